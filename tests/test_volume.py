"""Dynamic mask, DTMs, toe-grown pile volumes, uncertainty, tracking and series outputs vs analytic truth."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from scipy import ndimage
from yard_fixtures import BOXES, X0, Y0, Crane, default_piles, grid, noisy, render

from stockvol import io, shapes
from stockvol.align import AlignResult
from stockvol.volume import (
    DateQA,
    PileParams,
    SeriesParams,
    dsm_dataset,
    dynamic_mask,
    estimate_dtm,
    harmonic_fill,
    measure_volume,
    piles_geojson,
    results_dataset,
    series_from_config,
    series_dataset,
    track_piles,
    uncertainty_terms,
    volume_series,
)
from stockvol.volume.records import Candidate, Pile

ORIGIN = (X0, Y0)
REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def _truth(piles: list[shapes.Pile]) -> float:
    return sum(p.volume_m3 for p in piles)


def test_analytic_shapes_match_their_rasters() -> None:
    g = grid(400, 300)
    piles = default_piles()
    dsm, ground = render(g, piles, boxes=())
    assert float((dsm - ground).sum()) == pytest.approx(_truth(piles), rel=2e-3)
    # the brief's figure, from the windrow's own heights: a triangular 10 m windrow at 36 deg holds ~9 %
    # of its volume in the cells lower than 3 m (the foot the paper's clipping drops)
    s = math.tan(math.radians(36))
    w = shapes.Windrow(0, 0, 1e6, 2 * 10 / s, 10.0)
    across = np.linspace(-10 / s, 10 / s, 200_001)
    h = w.heights(np.zeros_like(across), across)
    assert h.max() == pytest.approx(10.0, abs=1e-3) and float(h[h < 3.0].sum() / h.sum()) == pytest.approx(0.09, abs=0.002)
    assert w.volume_m3 == pytest.approx(1e6 * float(h.mean()) * 20 / s, rel=1e-4)


def test_toes_strict_clipping_loses_them_grown_volume_keeps_them() -> None:
    g = grid(300, 200)
    s = math.tan(math.radians(36))
    pile = shapes.Windrow(X0 + 150, Y0 - 100, 200, 2 * 10 / s, 10.0)  # triangular cross-section
    dsm, ground = render(g, [pile], boxes=())
    r = measure_volume(dsm, ground, np.ones(g.shape, bool), g.gsd_m, ORIGIN)
    assert r.volume_m3 == pytest.approx(pile.volume_m3, rel=0.005)
    assert r.volume_strict_m3 / pile.volume_m3 == pytest.approx(0.91, abs=0.015)
    assert len(r.piles) == 1 and r.piles[0].max_height_m == pytest.approx(10.0, abs=0.5)  # sharp ridge, cell-averaged
    assert r.piles[0].centroid_x_m == pytest.approx(pile.cx_m, abs=0.5)
    assert r.piles[0].centroid_y_m == pytest.approx(pile.cy_m, abs=0.5)


@pytest.mark.parametrize(
    ("gx", "gy", "method", "tol"),
    [(0.0, 0.0, "plane", 0.01), (0.03, -0.02, "plane", 0.01), (0.03, -0.02, "morph", 0.02), (0.03, -0.02, "csf", 0.02)],
)
def test_volume_with_noise_flat_and_tilted(gx: float, gy: float, method: str, tol: float) -> None:
    g = grid()
    piles = default_piles()
    dsm, ground = render(g, piles, boxes=(), gx=gx, gy=gy)
    dsm = noisy(dsm, 0.3, np.random.default_rng(5), corr_px=1.0)
    dtm = estimate_dtm(dsm, g.gsd_m, method)
    r = measure_volume(dsm, dtm, np.ones(g.shape, bool), g.gsd_m, ORIGIN)
    assert len(r.piles) == 3
    assert abs(r.volume_m3 / _truth(piles) - 1) < tol
    assert abs(r.volume_m3 - _truth(piles)) < 3 * r.uncertainty_m3  # the uncertainty covers the error
    assert 0.6 * 0.3 < r.noise_m < 1.25 * 0.3  # relative to the DTM, which follows some of the noise


@pytest.mark.parametrize("method", ["morph", "csf"])
def test_a_ground_filter_on_a_noisy_dsm_scales_its_tolerances_with_the_measured_noise(method: str) -> None:
    """0.9 m of noise correlated over 1.6 m (the yard zoo's worst): with a ground filter's fixed 0.5 m
    tolerances a third of the bare ground stood above them, every cell came within 5 m of a noise "object",
    and the DTM raised ``no ground cells`` -- losing the whole series' volumes.  The tolerances now start
    at 3 noises, measured on the DSM."""
    g = grid()
    piles = default_piles()
    dsm, _ = render(g, piles, boxes=(), gx=0.03, gy=-0.02)
    dsm = noisy(dsm, 0.9, np.random.default_rng(11), corr_px=1.6)
    dtm = estimate_dtm(dsm, g.gsd_m, method)
    r = measure_volume(dsm, dtm, np.ones(g.shape, bool), g.gsd_m, ORIGIN)
    # (the DTM, block medians of 4 m, follows ~0.55 m of the noise: a noise mound of 0.4 % may pass as a pile)
    big = sorted(p.volume_m3 for p in r.piles)[-3:]
    assert big == pytest.approx(sorted(p.volume_m3 for p in piles), rel=0.1)  # (the plane DTM: -5.6 % on the cone)
    assert abs(r.volume_m3 - _truth(piles)) < 2 * r.uncertainty_m3


def test_percentile_dtm_is_biased_by_noise_and_its_uncertainty_shows_it() -> None:
    g = grid()
    piles = default_piles()
    dsm, ground = render(g, piles, boxes=())
    dsm = noisy(dsm, 0.3, np.random.default_rng(6))
    r = measure_volume(dsm, estimate_dtm(dsm, method="percentile"), np.ones(g.shape, bool), g.gsd_m, ORIGIN)
    err = r.volume_m3 / _truth(piles) - 1
    assert err > 0.01  # 25th percentile of noisy ground is below the ground
    assert r.uncertainty_m3 > 0.5 * abs(r.volume_m3 - _truth(piles))
    assert all(p.dtm_bias_m > 0.1 for p in r.piles)


def test_crane_and_voids_do_not_enter_the_volume() -> None:
    g = grid()
    piles = default_piles()
    crane = Crane(X0 + 60, Y0 - 60, X0 + 260, Y0 - 130)  # crosses the first windrow and the ground
    dsm, ground = render(g, piles, boxes=(), cranes=(crane,))
    dsm = noisy(dsm, 0.2, np.random.default_rng(7))
    dsm[105:112, 120:135] = np.nan  # a void on the first windrow
    dtm = estimate_dtm(dsm, g.gsd_m, "plane")
    r = measure_volume(dsm, dtm, np.ones(g.shape, bool), g.gsd_m, ORIGIN)
    assert len(r.piles) == 3
    assert abs(r.volume_m3 / _truth(piles) - 1) < 0.01
    assert np.all(r.ndsm[np.isfinite(r.ndsm)] <= 30)


@pytest.mark.parametrize("noise_m", [0.3, 1.0])
def test_plane_dtm_is_not_lifted_by_the_blurred_toes(noise_m: float) -> None:
    """A window about the plane keeps the blurred toes of the piles (and only on its upper side): the
    trimmed plane sits a share of the noise above the ground; the plane away from the objects does not."""
    import cv2

    g = grid(400, 300)
    piles = default_piles() + [shapes.Cone(X0 + 60, Y0 - 60, 12.0), shapes.Cone(X0 + 330, Y0 - 60, 9.0),
                               shapes.Windrow(X0 + 300, Y0 - 250, 120, 25, 7.0, azimuth_deg=-30)]  # fmt: skip
    dsm, ground = render(g, piles, boxes=BOXES, gx=0.01, gy=-0.02)
    dsm = cv2.GaussianBlur(dsm.astype(np.float32), (0, 0), 1.6)  # the stereo DSM's blur
    dsm = noisy(dsm, noise_m, np.random.default_rng(11), corr_px=1.0)
    bias_trimmed = float(np.mean(estimate_dtm(dsm, g.gsd_m, "plane", blur_m=None) - ground))
    bias = float(np.mean(estimate_dtm(dsm, g.gsd_m, "plane", blur_m=1.6) - ground))
    assert bias_trimmed > 0.02 * noise_m  # the measured defect this DTM removes
    assert abs(bias) < 0.015 * noise_m + 0.003


@pytest.mark.allow_warnings
@pytest.mark.parametrize(("gap_m", "tol_m", "warned"), [(6.0, 0.15, True), (12.0, 0.05, False)])
def test_plane_dtm_on_a_packed_yard(gap_m: float, tol_m: float, warned: bool, caplog: pytest.LogCaptureFixture) -> None:
    """Windrows 30 m wide and ``gap_m`` apart cover 60-80 % of the grid: the 25th percentile lies on their
    flanks and a trimmed fit from it climbs them (0.84 m up at 6 m gaps); the plane through the floors of
    80 m blocks starts on the ground and stays there.  With 6 m gaps almost no ground lies away from
    the toes: the log says so."""
    g = grid(200, 150)
    pitch = 30.0 + gap_m
    rows = [shapes.Windrow(X0 + 100, Y0 - 17 - pitch * k, 260, 30, 9.0 + (k % 2)) for k in range(int(146 // pitch))]
    dsm, ground = render(g, rows, boxes=())
    dsm = noisy(dsm, 0.3, np.random.default_rng(0))
    assert float(np.mean(estimate_dtm(dsm, g.gsd_m, "plane", blur_m=None) - ground)) > 0.1
    assert abs(float(np.mean(estimate_dtm(dsm, g.gsd_m, "plane") - ground))) < tol_m
    assert any("packed yard" in r.getMessage() for r in caplog.records) == warned


@pytest.mark.parametrize("shape", [(64, 64), (101, 77), (300, 301)])
def test_block_means_above_the_plane_in_one_pass_are_the_arrays_to_the_bit(shape: tuple[int, int]) -> None:
    """The DTM's 2 x 2 block means of the heights above a plane, compiled in one pass, equal those of
    the whole-grid arrays (plane, difference, block sums) to the bit: odd sizes, voids, infinities."""
    from stockvol.volume.dtm import _block_mean, _block_mean_above

    rng = np.random.default_rng(shape[0])
    z = rng.normal(0.0, 3.0, shape).astype(np.float32)
    z[rng.random(shape) < 0.2] = np.nan
    z[rng.random(shape) < 0.01] = np.inf
    k = np.array([1.3, 0.0123, -0.0071])
    cols, rows = np.arange(shape[1], dtype=np.float32)[None, :], np.arange(shape[0], dtype=np.float32)[:, None]
    want = _block_mean(z - (np.float32(k[0]) + np.float32(k[1]) * cols + np.float32(k[2]) * rows).astype(np.float32), 2)
    assert np.array_equal(_block_mean_above(z, k, 2).view(np.uint32), want.view(np.uint32))
    assert np.array_equal(_block_mean_above(z, np.zeros(3), 2).view(np.uint32), _block_mean(z, 2).view(np.uint32))


def test_harmonic_fill_is_exact_for_planes() -> None:
    rr, cc = np.mgrid[0:40, 0:50]
    plane = 3.0 + 0.2 * rr - 0.1 * cc
    holes = plane.copy()
    holes[10:30, 5:45] = np.nan
    assert np.allclose(harmonic_fill(holes), plane, atol=1e-6)


def _series(n_dates: int = 4, seed: int = 8):
    """A yard whose piles grow, shrink, appear; static boxes; one noise realisation per date."""
    g = grid()
    rng = np.random.default_rng(seed)
    heights = [10.0, 8.0, 6.0, 9.0, 7.0]
    lengths = [160.0, 130.0, 150.0, 110.0, 140.0]
    dsms, truths, ground = [], [], None
    for t in range(n_dates):
        piles = [shapes.Windrow(X0 + 150, Y0 - 110, lengths[t % 5], 30 - t, heights[t % 5]),
                 shapes.Windrow(X0 + 140, Y0 - 200, 110 - 10 * t, 40, 9.0 - t, azimuth_deg=15)]  # fmt: skip
        if t % 2 == 1:
            piles.append(shapes.Cone(X0 + 320, Y0 - 170, 18.0))
        dsm, ground = render(g, piles)
        dsms.append(noisy(dsm, 0.25, rng, corr_px=1.0))
        truths.append(_truth(piles))
    return g, np.stack(dsms), truths, ground


def test_series_volumes_mask_tracks_and_outputs(tmp_path) -> None:
    g, dsms, truths, _ = _series()
    dates = ["2020-01-01", "2020-01-15", "2020-02-01", "2020-02-20"]
    qa = [DateQA(4, 3, 0.3, 0.4)] * 4
    shifts = [AlignResult.identity()] * 4
    res = volume_series(dsms, dates, g.gsd_m, ORIGIN, qa=qa, shifts=shifts)
    for row, truth in zip(res.rows, truths):
        assert abs(row.volume_m3 / truth - 1) < 0.015, (row.date, row.volume_m3, truth)
        assert row.volume_strict_m3 < row.volume_m3
        assert row.flags == ()
        assert row.n_pairs == 3 and row.coverage_pct == 100.0
    # static boxes are outside the dynamic mask, the piles inside
    for b in BOXES:
        r, c = g.index(np.array(b.cx_m), np.array(b.cy_m))
        assert not res.mask.mask[int(r), int(c)]
    r, c = g.index(np.array(X0 + 150), np.array(Y0 - 110))
    assert res.mask.mask[int(r), int(c)]
    assert 0.3 < res.mask.threshold_m < 3.0
    # stable pile ids: the two windrows keep theirs; the cone gets one id and keeps it when it reappears
    ids = [{round(p.centroid_x_m): p.track_id for p in v.piles} for v in res.volumes]
    w1 = [next(i for x, i in d.items() if abs(x - (X0 + 150)) < 15) for d in ids]
    assert len(set(w1)) == 1
    # outputs
    fc = piles_geojson(res, g)
    assert {f["properties"]["date"] for f in fc["features"]} == set(dates)
    for date, row in zip(dates, res.rows):
        feats = [f["properties"] for f in fc["features"] if f["properties"]["date"] == date]
        vol = sum(f["volume_m3"] for f in feats if f["counted"])
        assert vol == pytest.approx(row.volume_m3, rel=1e-4)
        assert all(f["class"] and f["reason"] for f in feats)  # every candidate says what it is and why
    lon, lat = np.array(fc["features"][0]["geometry"]["coordinates"][0]).T
    assert np.all((lon > 2.9) & (lon < 3.1) & (lat > 36.0) & (lat < 36.2))  # UTM 31N near (3 E, 36.1 N)
    io.write_geojson(tmp_path / "piles.geojson", fc)
    assert json.loads((tmp_path / "piles.geojson").read_text())["type"] == "FeatureCollection"
    io.write_volumes_csv(tmp_path / "volumes.csv", res.rows)
    d, v, f = io.read_volumes_csv(tmp_path / "volumes.csv")
    assert d == dates and np.allclose(v, [r.volume_m3 for r in res.rows], rtol=1e-6)
    ds = series_dataset(res, dsms, g)
    assert ds["dsm"].dims == ("time", "y", "x") and ds.rio.crs.to_epsg() == g.epsg
    io.write_netcdf(tmp_path / "series.nc", ds)
    back = io.read_netcdf(tmp_path / "series.nc")
    assert back["ndsm"].shape == (4, g.height, g.width) and back.rio.crs.to_epsg() == g.epsg
    assert np.allclose(back["volume_m3"].values, [r.volume_m3 for r in res.rows])
    # in two parts, as the workflow writes it (the DSM cube while the series is measured): the same Dataset
    io.start_netcdf(tmp_path / "parts.nc", dsm_dataset(dsms, dates, g))
    assert not (tmp_path / "parts.nc").exists()
    io.finish_netcdf(tmp_path / "parts.nc", results_dataset(res, g))
    assert io.read_netcdf(tmp_path / "parts.nc").identical(back)
    io.start_netcdf(tmp_path / "dropped.nc", dsm_dataset(dsms, dates, g))
    io.discard_netcdf(tmp_path / "dropped.nc")
    assert not list(tmp_path.glob(".tmp_*"))
    with pytest.raises(FileNotFoundError):
        io.finish_netcdf(tmp_path / "dropped.nc", results_dataset(res, g))


@pytest.mark.allow_warnings
def test_mostly_void_date_is_flagged_and_left_out_of_the_std() -> None:
    g, dsms, truths, _ = _series()
    dsms[2, :, 80:] = np.nan  # 80 % void
    res = volume_series(dsms, ["2020-01-01", "2020-01-15", "2020-02-01", "2020-02-20"], g.gsd_m, ORIGIN)
    assert "mostly_void" in res.rows[2].flags
    assert list(res.mask.used) == [True, True, False, True]
    # the other dates get exactly what they get when the void date is not there at all
    without = volume_series(dsms[[0, 1, 3]], ["2020-01-01", "2020-01-15", "2020-02-20"], g.gsd_m, ORIGIN)
    assert np.array_equal(without.mask.mask, res.mask.mask)
    for k, row in zip((0, 1, 3), without.rows):
        assert res.rows[k].volume_m3 == row.volume_m3


@pytest.mark.allow_warnings
def test_single_date_falls_back_to_the_whole_aoi(caplog) -> None:
    g, dsms, truths, _ = _series(1)
    res = volume_series(dsms, ["2020-01-01"], g.gsd_m, ORIGIN)
    assert res.mask.mask.all() and "whole_aoi_fallback" in res.mask.flags
    assert "whole_aoi_mask" in res.rows[0].flags
    assert "whole AOI" in caplog.text
    # the static boxes (6-15 m, vertical walls) are still not piles: they have no toes
    assert abs(res.rows[0].volume_m3 / truths[0] - 1) < 0.015
    paper = volume_series(dsms, ["2020-01-01"], g.gsd_m, ORIGIN, params=SeriesParams(piles=PileParams(classify=False)))
    assert paper.rows[0].volume_m3 > truths[0] + 0.5 * sum(b.half_x_m * b.half_y_m * 4 * b.height_m for b in BOXES)


def test_dynamic_mask_explicit_threshold_and_no_change() -> None:
    rng = np.random.default_rng(9)
    dsms = rng.normal(0, 0.2, (5, 100, 120))
    dm = dynamic_mask(dsms)
    assert dm.mask.mean() < 0.01  # pure noise: nothing dynamic
    dsms[2, 30:60, 40:90] += 8.0
    dm = dynamic_mask(dsms, threshold_m=1.0, dilate_m=0.0)
    assert dm.threshold_m == 1.0
    assert dm.mask[30:60, 40:90].mean() > 0.95 and dm.mask.mean() < 0.15


def test_track_piles_split_and_new() -> None:
    a = np.zeros((20, 30), np.int32)
    a[2:8, 2:20] = 1
    b = np.zeros_like(a)
    b[2:8, 2:9] = 1  # split: the larger part keeps the id
    b[2:8, 10:20] = 2
    b[12:18, 5:10] = 3  # new pile
    tr = track_piles([a, b, a])
    assert tr[0] == {1: 1}
    assert tr[1][2] == 1 and tr[1][1] != 1 and tr[1][3] not in (1, tr[1][1])
    assert tr[2] == {1: 1}


def test_qa_from_dict_tolerates_missing_and_null() -> None:
    q = DateQA.from_dict({"n_pairs": 3, "inter_pair_std_m": None, "flag": "no stereo pair"})
    assert q.n_pairs == 3 and math.isnan(q.inter_pair_std_m) and q.flags == ("no stereo pair",)
    with pytest.raises(ValueError, match="unknown DTM"):
        estimate_dtm(np.zeros((4, 4)), method="spline")


@pytest.mark.parametrize("dtm", ["csf", "morph"])
def test_tilted_series_with_a_ground_filter(dtm: str) -> None:
    """A tilted site (3 % / 2 %): the per-date ground filter DTM keeps every date within 2 %."""
    g = grid()
    rng = np.random.default_rng(10)
    dsms, truths = [], []
    for t in range(3):
        piles = [shapes.Windrow(X0 + 150, Y0 - 110, 160 - 25 * t, 30, 10.0 - t),
                 shapes.Cone(X0 + 320, Y0 - 170, 14.0 + 2 * t)]  # fmt: skip
        dsm, _ = render(g, piles, gx=0.03, gy=-0.02)
        dsms.append(noisy(dsm, 0.25, rng))
        truths.append(_truth(piles))
    cfg = {"dtm": dtm, "std_threshold_m": 0.0, "max_void_share": 0.5}
    res = series_from_config(np.stack(dsms), ["2021-05-01", "2021-05-09", "2021-05-17"], g, [DateQA()] * 3,
                             [AlignResult.identity()] * 3, cfg)  # fmt: skip
    for row, truth in zip(res.rows, truths):
        assert abs(row.volume_m3 / truth - 1) < 0.02, (row.date, row.volume_m3, truth)
    with pytest.raises(ValueError, match="unknown volume config key"):
        series_from_config(np.stack(dsms), ["a", "b", "c"], g, [DateQA()] * 3, [None] * 3, {"dtm_method": "plane"})


@pytest.mark.allow_warnings
def test_a_date_without_a_dtm_is_unusable_and_the_others_are_measured(monkeypatch: pytest.MonkeyPatch,
                                                                      caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    """A ground filter that finds no ground on one date (``ValueError``) loses that date only: flagged
    ``no_dtm`` and ``unusable`` with the reason in the log, the others measured as without it."""
    import stockvol.volume.series as S

    g = grid()
    rng = np.random.default_rng(12)
    dsms = np.stack([noisy(render(g, [shapes.Windrow(X0 + 150, Y0 - 110, 160 - 25 * t, 30, 10.0 - t)])[0], 0.2, rng)
                     for t in range(4)])  # fmt: skip
    dates = ["2021-05-01", "2021-05-09", "2021-05-17", "2021-05-25"]
    ref = volume_series(dsms, dates, g.gsd_m, ORIGIN)
    real = S.estimate_dtm

    def flaky(dsm: np.ndarray, *a: object, **k: object) -> np.ndarray:
        if np.array_equal(dsm, dsms[2], equal_nan=True):
            raise ValueError("no ground cells to build the DTM from")
        return real(dsm, *a, **k)

    monkeypatch.setattr(S, "estimate_dtm", flaky)
    res = volume_series(dsms, dates, g.gsd_m, ORIGIN)
    assert "no_dtm" in res.rows[2].flags and "unusable" in res.rows[2].flags and math.isnan(res.rows[2].volume_m3)
    assert "2021-05-17: no DTM could be built (no ground cells" in caplog.text
    for t in (0, 1, 3):
        assert res.rows[t].volume_m3 == pytest.approx(ref.rows[t].volume_m3, rel=0.01)


def test_walls_are_not_piles_even_when_they_change() -> None:
    """A box (vertical walls) inside the dynamic mask is rejected: steeper than any angle of repose."""
    from stockvol.volume import measure_volume

    h, w = 120, 160
    ground = np.zeros((h, w))
    dsm = ground.copy()
    dsm[30:60, 30:70] = 8.0  # a building: 8 m walls
    yy, xx = np.mgrid[0:h, 0:w]
    r = np.hypot(yy - 80.5, xx - 110.5)
    dsm = np.maximum(dsm, np.clip(np.tan(np.radians(36)) * (18 - r), 0, None))  # a cone at 36 deg
    dsm = ndi_smooth(dsm)
    mask = np.ones((h, w), bool)  # both inside the dynamic mask
    vol = measure_volume(dsm, ground, mask, 1.0)
    assert len(vol.piles) == 1
    cone_m3 = np.pi * 18**2 * 18 * np.tan(np.radians(36)) / 3
    assert abs(vol.volume_m3 - cone_m3) / cone_m3 < 0.05


def ndi_smooth(a: np.ndarray) -> np.ndarray:
    """Stereo-like smoothing of a 1 m DSM (sigma 0.7 px)."""
    from scipy import ndimage

    return ndimage.gaussian_filter(a, 0.7)


def test_granular_envelope_keeps_repose_slopes_and_cuts_steeper_objects() -> None:
    from stockvol.volume import granular_envelope

    yy, xx = np.mgrid[0:120, 0:120].astype(float)
    cone = np.clip(np.tan(np.radians(38)) * (30 - np.hypot(yy - 60, xx - 60)), 0, None)
    assert np.max(cone - granular_envelope(cone, 1.0, 55.0)) < 1e-4  # a pile at its angle of repose is untouched
    with_boom = cone.copy()
    with_boom[57:62, 20:100] = 25.0  # a 5 m wide boom 25 m up, across the pile
    excess = with_boom - granular_envelope(with_boom, 1.0, 55.0)
    assert excess[59, 35] > 10 and excess[59, 25] > 10  # over the flank and over the ground
    assert np.max(excess[:50]) < 1e-4  # the pile away from the boom keeps its surface


def test_static_cut_windrow_is_a_pile_and_a_building_is_not() -> None:
    """Outside the dynamic mask a windrow with a steep reclaimer face is kept; an 8 m building is not."""
    from stockvol.simulate.world import Windrow as SimWindrow

    h, w = 140, 220
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    t36 = np.tan(np.radians(36))
    wr = SimWindrow(90.0, 70.0, 140.0, 2 * 8 / t36 + 2, 8.0, t36, 0.0, cut_m=110.0, face_slope=np.tan(np.radians(60)))
    dsm = wr.height(xx, yy)
    dsm[6:30, 165:205] = 8.0  # a flat-roofed building
    dsm = ndimage.gaussian_filter(dsm, 1.6)  # the stereo's blur (bench/dsm_blur.py)
    ground = np.zeros((h, w))
    vol = measure_volume(dsm, ground, np.zeros((h, w), bool), 1.0)
    assert len(vol.piles) == 1 and not vol.piles[0].dynamic and vol.piles[0].cls == "pile"
    assert abs(vol.volume_m3 / wr.volume_m3() - 1) < 0.02
    building = [c for c in vol.candidates if not c.counted]
    assert len(building) == 1 and building[0].cls == "wall" and "steeper" in building[0].reason
    pile = next(c for c in vol.candidates if c.counted)
    assert building[0].slope_deg > 50 and abs(pile.slope_deg - 36) < 3, (building[0].slope_deg, pile.slope_deg)


def test_low_unchanged_components_are_uncertain_and_in_the_uncertainty() -> None:
    """A 4 m heap that never changed: a blurred 4 m wall would look as gentle, so it is counted in doubt
    and half its volume (a fair coin's std) enters the 1-sigma; a 4 m flat roof beside it is not counted,
    also in doubt, with half its volume, of the other sign."""
    yy, xx = np.mgrid[0:120, 0:200] + 0.5
    heap = np.clip(np.tan(np.radians(36)) * (14 - np.hypot(yy - 60, xx - 50)), 0, 4.0)
    dsm = heap.copy()
    dsm[35:85, 120:180] = np.maximum(dsm[35:85, 120:180], 4.0)
    dsm = ndimage.gaussian_filter(dsm, 1.6)
    ground, outside = np.zeros(dsm.shape), np.zeros(dsm.shape, bool)
    vol = measure_volume(dsm, ground, outside, 1.0)
    by_cls = sorted((c.cls, c.counted, round(c.fullness, 2)) for c in vol.candidates)
    assert [b[:2] for b in by_cls] == [("uncertain", False), ("uncertain", True)], by_cls
    doubt_in = sum(c.volume_m3 for c in vol.candidates if c.counted)
    doubt_out = sum(c.volume_m3 for c in vol.candidates if not c.counted)
    assert vol.uncertain_m3 == pytest.approx(doubt_in + doubt_out) and vol.uncertain_m3 > vol.volume_m3
    assert 0.5 * math.hypot(doubt_in, doubt_out) <= vol.uncertainty_m3 < 0.55 * math.hypot(doubt_in, doubt_out)
    changed = measure_volume(dsm, ground, np.hypot(yy - 60, xx - 50) < 16, 1.0)  # the heap changed: a pile
    assert [c.cls for c in changed.candidates if c.counted] == ["pile"]


def _ring_pile(label: int, area_m2: float, ring_median_m: float) -> Pile:
    return Pile(label, 3.0 * area_m2, area_m2, 6.0, 0.0, 0.0, ring_median_m, 0.3, 900)


def test_the_dtm_term_adds_a_shared_offset_linearly_and_the_rings_noise_in_quadrature() -> None:
    """Ten piles whose rings all read +0.2 m: the DTM is off under all of them, 0.2 m x their area; the
    same rings reading +-0.2 m in turn: the offsets cancel, only the rings' noise of the mean is left."""
    area = 1000.0
    shared = uncertainty_terms([_ring_pile(k, area, 0.2) for k in range(1, 11)], 10 * area, 0.3)
    mixed = uncertainty_terms([_ring_pile(k, area, 0.2 * (-1) ** k) for k in range(1, 11)], 10 * area, 0.3)
    ring_noise = math.sqrt(10) * area * 0.3 / math.sqrt(900 / 9.0)  # s_i / sqrt(n_i / L^2), L = 3 m
    assert shared.dtm_m3 == pytest.approx(math.hypot(10 * area * 0.2, ring_noise))
    assert mixed.dtm_m3 == pytest.approx(ring_noise)
    # a pile with no ground ring: an unmeasured offset as large as the noise
    lone = uncertainty_terms([Pile(1, 3000.0, area, 6.0, 0.0, 0.0, math.nan, math.nan, 0)], area, 0.3)
    assert lone.dtm_m3 == pytest.approx(0.3 * area)


def test_the_ground_ring_leaves_out_the_piles_own_toe() -> None:
    """A flat ground at exactly 0 under a blurred cone, 0.4 m of noise (so the growth stops 0.8 m up its toe):
    the toe ring's cells are the cone's own skirt, counted in its volume, so the ground ring beyond them
    reads the ground, 0 within the noise of its median (with the toe ring in it: +0.04..+0.09 m, every seed)."""
    yy, xx = np.mgrid[0:160, 0:160] + 0.5
    clean = ndimage.gaussian_filter(np.clip(np.tan(np.radians(36)) * (25 - np.hypot(yy - 80, xx - 80)), 0, None), 1.6)
    medians = []
    for seed in range(4):
        noise = ndimage.gaussian_filter(np.random.default_rng(seed).normal(0, 1, clean.shape), 1.0) * 0.4 / 0.28
        vol = measure_volume(clean + noise, np.zeros(clean.shape), np.ones(clean.shape, bool), 1.0)
        assert len(vol.piles) == 1
        medians.append(vol.piles[0].dtm_bias_m)
    assert abs(np.mean(medians)) < 0.025, medians


def test_the_toe_below_the_growth_tolerance_is_integrated_by_the_toe_ring() -> None:
    """Growth stops at ~2 sigma of the ground (or a fixed 0.3 m); the ring beyond integrates the rest of
    the blurred toe with its noise, so the volume no longer depends on the tolerance; on a noisy DSM
    the growth does not leak into the noise."""
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:160, 0:160] + 0.5
    cone = np.clip(np.tan(np.radians(36)) * (25 - np.hypot(yy - 80, xx - 80)), 0, None)
    blurred = ndimage.gaussian_filter(cone, 1.6)  # the stereo's blur: a long tail of low heights
    truth = float(blurred.sum())
    ground, mask = np.zeros(cone.shape), np.ones(cone.shape, bool)
    quiet = blurred + rng.normal(0, 0.03, cone.shape)
    auto = measure_volume(quiet, ground, mask, 1.0).volume_m3
    fixed = measure_volume(quiet, ground, mask, 1.0, params=PileParams(toe_tol_m=0.3)).volume_m3
    no_ring = measure_volume(quiet, ground, mask, 1.0, params=PileParams(toe_tol_m=0.3, toe_ring=False)).volume_m3
    assert abs(auto / truth - 1) < 1e-3 and abs(fixed / truth - 1) < 1e-3
    assert no_ring / truth - 1 < -2e-3  # what the ring recovers
    noisy = blurred + rng.normal(0, 0.25, cone.shape)
    vol = measure_volume(noisy, ground, mask, 1.0)
    assert abs(vol.volume_m3 / truth - 1) < 0.02 and vol.area_m2 < 1.5 * np.pi * 27**2


def test_a_doubt_is_settled_by_a_neighbour_that_counted_the_same_heap() -> None:
    """A low unchanged heap is uncertain alone; a neighbouring date that counted it as a pile with the
    same heights makes it a pile; a neighbour with other heights or another heap vouches for nothing."""
    from stockvol.volume import Neighbour

    yy, xx = np.mgrid[0:100, 0:100] + 0.5
    dsm = ndimage.gaussian_filter(np.clip(np.tan(np.radians(36)) * (14 - np.hypot(yy - 50, xx - 50)), 0, 4.5), 1.6)
    ground, outside = np.zeros(dsm.shape), np.zeros(dsm.shape, bool)
    alone = measure_volume(dsm, ground, outside, 1.0)
    assert [c.cls for c in alone.candidates] == ["uncertain"]
    here = np.hypot(yy - 50, xx - 50) < 16
    same = measure_volume(dsm, ground, outside, 1.0, neighbours=(Neighbour("2020-01-01", here, dsm),))
    assert [c.cls for c in same.candidates] == ["pile"] and "2020-01-01" in same.candidates[0].reason
    assert same.uncertain_m3 == 0 and same.uncertainty_m3 < alone.uncertainty_m3
    taller = measure_volume(dsm, ground, outside, 1.0, neighbours=(Neighbour("2020-01-01", here, dsm + 2.0),))
    assert [c.cls for c in taller.candidates] == ["uncertain"]  # the heights changed: no vouching
    far = measure_volume(dsm, ground, outside, 1.0, neighbours=(Neighbour("2020-01-01", np.roll(here, 45, 1), dsm),))
    assert [c.cls for c in far.candidates] == ["uncertain"]


def test_a_rejection_is_outvoted_only_when_it_is_the_odd_date_out() -> None:
    """A 6 m block blurred by 1.6 m reads as a wall.  Counted (in doubt) with the same heights on every
    neighbouring date, this date's verdict is the odd one out: counted in doubt, the neighbours named.  Counted
    on one neighbour of two, the majority is the rejection: left out.  With other heights there, no vote."""
    from stockvol.volume import Neighbour

    yy, xx = np.mgrid[0:100, 0:100] + 0.5
    block = (np.abs(yy - 50) < 10) & (np.abs(xx - 50) < 25)
    dsm = ndimage.gaussian_filter(6.0 * block, 1.6)
    ground, outside = np.zeros(dsm.shape), np.zeros(dsm.shape, bool)
    alone = measure_volume(dsm, ground, outside, 1.0)
    assert [(c.cls, c.counted) for c in alone.candidates] == [("wall", False)] and alone.volume_m3 == 0
    near = ndimage.binary_dilation(block, iterations=4)
    none = np.zeros(dsm.shape, bool)

    def counted_by(*nbs: tuple[np.ndarray, float]) -> list[tuple[str, bool]]:
        neighbours = tuple(Neighbour(f"2020-0{i + 1}-01", none, dsm + dz, counted=cells)
                           for i, (cells, dz) in enumerate(nbs))  # fmt: skip
        return [(c.cls, c.counted) for c in measure_volume(dsm, ground, outside, 1.0, neighbours=neighbours).candidates]

    both = measure_volume(dsm, ground, outside, 1.0, neighbours=(Neighbour("2020-01-01", none, dsm, counted=near),
                                                                  Neighbour("2020-03-01", none, dsm, counted=near)))
    assert [(c.cls, c.counted) for c in both.candidates] == [("uncertain", True)]
    assert "2020-01-01" in both.candidates[0].reason and "2020-03-01" in both.candidates[0].reason
    assert "steeper than any angle of repose" in both.candidates[0].reason  # this date's own verdict kept in view
    assert both.uncertain_m3 > 0.9 * both.volume_m3 > 0  # in doubt: its whole volume in the 1 sigma's class term
    assert counted_by((near, 0.0)) == [("uncertain", True)]  # the only neighbour (a series' end)
    assert counted_by((near, 0.0), (none, 0.0)) == [("wall", False)]  # one of two: the majority rejects it
    assert counted_by((near, 2.0), (near, 2.0)) == [("wall", False)]  # other heights there: not the same object


def test_every_volume_schema_key_reaches_the_params_with_the_schema_default() -> None:
    """The schema's defaults are the dataclasses' defaults, and every key of the schema changes the params."""
    import yaml

    from stockvol.volume import VOLUME_KEYS, params_from_config

    schema = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
    props = schema["properties"]["volume"]["properties"]
    assert set(props) == set(VOLUME_KEYS)
    defaults = {k: v["default"] for k, v in props.items()}
    assert params_from_config(defaults) == SeriesParams() == params_from_config({})
    for key, spec in props.items():
        other = {"dtm": "csf"}.get(key) if spec["type"] == "string" else (
            not spec["default"] if spec["type"] == "boolean" else spec["default"] + 0.5)
        assert params_from_config({key: other}) != SeriesParams(), key


def test_a_low_heap_below_the_band_is_a_candidate_and_noise_is_not() -> None:
    """A 3.4 m windrow at 34 deg, blurred by the stereo, tops out below the 3 m band: the paper's band
    alone loses it, the low seeds find it and count its whole volume when it changed (in doubt and not
    counted when it did not); a noisy flat yard (0.5 m) yields no low candidate, since the seeds start
    at 4 ground noises."""
    yy, xx = np.mgrid[0:80, 0:120] + 0.5
    t34 = np.tan(np.radians(34))
    ridge = np.clip(t34 * (3.4 / t34 - np.abs(yy - 40)), 0, None) * ((xx > 30) & (xx < 90))
    dsm = ndimage.gaussian_filter(ridge, 2.0)
    truth = float(dsm.sum())
    ground, changed = np.zeros(dsm.shape), (np.abs(yy - 40) < 10) & (xx > 25) & (xx < 95)
    band_only = measure_volume(dsm, ground, changed, 1.0, params=PileParams(low_seed_m=None))
    assert band_only.volume_m3 == 0 and not band_only.candidates
    vol = measure_volume(dsm, ground, changed, 1.0)
    assert [(c.cls, c.counted, c.dynamic) for c in vol.candidates] == [("pile", True, True)]
    assert abs(vol.volume_m3 / truth - 1) < 0.02
    # the same mound unchanged all series long (a berm?): below the band only change says stock
    berm = measure_volume(dsm, ground, np.zeros(dsm.shape, bool), 1.0)
    assert [(c.cls, c.counted) for c in berm.candidates] == [("uncertain", False)], berm.candidates
    assert "below the 3 m band and unchanged" in berm.candidates[0].reason and berm.uncertain_m3 > 0.9 * truth
    rng = np.random.default_rng(5)
    flat = noisy(np.zeros((200, 200)), 0.5, rng, corr_px=3.0)
    none = measure_volume(flat, np.zeros(flat.shape), np.ones(flat.shape, bool), 1.0)
    assert not none.candidates and none.volume_m3 == 0


def test_an_unchanged_component_is_measured_on_the_series_median() -> None:
    """Five noisy dates of an unchanged 8 m windrow at 40 deg: measured on the median heights of the
    series, its flank slope's standard error is about sqrt(5) smaller than on one date, and the slope
    is still the windrow's."""
    from stockvol.volume.series import _median_heights

    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:120, 0:200] + 0.5
    t40 = np.tan(np.radians(40))
    ridge = np.clip(t40 * (8 / t40 + 1 - np.abs(yy - 60)), 0, 8.0) * ((xx > 40) & (xx < 160))
    clean = ndimage.gaussian_filter(ridge, 1.6)
    dsms = np.stack([noisy(clean, 0.5, rng, corr_px=2.0) for _ in range(5)])
    zero = [np.zeros(clean.shape, np.float32)] * 5
    static_h = _median_heights(dsms, zero, list(range(5)))
    outside = np.zeros(clean.shape, bool)
    one = measure_volume(dsms[0], zero[0], outside, 1.0)
    pooled = measure_volume(dsms[0], zero[0], outside, 1.0, static_h=static_h)
    (c1,), (c5,) = one.candidates, pooled.candidates
    assert c5.slope_sigma_deg < 0.6 * c1.slope_sigma_deg, (c1.slope_sigma_deg, c5.slope_sigma_deg)
    assert abs(c5.slope_deg - 40) < 2.0 and c5.counted
    assert pooled.volume_m3 == one.volume_m3  # the volume is this date's own heights


@pytest.mark.parametrize("noise_m, tol", [(0.3, 0.01), (1.0, 0.03)])
def test_noise_peaks_on_a_steep_flank_are_not_cut_out_as_machinery_and_a_boom_still_is(noise_m: float, tol: float) -> None:
    """On a 42 deg flank the noise alone stands above the 55 deg granular envelope; cut out as machinery
    (without the hysteresis: 1 m of noise split this cone and lost 16 % of it), its peaks would be
    interpolated away.  The noise level, measured on the flat ground tilted to the repose limit, is the
    hysteresis' upper threshold; a boom 2.5 m above the same noisy pile still reaches it, and is not
    counted (it would add 5 %)."""
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:240, 0:240] + 0.5
    cone = np.clip(np.tan(np.radians(42)) * (22 - np.hypot(yy - 120, xx - 120)), 0, None)
    blurred = ndimage.gaussian_filter(cone, 1.6)
    truth = float(blurred.sum())
    ground, mask = np.zeros(cone.shape), np.ones(cone.shape, bool)
    noise = ndimage.gaussian_filter(rng.normal(0, 1, cone.shape), 0.8)
    dsm = blurred + noise_m * noise / noise.std()
    r = measure_volume(dsm, ground, mask, 1.0)
    assert len(r.piles) == 1 and abs(r.volume_m3 / truth - 1) < tol
    boom = dsm.copy()
    boom[104:108, 95:145] = np.maximum(blurred[104:108, 95:145] + 2.5, boom[104:108, 95:145])
    assert float((boom - dsm).sum()) > 0.04 * truth
    assert measure_volume(boom, ground, mask, 1.0).volume_m3 < r.volume_m3


def test_the_blurred_skirt_of_a_boom_over_a_pile_is_not_counted_as_stock() -> None:
    """A boom 4 m wide standing 6 m above a 38 deg cone, blurred by 1.6 m, adds 7.6 % to the heights.
    Cut where it stands 1 m above the granular envelope, the skirt below was counted: +7.5 % (98 % of
    the boom).  Its skirt (the part above the envelope down to the noise, connected to it) is
    interpolated from the pile like the boom: about half of the boom is left in the volume, the part
    of its blurred flanks that no slope test sees (a limit, BENCHMARKS #11 session 7)."""
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:240, 0:240] + 0.5
    cone = np.clip(np.tan(np.radians(38)) * (30 - np.hypot(yy - 120, xx - 120)), 0, None)
    surf = cone.copy()
    surf[118:122, 100:170] += 6.0
    noise = ndimage.gaussian_filter(rng.normal(0, 1, cone.shape), 1.0)
    dsm = ndimage.gaussian_filter(surf, 1.6) + 0.1 * noise / noise.std()
    truth, boom = float(cone.sum()), float((surf - cone).sum())
    ground, mask = np.zeros(cone.shape), np.ones(cone.shape, bool)
    alone = measure_volume(ndimage.gaussian_filter(cone, 1.6) + 0.1 * noise / noise.std(), ground, mask, 1.0)
    assert abs(alone.volume_m3 / truth - 1) < 0.005
    counted = measure_volume(dsm, ground, mask, 1.0).volume_m3 - truth
    assert boom > 0.07 * truth and 0 < counted < 0.6 * boom


def test_a_small_void_on_a_piles_edge_is_interpolated_and_a_large_one_is_left_void() -> None:
    """A void open to the ground is not one of a pile's enclosed holes: it is interpolated from the
    valid cells around it (pile and ground) up to ``max_void_fill_m2``, like the merge's hole filling;
    a larger void is not guessed (the part of the pile under it is left out, as before)."""
    yy, xx = np.mgrid[0:200, 0:200] + 0.5
    cone = np.clip(np.tan(np.radians(38)) * (30 - np.hypot(yy - 100, xx - 100)), 0, None)
    blurred = ndimage.gaussian_filter(cone, 1.6)
    truth = float(blurred.sum())
    ground, mask = np.zeros(cone.shape), np.ones(cone.shape, bool)
    dsm = blurred + np.random.default_rng(5).normal(0, 0.1, cone.shape)
    void = np.hypot(yy - 100, xx - 128) < 9  # 254 m2 across the edge at 28 m from the centre
    small = np.where(void, np.nan, dsm)
    filled = measure_volume(small, ground, mask, 1.0).volume_m3
    left = measure_volume(small, ground, mask, 1.0, params=PileParams(max_void_fill_m2=0.0)).volume_m3
    hidden = float(blurred[void].sum())
    assert hidden > 0.02 * truth and left / truth - 1 < -0.02
    assert abs(filled / truth - 1) < 0.01
    big = np.where(np.hypot(yy - 100, xx - 135) < 16, np.nan, dsm)  # 804 m2
    assert measure_volume(big, ground, mask, 1.0).volume_m3 / truth - 1 < -0.03


def test_labels_spread_on_windows_are_the_whole_grids_dilation() -> None:
    """The toe ring's and the pile records' label dilation, on windows around the labels (two of them
    close enough to share one, one at the grid's edge), equals the whole grid's."""
    import cv2

    from stockvol.piles import disk
    from stockvol.volume.measure import _spread_labels

    labels = np.zeros((200, 500), np.int32)
    labels[20:40, 30:90], labels[45:60, 95:120], labels[150:200, 400:500], labels[100, 250] = 3, 1, 2, 4
    for r in (1, 5, 8):
        want = cv2.dilate(labels.astype(np.float32), disk(r)).astype(np.int32)
        assert np.array_equal(_spread_labels(labels, r), want)


def test_the_growth_and_bridge_on_windows_are_the_whole_grids() -> None:
    """_grow_region grows and closes on windows around the seeds: the same cells as the whole grid's
    growth and closing (seeds at the grid's edge, near each other, a boom across one)."""
    import cv2

    from stockvol.piles import disk
    from stockvol.volume.measure import PileParams, _geodesic_grow, _grow_region, fill_holes

    rng = np.random.default_rng(5)
    hgt = rng.normal(0.0, 0.3, (220, 400)).astype(np.float32)
    rr, cc = np.mgrid[0:220, 0:400]
    for r, c in [(40, 60), (45, 120), (180, 390), (0, 250), (120, 200)]:
        hgt += np.maximum(0.0, 8.0 - 0.5 * np.hypot(rr - r, cc - c)).astype(np.float32)
    hgt[rng.random(hgt.shape) < 0.01] = np.nan
    valid = np.isfinite(hgt)
    machinery = np.zeros(hgt.shape, bool)
    machinery[118:122, 150:260] = True
    seeds = valid & (hgt > 6.0) & ~machinery
    p = PileParams()
    grown, region = _grow_region(seeds, hgt, valid, machinery, 0.5, 1.0, p)
    want = _geodesic_grow(seeds, valid & (hgt > 0.5) & ~machinery, 10)
    closed = cv2.morphologyEx(want.astype(np.uint8), cv2.MORPH_CLOSE, disk(8)).astype(bool)
    assert np.array_equal(grown, want) and np.array_equal(region, fill_holes(want | (closed & machinery)))


def test_static_walls_are_steep_on_every_date_and_noise_is_not() -> None:
    """A dome standing all series long is a wall on every date; on a 40 deg flank, 0.9 m of noise correlated
    over 3 m (the drawn zoo's noisiest) steepens cells beyond 55 deg on single dates, not on all."""
    from stockvol.volume.mask import static_walls, steeper_than

    yy, xx = np.mgrid[0:160, 0:160] + 0.5
    r = np.hypot(yy - 50, xx - 50)
    dome = np.where(r < 20, np.sqrt(np.maximum(20.0**2 - r**2, 0.0)), 0.0)  # a hemisphere: vertical at its foot
    flank = np.clip(math.tan(math.radians(40.0)) * (xx - 100.0), 0.0, 40.0)  # a granular flank from col 100
    rng = np.random.default_rng(0)

    def noise() -> np.ndarray:
        f = ndimage.gaussian_filter(rng.standard_normal(xx.shape), 1.5)
        return 0.9 * f / f.std()

    dsms = np.stack([dome + flank + noise() for _ in range(5)]).astype(np.float32)
    steep = np.stack([steeper_than(d, 1.0, 55.0) for d in dsms])
    walls = static_walls(np.all(steep | ~np.isfinite(dsms), axis=0), np.isfinite(dsms).sum(axis=0), 1.0, 1.6)
    assert walls[(r > 18.5) & (r < 19.5)].mean() > 0.9  # the dome's foot, steep on every date
    assert not walls[r < 10].any()  # its gentle top
    on_flank = (xx > 110) & (xx < 150) & (yy > 10) & (yy < 150)
    assert steep[:, on_flank].mean() > 0.005 and walls[on_flank].mean() < 0.002  # measured 1.2-1.4 % and 0


def test_change_must_exceed_the_dates_own_pair_disagreement() -> None:
    """A roof whose pairs disagree by 0.7 m reads a std over time of as much with nothing moved: not change.
    A pile that grows by metres where the pairs agree to 0.25 m is change, with or without the pair std."""
    from stockvol.volume.mask import dynamic_mask

    rng = np.random.default_rng(1)
    t_n, shape = 5, (120, 120)
    dsms = np.zeros((t_n,) + shape, np.float32)
    pair = np.full((t_n,) + shape, 0.1, np.float32)
    for t in range(t_n):
        err = ndimage.gaussian_filter(rng.normal(0.0, 1.0, (30, 30)), 3.0)  # smooth, as stereo errors are
        dsms[t, 20:50, 20:50] = 8.0 + 0.8 * err / err.std()  # a roof the stereo cannot pin
        pair[t, 20:50, 20:50] = 0.7
        dsms[t, 70:100, 70:100] = 2.0 + 1.5 * t  # a heap growing by 1.5 m a date
        pair[t, 70:100, 70:100] = 0.25
    dsms += rng.normal(0.0, 0.05, dsms.shape).astype(np.float32)
    plain = dynamic_mask(dsms, gsd_m=1.0, threshold_m=0.5).mask
    paired = dynamic_mask(dsms, gsd_m=1.0, threshold_m=0.5, pair_std_m=pair.mean(axis=0), min_pair_sigmas=2.0).mask
    assert plain[25:45, 25:45].mean() > 0.9 and paired[25:45, 25:45].mean() < 0.05
    assert plain[75:95, 75:95].all() and paired[75:95, 75:95].all()


def _cone_and_mound() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dsm, changed, near_mound)``: a 10 m cone at column 50 and an unchanged 4 m mound at column 160, blurred
    by 1.6 m, with 0.3 m of noise correlated over 1 m (the pairs' agreement tests); the cone's cells (the only
    ones that moved over the series) and the mound's."""
    yy, xx = np.mgrid[0:120, 0:220] + 0.5
    cone = np.clip(np.tan(np.radians(36)) * (16 - np.hypot(yy - 60, xx - 50)), 0, None)
    mound = np.clip(np.tan(np.radians(36)) * (14 - np.hypot(yy - 60, xx - 160)), 0, 4.0)
    dsm = ndimage.gaussian_filter(np.maximum(cone, mound), 1.6)
    dsm += ndimage.gaussian_filter(np.random.default_rng(3).normal(0.0, 0.3, dsm.shape), 1.0)
    return dsm, np.hypot(yy - 60, xx - 50) < 20, np.hypot(yy - 60, xx - 160) < 18


def test_an_unchanged_heap_in_doubt_whose_pairs_disagree_like_a_roofs_is_left_out() -> None:
    """A changing 10 m cone whose pairs agree to 0.25 m and, beside it, an unchanged 4 m mound that its
    shape cannot tell from a blurred roof (counted in doubt).  Where the mound's pairs disagree 3 x as
    much as on the changing cone (a textureless roof) it is left out, in doubt, with the reason; where
    they agree like the cone's, or disagree more by less than the DSM's height noise, it stays counted;
    with no pair std, or no changing pile to compare with, nothing changes."""
    dsm, changed, near_mound = _cone_and_mound()
    ground = np.zeros(dsm.shape)

    def mound_of(pair_std: np.ndarray | None, mask: np.ndarray = changed) -> tuple[bool, str]:
        vol = measure_volume(dsm, ground, mask, 1.0, pair_std_m=pair_std)
        c = min(vol.candidates, key=lambda c: math.hypot(c.centroid_x_m - 160, c.centroid_y_m + 60))
        return c.counted, c.reason

    no_pairs = mound_of(None)
    assert no_pairs[0] and "too low for the slope to rule out a wall" in no_pairs[1], no_pairs
    roof_like = np.where(near_mound, 0.8, 0.25).astype(np.float32)
    counted, why = mound_of(roof_like)
    assert not counted and "pairs disagree 3.2 x" in why, why
    assert mound_of(np.where(near_mound, 0.3, 0.25).astype(np.float32))[0]  # agrees like the cone: stock
    assert mound_of(roof_like, np.zeros(dsm.shape, bool))[0]  # nothing changed: no reference, no verdict
    # 1.7 x, but 0.07 m more than the cone's: within the DSM's own height noise (~0.09 m here), no evidence
    assert mound_of(np.where(near_mound, 0.17, 0.10).astype(np.float32))[0]
    off = measure_volume(dsm, ground, changed, 1.0, params=PileParams(max_pair_std_ratio=0.0), pair_std_m=roof_like)
    assert all(c.counted for c in off.candidates)


def test_a_heap_left_out_by_its_pairs_is_outvoted_only_when_it_is_the_odd_date_out() -> None:
    """The unchanged mound whose pairs disagree 3 x as much as the changing cone's is left out on this date.
    Counted (in doubt) with the same heights on every neighbouring date, this date's verdict is the odd one
    out: counted in doubt, the neighbours and this date's own reason named.  Counted on one neighbour of two,
    or with other heights there, it stays out (the held-out rendered yard 1022: a 7.3 m stock heap counted
    on its neighbours, left out on 3 of 6 dates by 1.8 x)."""
    from stockvol.volume import Neighbour

    dsm, changed, near_mound = _cone_and_mound()
    ground = np.zeros(dsm.shape)
    roof_like = np.where(near_mound, 0.8, 0.25).astype(np.float32)
    none = np.zeros(dsm.shape, bool)

    def mound_of(*nbs: tuple[np.ndarray, float]) -> tuple[bool, str, str]:
        neighbours = tuple(Neighbour(f"2020-0{2 * i + 1}-01", none, dsm + dz, counted=cells)
                           for i, (cells, dz) in enumerate(nbs))  # fmt: skip
        vol = measure_volume(dsm, ground, changed, 1.0, pair_std_m=roof_like, neighbours=neighbours)
        c = min(vol.candidates, key=lambda c: math.hypot(c.centroid_x_m - 160, c.centroid_y_m + 60))
        return c.counted, c.cls, c.reason

    alone = mound_of()
    assert not alone[0] and "pairs disagree 3.2 x" in alone[2], alone
    counted, cls, why = mound_of((near_mound, 0.0), (near_mound, 0.0))
    assert counted and cls == "uncertain", why
    assert "2020-01-01" in why and "2020-03-01" in why and "pairs disagree 3.2 x" in why, why
    assert mound_of((near_mound, 0.0))[0]  # the only neighbour (a series' end)
    assert not mound_of((near_mound, 0.0), (none, 0.0))[0]  # one of two: this date's verdict stands
    assert not mound_of((near_mound, 2.0), (near_mound, 2.0))[0]  # other heights there: not the same object


def test_the_band_heights_no_candidate_holds_are_reported(caplog) -> None:
    """A 10 m cone with a 20 m high, 4 m wide boom standing on its edge: the boom is cut out as machinery with
    the end of the cone under it, which no candidate holds.  That band volume is reported (the date's summary,
    an INFO line), not dropped without a word; with no boom there is none."""
    yy, xx = np.mgrid[0:140, 0:160] + 0.5
    cone = np.clip(np.tan(np.radians(36)) * (10 / np.tan(np.radians(36)) - np.hypot(yy - 70, xx - 60)), 0, None)
    boom = np.where((np.abs(yy - 70) < 2) & (xx > 68) & (xx < 100), 20.0, 0.0)
    dsm = ndimage.gaussian_filter(np.maximum(cone, boom), 1.0)
    ground, changed = np.zeros(dsm.shape), np.hypot(yy - 70, xx - 60) < 20
    with caplog.at_level(logging.INFO, logger="stockvol.volume.measure"):
        vol = measure_volume(dsm, ground, changed, 1.0)
    machinery_m3, other_m3 = vol.band_outside_m3
    boom_band = float(np.sum(np.where((dsm >= 3) & (boom > 0), dsm, 0.0)))
    assert 0.5 * boom_band < machinery_m3 < 3.0 * boom_band, (machinery_m3, boom_band)
    assert other_m3 == 0.0, other_m3
    assert any("in no candidate" in r.getMessage() for r in caplog.records)
    quiet = measure_volume(ndimage.gaussian_filter(cone, 1.0), ground, changed, 1.0)
    assert quiet.band_outside_m3 == (0.0, 0.0)


def test_an_unchanged_clear_pile_whose_pairs_disagree_like_a_roofs_is_left_out_in_doubt() -> None:
    """A 10 m unchanged cone that its shape calls a pile (a blurred wall of its height would look far
    steeper): where its pairs disagree 3 x as much as on the changing cone beside it, as on a dome whose
    walls the stereo softened, it is left out, in doubt (class ``uncertain``, its volume in the 1 sigma)."""
    yy, xx = np.mgrid[0:120, 0:240] + 0.5
    changing = np.clip(np.tan(np.radians(36)) * (16 - np.hypot(yy - 60, xx - 50)), 0, None)
    still = np.clip(np.tan(np.radians(36)) * (16 - np.hypot(yy - 60, xx - 170)), 0, None)
    dsm = ndimage.gaussian_filter(np.maximum(changing, still), 1.6)
    dsm += ndimage.gaussian_filter(np.random.default_rng(4).normal(0.0, 0.3, dsm.shape), 1.0)
    ground, mask = np.zeros(dsm.shape), np.hypot(yy - 60, xx - 50) < 20
    near = np.hypot(yy - 60, xx - 170) < 20

    def still_of(pair_std: np.ndarray) -> Candidate:
        vol = measure_volume(dsm, ground, mask, 1.0, pair_std_m=pair_std)
        return min(vol.candidates, key=lambda c: math.hypot(c.centroid_x_m - 170, c.centroid_y_m + 60))

    agree = still_of(np.full(dsm.shape, 0.25, np.float32))
    assert (agree.cls, agree.counted) == ("pile", True), agree.reason
    apart = still_of(np.where(near, 0.8, 0.25).astype(np.float32))
    assert (apart.cls, apart.counted) == ("uncertain", False) and "pairs disagree" in apart.reason, apart.reason
