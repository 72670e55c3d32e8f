"""The refinement's row resampling (stockvol.stereo.resample_kernels) against OpenCV and exact shifts."""

import cv2
import numpy as np
import pytest

from stockvol.stereo.resample_kernels import lanczos4_taps, sample_rows_lanczos4


def _scene(rows: int = 64, cols: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.normal(100, 30, (rows, cols)).astype(np.float32), (0, 0), 1.5)
    grad = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    valid = rng.uniform(size=(rows, cols)) > 0.05
    return img, grad, valid


def test_taps_sum_to_one_and_a_whole_pixel_takes_itself():
    w = np.empty(8)
    for f in (0.0, 0.1, 0.5, 0.97):
        lanczos4_taps(f, w)
        assert w.sum() == pytest.approx(1.0, abs=1e-12)
    lanczos4_taps(0.0, w)
    assert np.array_equal(w, [0, 0, 0, 1, 0, 0, 0, 0])
    lanczos4_taps(0.5, w)
    assert np.allclose(w, w[::-1])  # half-way: symmetric about the two middle pixels


def test_matches_opencv_remap_at_its_own_1_32_px_positions():
    """OpenCV rounds the position to 1/32 px: at those positions the two agree to float rounding, and the
    nearest-pixel validity is the same as OpenCV's INTER_NEAREST remap with a zero border."""
    img, grad, valid = _scene()
    rows, cols = img.shape
    rng = np.random.default_rng(1)
    disp = np.round(rng.uniform(-6.0, 12.0, img.shape) * 32) / 32  # columns beyond both ends included
    disp = disp.astype(np.float32)
    img_w, grad_w, inside = sample_rows_lanczos4(img, grad, valid, disp)
    mx = (np.arange(cols, dtype=np.float32)[None, :] - disp).astype(np.float32)
    my = np.repeat(np.arange(rows, dtype=np.float32)[:, None], cols, 1)
    ref = cv2.remap(np.dstack([img, grad]), mx, my, cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE)
    assert np.abs(img_w - ref[..., 0]).max() < 1e-3
    assert np.abs(grad_w - ref[..., 1]).max() < 1e-3
    ref_in = cv2.remap(valid.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    off_half = np.abs((mx % 1.0) - 0.5) > 1e-3  # exact halves: rounding conventions may differ
    assert np.array_equal(inside[off_half], ref_in.astype(bool)[off_half])


def test_a_sub_pixel_shift_is_sampled_where_opencv_rounds_it_away():
    """A band-limited row shifted by 0.01 px: OpenCV's 1/32 px positions give the unshifted samples (BENCHMARKS,
    #12 session 12); the exact taps give the shifted row."""
    cols = 256
    x = np.arange(cols, dtype=np.float64)
    f = lambda u: 50 + 20 * np.sin(2 * np.pi * u / 17.0) + 10 * np.cos(2 * np.pi * u / 41.0)  # noqa: E731
    img = np.repeat(f(x)[None, :].astype(np.float32), 4, 0)
    grad = np.zeros_like(img)
    disp = np.full(img.shape, 0.01, np.float32)
    img_w, _, _ = sample_rows_lanczos4(img, grad, np.ones(img.shape, bool), disp)
    core = slice(20, cols - 20)
    err_exact = np.abs(img_w[0, core] - f(x - 0.01)[core]).max()
    mx = (np.arange(cols, dtype=np.float32)[None, :] - disp).astype(np.float32)
    my = np.repeat(np.arange(4, dtype=np.float32)[:, None], cols, 1)
    cv = cv2.remap(img, mx, my, cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE)
    err_cv = np.abs(cv[0, core] - f(x - 0.01)[core]).max()
    assert err_cv > 0.5 * np.abs(f(x - 0.01) - f(x))[core].max()  # OpenCV: (nearly) the unshifted row
    assert err_exact < 0.1 * err_cv
