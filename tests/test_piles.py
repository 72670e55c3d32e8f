"""Shape measurement and pile-or-not decision (stockvol.piles) on analytic objects, turned and noisy; the zoo."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy import ndimage
from yard_zoo import GSD_M, SIZE_PX, _correlated_noise, box, dome, make_yard, windrow

from stockvol.piles import CONVEX, NARROW, PILE, UNCERTAIN, WALL, ShapeParams, blurred_wall_slope_deg, classify, flank_slopes
from stockvol.piles import granular_envelope
from stockvol.volume import measure_volume, volume_series

N = 300
YY, XX = np.mgrid[0:N, 0:N] + 0.5


def _measure(h: np.ndarray, noise_m: float = 0.0, corr_m: float = 2.0, blur_m: float = 1.6, seed: int = 0):
    """Blur, add correlated noise, take the largest component above the noise and measure its shape."""
    rng = np.random.default_rng(seed)
    z = cv2.GaussianBlur(h.astype(np.float32), (0, 0), blur_m)
    if noise_m > 0:
        z = z + _correlated_noise(rng, z.shape, noise_m, corr_m)
    lab, _ = ndimage.label(ndimage.binary_opening(z > max(0.3, 2 * noise_m), iterations=2))
    k = int(np.argmax(np.bincount(lab.ravel())[1:])) + 1
    labels = (lab == k).astype(np.int32)
    ground = ~ndimage.binary_dilation(h > 0.0, iterations=10)  # the bare ground, known here
    return flank_slopes(z, labels, 1, np.ones(z.shape, bool), ground, noise_m=noise_m)


def _turned(fn, az_deg: float) -> np.ndarray:
    a = math.radians(az_deg)
    u = (XX - N / 2) * math.cos(a) + (YY - N / 2) * math.sin(a)
    v = -(XX - N / 2) * math.sin(a) + (YY - N / 2) * math.cos(a)
    return fn(u, v)


@pytest.mark.parametrize("repose_deg", [30.0, 37.0, 45.0])
def test_flank_slope_is_the_same_whatever_the_orientation(repose_deg: float) -> None:
    """The old boundary-length measure read a 37 deg windrow as 36 deg along the grid and 47 deg at 45 deg."""
    fn, _ = windrow(0.0, 0.0, 150.0, 10.0, math.tan(math.radians(repose_deg)), 0.0, None, None)
    slopes = [_measure(_turned(fn, az)).slope_deg[1] for az in (0, 15, 30, 45, 60, 90, 135)]
    assert max(slopes) - min(slopes) < 2.0, slopes
    assert all(abs(s - repose_deg) < 2.0 for s in slopes), slopes


@pytest.mark.parametrize("noise_m", [0.1, 0.5, 1.0])
def test_flank_slope_is_not_biased_by_noise(noise_m: float) -> None:
    """The gradient's noise power, measured on the ground, is taken out: 0.1-1 m of noise moves a 37 deg
    flank by less than 2 deg plus twice the stated error, at any orientation."""
    fn, _ = windrow(0.0, 0.0, 150.0, 10.0, math.tan(math.radians(37.0)), 0.0, None, None)
    for az in (0, 30, 45, 90):
        s = _measure(_turned(fn, az), noise_m, seed=az)
        assert abs(s.slope_deg[1] - 37.0) < 2.0 + 2 * s.slope_sigma_deg[1], (az, s.slope_deg[1], s.slope_sigma_deg[1])
        assert s.grad_noise > 0


@pytest.mark.parametrize("height_m", [8.0, 12.0, 20.0])
def test_a_blurred_wall_measures_what_the_blur_model_predicts(height_m: float) -> None:
    fn, _ = box(0.0, 0.0, 40.0, 25.0, height_m, 0.3)
    s = _measure(_turned(fn, 20.0))
    assert abs(s.slope_deg[1] - s.wall_slope_deg[1]) < 4.0, (s.slope_deg[1], s.wall_slope_deg[1])
    assert s.slope_deg[1] > 50.0


def test_blurred_wall_slope_grows_with_height_and_falls_with_blur() -> None:
    h = np.array([4.0, 8.0, 16.0])
    sharp, soft = blurred_wall_slope_deg(h, 1.0), blurred_wall_slope_deg(h, 3.0)
    assert np.all(np.diff(sharp) > 0) and np.all(sharp > soft)


def test_what_is_not_a_heap_is_rejected_and_a_heap_is_kept() -> None:
    """Unchanged objects: a 37 deg windrow and a 40 deg cone are piles; a 45 deg cone, at the repose
    limit, is counted in doubt by its profile (a cone fills a third of its area x top; nothing on walls fills less
    than half), a 40 deg shed roof on 3 m walls at the same slope is in doubt (not counted); a 12 m
    building is a wall, a 12 m gallery is narrow, a tall dome or a shed's roof on 7 m walls is steeper
    than repose or convex."""
    objs = {
        "windrow": windrow(0.0, 0.0, 150.0, 10.0, math.tan(math.radians(37.0)), 0.0, None, None)[0],
        "cone": lambda u, v: np.clip(math.tan(math.radians(40.0)) * (20.0 - np.hypot(u, v)), 0, None),
        "cone45": lambda u, v: np.clip((20.0 - np.hypot(u, v)), 0, None),
        "building": box(0.0, 0.0, 40.0, 25.0, 12.0, 0.3)[0],
        "gallery": box(0.0, 0.0, 200.0, 4.0, 12.0, 0.3)[0],
        "dome": dome(0.0, 0.0, 25.0, 22.0)[0],
        "shed": box(0.0, 0.0, 60.0, 26.0, 7.0, 0.3, math.tan(math.radians(40.0)))[0],
        "low_shed": box(0.0, 0.0, 60.0, 26.0, 3.0, 0.3, math.tan(math.radians(40.0)))[0],
    }
    got = {}
    for name, fn in objs.items():
        s = _measure(_turned(fn, 25.0), 0.3)
        v = classify(s, np.zeros(2, bool), ShapeParams())
        got[name] = (v.cls[1], bool(v.counted[1]))
        if name == "cone45":  # at the repose limit: a pile when it changed, in doubt (not counted) when not
            changed = classify(s, np.ones(2, bool), ShapeParams())
            assert (changed.cls[1], bool(changed.counted[1])) == (PILE, True)
    assert got["windrow"] == (PILE, True) and got["cone"] == (PILE, True), got
    assert got["cone45"] == (UNCERTAIN, True) and got["low_shed"] == (UNCERTAIN, False), got
    assert got["building"] == (WALL, False) and got["gallery"] == (NARROW, False), got
    assert got["dome"][1] is False and got["dome"][0] in (WALL, CONVEX), got
    assert got["shed"][1] is False, got


def test_material_within_its_accuracy_of_a_heap_is_a_doubt_not_a_rejection() -> None:
    """A heap at the steepest repose holds just the least material a heap of its top holds (1.0), and the same
    component's measure moves by ~4-11 % from date to date: an unchanged component is `narrow` only below 1 by
    ``material_accuracy``; within it, it is in doubt and not counted, its volume in the uncertainty.  A 4 m
    high, 6 m wide block blurred by 1.6 m reads 0.99 (in doubt), a 5 m one 0.85 (narrow); both were narrow."""
    yy, xx = np.mgrid[0:100, 0:100] + 0.5
    got = {}
    for height_m in (4.0, 5.0):
        dsm = ndimage.gaussian_filter(height_m * ((np.abs(yy - 50) < 3) & (np.abs(xx - 50) < 25)), 1.6)
        vol = measure_volume(dsm, np.zeros(dsm.shape), np.zeros(dsm.shape, bool), 1.0)
        (c,) = vol.candidates
        got[height_m] = (c.cls, c.counted, round(c.material, 2), vol.uncertain_m3 / c.volume_m3)
    assert got[4.0][:2] == (UNCERTAIN, False) and 0.9 <= got[4.0][2] < 1.0 and got[4.0][3] == 1.0, got
    assert got[5.0][:2] == (NARROW, False) and got[5.0][2] < 0.9 and got[5.0][3] == 0.0, got
    strict = ShapeParams(material_accuracy=0.0)  # no margin: the old test, narrow at 0.99
    assert classify_material_only(0.985, strict) == NARROW and classify_material_only(0.985, ShapeParams()) == UNCERTAIN


def classify_material_only(material: float, params: ShapeParams) -> str:
    """The class of an unchanged component that only its material could reject (a gentle granular flank)."""
    shape = _measure(_turned(windrow(0.0, 0.0, 150.0, 6.0, math.tan(math.radians(35.0)), 0.0, None, None)[0], 0.0),
                     0.1, blur_m=1.0, seed=4)  # fmt: skip
    shape = dataclasses.replace(shape, material=np.array([np.inf, material]))
    return classify(shape, np.zeros(2, bool), params).cls[1]


@pytest.mark.parametrize(("blur_m", "az_deg"), [(1.0, 0.0), (1.3, 30.0), (1.6, 75.0)])
def test_a_gallery_holds_too_little_material_for_a_heap_of_its_top(blur_m: float, az_deg: float) -> None:
    """Blurred, a 4 m wide 7 m high gallery looks like a 40-43 deg windrow to the slope and to the
    height/width measure; its cross-section is what gives it away: less than any heap of its top holds.
    Static low heaps at 30-45 deg, seen through the least blur, hold more.  (Beyond about 1.9 m of blur
    the gallery's 5 m top no longer gives it away against the least blur of 1 m.)"""
    gallery = box(0.0, 0.0, 200.0, 4.0, 7.0)[0]
    s = _measure(_turned(gallery, az_deg), 0.3, blur_m=blur_m, seed=1)
    v = classify(s, np.zeros(2, bool), ShapeParams())
    assert s.material[1] < 1.0 and (v.cls[1], bool(v.counted[1])) == (NARROW, False), (s.material[1], v.reason[1])
    for repose_deg, height_m, noise_m in ((40.0, 6.0, 0.3), (45.0, 5.0, 0.3), (30.0, 4.0, 0.3), (44.0, 8.0, 1.0)):
        heap = windrow(0.0, 0.0, 150.0, height_m, math.tan(math.radians(repose_deg)), 0.0, None, None)[0]
        sh = _measure(_turned(heap, az_deg), noise_m, blur_m=1.0, seed=2)  # 1 m of noise lifts the top by ~1.6 m
        assert sh.material[1] > 1.0, (repose_deg, height_m, noise_m, sh.material[1])
    def cone(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.clip(9.0 - np.hypot(u, v), 0, None)  # 45 deg, 9 m

    assert _measure(_turned(cone, az_deg), 0.3, blur_m=1.0, seed=3).material[1] > 1.0


@pytest.mark.parametrize("seed", [0, 3])
def test_zoo_yard_every_date_off_by_more_than_3_percent_is_flagged(seed: int) -> None:
    """Development yards of the zoo (tests/yard_zoo.py): a date the volume stage gets wrong by more
    than 3 % says so in its flags, its stated 1 sigma covers its error at 2 sigma (on 94 % of the
    development dates, BENCHMARKS #11 session 9; on all eight of these), and every candidate carries a
    class and a reason."""
    yard = make_yard(seed, n_dates=4)
    res = volume_series(yard.dsms, yard.dates, GSD_M, (0.0, SIZE_PX * GSD_M), aoi=yard.aoi, workers=2)
    for t, row in enumerate(res.rows):
        err = abs(row.volume_m3 / yard.truth_m3[t] - 1)
        assert err <= 0.03 or row.flags, (row.date, err, row.flags)
        assert err <= 2.0 * row.uncertainty_m3 / yard.truth_m3[t], (row.date, err, row.uncertainty_m3)
        assert all(c.cls and c.reason for c in res.volumes[t].candidates)


def _envelope_by_opencv(h_m: np.ndarray, gsd_m: float, slope_deg: float, radius_m: float) -> np.ndarray:
    """The cone opening as two flat 3 x 3 erosions / dilations per step (the version before the compiled loop)."""
    t = np.float32(math.tan(math.radians(slope_deg)) * gsd_m)
    t_diag = np.float32(math.tan(math.radians(slope_deg)) * gsd_m * math.sqrt(2.0))
    k_side = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], np.uint8)
    k_diag = np.array([[1, 0, 1], [0, 0, 0], [1, 0, 1]], np.uint8)
    out, rep = np.ascontiguousarray(h_m, np.float32), cv2.BORDER_REPLICATE
    n = max(1, int(math.ceil(radius_m / gsd_m)))
    for _ in range(n):
        out = np.minimum(np.minimum(out, cv2.erode(out, k_side, borderType=rep) + t),
                         cv2.erode(out, k_diag, borderType=rep) + t_diag)  # fmt: skip
    for _ in range(n):
        out = np.maximum(np.maximum(out, cv2.dilate(out, k_side, borderType=rep) - t),
                         cv2.dilate(out, k_diag, borderType=rep) - t_diag)  # fmt: skip
    return np.minimum(out, np.asarray(h_m, np.float32))


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (7, 1), (2, 3), (40, 57), (150, 33), (129, 5)])  # > 64 rows: bands
def test_granular_envelope_compiled_equals_opencv_to_the_bit(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    h = np.clip(rng.normal(2.0, 4.0, shape), 0.0, None).astype(np.float32)
    for gsd_m, slope_deg, radius_m in ((1.0, 55.0, 8.0), (0.5, 40.0, 3.0)):
        assert np.array_equal(granular_envelope(h, gsd_m, slope_deg, radius_m),
                              _envelope_by_opencv(h, gsd_m, slope_deg, radius_m))  # fmt: skip


def test_geodesic_territories_equal_the_repeated_dilation() -> None:
    from stockvol.piles_kernels import geodesic_territories

    rng = np.random.default_rng(3)
    for _ in range(100):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        region = rng.random((h, w)) < rng.uniform(0.3, 1.0)
        seeds = np.zeros((h, w), np.int32)
        for j in range(int(rng.integers(0, 6))):
            seeds[rng.integers(0, h), rng.integers(0, w)] = j + 1
        lab = np.where(region, seeds, 0).astype(np.int32)
        todo = region & (lab == 0)
        cur, left = lab.astype(np.float32), todo.copy()  # the dilation loop the kernel replaces
        while left.any():
            grown = cv2.dilate(cur, np.ones((3, 3), np.uint8))
            new = left & (grown > 0)
            if not new.any():
                break
            cur[new] = grown[new]
            left &= ~new
        geodesic_territories(lab, todo)
        assert np.array_equal(lab, cur.astype(np.int32)) and np.array_equal(todo, left)


def test_a_flank_of_a_few_cells_measures_no_slope_and_decides_nothing() -> None:
    """A building whose walls leave a handful of cells in the mid-flank band (here 6 cells, alike) has
    no measurable slope: the interquartile range of fewer than 4 independent cells is 0, which once
    gave a 12.7 m building of the simulator a slope of 12.1 +- 0.0 deg, a `pile` verdict, and through the
    neighbouring dates' vote +5 % on three skysat dates.  Its error is now infinite: `uncertain`, not counted."""
    h = np.zeros((80, 80), np.float32)
    h[20:60, 20:60] = 12.7
    h[60, 30:36] = 5.0  # a few cells at mid-height along one wall
    labels = (h > 0).astype(np.int32)
    ground = labels == 0
    shape = flank_slopes(h, labels, 1, labels > 0, ground, 1.0, ShapeParams(smooth_m=0.0))
    assert 0 < shape.n_band[1] < 36 and not np.isfinite(shape.slope_sigma_deg[1])
    verdict = classify(shape, np.zeros(2, bool), ShapeParams(smooth_m=0.0))
    assert verdict.cls[1] != PILE and not verdict.counted[1]


@pytest.mark.skipif(cv2.getNumThreads() < 2, reason="on one thread OpenCV's precise distance transform is IPP's, "
                                                   "not the same from call to call")  # fmt: skip
def test_the_shape_measurement_on_windows_is_the_whole_grids_to_the_bit() -> None:
    """`flank_slopes` takes the gradient and the half-height distances on windows around the components
    (heights 0 outside them, as in the volume stage), one touching the grid's edge, two sharing a window:
    the same values, to the bit, as on the whole grid."""
    from stockvol.piles import _windowed_gradient, distance_inside_windows, gradient_magnitude

    rng = np.random.default_rng(3)
    h = np.zeros((300, 700), np.float32)
    labels = np.zeros(h.shape, np.int32)
    rr, cc = np.mgrid[0:300, 0:700]
    for k, (r, c) in enumerate([(60, 90), (200, 333), (212, 350), (140, 600), (4, 695)], 1):
        cone = 9.0 - 0.8 * np.hypot(rr - r, cc - c)
        on = (cone > 0) & (labels == 0)
        labels[on], h[on] = k, (cone + rng.normal(0.0, 0.2, h.shape))[on]
    grad, gx, gy, wins = _windowed_gradient(h, 5, labels > 0, 1.0, 1.0)
    assert 1 < len(wins) < 5 and sum(h_.stop - h_.start for h_, _ in wins) < 300
    for got, want in zip((grad, gx, gy), gradient_magnitude(h, 1.0, 1.0)):
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    upper = (labels > 0) & (h > 4.0)
    dist = distance_inside_windows(upper, wins)
    want = cv2.distanceTransform(np.pad(upper, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    assert np.array_equal(dist, want)


def test_an_unchanged_cone_read_2_deg_steeper_than_repose_is_in_doubt_not_a_wall() -> None:
    """A 45 deg cone whose DSM reads 2 deg steep (the slope's systematic accuracy: orientation, noise, the
    stereo) is still at the repose limit: counted in doubt by its profile, not dropped as a wall; read
    beyond the limit by more than that accuracy plus its errors, it is a wall.  The 12 m building stays a wall."""
    cone = _measure(_turned(lambda u, v: np.clip(math.tan(math.radians(47.0)) * (20.0 - np.hypot(u, v)), 0, None),
                            25.0), 0.3)  # fmt: skip
    assert 46.0 < cone.slope_deg[1] < 48.5 and cone.fullness[1] < 0.5, (cone.slope_deg[1], cone.fullness[1])
    v = classify(cone, np.zeros(2, bool), ShapeParams())
    assert (v.cls[1], bool(v.counted[1])) == (UNCERTAIN, True), v.reason[1]
    strict = classify(cone, np.zeros(2, bool), ShapeParams(slope_accuracy_deg=0.0))
    assert strict.cls[1] == WALL, strict.reason[1]
    steep = _measure(_turned(lambda u, v: np.clip(math.tan(math.radians(52.0)) * (20.0 - np.hypot(u, v)), 0, None),
                             25.0), 0.3)  # fmt: skip
    assert classify(steep, np.zeros(2, bool), ShapeParams()).cls[1] == WALL
    building = _measure(_turned(box(0.0, 0.0, 40.0, 25.0, 12.0, 0.3)[0], 25.0), 0.3)
    assert classify(building, np.zeros(2, bool), ShapeParams()).cls[1] == WALL
