"""SIFT keypoints (pixel convention, mask, cap), epipolar/exhaustive matching."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from ba_fixtures import make_date, render, texture, true_correspondence
from stockvol import features, io

W, H = 500, 360


@pytest.fixture(scope="module")
def scenes():
    d = make_date(3, width=W, height=H, offsets_e_m=[-20.0, 0.0, 20.0], sigma_urad=20.0, seed=2,
                  tilts=[(-0.2, 0.2), (0.0, 0.2), (0.2, 0.2)])  # fmt: skip
    tex = texture()
    imgs = [render(c, W, H, tex) for c in d.cams_true]
    kps = [features.detect_sift(im, max_keypoints=1500) for im in imgs]
    return d, imgs, kps


@pytest.mark.parametrize("x0, y0, sigma", [(30.0, 21.0, 2.5), (30.3, 21.7, 2.5), (40.1, 33.6, 6.0)])
def test_keypoint_pixel_convention(x0: float, y0: float, sigma: float) -> None:
    """A blob centred on array position (x0, y0) is found at (x0 + 0.5, y0 + 0.5) (top-left corner origin)."""
    img = np.full((96, 96), 1000.0)
    yy, xx = np.mgrid[0:96, 0:96]
    img += 3000.0 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * sigma**2))
    kp = features.detect_sift(img.astype(np.uint16))
    best = kp.xy_colrow[np.argmax(kp.response)]
    np.testing.assert_allclose(best, [x0 + 0.5, y0 + 0.5], atol=0.04)


def test_mask_and_cap(scenes) -> None:
    _, imgs, _ = scenes
    poly = np.array([[100.0, 50.0], [400.0, 50.0], [400.0, 300.0], [100.0, 300.0]])
    kp = features.detect_sift(imgs[0], mask=poly, max_keypoints=300)
    assert len(kp) == 300
    assert np.all((kp.xy_colrow >= [99.0, 49.0]) & (kp.xy_colrow <= [401.0, 301.0]))
    assert np.all(np.diff(kp.response) <= 0)  # strongest first
    m = features.polygon_mask(imgs[0].shape, poly)
    assert m[51, 101] and m[298, 398] and not m[48, 100] and not m[50, 401]
    assert abs(int(m.sum()) - 300 * 250) < 2 * (300 + 250)


def test_stretch_is_robust() -> None:
    img = np.full((50, 50), 1000, dtype=np.uint16)
    img[:25] = 2000
    img[0, 0] = 65000  # a hot pixel does not squash the stretch
    out = features.stretch_to_uint8(img)
    assert out.dtype == np.uint8 and out[30, 30] == 0 and out[10, 10] == 255


@pytest.mark.parametrize("mode", ["epipolar", "exhaustive"])
def test_matches_are_true_correspondences(scenes, mode: str) -> None:
    d, _, kps = scenes
    m = features.match_pair(kps[0], kps[2], d.rpcs[0], d.rpcs[2], (-10.0, 40.0), mode=mode, i=0, j=2)
    assert len(m.idx) > 300
    xa, xb = kps[0].xy_colrow[m.idx[:, 0]], kps[2].xy_colrow[m.idx[:, 1]]
    err = np.hypot(*(true_correspondence(d.cams_true[0], d.cams_true[2], xa) - xb).T)
    assert np.median(err) < 0.2
    assert np.mean(err > 1.0) < 0.01


def test_epipolar_without_coarse_pass_misses_when_band_too_narrow(scenes) -> None:
    """The RPC pointing error (tens of px here) is what the coarse offset pass corrects."""
    d, _, kps = scenes
    narrow = features.match_pair(kps[0], kps[2], d.rpcs[0], d.rpcs[2], (-10.0, 40.0), band_px=5.0, coarse_band_px=0)
    full = features.match_pair(kps[0], kps[2], d.rpcs[0], d.rpcs[2], (-10.0, 40.0), band_px=5.0)
    assert len(full.idx) > 3 * max(len(narrow.idx), 1)


def test_bad_mode_and_missing_rpcs(scenes) -> None:
    _, _, kps = scenes
    with pytest.raises(ValueError, match="unknown matching mode"):
        features.match_pair(kps[0], kps[1], mode="brute")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs both RPCs"):
        features.match_pair(kps[0], kps[1])


def test_keypoints_round_trip(scenes, tmp_path) -> None:
    _, _, kps = scenes
    io.write_keypoints(tmp_path / "a.npz", kps[0])
    back = io.read_keypoints(tmp_path / "a.npz")
    np.testing.assert_array_equal(back.xy_colrow, kps[0].xy_colrow)
    np.testing.assert_array_equal(back.descriptors, kps[0].descriptors)
    assert back.image_shape == (H, W)
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(io.InputError, match="bad.npz"):
        io.read_keypoints(tmp_path / "bad.npz")


def test_ratio_exhaustive_decides_as_opencv_knn_match() -> None:
    """The BLAS distances of integer descriptors (OpenCV SIFT's) are exact: the same matches as knnMatch."""
    rng = np.random.default_rng(3)
    d2 = rng.integers(0, 60, (700, 128)).astype(np.float32)
    d1 = np.concatenate([d2[:200] + rng.integers(-3, 4, (200, 128)), rng.integers(0, 60, (150, 128))]).astype(np.float32)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    expected = [(m[0].queryIdx, m[0].trainIdx) for m in knn if m[0].distance < 0.8 * m[1].distance]
    got = features._ratio_exhaustive(d1, d2, 0.8, chunk=64)
    assert len(expected) > 150 and got.tolist() == [list(e) for e in expected]
    assert features._ratio_exhaustive(d1, d2[:1], 0.8).shape == (0, 2)


def test_stretch_of_uint16_by_table_equals_the_float_stretch() -> None:
    img = np.random.default_rng(0).integers(0, 4096, (64, 80)).astype(np.uint16)
    mask = np.zeros(img.shape, bool)
    mask[10:50, 5:70] = True
    assert np.array_equal(features.stretch_to_uint8(img, mask), features.stretch_to_uint8(img.astype(np.float32), mask))


def test_sift_on_the_window_finds_the_whole_image_keypoints() -> None:
    """SIFT on the mask's window gives the whole image's keypoints, in the whole image's frame.

    The blobs (sigma 1.5-4 px: octaves -1..1) lie >= 148 px inside the window's edges, beyond the support of
    their pyramid levels and descriptors, and the window's origin is a multiple of 64 px: the two pyramids are
    the same numbers there.  Positions then agree to OpenCV's float32 coordinates (1e-4 px at 1000 px), well
    within 1e-3 px; a wrong offset moves them by whole pixels, a window origin off the octaves' grid by
    0.01-0.1 px and changes the descriptors.
    """
    rng = np.random.default_rng(5)
    h, w = 600, 800
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.full((h, w), 1000.0) + rng.normal(0.0, 3.0, (h, w))
    grid = [(c, r) for r in range(255, 420, 40) for c in range(355, 630, 40)]  # >= 18 px inside the mask
    centres = np.array(grid, float) + rng.uniform(-4, 4, (len(grid), 2))
    for (x0, y0), sigma in zip(centres, rng.choice([1.5, 2.5, 4.0], len(centres))):
        img += rng.choice([-1, 1]) * 800.0 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * sigma**2))
    img16 = np.clip(img, 0, None).astype(np.uint16)
    mask = np.zeros((h, w), bool)
    mask[230:430, 333:640] = True
    assert features.sift_window(mask) == (slice(64, 558), slice(192, 768))  # inside the image on all four sides
    kw = {"max_keypoints": 500, "low_pct": 0.0, "high_pct": 100.0}  # no saturated blob top
    whole = features.detect_sift(img16, mask, **kw, window_margin_px=None)
    win = features.detect_sift(img16, mask, **kw)
    assert 100 < len(win) == len(whole) < 500
    np.testing.assert_allclose(win.xy_colrow, whole.xy_colrow, rtol=0, atol=1e-3)
    np.testing.assert_array_equal(win.descriptors, whole.descriptors)
    np.testing.assert_array_equal(win.response, whole.response)
    assert win.image_shape == (h, w)
    # and the frame is the image's: each blob centred on array position (x0, y0) is found at (x0 + 0.5, y0 + 0.5)
    dist = np.hypot(*(win.xy_colrow[None, :, :] - (centres[:, None, :] + 0.5)).transpose(2, 0, 1)).min(axis=1)
    assert np.all(dist < 0.05)


def test_keypoints_crowded_out_of_the_mask_are_searched_again(caplog) -> None:
    """OpenCV keeps its ``nfeatures`` strongest of the window before it applies the mask: when strong texture
    around a faint mask leaves fewer than ``max_keypoints`` in it, SIFT runs again uncut and finds them all."""
    rng = np.random.default_rng(7)
    h, w = 500, 500
    yy, xx = np.mgrid[0:h, 0:w]
    img = 1000.0 + 900.0 * np.tanh(cv2.GaussianBlur(rng.normal(0, 1, (h, w)), (0, 0), 2.0) * 4)
    img[170:330, 170:330] = 1000.0
    mask = np.zeros((h, w), bool)
    mask[200:300, 200:300] = True
    for r in range(215, 290, 16):
        for c in range(215, 290, 16):
            img += 200.0 * np.exp(-((xx - c - rng.uniform(-2, 2)) ** 2 + (yy - r) ** 2) / (2 * 2.0**2))
    img[203, 203], img[296, 296] = 1900.0, 100.0  # the range of the stretch: the mask stays faint
    img16 = img.astype(np.uint16)
    img8 = features.stretch_to_uint8(img16, mask, 0.0, 100.0)
    ref = cv2.SIFT_create(nfeatures=0, contrastThreshold=0.02).detect(img8, mask.astype(np.uint8) * 255)
    ref = sorted(ref, key=lambda k: -k.response)[:100]  # the mask's 100 strongest, on the whole image, uncut
    with caplog.at_level(logging.INFO, logger="stockvol.features"):
        kp = features.detect_sift(img16, mask, max_keypoints=100, low_pct=0.0, high_pct=100.0)
    assert "again, uncut" in caplog.text
    assert len(kp) == len(ref) == 100
    ref_xy = np.array([k.pt for k in ref]) + features.OPENCV_SIFT_TO_CORNER_PX
    got = kp.xy_colrow[np.lexsort(kp.xy_colrow.T)]
    np.testing.assert_allclose(got, ref_xy[np.lexsort(ref_xy.T)], rtol=0, atol=1e-3)


def _band_pairs_brute_force(xy: np.ndarray, a: np.ndarray, b: np.ndarray, band_px: float) -> np.ndarray:
    """Every (segment, point) of exact point-to-segment distance <= band_px, by the expressions of the matcher."""
    q, t = np.repeat(np.arange(len(a)), len(xy)), np.tile(np.arange(len(xy)), len(a))
    ab, ap = b[q] - a[q], xy[t] - a[q]
    with np.errstate(invalid="ignore"):
        s = np.clip(np.einsum("ij,ij->i", ap, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
        keep = np.linalg.norm(ap - s[:, None] * ab, axis=1) <= band_px
    return np.stack([q[keep], t[keep]], axis=1)


def _epipolar_segments_case(seed: int) -> tuple[features.Keypoints, features.Keypoints, np.ndarray, np.ndarray]:
    """Keypoints on a 400 x 300 image, integer descriptors of few values (many equal distances), segments of
    scattered directions and lengths (some of length 0, some off the image, one NaN), points on a segment's end."""
    rng = np.random.default_rng(seed)
    n1, n2 = 300, 900

    def kp(n: int, xy: np.ndarray) -> features.Keypoints:
        z = np.zeros(n)
        return features.Keypoints(xy, rng.integers(0, 3, (n, 128)).astype(np.float32), z, z, z, (300, 400))

    a = rng.uniform([-30, -30], [430, 330], (n1, 2))
    angle = rng.normal(1.5, 0.6, n1)
    length = rng.choice([0.0, 5.0, 40.0, 120.0], n1)
    b = a + length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    a[7] = np.nan
    xy2 = rng.uniform([0, 0], [400, 300], (n2, 2))
    xy2[:40:2], xy2[1:40:2] = a[20:40] + [0.0, 15.0], b[20:40]  # at exactly the band's distance and on an end
    xy2[40:50] = xy2[50:60]  # equal points
    return kp(n1, rng.uniform(0, 400, (n1, 2))), kp(n2, xy2), a, b


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_band_candidates_hold_every_point_of_the_band_once(seed: int) -> None:
    _, kp2, a, b = _epipolar_segments_case(seed)
    q, t = features._band_candidates(kp2.xy_colrow, a, b, 15.0)
    pairs = np.stack([q, t], axis=1)
    assert np.all(np.diff(q) >= 0) and len(np.unique(pairs, axis=0)) == len(pairs)  # q sorted, no pair twice
    expected = _band_pairs_brute_force(kp2.xy_colrow, a, b, 15.0)
    found = set(map(tuple, pairs.tolist()))
    assert len(expected) > 2500 and all(tuple(p) in found for p in expected.tolist())
    assert not np.any(q == 7)  # the NaN segment has none
    assert len(pairs) < 3 * len(expected)  # a rectangle per segment, not the whole image


@pytest.mark.parametrize("seed, ratio", [(0, 0.99), (1, 0.99), (2, 1.0), (2, 1.2)])
def test_ratio_epipolar_equals_the_sorted_brute_force(seed: int, ratio: float) -> None:
    """The best candidate is the nearest descriptor, the lowest keypoint index among equals (as a stable sort;
    seen only with a ratio above 1, else equal best and second fail the test)."""
    kp1, kp2, a, b = _epipolar_segments_case(seed)
    q, t = _band_pairs_brute_force(kp2.xy_colrow, a, b, 15.0).T
    diff = kp1.descriptors[q] - kp2.descriptors[t]
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    order = np.lexsort((d, q))
    q, t, d = q[order], t[order], d[order]
    first = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
    second = np.where(np.diff(np.r_[first, q.size]) > 1, d[np.minimum(first + 1, q.size - 1)], np.inf)
    ok = d[first] < ratio * second
    expected = np.stack([q[first][ok], t[first][ok]], axis=1)
    got = features._ratio_epipolar(kp1, kp2, a, b, 15.0, ratio)
    assert len(expected) > 50 and got.dtype == np.int64 and np.array_equal(got, expected)
