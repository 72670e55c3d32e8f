"""Check: the time-series stage on a simulated site's *true* DSMs (noise and 3-D shifts added) vs its truth.

Measures alignment, volumes and the fitted density against ``truth/`` of ``stockvol simulate`` output
(the truth only measures; nothing of it enters the computation except the DSM surfaces themselves,
which stand in for the stereo DSMs).  The 0.5 m truth DSM is block-averaged to the 1 m site grid and,
with ``--blur-m``, blurred by a Gaussian of that sigma (a stereo DSM's resolution).

    OPENBLAS_NUM_THREADS=1 .venv/bin/stockvol simulate small /tmp/sim_small --dates 6
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/check_sim_volumes.py /tmp/sim_small
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from stockvol import io
from stockvol.align import align_to_reference, shift_image
from stockvol.grid import Grid
from stockvol.validate import fit_density
from stockvol.volume import SeriesParams, volume_series


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", type=Path, help="output folder of `stockvol simulate`")
    ap.add_argument("--noise-m", type=float, default=0.25)
    ap.add_argument("--blur-m", type=float, default=0.0,
                    help="Gaussian blur of each true DSM, metres (a stereo DSM's resolution; bench/dsm_blur.py)")
    ap.add_argument("--dtm", default="plane")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    site = io.read_json(args.site / "truth" / "site.json")
    dates, v_true, _ = io.read_volumes_csv(args.site / "truth" / "volumes.csv")
    dsms, shifts = [], []
    for k, d in enumerate(dates):
        z, g = io.read_raster(args.site / "truth" / "dsm" / f"{d}.tif")
        f = int(round(1.0 / g.gsd_m))
        h, w = (z.shape[0] // f) * f, (z.shape[1] // f) * f
        z1 = z[:h, :w].reshape(h // f, f, w // f, f).mean(axis=(1, 3))
        if args.blur_m > 0:
            z1 = cv2.GaussianBlur(z1.astype(np.float32), (0, 0), args.blur_m / (g.gsd_m * f)).astype(np.float64)
        dx, dy, dz = (0.0, 0.0, 0.0) if k == 0 else (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1))
        dsms.append(shift_image(z1, -dy, dx, 2) + dz + rng.normal(0, args.noise_m, z1.shape))
        shifts.append((dx, dy, dz))
    grid = Grid(g.epsg, g.x0_m, g.y0_m, g.gsd_m * f, w // f, h // f)
    out = [align_to_reference(dsms[0], z, grid.gsd_m, is_reference=k == 0, max_shift_m=10.0)
           for k, z in enumerate(dsms)]
    res = volume_series(np.stack([a for a, _ in out]), dates, grid.gsd_m, (grid.x0_m, grid.y0_m),
                        shifts=[r for _, r in out], params=SeriesParams(dtm_method=args.dtm))  # fmt: skip
    lines = [f"{args.site}: {len(dates)} dates, grid {grid.width} x {grid.height} at {grid.gsd_m} m, "
             f"noise {args.noise_m} m, blur {args.blur_m} m, dtm {args.dtm}"]  # fmt: skip
    for (_, r), s, row, vt in zip(out, shifts, res.rows, v_true):
        lines.append(f"{row.date}: shift error ({r.dx_m + s[0]:+.3f}, {r.dy_m + s[1]:+.3f}, {r.dz_m + s[2]:+.3f}) m; "
                     f"V {row.volume_m3:.0f} vs true {vt:.0f} m3 ({100 * (row.volume_m3 / vt - 1):+.2f} %, "
                     f"1-sigma {100 * row.uncertainty_m3 / vt:.2f} %), "
                     f"strict {100 * (row.volume_strict_m3 / vt - 1):+.1f} %, "
                     f"{row.n_piles} piles {' '.join(row.flags)}")  # fmt: skip
    m_dates, tonnes = io.read_measurements_csv(args.site / "measurements.csv")
    fit = fit_density(dates, [r.volume_m3 for r in res.rows], m_dates, tonnes)
    true_a = float(site["density_t_m3"])
    lines.append(f"density a = {fit.a_t_per_m3:.4f} t/m3 vs true {true_a} "
                 f"({100 * (fit.a_t_per_m3 / true_a - 1):+.1f} %), "
                 f"b = {fit.b_t:.0f} t, R2 {fit.r2_train:.3f}")  # fmt: skip
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
