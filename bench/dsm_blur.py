"""The merged DSM's blur, measured against the simulator's truth: the Gaussian sigma that best explains it.

The stereo DSM is, to first order, the true surface seen through a low-pass filter (the matching window,
SGM's smoothness term, the sub-pixel refinement's averaging, the 5 x 5 median).  This registers a
run's merged DSM on the truth (3-D shift, as ``bench/dsm_vs_truth.py``), then for each sigma blurs the
truth with a Gaussian and reports the RMS of ``est - blur(truth)`` on the cells near a height edge
split into walls (cells within 6 m of a true slope steeper than 2.5 m/m:
buildings, galleries, machines) and pile flanks (true slope 0.3-1 m/m, away from anything steeper).  The best sigma is the DSM's blur; ``volume.dsm_blur_m`` takes its default from it.
The truth is used here only to measure.

    .venv/bin/python bench/dsm_blur.py RUN_DIR SITE_DIR [DATE ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.warp import Resampling, reproject

from stockvol.align import align_dsm, apply_shift

SIGMAS_M = (0.0, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0)


def _load(path: Path, like: rasterio.DatasetReader) -> np.ndarray:
    out = np.full((like.height, like.width), np.nan, np.float32)
    with rasterio.open(path) as t:
        reproject(t.read(1), out, src_transform=t.transform, src_crs=t.crs, dst_transform=like.transform,
                  dst_crs=like.crs, resampling=Resampling.average, dst_nodata=np.nan)  # fmt: skip
    return out.astype(np.float64)


def measure(run: Path, site: Path, date: str) -> dict[str, object]:
    with rasterio.open(run / "results" / "dsm_merged" / f"{date}.tif") as d:
        est = d.read(1).astype(np.float64)
        truth, ground = _load(site / "truth" / "dsm" / f"{date}.tif", d), _load(site / "truth" / "ground" / f"{date}.tif", d)
    res = align_dsm(truth, est, 1.0, max_shift_m=60.0)
    est = apply_shift(est, res, 1.0)
    ok = np.isfinite(est) & np.isfinite(truth)
    t0 = np.where(np.isfinite(truth), truth, np.nanmedian(truth)).astype(np.float32)
    gy, gx = np.gradient(t0)
    grad = np.hypot(gx, gy)

    def near(m: np.ndarray, px: int) -> np.ndarray:
        return cv2.dilate(m.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)

    # walls: only structures and machines are steeper than 2.5 m/m (piles <= 0.8, cut faces <= 1.7)
    walls = near(grad > 2.5, 6)
    flanks = near((grad > 0.3) & (grad < 1.0) & (truth - ground > 1.0), 2) & ~near(grad > 1.2, 8)
    sets = {"walls": ok & walls, "pile_flanks": ok & flanks}
    rms: dict[str, list[float]] = {k: [] for k in sets}
    for s in SIGMAS_M:
        b = cv2.GaussianBlur(t0, (0, 0), s) if s > 0 else t0
        r = est - b
        for k, m in sets.items():
            rr = r[m] - np.median(r[m]) if m.any() else np.array([np.nan])
            rms[k].append(float(np.sqrt(np.mean(rr**2))))
    return {"date": date, "cells": {k: int(m.sum()) for k, m in sets.items()}, "rms": rms,
            "best": {k: SIGMAS_M[int(np.nanargmin(v))] for k, v in rms.items()}}  # fmt: skip


def main(argv: list[str]) -> None:
    run, site = Path(argv[0]), Path(argv[1])
    dates = argv[2:] or sorted(p.stem for p in (run / "results" / "dsm_merged").glob("????-??-??.tif"))
    print("sigma_m     " + " ".join(f"{s:6.2f}" for s in SIGMAS_M))
    for date in dates:
        m = measure(run, site, date)
        for k, v in m["rms"].items():  # type: ignore[union-attr]
            print(f"{date} {k:10s} rms_m " + " ".join(f"{x:6.3f}" for x in v) + f"   best {m['best'][k]:.2f} m"
                  f" ({m['cells'][k]} cells)")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
