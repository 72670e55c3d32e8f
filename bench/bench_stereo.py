"""Benchmark of the stereo stage: the real Pléiades pair against s2p (and CARS), simulated dates.

Usage (from the repository root)::

    .venv/bin/python bench/bench_stereo.py [--cars /tmp/cars_venv/bin/cars]     # the Pléiades pair
    .venv/bin/python bench/bench_stereo.py --no-pleiades --site SITE_DIR --date YYYY-MM-DD --rpcs ideal \\
        --truth SITE_DIR/truth/dsm/YYYY-MM-DD.tif --preset skysat                # one date in memory
    .venv/bin/python bench/bench_stereo.py --no-pleiades --run RUN_DIR --site SITE_DIR --preset small
                                                                                 # a workflow run's DSMs

**Pléiades** (``tests/data/s2p_pair``): stockvol's pair DSM on s2p's ROI and 0.5 m grid, and, when the
``cars`` executable is given or on the PATH, CARS on the whole scene pair (``pip install cars`` in
its own venv; a flat initial DEM at the site's height, from stockvol's SIFT height range).  Both are
timed (wall and CPU of the process / of the child process) and compared with s2p's DSM after one
vertical offset each (CARS writes heights above the EGM96 geoid): median ``|dh|`` and the share of
s2p's valid cells that hold a height.

**A date in memory** (``--site --date``): the scenes of the date, pairs selected, stereo + merge with
:func:`stockvol.dsm.stereo_date` on ``--workers`` threads, with ``--rpcs`` ``delivered``, ``ideal``
(the truth's ``rpc_true``, measurement only) or ``refined`` (the bundle stage first, untimed).

**A workflow run** (``--run RUN_DIR --site SITE``): every merged DSM of the run (refined RPCs) is
registered on the truth by a 3-D translation (the bundle's frame is free) and measured.  With
``--date`` too: what each extra pair of that date buys (:func:`pair_value`).

Fidelity (the truth only measures): ``k`` of the fit ``dh = k h`` on the pure pile cells (``h`` the
true pile height, ``k < 0`` = compressed heights), by least squares and robustly (Huber weights), the
error of each cone's volume (the heights above the true ground over the cone's footprint grown by 3 m,
against the truth's on the same cells), the same for all the stock (``stock_volume_err``: the stock's
footprint grown by 3 m, without the cells within 4 m of other objects), the NMAD on the flat bare
ground, and median ``|dh|`` on the piles.  The least-squares ``k`` is mostly the DSM's resolution: the
pure pile cells stop at 3 m, so a blur that takes height off the crests and moves it onto the toes
lowers it without any volume lost; ``truth_blurred_vs_truth`` gives what the metrics read on the truth
blurred by a Gaussian of 0.5, 1 and 1.5 m (skysat 2020-04-13: ``k`` -0.15, -0.64, -1.32 %, every volume
within 0.1 %).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import scipy.ndimage as ndi

from stockvol import dsm, io, pairs, stereo
from stockvol._typing import NDArrayb, NDArrayf
from stockvol.grid import Grid

log = logging.getLogger("bench.stereo")
REPO = Path(__file__).resolve().parents[1]


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def vs_reference(dsm_m: NDArrayf, ref_m: NDArrayf) -> dict[str, float]:
    """Median ``|dh|`` after one vertical offset, and the share of the reference's valid cells covered."""
    dh = dsm_m - ref_m
    off = float(np.nanmedian(dh))
    ok = np.isfinite(ref_m)
    return {"median_abs_dh_m": float(np.nanmedian(np.abs(dh - off))), "offset_m": off,
            "share_of_s2p_cells": float(np.isfinite(dsm_m[ok]).mean())}  # fmt: skip


def bench_pleiades(data: Path, params: stereo.StereoParams) -> dict[str, object]:
    d = data / "s2p_pair"
    cfg = json.loads((d / "s2p_config.json").read_text())
    roi = tuple(cfg["roi"][k] for k in ("x", "y", "w", "h"))
    img_a, img_b = io.read_image(d / "img_01.tif"), io.read_image(d / "img_02.tif")
    rpc_a, rpc_b = io.read_rpc(d / "img_01.tif"), io.read_rpc(d / "img_02.tif")
    ref, grid = io.read_raster(d / "dsm_s2p_reference.tif")
    t0, c0 = time.perf_counter(), time.process_time()
    coarse = (rpc_a.alt_off - rpc_a.alt_scale, rpc_a.alt_off + rpc_a.alt_scale)
    alts = stereo.alt_range_from_sift(img_a, img_b, rpc_a, rpc_b, roi, coarse)
    out, info = stereo.pair_dsm(img_a, img_b, rpc_a, rpc_b, roi, alts, grid, params)
    t1, c1 = time.perf_counter(), time.process_time()
    return {"roi": list(roi), "alt_range_m": list(alts), "wall_s": t1 - t0, "cpu_s": c1 - c0,
            **vs_reference(out, ref)}  # fmt: skip


def bench_cars(data: Path, cars: str, site_alt_m: float, workdir: Path) -> dict[str, object]:
    """CARS on the whole scene pair at s2p's resolution and EPSG; its DSM resampled on s2p's grid."""
    import rasterio
    from rasterio.transform import from_origin
    from rasterio.warp import Resampling, reproject

    d = (data / "s2p_pair").resolve()
    ref, grid = io.read_raster(d / "dsm_s2p_reference.tif")
    rpc = io.read_rpc(d / "img_01.tif")
    lon, lat = rpc.localization(np.array([0.0, 1024, 0, 1024]), np.array([0.0, 0, 1024, 1024]), np.full(4, site_alt_m))
    dem = workdir / "flat_dem.tif"  # CARS needs an initial elevation; SRTM is not here: the site's height
    n, step = 64, (float(lon.max() - lon.min()) + 0.1) / 64
    with rasterio.open(dem, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(float(lon.min()) - 0.05, float(lat.max()) + 0.05, step, step)) as f:
        f.write(np.full((1, n, n), site_alt_m, np.float32))  # fmt: skip
    sensor = {k: {"image": str(d / f"img_0{i}.tif"), "geomodel": {"path": str(d / f"img_0{i}.tif"), "model_type": "RPC"}}
              for i, k in ((1, "one"), (2, "two"))}  # fmt: skip
    conf = {"input": {"sensors": sensor, "pairing": [["one", "two"]], "initial_elevation": {"dem": str(dem)}},
            "output": {"directory": str(workdir / "out"), "resolution": grid.gsd_m, "epsg": grid.epsg}}  # fmt: skip
    (workdir / "cars.json").write_text(json.dumps(conf, indent=1))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([cars, str(workdir / "cars.json")], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    out = {"wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode}
    dsm_path = workdir / "out" / "dsm" / "dsm.tif"
    if proc.returncode != 0 or not dsm_path.exists():
        out["error"] = proc.stderr[-2000:]
        return out
    est = np.full(ref.shape, np.nan, np.float32)
    with rasterio.open(dsm_path) as f:
        reproject(f.read(1, masked=True).filled(np.nan).astype(np.float32), est, src_transform=f.transform,
                  src_crs=f.crs, dst_transform=grid.transform, dst_crs=f"EPSG:{grid.epsg}", src_nodata=np.nan,
                  dst_nodata=np.nan, resampling=Resampling.bilinear)  # fmt: skip
    return {**out, **vs_reference(est.astype(np.float64), ref)}


def truth_on_grid(truth_path: Path, grid: Grid) -> NDArrayf:
    """The true DSM averaged over the cells of ``grid`` (mean of the truth cells centred in each)."""
    t, tgrid = io.read_raster(truth_path)
    if tgrid.epsg != grid.epsg:
        raise ValueError(f"{truth_path}: EPSG {tgrid.epsg} differs from the site grid's {grid.epsg}")
    xx, yy = tgrid.cell_centers()
    out, _ = stereo.rasterize_points(xx.ravel(), yy.ravel(), np.asarray(t, float).ravel(), grid)
    return out


def world_masks(preset: str, date: str, grid: Grid, pile_min_m: float = 3.0
                ) -> tuple[NDArrayb, list[NDArrayb], NDArrayb]:  # fmt: skip
    """From the simulator's world (truth, measurement only), on ``grid``: the cells that are stockpile
    more than ``pile_min_m`` high with nothing on top, each cone's footprint grown by 3 m, and the stock's
    footprint grown by 3 m without the cells within 4 m of anything else standing on the ground (what the
    piles' volume is measured on: a DSM's blur moves no volume out of it)."""
    from stockvol.simulate import load_config, plan_site, static_ground_albedo
    from stockvol.simulate.world import build_world

    plan = plan_site(load_config(preset))
    k = [d.date.isoformat() for d in plan.dates].index(date)
    world = build_world(plan.layout, plan.dates[k].state, plan.world_grid, static_ground_albedo(plan),
                        np.random.default_rng(0))  # fmt: skip
    pure = (world.pile_h > pile_min_m) & (np.abs(world.dsm - world.ground - world.pile_h) < 0.05)
    xx, yy = world.grid.cell_centers()

    def on_grid(v: NDArrayf) -> NDArrayf:
        return np.nan_to_num(stereo.rasterize_points(xx.ravel(), yy.ravel(), v.ravel().astype(float), grid)[0])

    lab, _ = ndi.label(world.pile_h > 0)
    cones = []
    for slot in plan.layout.slots:
        if slot.kind != "cone":
            continue
        r, c = world.grid.index(np.array([slot.base.x_m]), np.array([slot.base.y_m]))
        cid = lab[int(r[0]), int(c[0])]
        if cid == 0:  # the slot is empty on this date
            continue
        cones.append(ndi.binary_dilation(on_grid(lab == cid) > 0, iterations=3))
    other = ndi.binary_dilation(on_grid(world.dsm - world.ground - world.pile_h > 0.05) > 0, iterations=4)
    stock = ndi.binary_dilation(on_grid(world.pile_h > 0) > 0, iterations=3) & ~other
    return on_grid(pure) >= 1.0, cones, stock


def robust_line(h: NDArrayf, dh: NDArrayf, n_iter: int = 10, c: float = 1.5) -> tuple[float, float]:
    """``(b, k)`` of ``dh = b + k h`` by iteratively reweighted least squares with Huber weights (``c`` NMADs)."""
    a = np.c_[np.ones(h.size), h]
    w = np.ones(h.size)
    coef = np.zeros(2)
    for _ in range(n_iter):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(a * sw[:, None], dh * sw, rcond=None)[0]
        r = np.abs(dh - a @ coef)
        s = 1.4826 * float(np.median(r)) + 1e-9
        w = np.minimum(1.0, c * s / np.maximum(r, 1e-9))
    return float(coef[0]), float(coef[1])


def fidelity(dsm_m: NDArrayf, truth_m: NDArrayf, ground_m: NDArrayf, piles: NDArrayb,
             cones: list[NDArrayb], stock: NDArrayb | None = None) -> dict[str, object]:  # fmt: skip
    """``k`` of ``dh = k h`` on the pile cells (least squares, and robust), cone volume errors, the piles'
    volume error on ``stock`` (their footprint grown by 3 m, away from other objects), flat NMAD, median
    |dh| on the piles."""
    dh = dsm_m - truth_m
    h = truth_m - ground_m
    sel = piles & np.isfinite(dh)
    flat = (np.abs(h) < 0.05) & np.isfinite(dh)
    k = k_robust = float("nan")
    if sel.any() and flat.any():  # dh = b + k h on the pile and flat cells: the flat ground fixes b
        both = sel | flat
        k = float(np.linalg.lstsq(np.c_[np.ones(both.sum()), h[both]], dh[both], rcond=None)[0][1])
        k_robust = robust_line(h[both], dh[both])[1]
    on = None if stock is None else stock & np.isfinite(dsm_m)
    vol_err = float(np.sum(dsm_m[on] - ground_m[on]) / np.sum(h[on]) - 1.0) if on is not None and on.any() else None
    fd = dh[flat]
    errs = []
    for m in cones:
        true_v = float(np.nansum(h[m]))
        if true_v < 500.0 or np.isnan(dsm_m[m]).mean() > 0.02:
            continue  # empty slot or voids in the footprint: not a measure of the stereo's shape
        errs.append(float(np.nansum(dsm_m[m] - ground_m[m])) / true_v - 1.0)
    e = np.array(errs)
    return {"k_dh_per_h": k, "k_robust_dh_per_h": k_robust, "stock_volume_err": vol_err,
            "piles_median_abs_dh_m": float(np.median(np.abs(dh[sel]))) if sel.any() else None,
            "piles_coverage": float(np.isfinite(dh[piles]).mean()) if piles.any() else None,
            "flat_nmad_m": float(1.4826 * np.median(np.abs(fd - np.median(fd)))) if fd.size else None,
            "n_cones": len(errs), "cone_volume_err_median": float(np.median(e)) if len(e) else None,
            "cone_volume_err_worst": float(e[np.argmax(np.abs(e))]) if len(e) else None,
            "cone_volume_within_2pct": float(np.mean(np.abs(e) <= 0.02)) if len(e) else None}  # fmt: skip


def bench_run(run: Path, site: Path, preset: str) -> dict[str, object]:
    """Every merged DSM of a workflow run, registered on the truth (3-D translation), then measured."""
    from stockvol.align import align_dsm, apply_shift

    grid = Grid.from_dict(io.read_json(run / "results" / "site" / "grid.json"))
    out: dict[str, object] = {}
    for p in sorted((run / "results" / "dsm_merged").glob("????-??-??.tif")):
        date = p.stem
        est, _ = io.read_raster(p)
        truth = truth_on_grid(site / "truth" / "dsm" / f"{date}.tif", grid)
        ground = truth_on_grid(site / "truth" / "ground" / f"{date}.tif", grid)
        shift = align_dsm(truth, est, grid.gsd_m, max_shift_m=60.0)
        piles, cones, stock = world_masks(preset, date, grid)
        out[date] = {"shift_m": [shift.dx_m, shift.dy_m, shift.dz_m],
                     **fidelity(apply_shift(est, shift, grid.gsd_m), truth, ground, piles, cones, stock)}  # fmt: skip
    return out


def pair_value(run: Path, site: Path, date: str, preset: str) -> list[dict[str, object]]:
    """What each extra pair of a workflow run's date buys: the pairs are added one at a time, each
    time the one that adds the most cells to the merge (then, once everything is covered, the one
    whose cells are seen by the fewest pairs so far), and the merge (NaN-aware mean) is measured
    against the truth after one 3-D registration (that of the whole date's merge)."""
    from stockvol.align import align_dsm, apply_shift

    grid = Grid.from_dict(io.read_json(run / "results" / "site" / "grid.json"))
    paths = sorted((run / "results" / "dsm" / date).glob("*.tif"))
    stack = np.stack([io.read_raster(q)[0] for q in paths])
    truth = truth_on_grid(site / "truth" / "dsm" / f"{date}.tif", grid)
    ground = truth_on_grid(site / "truth" / "ground" / f"{date}.tif", grid)
    full = dsm.merge_pair_dsms(list(stack)).mean
    shift = align_dsm(truth, full, grid.gsd_m, max_shift_m=60.0)
    piles, cones, stock = world_masks(preset, date, grid)
    count = np.zeros(grid.shape)
    left, out = list(range(len(paths))), []
    while left:
        gains = [float(np.sum(np.isfinite(stack[i]) & (count == 0))) or -float(np.nanmean(
            np.where(np.isfinite(stack[i]), count, np.nan))) for i in left]  # fmt: skip
        best = left.pop(int(np.argmax(gains)))
        count += np.isfinite(stack[best])
        merged = dsm.merge_pair_dsms([stack[i] for i in range(len(paths)) if i not in left]).mean
        m = fidelity(apply_shift(merged, shift, grid.gsd_m), truth, ground, piles, cones, stock)
        out.append({"n_pairs": len(paths) - len(left), "added": paths[best].stem,
                    "aoi_cells_covered": int(np.sum(count > 0)), "median_pairs_per_cell": float(np.median(count[count > 0])),
                    **{k: m[k] for k in ("k_dh_per_h", "stock_volume_err", "piles_median_abs_dh_m", "flat_nmad_m",
                                         "cone_volume_err_median")}})  # fmt: skip
    return out


def bench_site_inputs(site: Path, date: str, rpcs: str, alt_margins_m: tuple[float, float] = (-20.0, 60.0)
                      ) -> tuple[dict[str, NDArrayf], list[pairs.Scene], Any, float, tuple[float, float], Grid]:  # fmt: skip
    """A simulated date's images, scenes (``rpcs``: ``delivered``, ``ideal`` = the truth's ``rpc_true``,
    measurement only, or ``refined`` = the bundle stage first, untimed), AOI, ground height, scene height
    range and the site's 1 m grid."""
    from stockvol.grid import grid_for_aoi
    from stockvol.rpc import RPCModel
    from stockvol.scenes import build_inventory, list_candidates

    aoi = io.read_aoi(site / "aoi.geojson")
    ground = float(aoi.ground_alt_m or 0.0)
    inv = build_inventory(date, list_candidates(site).dates[date], aoi, ground)
    chosen: dict[str, RPCModel] = {}
    if rpcs == "refined":  # the bundle stage on the delivered data (bench/bench_bundle.py's pipeline)
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import bench_bundle

        ba = bench_bundle.run_pipeline(site / date, site / "aoi.geojson")
        chosen = dict(zip(ba["ids"], ba["result"].rpcs))
    if rpcs == "ideal":
        cams = io.read_json(site / "truth" / "cameras" / f"{date}.json")
        chosen = {c["id"]: RPCModel.from_dict(c["rpc_true"]) for c in cams["scenes"]}
    images, scenes = {}, []
    for s in inv.scenes:
        images[s.scene_id] = io.read_image(s.image)
        scenes.append(pairs.Scene(s.scene_id, chosen.get(s.scene_id) or io.read_rpc(s.rpc_path), s.width, s.height))
    grid = grid_for_aoi(aoi.lonlat, 1.0, 0.0)
    return images, scenes, aoi, ground, (ground + alt_margins_m[0], ground + alt_margins_m[1]), grid


def bench_site(site: Path, date: str, rpcs: str, truth: Path | None, alt_margins_m: tuple[float, float],
               params: stereo.StereoParams, n_workers: int, preset: str | None = None) -> dict[str, object]:  # fmt: skip
    """One date of a simulated site in memory (``rpcs``: ``delivered``, ``ideal`` or ``refined``)."""
    images, scenes, aoi, ground, alts, grid = bench_site_inputs(site, date, rpcs, alt_margins_m)
    t0, c0 = time.perf_counter(), time.process_time()
    res = dsm.stereo_date(images, scenes, aoi.lonlat, ground, alts, grid, params, n_workers=n_workers,
                          refined_rpcs=rpcs != "delivered")
    t1, c1 = time.perf_counter(), time.process_time()
    out: dict[str, object] = {
        "rpcs": rpcs, "n_scenes": len(scenes), "n_pairs": len(res.pair_dsms), "date_s": t1 - t0,
        "date_cpu_s": c1 - c0, "load_average_1min": os.getloadavg()[0], "peak_rss_after_date_gb": peak_rss_gb(),
        "pair_s": {k: round(v.seconds, 2) for k, v in res.pair_infos.items()},
        "pair_valid_fraction": {k: round(v.valid_fraction, 3) for k, v in res.pair_infos.items()},
        "pair_row_offsets_px": {k: [round(t.row_offset_px, 2) for t in v.tiles] for k, v in res.pair_infos.items()},
        "date_info": res.info.to_dict(),
    }  # fmt: skip
    if truth is not None and res.filled is not None:
        t = truth_on_grid(truth, grid)
        g = truth_on_grid(truth.parent.parent / "ground" / truth.name, grid)
        piles, cones, stock = world_masks(preset, date, grid) if preset else ((t - g) > 3.0, [], None)
        out["merged_vs_truth"] = fidelity(res.merged.mean, t, g, piles, cones, stock)
        out["pairs_vs_truth"] = {k: fidelity(v, t, g, piles, []) for k, v in res.pair_dsms.items()}
        # the same metrics on the truth itself blurred by a Gaussian PSF: what a DSM with no height error reads
        keys = ("k_dh_per_h", "k_robust_dh_per_h", "stock_volume_err", "cone_volume_err_worst")
        out["truth_blurred_vs_truth"] = {}
        for s in (0.5, 1.0, 1.5):
            blurred = cv2.GaussianBlur(t.astype(np.float32), (0, 0), s / grid.gsd_m).astype(np.float64)
            f = fidelity(blurred, t, g, piles, cones, stock)
            out["truth_blurred_vs_truth"][f"{s:.2f}"] = {k: f[k] for k in keys}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=REPO / "tests" / "data", help="holds s2p_pair/")
    p.add_argument("--cars", help="the cars executable (default: `cars` on the PATH, if any)")
    p.add_argument("--no-pleiades", action="store_true")
    p.add_argument("--site", type=Path)
    p.add_argument("--date")
    p.add_argument("--run", type=Path, help="a workflow run folder (with results/): measure its merged DSMs")
    p.add_argument("--rpcs", choices=("delivered", "ideal", "refined"), default="delivered")
    p.add_argument("--truth", type=Path)
    p.add_argument("--alt-margins", type=float, nargs=2, default=(-20.0, 60.0),
                   help="scene heights relative to the AOI ground height, metres")
    p.add_argument("--preset", help="simulator preset of SITE (true pile cells and cones for the fidelity)")
    p.add_argument("--workers", type=int, default=2, help="pairs processed concurrently (threads)")
    p.add_argument("--stereo", default="{}", help="JSON of stereo config keys overriding the schema's defaults")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cv2.setNumThreads(2)
    params = stereo.StereoParams.from_config(json.loads(args.stereo))
    result: dict[str, object] = {"stereo_params": params.__dict__}
    if not args.no_pleiades:
        result["pleiades_stockvol"] = ours = bench_pleiades(args.data, params)
        cars = args.cars or shutil.which("cars")
        if cars:
            with tempfile.TemporaryDirectory(prefix="bench_cars_") as tmp:
                result["pleiades_cars"] = c = bench_cars(args.data, cars, float(np.mean(ours["alt_range_m"])), Path(tmp))
            result["cars_over_stockvol_wall"] = c["wall_s"] / ours["wall_s"]
    if args.run and args.date:
        result["pair_value"] = pair_value(args.run, args.site, args.date, args.preset)
    elif args.run:
        result["run"] = bench_run(args.run, args.site, args.preset)
    elif args.site:
        result["site"] = bench_site(args.site, args.date, args.rpcs, args.truth, tuple(args.alt_margins), params,
                                    args.workers, args.preset)  # fmt: skip
    result["peak_rss_gb"] = peak_rss_gb()
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
