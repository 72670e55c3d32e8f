"""Truth helpers for the stereo/DSM tests on the simulated ``tiny`` site (measurement only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stockvol import io, pairs, stereo
from stockvol.camera import PinholeCamera
from stockvol.grid import Grid, grid_for_aoi
from stockvol.rpc import RPCModel, fit_rpc
from stockvol.scenes import build_inventory, list_candidates
from stockvol.simulate.world import build_world


def ideal_rpc(
    scene_truth: dict, delivered: RPCModel, width: int, height: int, alt_range_m: tuple[float, float]
) -> RPCModel:
    """An RPC fitted to the TRUE pinhole camera over the scene's footprint (the ideal refined RPC)."""
    cam = PinholeCamera(np.array(scene_truth["K"]), np.array(scene_truth["R"]), np.array(scene_truth["center_ecef"]))
    cc, rr = np.meshgrid([0.0, width], [0.0, height])
    lons, lats = [], []
    for alt in alt_range_m:
        lon, lat = delivered.localization(cc.ravel(), rr.ravel(), np.full(4, alt))
        lons.append(lon)
        lats.append(lat)
    lon, lat = np.concatenate(lons), np.concatenate(lats)
    pad_lon, pad_lat = 0.1 * np.ptp(lon), 0.1 * np.ptp(lat)
    rpc, err_px = fit_rpc(cam.project, (lon.min() - pad_lon, lon.max() + pad_lon),
                          (lat.min() - pad_lat, lat.max() + pad_lat), alt_range_m)  # fmt: skip
    assert err_px < 0.01, f"ideal RPC fit error {err_px:.3g} px"
    return rpc


def load_date(site: Path, date: str, ideal: bool) -> tuple[dict, list[pairs.Scene], np.ndarray, float, Grid]:
    """Images, scenes (delivered or ideal RPCs), AOI polygon, ground height and the 1 m site grid."""
    aoi = io.read_aoi(site / "aoi.geojson")
    ground = float(aoi.ground_alt_m)
    inv = build_inventory(date, list_candidates(site).dates[date], aoi, ground)
    truth = {c["id"]: c for c in io.read_json(site / "truth" / "cameras" / f"{date}.json")["scenes"]}
    images, scenes = {}, []
    for s in inv.scenes:
        rpc = io.read_rpc(s.rpc_path)
        if ideal:
            rpc = ideal_rpc(truth[s.scene_id], rpc, s.width, s.height, (ground - 30.0, ground + 60.0))
        images[s.scene_id] = io.read_image(s.image)
        scenes.append(pairs.Scene(s.scene_id, rpc, s.width, s.height))
    return images, scenes, aoi.lonlat, ground, grid_for_aoi(aoi.lonlat, 1.0, 0.0)


def on_grid(values: np.ndarray, src: Grid, grid: Grid) -> np.ndarray:
    """Mean of the ``src`` cells whose centres fall in each cell of ``grid`` (NaN where none)."""
    xx, yy = src.cell_centers()
    out, _ = stereo.rasterize_points(xx.ravel(), yy.ravel(), np.asarray(values, float).ravel(), grid)
    return out


def truth_rasters(site: Path, plan, date: str, grid: Grid, pile_min_m: float = 3.0):
    """``(true dsm, true ground, pile mask)`` on ``grid``: the mask holds the cells that are
    entirely stockpile higher than ``pile_min_m`` with no machine or structure on top."""
    t, tg = io.read_raster(site / "truth" / "dsm" / f"{date}.tif")
    g, gg = io.read_raster(site / "truth" / "ground" / f"{date}.tif")
    k = [d.date.isoformat() for d in plan.dates].index(date)
    alb = np.full(plan.world_grid.shape, 0.3, np.float32)
    world = build_world(plan.layout, plan.dates[k].state, plan.world_grid, alb, np.random.default_rng(0))
    pure = (world.pile_h > pile_min_m) & (np.abs(world.dsm - world.ground - world.pile_h) < 0.05)
    return on_grid(t, tg, grid), on_grid(g, gg, grid), np.nan_to_num(on_grid(pure, world.grid, grid)) >= 1.0
