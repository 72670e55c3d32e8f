"""Merged DSM of a workflow run vs the simulator truth, after removing the absolute 3-D shift.

The bundle adjustment is relative (a reference camera per date is fixed), so a date DSM keeps that
camera's geolocation error (10-30 m on the simulator); this registers the DSM on the truth with the
alignment stage, then reports the median |dh| on the pile cells (truth > 3 m above ground).  The truth
is used here only to measure.

    .venv/bin/python bench/dsm_vs_truth.py RUN_DIR SITE_DIR DATE
"""

from __future__ import annotations

import sys

import numpy as np
import rasterio
from rasterio.warp import Resampling, reproject

from stockvol.align import align_dsm, apply_shift


def main(run: str, site: str, date: str) -> None:
    with rasterio.open(f"{run}/results/dsm_merged/{date}.tif") as d:
        est, tr, crs = d.read(1).astype(np.float64), d.transform, d.crs

    def load(kind: str) -> np.ndarray:
        out = np.full(est.shape, np.nan, np.float32)
        with rasterio.open(f"{site}/truth/{kind}/{date}.tif") as t:
            reproject(t.read(1), out, src_transform=t.transform, src_crs=t.crs, dst_transform=tr, dst_crs=crs,
                      resampling=Resampling.average, dst_nodata=np.nan)  # fmt: skip
        return out.astype(np.float64)

    truth, ground = load("dsm"), load("ground")
    res = align_dsm(truth, est, 1.0, max_shift_m=60.0)
    dh = apply_shift(est, res, 1.0) - truth
    piles = np.isfinite(dh) & (truth - ground > 3)
    print(f"{date}: shift to truth ({res.dx_m:.2f}, {res.dy_m:.2f}, {res.dz_m:.2f}) m; median |dh| on piles "
          f"{np.median(np.abs(dh[piles])):.2f} m, everywhere {np.nanmedian(np.abs(dh)):.2f} m")


if __name__ == "__main__":
    main(*sys.argv[1:4])
