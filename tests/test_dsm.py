"""Tests of stockvol.dsm: merge of pair DSMs, inter-pair std, hole filling, bad dates."""

from __future__ import annotations

import concurrent.futures
import warnings

import numpy as np
import pytest
import scipy.ndimage

import sim_truth
from stockvol import dsm


def cone_on_plane(shape=(80, 100), gsd_m=1.0):
    """Heights (m): a plane at 100 m with a cone of height 10 m, radius 25 m."""
    ii, jj = np.mgrid[0:shape[0], 0:shape[1]]
    r = np.hypot((ii - 40) * gsd_m, (jj - 50) * gsd_m)
    return 100.0 + 0.02 * jj + np.clip(10.0 - 0.4 * r, 0.0, None)


def test_merge_mean_count_std():
    truth = cone_on_plane()
    a = truth + 0.1
    b = truth - 0.1
    a[:, 60:] = np.nan
    b[:, :40] = np.nan
    m = dsm.merge_pair_dsms([a, b])
    assert m.used == (0, 1) and m.dropped == ()
    assert np.allclose(m.mean[:, 40:60], truth[:, 40:60])
    assert np.allclose(m.mean[:, :40], a[:, :40]) and np.allclose(m.mean[:, 60:], b[:, 60:])
    assert (m.count[:, 40:60] == 2).all() and (m.count[:, :40] == 1).all()
    assert np.allclose(m.std[:, 40:60], 0.1) and np.isnan(m.std[:, :40]).all()
    med, n = dsm.inter_pair_std(m)
    assert med == pytest.approx(0.1) and n == 80 * 20


@pytest.mark.allow_warnings
def test_flagged_and_empty_pairs_are_dropped():
    truth = cone_on_plane()
    junk = np.full(truth.shape, np.nan)
    junk[0, 0] = 1e4
    empty = np.full(truth.shape, np.nan)
    m = dsm.merge_pair_dsms([truth, junk, empty], [(), ("few_matches",), ()])
    assert m.used == (0,)
    assert dict(m.dropped)[1].startswith("flagged") and 2 in dict(m.dropped)
    assert np.allclose(m.mean, truth)


def test_fill_small_holes_median_and_cubic_leave_large_voids():
    truth = cone_on_plane()
    d = truth.copy()
    rng = np.random.default_rng(0)
    speck = rng.random(d.shape) < 0.05
    d[speck] = np.nan  # isolated missing cells -> median
    d[30:38, 45:53] = np.nan  # 64 m2 hole on the cone flank -> cubic
    d[60:75, 5:35] = np.nan  # 450 m2 void: too large, stays
    d[:, -3:] = np.nan  # edge strip: outside coverage, stays
    filled, info = dsm.fill_holes(d, 1.0, max_hole_area_m2=100.0)
    assert info.n_filled_median > 0 and info.n_filled_cubic > 0
    assert np.isnan(filled[60:75, 5:35]).all() and np.isnan(filled[:, -3:]).all()
    assert np.isfinite(filled[30:38, 45:53]).all()
    err = np.abs(filled - truth)[np.isfinite(filled) & ~np.isfinite(d)]
    assert np.median(err) < 0.1 and np.max(err) < 1.5
    assert info.n_large_voids == 2
    assert info.void_area_m2 == pytest.approx(15 * 30 + 80 * 3, abs=15 * 30 * 0.05 + 10)
    assert info.max_void_area_m2 >= 450


def test_fill_all_nan_and_no_hole():
    nan = np.full((10, 10), np.nan)
    out, info = dsm.fill_holes(nan, 1.0, 100.0)
    assert np.isnan(out).all() and info.void_area_m2 == 100.0
    ok = cone_on_plane()
    out, info = dsm.fill_holes(ok, 1.0, 100.0)
    assert np.array_equal(out, ok) and info.n_large_voids == 0
    # only voids too large to fill (a rendered yard's date, zoo 1020, had no small hole at all): left as they are
    big = ok.copy()
    big[:, -20:] = np.nan
    out, info = dsm.fill_holes(big, 1.0, 100.0)
    assert np.array_equal(out, big, equal_nan=True) and (info.n_filled_median, info.n_filled_cubic) == (0, 0)
    assert info.n_large_voids == 1 and info.void_area_m2 == 20.0 * ok.shape[0]


@pytest.mark.allow_warnings
def test_date_without_pairs_or_all_nan_is_flagged():
    merged, filled, info = dsm.date_dsm([], None, 1.0)
    assert merged is None and filled is None and info.flag
    nan = np.full((20, 20), np.nan)
    merged, filled, info = dsm.date_dsm([nan, nan], [(), ()], 1.0)
    assert filled is None and "no usable pair" in info.flag
    assert info.to_dict()["flag"] == info.flag


def test_date_dsm_reports_inter_pair_std():
    truth = cone_on_plane()
    rng = np.random.default_rng(3)
    a = truth + rng.normal(0, 0.2, truth.shape)
    b = truth + rng.normal(0, 0.2, truth.shape)
    merged, filled, info = dsm.date_dsm([a, b], [(), ()], 1.0)
    # std of 2 samples of N(0, 0.2): |a-b|/2, median = 0.2 * sqrt(2) * 0.674 / 2 ~ 0.095
    assert info.inter_pair_std_m == pytest.approx(0.095, rel=0.15)
    assert info.flag == "" and info.n_overlap_cells == truth.size and np.isfinite(filled).all()


def _noisy_pairs(n_pairs=5, shape=(83, 61), seed=4):
    """Pair DSMs of the cone with noise, speckle, blocks of NaN and one empty pair."""
    truth = cone_on_plane(shape)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_pairs):
        d = truth + rng.normal(0.0, 0.3, shape)
        d[rng.random(shape) < 0.1] = np.nan
        d[10 * k:10 * k + 12, 5:20] = np.nan
        out.append(d)
    out[-1] = np.full(shape, np.nan)
    return out


def _same_bits(a, b) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.allow_warnings
@pytest.mark.parametrize("rows_per_band", [1, 7, 64, 1000])
def test_merge_on_threads_by_bands_is_the_same_bits(rows_per_band):
    dsms = _noisy_pairs()
    one = dsm.merge_pair_dsms(dsms, None, 1, None, rows_per_band=10_000)
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        two = dsm.merge_pair_dsms(dsms, None, 1, pool, rows_per_band=rows_per_band)
    assert one.used == two.used == (0, 1, 2, 3) and one.dropped == two.dropped
    for field in ("mean", "count", "std"):
        assert _same_bits(getattr(one, field), getattr(two, field)), field
    # and the plain formulas: NaN-aware mean, population std about it
    stack = np.stack(dsms[:4])
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        assert np.allclose(two.mean, np.nanmean(stack, 0), equal_nan=True)
        std = np.where(one.count >= 2, np.nanstd(stack, 0), np.nan)
    assert np.allclose(two.std, std, equal_nan=True) and (two.count == np.isfinite(stack).sum(0)).all()


@pytest.mark.allow_warnings
def test_date_dsm_on_threads_is_the_same_bits():
    dsms = _noisy_pairs()
    merged1, filled1, info1 = dsm.date_dsm(dsms, None, 1.0)
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        merged2, filled2, info2 = dsm.date_dsm(dsms, None, 1.0, pool=pool)
    assert _same_bits(filled1, filled2) and _same_bits(merged1.std, merged2.std)
    assert info1 == info2 and info1.fill.n_filled_median > 0


def test_fill_reports_the_voids_left_as_labelled():
    """The voids of the info are the 4-connected NaN components of the filled DSM, the pieces of a small hole
    the interpolation cannot reach (the top edge) included."""
    d = cone_on_plane()
    d[0:6, 0:40] = np.nan  # 240 m2 along the edge: small, but its corner is outside the ring's hull
    d[60:75, 5:35] = np.nan  # 450 m2: large
    d[30:33, 45:48] = np.nan
    filled, info = dsm.fill_holes(d, 0.5, 75.0)
    left = ~np.isfinite(filled)
    lab, n = scipy.ndimage.label(left)
    sizes = np.bincount(lab.ravel())[1:]
    assert info.n_large_voids == n == 2 and 0 < sizes.min() < 240
    assert info.void_area_m2 == left.sum() * 0.25 and info.max_void_area_m2 == sizes.max() * 0.25


@pytest.mark.parametrize("radius", [1, 2, 3])
def test_chebyshev_dilation_is_the_binary_dilation(radius):
    rng = np.random.default_rng(radius)
    mask = rng.random((40, 33)) < 0.02
    mask[0, 0] = mask[-1, 5] = mask[7, -1] = True
    rows, cols = np.nonzero(mask)
    ref = scipy.ndimage.binary_dilation(mask, np.ones((3, 3), bool), iterations=radius)
    assert np.array_equal(dsm._chebyshev_dilation(rows, cols, mask.shape, radius), ref)


@pytest.fixture(scope="module")
def pleiades_date(shared_data):
    from stockvol import io, pairs

    d = shared_data / "s2p_pair"
    imgs = {n: io.read_image(d / f"{n}.tif") for n in ("img_01", "img_02")}
    scenes = [pairs.Scene(n, io.read_rpc(d / f"{n}.tif"), a.shape[1], a.shape[0]) for n, a in imgs.items()]
    ref, grid = io.read_raster(d / "dsm_s2p_reference.tif")
    x0, y0, x1, y1 = grid.bounds
    from stockvol import geo

    aoi = np.stack(geo.utm_to_lonlat(np.array([x0, x1, x1, x0]), np.array([y0, y0, y1, y1]), grid.epsg), -1)
    return imgs, scenes, aoi, ref, grid


def test_stereo_date_on_real_pair(pleiades_date):
    imgs, scenes, aoi, ref, grid = pleiades_date
    res = dsm.stereo_date(imgs, scenes, aoi, 2320.0, (2260.0, 2390.0), grid)
    assert list(res.pair_dsms) == ["img_01__img_02"] and res.info.flag == ""
    dh = res.filled - ref
    assert np.nanmedian(np.abs(dh - np.nanmedian(dh))) < 0.5
    assert res.info.n_valid_filled >= res.info.n_valid_cells >= 0.9 * np.isfinite(ref).sum()
    assert res.info.n_overlap_cells == 0 and np.isnan(res.info.inter_pair_std_m)


@pytest.mark.allow_warnings
def test_stereo_date_without_passing_pair(pleiades_date):
    imgs, scenes, aoi, ref, grid = pleiades_date
    res = dsm.stereo_date(imgs, scenes, aoi, 2320.0, (2260.0, 2390.0), grid, min_angle_deg=20.0)
    assert res.selection.flag and res.pair_dsms == {}
    assert res.filled is None and res.info.flag == "no pair DSM for this date"


# --------------------------------------------------------------------------- simulated site (tiny preset)
@pytest.fixture(scope="module")
def tiny_merged(tiny_site):
    """One date of the tiny site, stereo + merge with ideal RPCs (fitted to the true cameras)
    and with the delivered ones."""
    site, plan = tiny_site
    date = plan.dates[0].date.isoformat()
    out = {}
    for ideal in (True, False):
        images, scenes, aoi, ground, grid = sim_truth.load_date(site, date, ideal=ideal)
        out[ideal] = dsm.stereo_date(images, scenes, aoi, ground, (ground - 10.0, ground + 20.0), grid,
                                     min_overlap_m=100.0, n_workers=2)  # fmt: skip
    return out, sim_truth.truth_rasters(site, plan, date, grid)


def test_sim_merged_dsm_with_ideal_rpcs_matches_truth(tiny_merged):
    res, (truth, ground, piles) = tiny_merged
    r = res[True]
    assert r.info.flag == "" and len(r.info.used) == len(r.pair_dsms) >= 3 and not r.info.dropped
    dh = r.merged.mean - truth
    assert piles.sum() > 500
    assert np.isfinite(dh[piles]).mean() > 0.95
    assert float(np.nanmedian(np.abs(dh[piles]))) <= 0.5
    flat = np.abs(truth - ground) < 0.05
    assert abs(float(np.nanmedian(dh[flat]))) < 0.15
    assert r.info.inter_pair_std_m <= 0.3 and r.info.n_overlap_cells > 0.5 * np.isfinite(truth).sum()
    # hole filling keeps the accuracy
    dhf = r.filled - truth
    assert np.isfinite(r.filled).sum() >= np.isfinite(r.merged.mean).sum()
    assert float(np.nanmedian(np.abs(dhf[piles]))) <= 0.5


def test_sim_merged_dsm_with_delivered_rpcs_disagrees_by_metres(tiny_merged):
    """Without bundle adjustment every pair still matches, but the pairs are misregistered."""
    res, _ = tiny_merged
    r = res[False]
    assert r.info.flag == "" and not r.info.dropped
    assert all(i.valid_fraction > 0.7 for i in r.pair_infos.values())
    assert r.info.inter_pair_std_m >= 1.0
