"""Benchmark: two versions of the code on one date, run alternately, so that the host's drift cancels.

This VM's speed drifts by a quarter to a third within minutes (BENCHMARKS, #12 sessions 12-13): two
runs of ``bench/bench_date.py`` minutes apart do not compare.  Here each revision is exported
(``git archive``) into a temporary folder, and ``bench/bench_date.py SITE DATE`` runs from each export
in turn, ``--rounds`` times (A B A B ...; the venv is this repository's, ``PYTHONPATH`` the export).
Printed: every run's CPU of all processes, wall and stereo rule, then per revision the median, and the
median and range of the paired differences (each B run against the A run before it).

    .venv/bin/python bench/bench_date_ab.py SITE 2020-04-13 --rev 64eff0d --rev HEAD --rounds 5
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_TOTAL = re.compile(r"wall ([\d.]+) s with -j\d+; CPU of every process of the run ([\d.]+) s")
_STEREO = re.compile(r"^stereo\s+\d+\s+[\d.na]+\s+([\d.]+)", re.MULTILINE)


def export(rev: str, dest: Path) -> Path:
    """The tree of ``rev`` (any git revision of this repository) in ``dest``."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", rev], cwd=REPO, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def one_run(tree: Path, site: Path, date: str, extra: list[str]) -> dict[str, float]:
    """``bench/bench_date.py`` of ``tree``: its wall, CPU of every process and stereo rule (sampled), seconds."""
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "bench/bench_date.py", str(site), date, *extra]
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    m = _TOTAL.search(out.stdout)
    if out.returncode != 0 or m is None:
        raise SystemExit(f"{tree}: bench_date failed ({out.returncode}):\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    s = _STEREO.search(out.stdout)
    return {"wall_s": float(m.group(1)), "cpu_s": float(m.group(2)), "stereo_s": float(s.group(1)) if s else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", type=Path, help="the site folder (aoi.geojson, one folder per date)")
    ap.add_argument("date", help="the date folder to run, YYYY-MM-DD")
    ap.add_argument("--rev", action="append", required=True, help="a git revision; give it twice (A, then B)")
    ap.add_argument("--rounds", type=int, default=3, help="A-B rounds (default 3)")
    ap.add_argument("--config", nargs="*", default=[], help="passed to bench_date.py --config")
    args = ap.parse_args()
    if len(args.rev) != 2:
        raise SystemExit("give --rev twice: the revision to compare against, then the one measured")
    extra = ["--config", *args.config] if args.config else []
    with tempfile.TemporaryDirectory() as tmp:
        trees = [export(rev, Path(tmp) / f"rev{k}") for k, rev in enumerate(args.rev)]
        runs: list[list[dict[str, float]]] = [[], []]
        for r in range(args.rounds):
            for k in (0, 1):
                res = one_run(trees[k], args.site.resolve(), args.date, extra)
                runs[k].append(res)
                print(f"round {r + 1} {args.rev[k]:>12}: CPU {res['cpu_s']:6.1f} s  wall {res['wall_s']:5.1f} s  "
                      f"stereo {res['stereo_s']:5.1f} s  (load {os.getloadavg()[0]:.1f})", flush=True)  # fmt: skip
    for key, name in (("cpu_s", "CPU of every process"), ("wall_s", "wall"), ("stereo_s", "stereo rule")):
        med = [statistics.median(x[key] for x in runs[k]) for k in (0, 1)]
        diff = [b[key] - a[key] for a, b in zip(runs[0], runs[1])]
        print(f"{name:>21}: {args.rev[0]} median {med[0]:.1f} s, {args.rev[1]} median {med[1]:.1f} s; "
              f"paired B - A median {statistics.median(diff):+.1f} s (range {min(diff):+.1f} .. {max(diff):+.1f})")


if __name__ == "__main__":
    main()
