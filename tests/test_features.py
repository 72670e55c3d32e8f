"""SIFT keypoints (pixel convention, mask, cap), epipolar/exhaustive matching."""

from __future__ import annotations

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
