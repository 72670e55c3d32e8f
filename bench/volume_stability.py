"""How far each date's volume moves when the DSMs move by millimetres: the stability of the volume stage's decisions.

The volume stage decides component by component (pile or not, from slopes, material, the pairs' agreement and
the neighbours' votes), and a component's outline follows the band's thresholds.  A decision on the edge of a
threshold flips with a change of the DSM far below its noise: a stereo change of a few millimetres (median)
moved one rendered yard by 8 points (BENCHMARKS, #12 session 13).  This bench measures that: the volume stage
alone (:func:`stockvol.volume.series_from_config`, as ``bench/volume_on_run.py`` runs it) on a finished run's
aligned DSMs, then ``--draws`` times on the same DSMs plus white Gaussian noise of ``--sigma-m`` per cell
(seeds 1 .. draws).  Printed per date: the error against the truth (when the site has one), the range of the
draws' volumes against the unperturbed one, and the largest move; then the share of dates that move by more
than 1 %.

    .venv/bin/python bench/volume_stability.py RUN SITE [--sigma-m 0.005] [--draws 5]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from volume_on_run import load_run, run_series, site_truth  # noqa: E402


def volumes(r: dict, dsms: np.ndarray) -> list[float]:
    return [row.volume_m3 for row in run_series(r, dsms).rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the run folder (holds results/)")
    ap.add_argument("site", type=Path, help="the site folder (holds aoi.geojson, truth/)")
    ap.add_argument("--sigma-m", type=float, default=0.005, help="std of the added per-cell noise, metres")
    ap.add_argument("--draws", type=int, default=5, help="perturbed runs (seeds 1 .. draws)")
    args = ap.parse_args()
    r = load_run(args.run, args.site)
    base = np.array(volumes(r, r["dsms"]))
    draws = []
    for seed in range(1, args.draws + 1):
        noise = np.random.default_rng(seed).normal(0.0, args.sigma_m, r["dsms"].shape).astype(np.float32)
        draws.append(volumes(r, r["dsms"] + noise))
    rel = 100.0 * (np.array(draws) / base[None, :] - 1.0)  # (draws, dates), % of the unperturbed volume
    truth = site_truth(args.site)
    for t, date in enumerate(r["dates"]):
        tv = truth.get(date)
        err = f"{100 * (base[t] - tv) / tv:+7.2f} %" if tv else "      -"
        print(f"{args.run}  {date}  error {err}  perturbed {rel[:, t].min():+6.2f} .. {rel[:, t].max():+6.2f} %  "
              f"largest {np.abs(rel[:, t]).max():5.2f} %")  # fmt: skip
    moved = np.abs(rel).max(axis=0)
    print(f"{len(base)} dates, sigma {args.sigma_m} m, {args.draws} draws: {int((moved > 1.0).sum())} dates move by more "
          f"than 1 %, the largest {moved.max():.2f} %, median {np.median(moved):.2f} %")  # fmt: skip


if __name__ == "__main__":
    main()
