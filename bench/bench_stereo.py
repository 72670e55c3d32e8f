"""Benchmark of the stereo stage: one pair DSM and one full date (stereo + merge).

Usage (from the repository root)::

    .venv/bin/python bench/bench_stereo.py                 # the real Pléiades pair only
    .venv/bin/python bench/bench_stereo.py --site SITE_DIR --date YYYY-MM-DD [--truth TRUTH_DSM.tif]

``SITE_DIR`` is a simulated site (``stockvol simulate config/sim/skysat.yaml OUT`` writes
``OUT/site``); the date's scenes are read with :mod:`stockvol.scenes`, the grid is built from the
AOI, and the whole date is run in memory with :func:`stockvol.dsm.stereo_date` using the
delivered RPCs found in the site (pass ``--rpc-dir`` to use refined ones).  OpenCV is limited
to 2 threads.  Peak memory is the process's maximum resident set size.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from stockvol import dsm, io, pairs, stereo

log = logging.getLogger("bench.stereo")
REPO = Path(__file__).resolve().parents[1]


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def bench_pleiades(shared: Path) -> dict[str, float]:
    d = shared / "s2p_pair"
    img_a, img_b = io.read_image(d / "img_01.tif"), io.read_image(d / "img_02.tif")
    rpc_a, rpc_b = io.read_rpc(d / "img_01.tif"), io.read_rpc(d / "img_02.tif")
    ref, grid = io.read_raster(d / "dsm_s2p_reference.tif")
    roi = (150, 150, 700, 700)
    t0 = time.perf_counter()
    alts = stereo.alt_range_from_sift(img_a, img_b, rpc_a, rpc_b, roi, (rpc_a.alt_off - 1315, rpc_a.alt_off + 1315))
    t1 = time.perf_counter()
    out, info = stereo.pair_dsm(img_a, img_b, rpc_a, rpc_b, roi, alts, grid)
    t2 = time.perf_counter()
    dh = out - ref
    off = float(np.nanmedian(dh))
    return {"height_range_s": t1 - t0, "pair_dsm_s": t2 - t1, "median_abs_dh_m": float(np.nanmedian(np.abs(dh - off))),
            "offset_m": off, "valid_ratio_vs_s2p": float(np.isfinite(out).sum() / np.isfinite(ref).sum())}  # fmt: skip


def bench_site(site: Path, date: str, rpc_dir: Path | None, truth: Path | None) -> dict[str, object]:
    from stockvol.grid import grid_for_aoi
    from stockvol.scenes import build_inventory, list_candidates

    aoi = io.read_aoi(site / "aoi.geojson")
    ground = float(aoi.ground_alt_m or 0.0)
    inv = build_inventory(date, list_candidates(site).dates[date], aoi, ground)
    images, scenes = {}, []
    for s in inv.scenes:
        rpc_path = rpc_dir / f"{s.scene_id}.rpc" if rpc_dir else s.rpc_path
        images[s.scene_id] = io.read_image(s.image)
        scenes.append(pairs.Scene(s.scene_id, io.read_rpc(rpc_path), s.width, s.height))
    grid = grid_for_aoi(aoi.lonlat, 1.0)
    alts = (ground - 20.0, ground + 60.0)
    t0 = time.perf_counter()
    res = dsm.stereo_date(images, scenes, aoi.lonlat, ground, alts, grid)
    t1 = time.perf_counter()
    out: dict[str, object] = {
        "n_scenes": len(scenes), "n_pairs": len(res.pair_dsms), "date_s": t1 - t0,
        "pair_s": {k: v.seconds for k, v in res.pair_infos.items()}, "date_info": res.info.to_dict(),
    }  # fmt: skip
    if truth is not None and res.filled is not None:
        t, tgrid = io.read_raster(truth)
        if tgrid == grid:
            dh = res.filled - t
            out["median_abs_dh_vs_truth_m"] = float(np.nanmedian(np.abs(dh)))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", type=Path, default=REPO.parent / "shared" / "data")
    p.add_argument("--site", type=Path)
    p.add_argument("--date")
    p.add_argument("--rpc-dir", type=Path)
    p.add_argument("--truth", type=Path)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cv2.setNumThreads(2)
    result: dict[str, object] = {"pleiades": bench_pleiades(args.shared)}
    if args.site:
        result["site"] = bench_site(args.site, args.date, args.rpc_dir, args.truth)
    result["peak_rss_gb"] = peak_rss_gb()
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
