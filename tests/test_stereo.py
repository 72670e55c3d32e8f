"""Tests of stockvol.stereo: rectification, matching, rays, rasterisation, params, and the real Pléiades pair vs s2p."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import sim_truth
from stockvol import geo, io, stereo
from stockvol.camera import _intersect_two, intersect_rays, triangulate_rpc
from stockvol.grid import Grid
from stockvol.stereo.rectify import apply_affine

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
    ua, ub = apply_affine(rect.h_a, pa), apply_affine(rect.h_b, pb)
    assert np.max(np.abs(ub[:, 1] - ua[:, 1])) < 0.1
    disp = ub[:, 0] - ua[:, 0]
    pred = (alt - rect.alt_ref_m) * rect.disp_per_m
    assert np.max(np.abs(disp - pred)) < 0.5
    lo, hi = rect.disp_range_px
    assert lo <= disp.min() + 0.5 and disp.max() - 0.5 <= hi
    assert abs(rect.disp_per_m) > 0.1  # a 15 deg pair: ~0.27 px per metre


def test_lattice_lookup_is_scipys_trilinear_with_its_border_clamping() -> None:
    """The compiled look-up of the four fields against ``map_coordinates(order=1, mode="nearest")``, with
    coordinates beyond every face of the lattice (clamped to the border values) and on its last nodes."""
    import scipy.ndimage

    rng = np.random.default_rng(3)
    fields = rng.normal(5e5, 1e5, (4, 7, 9, 5))
    lat_ = stereo.RectifiedLattice((10.0, -3.0, 0.5), (32.0, 16.0, 2.0), fields)
    n = 20000
    idx = np.stack([rng.uniform(-1.5, 7.5, n), rng.uniform(-2.0, 10.0, n), rng.uniform(-0.7, 5.2, n)])
    idx[:, :3] = [[6.0, 0.0, 6.0], [8.0, 8.0, 0.0], [4.0, 4.0, 4.0]]  # the far corner and faces exactly
    v, u, d = (o + s * c for o, s, c in zip(lat_.start, lat_.step, idx))
    got = np.stack(lat_.points(u, v, d))
    want = np.stack([scipy.ndimage.map_coordinates(f, idx, order=1, mode="nearest") for f in fields])
    assert np.max(np.abs(got - want) / np.abs(want)) < 1e-12


def test_lattice_triangulation_is_mm_accurate(pleiades):
    """The trilinear lattice against the exact intersection of the RPC rays, and the true point."""
    ra, rb = pleiades["rpc_a"], pleiades["rpc_b"]
    rect = stereo.rectify_affine(ra, rb, ROI_DEFAULT, (2250.0, 2400.0))
    rng = np.random.default_rng(0)
    pa = rng.uniform(150, 850, size=(400, 2))
    h = rng.uniform(2270, 2380, 400)
    lon, lat = ra.localization(pa[:, 0], pa[:, 1], h)
    cb, rbw = rb.projection(lon, lat, h)
    pb = np.stack([cb, rbw], -1)
    ua, ub = apply_affine(rect.h_a, pa), apply_affine(rect.h_b, pb)
    u, v, d = ua[:, 0], ua[:, 1], ua[:, 0] - ub[:, 0]
    bounds = ((v.min(), v.max()), (u.min(), u.max()), (d.min(), d.max()))
    inv_b = np.linalg.inv(rect.h_b)
    lat_ = stereo.RectifiedLattice.build(ra, rb, np.linalg.inv(rect.h_a), inv_b, bounds, 32.0, (2200.0, 2450.0), 32740)
    x, y, alt, miss = lat_.points(u, v, d)
    # exact: the same pixels (A, and B at the rectified (u - d, v)) triangulated ray by ray
    qb = apply_affine(inv_b, np.stack([u - d, v], -1))
    exact, _ = triangulate_rpc([ra, rb], np.stack([pa[:, 0], qb[:, 0]], 1), np.stack([pa[:, 1], qb[:, 1]], 1),
                               (2200.0, 2450.0))  # fmt: skip
    ex, ey, eh = stereo.ecef_to_utm(exact, 32740)
    assert np.max(np.hypot(x - ex, y - ey)) < 0.002 and np.max(np.abs(alt - eh)) < 0.002  # metres
    # and against the truth: the row error of the affine model is the only departure (a few mm)
    assert np.median(np.abs(alt - h)) < 0.02 and np.median(miss) < 0.02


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


@pytest.mark.parametrize("lr_check", ["two_pass", "opencv"])
def test_lr_check_rejects_inconsistent_matches(lr_check: str):
    params = stereo.StereoParams(lr_check=lr_check)
    rng = np.random.default_rng(1)
    base = (rng.random((120, 200)) * 255).astype(np.uint8)
    left = base.copy()
    right = np.roll(base, -7, axis=1)  # left(x) = right(x - 7)
    valid = np.ones(base.shape, bool)
    d = stereo.match_rectified(left, right, valid, valid, 32, params)
    sel = np.isfinite(d[:, 40:-40])
    assert sel.mean() > 0.9
    assert np.median(np.abs(d[:, 40:-40][sel] - 7.0)) < 0.1
    # occluded band: a region of the left image that does not exist in the right one
    left2 = left.copy()
    left2[:, 100:130] = (rng.random((120, 30)) * 255).astype(np.uint8)
    d2 = stereo.match_rectified(left2, right, valid, valid, 32, params)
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
                                stereo.StereoParams(sift_correction="never"))  # fmt: skip
    assert "few_matches" in info.flags
    assert info.n_valid_cells == int(np.isfinite(dsm).sum())


def test_roi_outside_image_raises(pleiades):
    p = pleiades
    _, grid = p["ref"]
    with pytest.raises(stereo.StereoError, match="no usable part"):
        stereo.pair_dsm(p["img_a"], p["img_b"], p["rpc_a"], p["rpc_b"], (2000, 2000, 100, 100), (2270.0, 2380.0), grid)


# --------------------------------------------------------------------------- simulated site
def test_search_range_trusts_consistent_rpcs_and_shifts_biased_ones():
    assert stereo.search_range((-10.0, 10.0), np.array([-4.0, -3.0, 2.0])) == (-10.0, 10.0)
    assert stereo.search_range((-10.0, 10.0), np.zeros(0)) == (-10.0, 10.0)
    lo, hi = stereo.search_range((-10.0, 10.0), np.linspace(30.0, 32.0, 50))
    assert lo <= 30.0 - 0.0 and hi >= 32.0 and hi - lo <= 2 * 20.0
    assert lo <= 32.0 - 20.0 and hi >= 30.0 + 20.0  # any 20 px window holding the matches fits


def test_two_ray_closed_form_equals_least_squares():
    """camera.intersect_rays takes a closed form for two rays: the same point as the normal equations."""
    rng = np.random.default_rng(3)
    pa, da, pb, db = (rng.normal(size=(50, 3)) * 100 for _ in range(4))
    x1, d1 = intersect_rays(np.stack([pa, pb], 1), np.stack([da, db], 1))
    x3, d3 = intersect_rays(np.stack([pa, pb, pb], 1), np.stack([da, db, db], 1))  # B twice: normal equations
    assert np.all(d1 > 0) and np.allclose(_intersect_two(pa, da, pb, db)[0], x1)
    # weight 1:2 moves the point towards B along the common perpendicular: 1/3 of the way from its middle
    dist_a = np.linalg.norm(np.cross(x1 - pa, da / np.linalg.norm(da, axis=1)[:, None]), axis=1)
    dist_b = np.linalg.norm(np.cross(x1 - pb, db / np.linalg.norm(db, axis=1)[:, None]), axis=1)
    assert np.allclose(dist_a, dist_b) and np.allclose(d1, dist_a)
    dist_b3 = np.linalg.norm(np.cross(x3 - pb, db / np.linalg.norm(db, axis=1)[:, None]), axis=1)
    assert np.allclose(dist_b3, dist_a * 2 / 3)


def test_refinement_removes_pixel_locking():
    """A constant fractional shift: SGBM's parabola locks towards integers, the refinement does not."""
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur((rng.random((160, 420)) * 200).astype(np.float32), (0, 0), 1.0)
    true_d = 7.3
    xs = np.arange(base.shape[1], dtype=np.float32)[None, :].repeat(base.shape[0], 0)
    ys = np.arange(base.shape[0], dtype=np.float32)[:, None].repeat(base.shape[1], 1)
    right = cv2.remap(base, xs + true_d, ys, cv2.INTER_CUBIC)  # left(x) = right(x - d)
    valid = np.ones(base.shape, bool)
    l8, r8 = stereo.to_uint8(base, valid), stereo.to_uint8(right, valid)
    raw = stereo.match_rectified(l8, r8, valid, valid, 32, stereo.StereoParams())
    ref = stereo.refine_disparity(base, right, raw, valid, smooth_px=15)
    core = (slice(20, -20), slice(60, -60))
    err_raw = abs(float(np.nanmedian(raw[core])) - true_d)
    err_ref = abs(float(np.nanmedian(ref[core])) - true_d)
    assert err_ref < 0.03, f"refined bias {err_ref:.3f} px (SGBM {err_raw:.3f} px)"
    assert np.isfinite(ref[core]).mean() >= np.isfinite(raw[core]).mean() - 1e-9


@pytest.fixture(scope="module")
def tiny_date(tiny_site):
    site, plan = tiny_site
    date = plan.dates[0].date.isoformat()
    return site, plan, date


def _first_pair(scenes, aoi, ground, alts):
    from stockvol import pairs

    sel = pairs.select_pairs(scenes, aoi, ground, min_overlap_m=100.0)
    assert len(sel.kept) >= 2
    p = sel.kept[0]
    sa, sb = ({s.name: s for s in scenes}[n] for n in (p.a, p.b))
    roi = pairs.roi_in_image(sa.rpc, np.array(p.polygon_lonlat), alts, sa.width, sa.height)
    return sa, sb, roi


def test_sim_pair_with_delivered_rpcs_finds_the_row_offset(tiny_date):
    """Delivered RPCs (attitude errors of 10-30 m): the rectified rows are off by many pixels and
    the disparities are outside the RPC-derived range; the per-tile SIFT estimate recovers both."""
    site, plan, date = tiny_date
    images, scenes, aoi, ground, grid = sim_truth.load_date(site, date, ideal=False)
    _, ideal, _, _, _ = sim_truth.load_date(site, date, ideal=True)
    alts = (ground - 10.0, ground + 20.0)
    sa, sb, roi = _first_pair(scenes, aoi, ground, alts)
    dsm, info = stereo.pair_dsm(images[sa.name], images[sb.name], sa.rpc, sb.rpc, roi, alts, grid)
    assert info.flags == () and info.valid_fraction > 0.8
    # the row offset that the true geometry implies in the delivered rectification of the tile
    ia, ib = ({s.name: s.rpc for s in ideal}[n] for n in (sa.name, sb.name))
    tile = info.tiles[0]
    rect = stereo.rectify_affine(sa.rpc, sb.rpc, tile.roi_a, info.alt_range_m)
    pa, pb, _ = stereo.rpc_correspondences(ia, ib, tile.roi_a, (ground, ground + 5.0))
    dv_true = float(np.median(apply_affine(rect.h_b, pb)[:, 1] - apply_affine(rect.h_a, pa)[:, 1]))
    assert abs(dv_true) > 2.0  # the case that used to fail: several pixels
    assert tile.row_offset_px == pytest.approx(dv_true, abs=0.15)
    # heights are biased (no bundle adjustment) but the shape is right: flat ground stays flat
    t, g, _ = sim_truth.truth_rasters(site, plan, date, grid)
    dh = dsm - t
    flat = np.abs(t - g) < 0.05
    off = np.nanmedian(dh[flat])
    assert np.nanmedian(np.abs(dh[flat] - off)) < 0.5


def test_sim_pair_with_ideal_rpcs_is_accurate(tiny_date):
    site, plan, date = tiny_date
    images, scenes, aoi, ground, grid = sim_truth.load_date(site, date, ideal=True)
    alts = (ground - 10.0, ground + 20.0)
    sa, sb, roi = _first_pair(scenes, aoi, ground, alts)
    dsm, info = stereo.pair_dsm(images[sa.name], images[sb.name], sa.rpc, sb.rpc, roi, alts, grid)
    assert info.flags == () and info.valid_fraction > 0.8
    assert all(abs(t.row_offset_px) < 0.1 for t in info.tiles)  # refined geometry: nothing to correct
    assert info.median_ray_miss_m < 0.05
    t, g, piles = sim_truth.truth_rasters(site, plan, date, grid)
    dh = dsm - t
    assert abs(float(np.nanmedian(dh))) < 0.2  # no vertical bias (pixel locking removed)
    assert float(np.nanmedian(np.abs(dh[piles]))) < 0.5


def test_ecef_to_utm_pipeline_matches_geo():
    rng = np.random.default_rng(2)
    lon, lat, alt = 32.0 + rng.uniform(0, 0.02, 100), -28.8 + rng.uniform(0, 0.02, 100), rng.uniform(0, 100, 100)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, alt), -1)
    e, n, h = stereo.ecef_to_utm(xyz, 32736)
    e2, n2 = geo.lonlat_to_utm(lon, lat, 32736)
    assert np.abs(e - e2).max() < 1e-4 and np.abs(n - n2).max() < 1e-4 and np.abs(h - alt).max() < 1e-4


REPO = Path(__file__).resolve().parents[1]


def _schema_section(name: str) -> dict:
    import yaml

    schema = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
    return schema["properties"][name]["properties"]


def _other_value(spec: dict) -> object:
    """A valid value different from the schema default."""
    if "enum" in spec:
        return next(v for v in spec["enum"] if v != spec["default"])
    if spec["type"] == "boolean":
        return not spec["default"]
    if spec["type"] == "integer":
        return spec["default"] + 1 if spec.get("maximum", 10**9) > spec["default"] else spec["default"] - 1
    return spec["default"] + 0.5


def test_every_stereo_schema_key_reaches_the_params_with_the_schema_default():
    props = _schema_section("stereo")
    assert set(props) == {f.name for f in dataclasses.fields(stereo.StereoParams)}
    defaults = {k: v["default"] for k, v in props.items()}
    assert stereo.StereoParams.from_config(defaults) == stereo.StereoParams() == stereo.StereoParams.from_config({})
    for key, spec in props.items():
        assert getattr(stereo.StereoParams.from_config({key: _other_value(spec)}), key) == _other_value(spec), key
    with pytest.raises(ValueError, match="unknown"):
        stereo.StereoParams.from_config({"blocksize": 5})
    with pytest.raises(ValueError, match="sift_correction"):
        stereo.StereoParams(sift_correction="sometimes")


def test_every_merge_schema_key_reaches_the_params_with_the_schema_default():
    from stockvol.dsm import MergeParams

    props = _schema_section("merge")
    assert set(props) == {f.name for f in dataclasses.fields(MergeParams)}
    assert MergeParams.from_config({k: v["default"] for k, v in props.items()}) == MergeParams()
    for key, spec in props.items():
        assert getattr(MergeParams.from_config({key: _other_value(spec)}), key) == _other_value(spec), key


def test_config_yaml_stereo_and_merge_values_are_valid_keys():
    import yaml

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    stereo.StereoParams.from_config(cfg["stereo"])
    from stockvol.dsm import MergeParams

    MergeParams.from_config(cfg["merge"])


def test_rasterize_fills_sampling_gaps_only():
    """A cell between points (8 neighbours with data) is filled; a hole of 3 x 3 empty cells is not."""
    grid = Grid(32740, 0.0, 9.0, 1.0, 9, 9)
    yy, xx = np.mgrid[0:9, 0:9]
    keep = (xx % 2 == 0) | (yy % 2 == 0)  # every other cell of odd rows and columns empty
    keep[3:6, 3:6] = False
    x, y, z = xx[keep] + 0.5, 9.0 - (yy[keep] + 0.5), xx[keep].astype(float)
    plain, cnt = stereo.rasterize_points(x, y, z, grid)
    filled, cnt2 = stereo.rasterize_points(x, y, z, grid, fill_min_neighbours=6)
    assert np.isnan(plain[1, 1]) and filled[1, 1] == pytest.approx(1.0)  # mean of columns 0, 1, 2
    assert np.isnan(filled[4, 4]) and (cnt == cnt2).all()
    assert np.isfinite(filled).sum() > np.isfinite(plain).sum()


def test_guided_smoothing_restores_compressed_relief_and_keeps_the_edge():
    """SGBM's disparities flattened by 10 % with a sharp step, the refinement's unbiased but noisy:
    both smoothings restore the gain, only the guided filter keeps the step sharp."""
    from stockvol.stereo.matching import smooth_refinement

    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:120, 0:160]
    true = 10.0 + 0.05 * xx + np.where(xx >= 80, 4.0, 0.0)  # a ramp with a 4 px step
    d0 = 10.0 + 0.9 * (true - 10.0)
    d = true + rng.normal(0.0, 0.3, true.shape)
    keep = np.ones(true.shape, bool)
    guided = smooth_refinement(d0, d, keep, 15, 0.1)
    plain = smooth_refinement(d0, d, keep, 15, 0.0)
    core = (slice(10, -10), slice(10, -10))
    assert np.median(np.abs(guided - true)[core]) < 0.03 and np.median(np.abs(plain - true)[core]) < 0.03
    # at the step the mean correction mixes the two sides, the guided filter does not
    assert np.median(np.abs(guided - true)[:, 78:82]) < 0.05 < 0.1 < np.median(np.abs(plain - true)[:, 78:82])
    assert np.std((guided - true)[core]) < 0.3 / 5  # the refinement's noise is averaged


def test_quadratic_smoothing_keeps_a_crest_the_mean_correction_rounds():
    """A cone's apex that SGBM rounded (a 3 px blur), refined disparities unbiased but noisy: the mean
    correction spreads the apex's correction over its window and keeps SGBM's noise; the local
    quadratic fit rounds the apex half as much and averages the noise more."""
    from stockvol.stereo.matching import quadratic_smoothing, smooth_refinement

    rng = np.random.default_rng(6)
    yy, xx = np.mgrid[0:120, 0:160].astype(float)
    true = 20.0 - 0.5 * np.hypot(xx - 80.0, yy - 60.0)
    d0 = cv2.GaussianBlur(true.astype(np.float32), (0, 0), 3.0) + rng.normal(0.0, 0.05, true.shape)
    d = true + rng.normal(0.0, 0.3, true.shape)
    keep = np.ones(true.shape, bool)
    quad = quadratic_smoothing(d0, d, keep, keep, 15)
    mean = smooth_refinement(d0, d, keep, 15, 0.0)
    top, core = (slice(58, 63), slice(78, 83)), (slice(15, -15), slice(15, -15))
    assert abs(float(np.median((quad - true)[top]))) < 0.5 * abs(float(np.median((mean - true)[top])))
    assert np.std((quad - true)[core]) < np.std((mean - true)[core])
    # a window reaching a pixel SGBM did not match keeps the mean-correction value
    ok = keep.copy()
    ok[60, 80] = False
    holed = quadratic_smoothing(d0, d, keep, ok, 15)
    assert holed[60, 75] == pytest.approx(mean[60, 75]) and holed[60, 100] == pytest.approx(quad[60, 100])


def test_census_sgm_recovers_a_shift_through_a_radiometric_change():
    """Census costs compare orders only: a gamma and a gain on the right image leave the match unchanged."""
    from stockvol.stereo.census import census_sgm

    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur((rng.random((100, 180)) * 255).astype(np.float32), (0, 0), 1.0)
    right = 3.0 * (np.roll(base, -7, axis=1) / 255.0) ** 0.6 * 255.0 + 40.0  # left(x) = right(x - 7), other radiometry
    valid = np.ones(base.shape, bool)
    d = census_sgm(base, right, valid, valid, 32)
    core = (slice(10, -10), slice(40, -10))
    sel = np.isfinite(d[core])
    assert sel.mean() > 0.95
    assert np.median(np.abs(d[core][sel] - 7.0)) < 0.1


def test_census_sgm_matches_nothing_where_the_left_window_holds_no_intensity_difference():
    """A saturated (constant) patch has no census information: the aggregation alone would give it the disparity
    carried in from its borders.  It is left unmatched; the textured image around it keeps its match."""
    from stockvol.stereo.census import census_sgm

    rng = np.random.default_rng(2)
    base = cv2.GaussianBlur((rng.random((100, 180)) * 255).astype(np.float32), (0, 0), 1.0) + rng.normal(0, 2, (100, 180))
    base[30:70, 80:140] = 255.0  # saturated in both views
    right = np.roll(base, -7, axis=1).astype(np.float32)
    valid = np.ones(base.shape, bool)
    d = census_sgm(base.astype(np.float32), right, valid, valid, 32)
    assert not np.isfinite(d[34:66, 84:136]).any()
    core = np.isfinite(d[10:-10, 40:70])
    assert core.mean() > 0.95 and np.median(np.abs(d[10:-10, 40:70][core] - 7.0)) < 0.1


def test_census_cost_volume_counts_differing_bits():
    from stockvol.stereo.census import census_cost_volume, census_transform

    rng = np.random.default_rng(2)
    img = rng.random((12, 20))
    codes, ok = census_transform(img, np.ones(img.shape, bool))
    cost = census_cost_volume(codes, ok, np.roll(codes, -3, axis=1), ok, 6)
    assert (cost[2:-2, 8:-5, 3] == 0).all()  # the true disparity: identical bit strings
    assert int(cost[5, 10, 0]) == bin(int(codes[5, 10]) ^ int(codes[5, 13])).count("1")
    assert (cost[:, :3, 3] == 255).all()  # the right pixel would be outside the image


def _dark_pile_pair(seed: int = 1, rows: int = 400, cols: int = 200, over: int = 8, ground_px: float = 10.0,
                    half_px: float = 40.0, top_px: float = 6.0, albedo: float = 0.1):  # fmt: skip
    """A rectified pair of a dark pile on bright ground (synthetic truth): a trapezoid of disparity
    (flanks of 0.35 px/px, ``top_px`` high, ``2 half_px`` wide at its toe, on ground of disparity
    ``ground_px``) whose albedo is ``albedo`` times the ground's, both views rendered exactly from one
    band-limited texture (8 x oversampled, 0.6 px PSF, noise).

    :returns: ``(left, right, true disparity per column, pixels inside the toe per column)``.
    """
    rng = np.random.default_rng(seed)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (rows, cols * over)).astype(np.float32), (0, 0), sigmaX=1.0 * over,
                            sigmaY=0.01)  # fmt: skip
    fine = np.exp(0.4 * cv2.GaussianBlur(fine, (0, 0), sigmaX=0.01, sigmaY=1.0) / fine.std())
    xf = (np.arange(cols * over) + 0.5) / over
    centre, half = cols / 2, half_px
    fine = fine * np.where(np.abs(xf - centre) < half, albedo, 1.0)[None, :]

    def disp(x):
        return ground_px + np.maximum(0.0, np.minimum(top_px, 0.35 * (half - np.abs(x - centre))))

    def render(u_of_x):  # the image samples the texture where its pixels see it, then the PSF
        xs = np.interp(xf, u_of_x(xf), xf)
        img = np.stack([np.interp(xs, xf, fine[r]) for r in range(rows)]).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.6 * over, sigmaY=0.01).reshape(rows, cols, over).mean(-1)
        return cv2.GaussianBlur(img, (0, 0), sigmaX=0.01, sigmaY=0.6)

    left = 1000 * render(lambda x: x) + 50 + rng.normal(0, 2, (rows, cols))
    right = 1000 * render(lambda x: x - disp(x)) + 50 + rng.normal(0, 2, (rows, cols))
    u = np.arange(cols) + 0.5
    return left.astype(np.float32), right.astype(np.float32), disp(u), half - np.abs(u - centre)


def test_normalised_refinement_keeps_the_lower_flank_of_a_dark_pile():
    """The toe of a dark pile on bright ground is the strongest intensity edge; with each window pixel
    weighted by its squared gradient the lower flank's windows take the edge's (the ground's)
    disparity and the pile loses volume (the simulator's tiny and skysat piles, BENCHMARKS #12 session
    7). With the normalised weighting most of that loss goes, the flat ground stays exact."""
    left, right, true_d, inside = _dark_pile_pair()
    valid = np.ones(left.shape, bool)
    raw = stereo.match_rectified(stereo.to_uint8(left, valid), stereo.to_uint8(right, valid), valid, valid, 32,
                                 stereo.StereoParams())  # fmt: skip
    err = {}
    for weighting in ("gradient", "normalised"):
        ref = stereo.refine_disparity(left, right, raw, valid, smooth_px=0, weighting=weighting)
        e = np.nanmean(ref[20:-20, 40:-30] - true_d[40:-30], axis=0)  # the columns SGBM matched
        ins = inside[40:-30]
        err[weighting] = (float(np.sum(e[ins > -3])), float(np.mean(e[ins < -5])))
    # the pile's summed disparity error (px x px, its volume; the pile holds 380): -4.75 .. -5.44 with the
    # gradient weighting, -3.06 .. -3.29 normalised (seeds 1-3)
    assert err["gradient"][0] < -4.2, err
    assert err["normalised"][0] > -3.7, err
    assert abs(err["normalised"][1]) < 0.01 and abs(err["gradient"][1]) < 0.01, err


def test_centre_refinement_does_not_depend_on_the_sampling_phase():
    """A pile narrower than the 15 px smoothing (30 px at its toe, 4 px high) on ground whose disparity
    is 10, 10.25, 10.5 or 10.75 px: the same scene sampled at four phases.  SGBM's sub-pixel disparities
    are locked to the integers by a phase-dependent bias (the flat ground's and the flanks' differ);
    the default refinement adds back SGBM's disparities' detail to its 15 px mean correction, so the
    pile's volume moves with the phase (the simulator's small piles with refined RPCs, BENCHMARKS #12
    session 8).  The classic (centre) Lucas-Kanade, Lanczos-4 and the quadratic fit of the refined values
    keep it within a few tenths of a px x px."""
    vol: dict[str, list[float]] = {"default": [], "centre": []}
    kwargs = {"default": {}, "centre": dict(model="centre", interpolation="lanczos4", smooth_fit="quadratic")}
    for phase in (0.0, 0.25, 0.5, 0.75):
        left, right, true_d, inside = _dark_pile_pair(ground_px=10.0 + phase, half_px=15.0, top_px=4.0, albedo=1.0)
        valid = np.ones(left.shape, bool)
        raw = stereo.match_rectified(stereo.to_uint8(left, valid), stereo.to_uint8(right, valid), valid, valid, 32,
                                     stereo.StereoParams())  # fmt: skip
        for name, kw in kwargs.items():
            ref = stereo.refine_disparity(left, right, raw, valid, smooth_px=15, **kw)
            e = np.nanmean(ref[20:-20, 40:-30] - true_d[40:-30], axis=0)  # the columns SGBM matched
            ins = inside[40:-30]
            vol[name].append(float(np.sum(e[ins > -8] - np.median(e[ins < -10]))))  # the flat offset removed
    spread = {name: max(v) - min(v) for name, v in vol.items()}
    # measured (seeds 1, 2): default spread 1.59 / 1.47 px x px (of the pile's ~74), centre 0.10 / 0.16
    assert spread["default"] > 1.0, vol
    assert spread["centre"] < 0.4, vol
    assert max(abs(v) for v in vol["centre"]) < 0.4, vol
