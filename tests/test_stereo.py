"""Tests of stockvol.stereo: rectification, rays, rasterisation, and the real Pléiades pair vs s2p."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stockvol import geo, io, stereo
from stockvol.camera import triangulate_rpc
from stockvol.grid import Grid

ROI_DEFAULT = (150, 150, 700, 700)


@pytest.fixture(scope="module")
def pleiades(shared_data):
    d = shared_data / "s2p_pair"
    cfg = json.loads((d / "s2p_config.json").read_text())
    roi = tuple(cfg["roi"][k] for k in ("x", "y", "w", "h"))
    return {
        "img_a": io.read_image(d / "img_01.tif"), "img_b": io.read_image(d / "img_02.tif"),
        "rpc_a": io.read_rpc(d / "img_01.tif"), "rpc_b": io.read_rpc(d / "img_02.tif"),
        "ref": io.read_raster(d / "dsm_s2p_reference.tif"), "roi": roi, "gsd_m": cfg["dsm_resolution"],
    }  # fmt: skip


def test_rectification_aligns_rows_and_orders_disparity_by_height(pleiades):
    ra, rb = pleiades["rpc_a"], pleiades["rpc_b"]
    rect = stereo.rectify_affine(ra, rb, ROI_DEFAULT, (2250.0, 2400.0))
    assert rect.row_rms_px < 0.05
    # independent correspondences (other grid, other heights): same row, disparity linear in height
    pa, pb, alt = stereo.rpc_correspondences(ra, rb, (200, 180, 600, 640), (2260.0, 2390.0), n_xy=7, n_alt=4)
    ua, ub = stereo._apply(rect.h_a, pa), stereo._apply(rect.h_b, pb)
    assert np.max(np.abs(ub[:, 1] - ua[:, 1])) < 0.1
    disp = ub[:, 0] - ua[:, 0]
    pred = (alt - rect.alt_ref_m) * rect.disp_per_m
    assert np.max(np.abs(disp - pred)) < 0.5
    lo, hi = rect.disp_range_px
    assert lo <= disp.min() + 0.5 and disp.max() - 0.5 <= hi
    assert abs(rect.disp_per_m) > 0.1  # a 15 deg pair: ~0.27 px per metre


def test_ray_grid_interpolation_is_mm_accurate(pleiades):
    ra, rb = pleiades["rpc_a"], pleiades["rpc_b"]
    alts = (2200.0, 2450.0)
    rng = np.random.default_rng(0)
    pa = rng.uniform(150, 850, size=(400, 2))
    lon, lat = ra.localization(pa[:, 0], pa[:, 1], rng.uniform(2270, 2380, 400))
    h = rng.uniform(2270, 2380, 400)
    lon, lat = ra.localization(pa[:, 0], pa[:, 1], h)
    cb, rbw = rb.projection(lon, lat, h)
    pb = np.stack([cb, rbw], -1)
    ga = stereo.RayGrid.build(ra, (150, 150, 850, 850), alts, 32.0)
    gb = stereo.RayGrid.build(rb, (pb[:, 0].min(), pb[:, 1].min(), pb[:, 0].max(), pb[:, 1].max()), alts, 32.0,
                              ga.origin_ecef)  # fmt: skip
    xyz, miss = stereo.triangulate_pixels(ga, gb, pa, pb)
    exact, _ = triangulate_rpc([ra, rb], np.stack([pa[:, 0], pb[:, 0]], 1), np.stack([pa[:, 1], pb[:, 1]], 1), alts)
    assert np.max(np.linalg.norm(xyz - exact, axis=1)) < 0.005  # metres
    truth = np.stack(geo.lonlatalt_to_ecef(lon, lat, h), -1)
    assert np.max(np.linalg.norm(xyz - truth, axis=1)) < 0.01
    assert np.median(miss) < 0.005


def test_rasterize_points_means_and_nan():
    grid = Grid(32740, 100.0, 200.0, 1.0, 4, 3)
    x = np.array([100.2, 100.7, 103.5, 50.0])
    y = np.array([199.5, 199.1, 197.5, 199.0])
    z = np.array([10.0, 12.0, 5.0, 99.0])
    dsm, cnt = stereo.rasterize_points(x, y, z, grid)
    assert dsm[0, 0] == pytest.approx(11.0) and cnt[0, 0] == 2
    assert dsm[2, 3] == pytest.approx(5.0)
    assert np.isfinite(dsm).sum() == 2 and cnt.sum() == 3


def test_rasterize_no_points_is_all_nan():
    grid = Grid(32740, 0.0, 10.0, 1.0, 5, 5)
    dsm, cnt = stereo.rasterize_points(np.zeros(0), np.zeros(0), np.zeros(0), grid)
    assert np.isnan(dsm).all() and cnt.sum() == 0


def test_lr_check_rejects_inconsistent_matches():
    rng = np.random.default_rng(1)
    base = (rng.random((120, 200)) * 255).astype(np.uint8)
    left = base.copy()
    right = np.roll(base, -7, axis=1)  # left(x) = right(x - 7)
    valid = np.ones(base.shape, bool)
    d = stereo.match_rectified(left, right, valid, valid, 32, stereo.SGBMParams())
    sel = np.isfinite(d[:, 40:-40])
    assert sel.mean() > 0.9
    assert np.median(np.abs(d[:, 40:-40][sel] - 7.0)) < 0.1
    # occluded band: a region of the left image that does not exist in the right one
    left2 = left.copy()
    left2[:, 100:130] = (rng.random((120, 30)) * 255).astype(np.uint8)
    d2 = stereo.match_rectified(left2, right, valid, valid, 32, stereo.SGBMParams())
    assert np.isfinite(d2[:, 105:125]).mean() < 0.3


@pytest.mark.slow
def test_pleiades_pair_matches_s2p_reference(pleiades):
    """Real data: our DSM on s2p's grid vs s2p's, after one vertical median offset."""
    ref, grid = pleiades["ref"]
    assert grid.epsg == 32740 and grid.gsd_m == pleiades["gsd_m"]
    p = pleiades
    coarse = (p["rpc_a"].alt_off - p["rpc_a"].alt_scale, p["rpc_a"].alt_off + p["rpc_a"].alt_scale)
    alts = stereo.alt_range_from_sift(p["img_a"], p["img_b"], p["rpc_a"], p["rpc_b"], p["roi"], coarse)
    assert 2200 < alts[0] < alts[1] < 2450
    dsm, info = stereo.pair_dsm(p["img_a"], p["img_b"], p["rpc_a"], p["rpc_b"], p["roi"], alts, grid)
    dh = dsm - ref
    offset = np.nanmedian(dh)
    med = float(np.nanmedian(np.abs(dh - offset)))
    n_ours, n_ref = int(np.isfinite(dsm).sum()), int(np.isfinite(ref).sum())
    assert abs(offset) < 1.0
    assert med <= 0.5, f"median |dh| = {med:.3f} m"
    assert n_ours >= 0.9 * n_ref, f"{n_ours} valid cells vs s2p's {n_ref}"
    assert info.flags == () and info.n_valid_cells == n_ours
    assert info.disp_range_px[1] - info.disp_range_px[0] < 200  # bounded search


@pytest.mark.allow_warnings
def test_textureless_pair_is_flagged(pleiades):
    p = pleiades
    flat = np.full_like(p["img_a"], 300)
    _, grid = p["ref"]
    dsm, info = stereo.pair_dsm(flat, flat, p["rpc_a"], p["rpc_b"], (300, 300, 200, 200), (2270.0, 2380.0), grid,
                                sift_correction=False)  # fmt: skip
    assert "few_matches" in info.flags
    assert info.n_valid_cells == int(np.isfinite(dsm).sum())


def test_roi_outside_image_raises(pleiades):
    p = pleiades
    _, grid = p["ref"]
    with pytest.raises(stereo.StereoError, match="no usable part"):
        stereo.pair_dsm(p["img_a"], p["img_b"], p["rpc_a"], p["rpc_b"], (2000, 2000, 100, 100), (2270.0, 2380.0), grid)
