"""Benchmark: generate one full-size ``skysat`` date (8 scenes of 3199 x 1349 px over 1.6 km²).

Prints the wall time of each phase and the peak memory (``resource.getrusage``), plus the
machine (nproc, CPU model).  Files go to a temporary folder that is deleted afterwards.

    .venv/bin/python bench/bench_simulate.py [--dates N]
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from stockvol.simulate import load_config, run_simulation


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dates", type=int, default=1)
    parser.add_argument("--preset", default="skysat")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    cfg = load_config(args.preset)
    cfg = replace(cfg, schedule=replace(cfg.schedule, n_dates=args.dates))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_simulation(cfg, Path(tmp) / "site")
        wall = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in (Path(tmp) / "site").rglob("*") if p.is_file())
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    sys.stdout.write(
        f"preset {args.preset}: {args.dates} date(s) x {cfg.sensor.n_scenes} scenes of {cfg.sensor.width_px} x "
        f"{cfg.sensor.height_px} px: {wall:.1f} s wall ({wall / args.dates:.1f} s per date), peak RSS "
        f"{peak_gb:.2f} GB, output {size / 1e6:.0f} MB\nmachine: nproc {os.cpu_count()}, {cpu_model()}, "
        f"load {os.getloadavg()[0]:.1f}\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
