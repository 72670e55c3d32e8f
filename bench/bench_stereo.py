"""Benchmark of the stereo stage: one pair DSM and one full date (stereo + merge).

Usage (from the repository root)::

    .venv/bin/python bench/bench_stereo.py                 # the real Pléiades pair only
    .venv/bin/python bench/bench_stereo.py --site SITE_DIR --date YYYY-MM-DD [--truth TRUTH_DSM.tif]

``SITE_DIR`` is a simulated site (``stockvol simulate config/sim/skysat.yaml OUT`` writes it to
``OUT``); the date's scenes are read with :mod:`stockvol.scenes`, the grid is built from the AOI,
and the whole date is run in memory with :func:`stockvol.dsm.stereo_date` (pairs on ``--workers``
threads) with ``--rpcs``: ``delivered`` (the site's), ``ideal`` (the truth's ``rpc_true``, for
measurement), ``refined`` (bundle stage run first, untimed) or ``--rpc-dir``.  With ``--truth``
the pair and merged DSMs are compared with the true DSM (``--preset``: on the true pile cells
too).  OpenCV is limited
to 2 threads.  Peak memory is the process's maximum resident set size.
"""

from __future__ import annotations

import argparse
import json
import os
import logging
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from stockvol import dsm, io, pairs, stereo
from stockvol._typing import NDArrayb, NDArrayf
from stockvol.grid import Grid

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


def truth_on_grid(truth_path: Path, grid: Grid) -> NDArrayf:
    """The true DSM averaged over the cells of ``grid`` (mean of the truth cells centred in each)."""
    t, tgrid = io.read_raster(truth_path)
    if tgrid.epsg != grid.epsg:
        raise ValueError(f"{truth_path}: EPSG {tgrid.epsg} differs from the site grid's {grid.epsg}")
    xx, yy = tgrid.cell_centers()
    out, _ = stereo.rasterize_points(xx.ravel(), yy.ravel(), np.asarray(t, float).ravel(), grid)
    return out


def pile_mask(preset: str, date: str, grid: Grid, pile_min_m: float = 3.0) -> NDArrayb:
    """Cells of ``grid`` that are stockpile more than ``pile_min_m`` high with nothing on top
    (no machine boom, structure), from the simulator's world re-built from the preset (truth)."""
    from stockvol.simulate import load_config, plan_site, static_ground_albedo
    from stockvol.simulate.world import build_world

    plan = plan_site(load_config(preset))
    k = [d.date.isoformat() for d in plan.dates].index(date)
    world = build_world(plan.layout, plan.dates[k].state, plan.world_grid, static_ground_albedo(plan),
                        np.random.default_rng(0))  # fmt: skip
    pure = (world.pile_h > pile_min_m) & (np.abs(world.dsm - world.ground - world.pile_h) < 0.05)
    xx, yy = world.grid.cell_centers()
    frac, _ = stereo.rasterize_points(xx.ravel(), yy.ravel(), pure.ravel().astype(float), grid)
    return np.nan_to_num(frac) >= 1.0


def accuracy(dsm_m: NDArrayf, truth_m: NDArrayf, ground_m: NDArrayf, pile_min_m: float = 3.0,
             piles_mask: NDArrayb | None = None) -> dict[str, float]:  # fmt: skip
    """Median ``|dh|`` overall and on the piles (truth > ``pile_min_m`` above ground, or the true
    pile cells when ``piles_mask`` is given), NMAD on the flat ground."""
    dh = dsm_m - truth_m
    piles = (truth_m - ground_m) > pile_min_m
    flat = np.abs(truth_m - ground_m) < 0.05
    out = {"median_abs_dh_m": float(np.nanmedian(np.abs(dh))), "median_dh_m": float(np.nanmedian(dh))}
    if piles_mask is not None:
        pd = dh[piles_mask & np.isfinite(dh)]
        out["true_piles_median_abs_dh_m"] = float(np.median(np.abs(pd))) if pd.size else float("nan")
    pd = dh[piles & np.isfinite(dh)]
    out["piles_median_abs_dh_m"] = float(np.median(np.abs(pd))) if pd.size else float("nan")
    out["piles_coverage"] = float(np.isfinite(dh[piles]).mean()) if piles.any() else float("nan")
    fd = dh[flat & np.isfinite(dh)]
    out["flat_nmad_m"] = float(1.4826 * np.median(np.abs(fd - np.median(fd)))) if fd.size else float("nan")
    return out


def bench_site(site: Path, date: str, rpcs: str, rpc_dir: Path | None, truth: Path | None,
               alt_margins_m: tuple[float, float], kwargs: dict[str, object], preset: str | None = None,
               ) -> dict[str, object]:  # fmt: skip
    """One date of a simulated site.  ``rpcs``: ``delivered``, ``ideal`` (the truth's ``rpc_true``,
    measurement only), ``refined`` (the bundle stage on the delivered data, run first, not timed)
    or ``dir`` (``rpc_dir/<scene>.rpc``)."""
    from stockvol.grid import grid_for_aoi
    from stockvol.rpc import RPCModel
    from stockvol.scenes import build_inventory, list_candidates

    aoi = io.read_aoi(site / "aoi.geojson")
    ground = float(aoi.ground_alt_m or 0.0)
    inv = build_inventory(date, list_candidates(site).dates[date], aoi, ground)
    true_rpcs = {}
    if rpcs == "refined":  # the bundle stage on the delivered data (bench/bench_bundle.py's pipeline)
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import bench_bundle

        ba = bench_bundle.run_pipeline(site / date, site / "aoi.geojson")
        true_rpcs = dict(zip(ba["ids"], ba["result"].rpcs))
    if rpcs == "ideal":
        cams = io.read_json(site / "truth" / "cameras" / f"{date}.json")
        true_rpcs = {c["id"]: RPCModel.from_dict(c["rpc_true"]) for c in cams["scenes"]}
    images, scenes = {}, []
    for s in inv.scenes:
        if rpcs in ("ideal", "refined"):
            rpc = true_rpcs[s.scene_id]
        else:
            rpc = io.read_rpc(rpc_dir / f"{s.scene_id}.rpc" if rpcs == "dir" else s.rpc_path)
        images[s.scene_id] = io.read_image(s.image)
        scenes.append(pairs.Scene(s.scene_id, rpc, s.width, s.height))
    grid = grid_for_aoi(aoi.lonlat, 1.0)
    alts = (ground + alt_margins_m[0], ground + alt_margins_m[1])
    t0, c0 = time.perf_counter(), time.process_time()
    res = dsm.stereo_date(images, scenes, aoi.lonlat, ground, alts, grid, **kwargs)
    t1, c1 = time.perf_counter(), time.process_time()
    out: dict[str, object] = {
        "rpcs": rpcs, "n_scenes": len(scenes), "n_pairs": len(res.pair_dsms), "date_s": t1 - t0,
        "date_cpu_s": c1 - c0, "load_average_1min": os.getloadavg()[0], "peak_rss_after_date_gb": peak_rss_gb(),
        "pair_s": {k: round(v.seconds, 2) for k, v in res.pair_infos.items()},
        "pair_valid_fraction": {k: round(v.valid_fraction, 3) for k, v in res.pair_infos.items()},
        "pair_row_offsets_px": {k: [round(t.row_offset_px, 2) for t in v.tiles] for k, v in res.pair_infos.items()},
        "pair_disp_ranges_px": {k: [[round(x, 1) for x in t.disp_range_px] for t in v.tiles]
                                for k, v in res.pair_infos.items()},
        "date_info": res.info.to_dict(),
    }  # fmt: skip
    if truth is not None and res.filled is not None:
        t = truth_on_grid(truth, grid)
        g = truth_on_grid(truth.parent.parent / "ground" / truth.name, grid)
        pm = pile_mask(preset, date, grid) if preset else None
        out["merged_vs_truth"] = accuracy(res.merged.mean, t, g, piles_mask=pm)
        out["filled_vs_truth"] = accuracy(res.filled, t, g, piles_mask=pm)
        out["pairs_vs_truth"] = {k: accuracy(v, t, g, piles_mask=pm) for k, v in res.pair_dsms.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", type=Path, default=REPO / "tests" / "data")
    p.add_argument("--site", type=Path)
    p.add_argument("--date")
    p.add_argument("--rpcs", choices=("delivered", "ideal", "refined", "dir"), default="delivered",
                   help="delivered RPCs, ideal ones (truth cameras' rpc_true, measurement only), refined by the "
                        "bundle stage run first (not timed), or --rpc-dir")
    p.add_argument("--rpc-dir", type=Path)
    p.add_argument("--truth", type=Path)
    p.add_argument("--alt-margins", type=float, nargs=2, default=(-20.0, 60.0),
                   help="scene heights relative to the AOI ground height, metres")
    p.add_argument("--no-pleiades", action="store_true")
    p.add_argument("--preset", help="simulator preset of SITE (true pile cells for the accuracy)")
    p.add_argument("--min-overlap", type=float, default=200.0, help="pair selection, metres")
    p.add_argument("--tile-size", type=int, default=1200)
    p.add_argument("--workers", type=int, default=2, help="pairs processed concurrently (threads)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cv2.setNumThreads(2)
    result: dict[str, object] = {} if args.no_pleiades else {"pleiades": bench_pleiades(args.shared)}
    if args.site:
        rpcs = "dir" if args.rpc_dir else args.rpcs
        result["site"] = bench_site(args.site, args.date, rpcs, args.rpc_dir, args.truth, tuple(args.alt_margins),
                                    {"tile_size_px": args.tile_size, "n_workers": args.workers,
                                     "min_overlap_m": args.min_overlap}, args.preset)  # fmt: skip
    result["peak_rss_gb"] = peak_rss_gb()
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
