"""Dense matching of a rectified pair: semi-global matching, left-right check, sub-pixel
refinement; and the SIFT matches that measure the residual row offset of a tile.

Disparity convention: ``d >= 0`` with ``left(x) ~ right(x - d)`` on the SGBM frame.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stockvol._typing import NDArrayb, NDArrayf
from stockvol.stereo.params import StereoParams


def _sgbm(left: NDArrayf, right: NDArrayf, num_disp: int, params: StereoParams, disp12_max_diff: int = -1) -> NDArrayf:
    """One direction of OpenCV's semi-global matching, speckles filtered; NaN = no match.

    :param disp12_max_diff: OpenCV's own left-right check, whole pixels (-1: none).
    """
    bs2 = params.block_size**2
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disp, blockSize=params.block_size, P1=params.p1 * bs2,
        P2=params.p2 * bs2, disp12MaxDiff=disp12_max_diff, preFilterCap=63, uniquenessRatio=params.uniqueness_pct,
        speckleWindowSize=0, speckleRange=0,
        mode=cv2.STEREO_SGBM_MODE_HH if params.sgm_8_paths else cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )  # fmt: skip
    disp = matcher.compute(left, right).astype(np.int16)
    if params.speckle_window_px > 0:
        cv2.filterSpeckles(disp, -16, params.speckle_window_px, params.speckle_range_px * 16)
    out = disp.astype(np.float32) / 16.0
    out[disp < 0] = np.nan
    return out


def match_rectified(
    left: NDArrayf, right: NDArrayf, valid_left: NDArrayb, valid_right: NDArrayb, num_disp: int, params: StereoParams
) -> NDArrayf:
    """Dense disparity ``d >= 0`` with ``left(x) ~ right(x - d)``, left-right checked.

    :param left: ``uint8`` rectified left image ``(rows, cols)``.
    :param right: ``uint8`` rectified right image, same shape.
    :param num_disp: search range ``[0, num_disp)``, pixels (rounded up to a multiple of 16).
    :returns: float32 disparities (1/16 px sub-pixel), NaN where rejected.
    """
    num_disp = int(16 * math.ceil(max(num_disp, 16) / 16))
    rows, cols = left.shape
    one_pass = params.lr_check == "opencv"
    d_lr = _sgbm(left, right, num_disp, params, max(int(math.floor(params.lr_max_diff_px)), 0) if one_pass else -1)
    if not one_pass:
        from stockvol.stereo.match_kernels import left_right_check  # numba: loaded by the stereo jobs only

        d_rl = _sgbm(right[:, ::-1].copy(), left[:, ::-1].copy(), num_disp, params)[:, ::-1]
        return left_right_check(d_lr, d_rl, valid_left, valid_right, np.float32(params.lr_max_diff_px))
    jj = np.arange(cols)[None, :] - np.nan_to_num(d_lr, nan=0.0)
    jr = np.clip(np.rint(jj).astype(np.int64), 0, cols - 1)
    ok = np.isfinite(d_lr) & valid_left & valid_right[np.arange(rows)[:, None], jr] & (jj >= 0)
    out = np.where(ok, d_lr, np.nan).astype(np.float32)
    return out


def image_noise_std(img: NDArrayf, valid: NDArrayb) -> float:
    """Standard deviation of an image's noise, in its units (Immerkaer 1996, "Fast noise variance
    estimation": the mean absolute response to the difference of two Laplacians, which cancels any
    locally planar signal).

    :param img: ``(rows, cols)`` image.
    :param valid: its valid pixels (the response is taken where the whole 3 x 3 window is valid).

    >>> rng = np.random.default_rng(0)
    >>> ramp = np.add.outer(np.arange(200.0), 2 * np.arange(300.0))
    >>> round(image_noise_std(ramp + rng.normal(0, 5, ramp.shape), np.ones(ramp.shape, bool)), 1)
    5.0
    """
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    resp = cv2.filter2D(img.astype(np.float32), cv2.CV_32F, kernel, borderType=cv2.BORDER_REPLICATE)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    sel = inner.astype(bool)
    sel[[0, -1], :] = False
    sel[:, [0, -1]] = False
    if not sel.any():
        return 0.0
    return float(math.sqrt(math.pi / 2.0) / 6.0 * np.mean(np.abs(resp[sel]), dtype=np.float64))


def refine_disparity(
    left: NDArrayf, right: NDArrayf, disp: NDArrayf, valid_right: NDArrayb, window_px: int = 5, n_iter: int = 3,
    max_change_px: float = 1.0, smooth_px: int = 0, guided_eps_px: float = 0.0, smooth_fit: str = "mean_correction",
    weighting: str = "gradient", model: str = "field", interpolation: str = "cubic",
) -> NDArrayf:  # fmt: skip
    """Gradient-based sub-pixel refinement of disparities (1-D Lucas-Kanade with a brightness offset).

    SGBM's parabolic sub-pixel fit is biased towards integer disparities ("pixel locking", up to
    ~0.2 px); on flat ground every pixel has the same fractional disparity, so the bias does not
    average out (0.7 m on a 10 degree pair).  Here, at every pixel, ``d`` minimises
    ``sum_w (left(x) - right(x - d) - b)^2`` over a ``window_px`` square window (Gauss-Newton,
    each window pixel sampled at its own current disparity, bicubic), starting from SGBM's value.

    Each window pixel's equation weighs by its squared gradient ``g^2`` (``weighting="gradient"``,
    the least-squares optimum under pure noise), so one strong intensity edge outweighs the texture of
    the rest of the window: at the toe of a dark pile on bright ground, the windows of the lower flank
    take the edge's (the ground's) disparity.  ``weighting="normalised"`` divides each equation by
    ``sqrt(g^2 + s^2)`` (the constraint normalisation of variational optical flow, Zimmer, Bruhn &
    Weickert 2011), ``s^2`` the noise variance of the gradient (:func:`image_noise_std` of ``right``,
    halved for the central difference): every pixel whose gradient stands above the noise counts about
    equally, and a pixel of noise alone little.

    With ``model="field"`` each window pixel is sampled at its own current disparity and the window's
    step is added to the centre's: the iteration couples neighbouring pixels through the window sums and
    does not converge where the window's response is small or negative (a 5 px box's side lobes), so after
    its ``n_iter`` steps the result still holds part of SGBM's start, its pixel locking, which depends on
    the sampling phase of the pair (a sub-pixel shift of one image moves a small pile's volume by up to
    13 %, BENCHMARKS issue #12 session 8).  ``model="centre"`` is the classic Lucas-Kanade: the whole
    window is shifted by the centre's disparity ``d_c``, ``right(x' - d_c)`` linearised about the current
    field, ``right(x' - d(x')) + g(x') (d(x') - d_c)``, and ``d_c`` solved outright at every step (each
    pixel its own 2-unknown problem, Gauss-Newton, converged in a few steps whatever the start).
    ``interpolation="lanczos4"`` samples ``right`` with Lanczos-4 instead of OpenCV's bicubic (whose
    phase response biases a sub-pixel shift by up to 0.025 px), along the rows to 1/2048 px
    (:mod:`stockvol.stereo.resample_kernels`; OpenCV's remap rounds to 1/32 px, at 8 x the taps).  With
    both, and a smoothing that fits the refined values themselves (``smooth_fit="quadratic"``, the mean
    correction adds back SGBM's locking),
    the disparities no longer depend on the sampling phase.

    :param left: float rectified left image ``(rows, cols)``.
    :param right: float rectified right image, same shape and radiometry.
    :param disp: ``(rows, cols)`` disparities, ``left(x) ~ right(x - d)``, NaN = none.
    :param valid_right: valid pixels of ``right``.
    :param max_change_px: pixels moved farther than this from SGBM's value are rejected (NaN).
    :param smooth_px: window of :func:`smooth_refinement` (0 or 1: the refined values as they are).
    :param guided_eps_px: its guided filter's regularisation, pixels (0 = mean correction only).
    :param smooth_fit: ``"mean_correction"``: :func:`smooth_refinement`; ``"quadratic"``:
        :func:`quadratic_smoothing` of the refined values themselves.
    :param weighting: ``"gradient"`` (plain least squares) or ``"normalised"`` (see above).
    :param model: ``"field"`` (each window pixel at its own disparity) or ``"centre"`` (the window at the
        centre's, see above).
    :param interpolation: ``"cubic"`` or ``"lanczos4"``: the resampling of ``right`` at ``x - d``.
    :returns: refined float32 disparities, NaN where ``disp`` is NaN or the refinement failed.
    """
    rows, cols = disp.shape
    ok = np.isfinite(disp)
    if not ok.any():
        return disp.astype(np.float32)
    d0 = np.where(ok, disp, 0.0).astype(np.float32)
    d = d0.copy()
    left32 = left.astype(np.float32)
    right32 = right.astype(np.float32)
    grad = cv2.Sobel(right32, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # central difference, per pixel
    jj = np.broadcast_to(np.arange(cols, dtype=np.float32)[None, :], (rows, cols))
    ii = np.broadcast_to(np.arange(rows, dtype=np.float32)[:, None], (rows, cols))
    win = (int(window_px), int(window_px))

    def box(x: NDArrayf) -> NDArrayf:
        return cv2.boxFilter(x, cv2.CV_32F, win, normalize=False, borderType=cv2.BORDER_CONSTANT)

    # the central difference's noise variance: half the image noise's
    grad_var = np.float32(image_noise_std(right32, valid_right) ** 2 / 2.0) if weighting == "normalised" else None
    d_ref = np.float32(np.median(d0[ok]))
    if interpolation == "lanczos4":  # along the rows only, to 1/2048 px (resample_kernels)
        from stockvol.stereo.resample_kernels import sample_rows_lanczos4
    else:  # the image and its gradient in one remap (the same taps for both channels)
        right_grad = np.dstack([right32, grad])
        valid_u8, my = valid_right.astype(np.uint8), np.ascontiguousarray(ii)
    for _ in range(n_iter):
        if interpolation == "lanczos4":
            r_w, g_w, inside = sample_rows_lanczos4(right32, grad, valid_right, d)
        else:
            mx = np.ascontiguousarray(jj - d)
            rg_w = cv2.remap(right_grad, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            r_w, g_w = rg_w[..., 0], rg_w[..., 1]
            inside = cv2.remap(valid_u8, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=0).astype(bool)  # fmt: skip
        w = (ok & inside).astype(np.float32)
        if grad_var is not None:  # each equation scaled by 1 / sqrt(g^2 + s^2)
            w = w / np.sqrt(g_w * g_w + max(grad_var, np.float32(1e-12)))
        g = g_w * w
        if model == "centre":  # left(x') - right(x' - d_c) ~ r(x') + g (d_c - d(x')) = b: g d_c - b ~ g d - r
            e = (g_w * (d - d_ref) - (left32 - r_w)) * w  # about the median: float32 sums keep 1e-5 px
        else:  # residual r ~ -delta g + b
            e = (left32 - r_w) * w
        # each equation scaled by w: 2 x 2 normal equations from window sums
        sgg, sg, s1, seg, se = box(g * g), box(g * w), box(w * w), box(e * g), box(e * w)
        det = sgg * s1 - sg * sg
        good = det > 1e-6 * np.maximum(sgg * s1, 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            sol = (s1 * seg - sg * se) / np.where(good, det, 1.0)
        delta = np.where(good, sol - (d - d_ref) if model == "centre" else -sol, 0.0)
        d = d + np.clip(delta, -0.5, 0.5).astype(np.float32)
    keep = ok & (np.abs(d - d0) <= max_change_px)
    if smooth_px > 1:
        if smooth_fit == "quadratic":
            d = quadratic_smoothing(d0, d, keep, ok, int(smooth_px))
        else:
            d = smooth_refinement(d0, d, keep, int(smooth_px), guided_eps_px)
        keep = ok  # pixels whose own refinement failed take their neighbours' estimate
    out = np.where(keep, d, np.nan)
    return out.astype(np.float32)


def smooth_refinement(d0: NDArrayf, d: NDArrayf, keep: NDArrayb, smooth_px: int, guided_eps_px: float) -> NDArrayf:
    """Denoise the refined disparities ``d`` over ``smooth_px`` windows, keeping the edges of SGBM's ``d0``.

    The refinement is unbiased but noisy (a 5 x 5 window); SGBM's disparities are smooth but
    biased: pixel locking, and relief compressed where SGM's smoothness term outweighs a weak
    texture.  With ``guided_eps_px = 0`` the mean correction ``d - d0`` of the window is added to
    ``d0``: it removes the locking and a compression that is linear over the window, but mixes the
    corrections of both sides of an edge or a crest (measured: 0.17 px at a 4 px step).  With
    ``guided_eps_px > 0``, a guided filter (He et al. 2013) with ``d0`` as the guide: in each
    window ``d ~ a d0 + b`` by least squares, ``a = cov(d0, d) / (var(d0) + eps^2)``; the output is
    ``mean(a) d0 + mean(b)``.  Where the window holds relief (``var(d0) >> eps^2``) the gain ``a``
    measured by the refinement restores SGBM's compressed heights and the edges of ``d0`` stay
    where they are; on flat ground (``var(d0) << eps^2``) it is the mean of the refined values.

    :param d0: ``(rows, cols)`` SGBM disparities (0 where none), pixels.
    :param d: ``(rows, cols)`` refined disparities, pixels.
    :param keep: where ``d`` is valid.
    :returns: float32 ``(rows, cols)`` smoothed disparities (meaningless where no valid neighbour).
    """
    k = (smooth_px, smooth_px)
    w = keep.astype(np.float32)
    # centred on the median: float32 keeps var(d0) to ~1e-5 px^2 for disparities within +-100 px of it
    ref = float(np.median(d0[keep])) if keep.any() else 0.0
    i0 = np.where(keep, d0 - ref, 0.0).astype(np.float32)
    p0 = np.where(keep, d - ref, 0.0).astype(np.float32)

    def mean(x: NDArrayf) -> NDArrayf:
        return cv2.boxFilter(x, cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    n = np.maximum(mean(w), 1.0)
    m_i, m_p = mean(i0) / n, mean(p0) / n
    if guided_eps_px <= 0:
        return d0 + (m_p - m_i)
    var = mean(i0 * i0) / n - m_i * m_i
    cov = mean(i0 * p0) / n - m_i * m_p
    a = cov / (np.maximum(var, 0.0) + guided_eps_px**2)
    b = m_p - a * m_i
    has = mean(w) > 0
    n2 = np.maximum(mean(has.astype(np.float32)), 1.0)
    a_m = mean(np.where(has, a, 0.0)) / n2
    b_m = mean(np.where(has, b, 0.0)) / n2
    return a_m * (d0 - ref) + b_m + ref


def quadratic_kernel(window_px: int) -> NDArrayf:
    """Weights giving the centre value of the least-squares parabola through ``window_px`` samples
    (Savitzky-Golay, order 2); applied along both axes it fits the tensor-product quadratic surface.

    >>> k = quadratic_kernel(5)
    >>> [round(float(w) * 35) for w in k], round(float(k @ (np.arange(-2, 3) ** 2)), 12)   # exact on x^2
    ([-3, 12, 17, 12, -3], 0.0)
    """
    half = int(window_px) // 2
    x = np.arange(-half, half + 1, dtype=np.float64)
    return np.linalg.pinv(np.stack([np.ones_like(x), x, x * x], 1))[0].astype(np.float32)


def quadratic_smoothing(d0: NDArrayf, d: NDArrayf, keep: NDArrayb, ok: NDArrayb, smooth_px: int) -> NDArrayf:
    """Denoise the refined disparities by a local quadratic fit over ``smooth_px`` windows.

    :func:`smooth_refinement`'s mean correction keeps the high frequencies of SGBM's disparities:
    their noise, and their crests rounded by SGM's smoothness term and its 5 px block.  Here the
    refined disparities themselves are fitted, at every pixel, by the least-squares quadratic surface
    of its window (a separable Savitzky-Golay filter, :func:`quadratic_kernel`): the fit is exact on
    a plane and on a parabola, so a crest or a toe of the window's size keeps its curvature, while
    the noise is averaged (by a factor 0.15 in standard deviation for 15 px of white noise, a 7 px
    mean's).  Pixels whose refinement failed take the mean-correction value in the fit; windows
    reaching a pixel SGBM did not match keep the mean-correction value.

    :param d0: ``(rows, cols)`` SGBM disparities (0 where none), pixels.
    :param d: ``(rows, cols)`` refined disparities, pixels.
    :param keep: where ``d`` is valid.
    :param ok: where ``d0`` is valid (SGBM matched).
    :param smooth_px: window, pixels (odd).
    :returns: float32 ``(rows, cols)`` smoothed disparities (meaningless where ``ok`` is False).
    """
    k = int(smooth_px) | 1
    base = smooth_refinement(d0, d, keep, k, 0.0)
    fill = np.where(keep, d, base)
    ref = float(np.median(fill[ok])) if ok.any() else 0.0
    src = np.where(ok, fill - ref, 0.0).astype(np.float32)  # centred: float32 keeps 1e-5 px
    ker = quadratic_kernel(k)
    fit = cv2.sepFilter2D(src, cv2.CV_32F, ker, ker, borderType=cv2.BORDER_REPLICATE) + ref
    n_ok = cv2.boxFilter(ok.astype(np.float32), cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    return np.where(n_ok >= k * k - 0.5, fit, base).astype(np.float32)


# --------------------------------------------------------------------------- SIFT helpers
def sift_matches(
    img_a: NDArrayf, img_b: NDArrayf, valid_a: NDArrayb | None = None, valid_b: NDArrayb | None = None,
    ratio: float = 0.75, max_features: int = 4000,
) -> tuple[NDArrayf, NDArrayf]:  # fmt: skip
    """SIFT matches (Lowe ratio test) between two ``uint8`` images.

    :returns: ``(pts_a (n, 2), pts_b (n, 2))`` in ``(col, row)`` corner convention.
    """
    sift = cv2.SIFT_create(nfeatures=max_features)
    ma = None if valid_a is None else valid_a.astype(np.uint8)
    mb = None if valid_b is None else valid_b.astype(np.uint8)
    ka, da = sift.detectAndCompute(img_a, ma)
    kb, db = sift.detectAndCompute(img_b, mb)
    if da is None or db is None or len(ka) < 2 or len(kb) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    pa = np.array([ka[m.queryIdx].pt for m in good], dtype=np.float64).reshape(-1, 2) + 0.5
    pb = np.array([kb[m.trainIdx].pt for m in good], dtype=np.float64).reshape(-1, 2) + 0.5
    return pa, pb


def _shrink(img: NDArrayf, valid: NDArrayb, factor: int) -> tuple[NDArrayf, NDArrayb]:
    """``img`` reduced by an integer ``factor`` (area mean) and its valid mask (all valid pixels)."""
    h, w = img.shape[0] // factor, img.shape[1] // factor
    small = cv2.resize(img[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
    v = cv2.resize(valid[: h * factor, : w * factor].astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    return small, v >= 1.0


def rectified_sift(
    left: NDArrayf, right: NDArrayf, valid_left: NDArrayb, valid_right: NDArrayb,
    origin_left: tuple[float, float] = (0.0, 0.0), origin_right: tuple[float, float] = (0.0, 0.0),
    max_row_err_px: float = 1.5, downsample: int = 2, max_features: int = 2000,
) -> tuple[NDArrayf, NDArrayf]:  # fmt: skip
    """SIFT matches between rectified images, kept when their row offset is the consensus one.

    The images are reduced by ``downsample`` first (OpenCV's SIFT doubles its input: at full
    resolution the scale space costs 4 times more for keypoints the median does not need); the
    consensus offset is a median over hundreds of matches, precise to a few hundredths of a pixel.

    The two images may be different windows of the rectified frame (``origin_*`` = rectified
    ``(u, v)`` of their top-left corners).  The consensus row offset is the median of all the
    matches' ``v_right - v_left``; matches farther than ``max_row_err_px`` from it are dropped.

    :returns: ``(disp_px (n,), dv_px (n,))``: ``u_right - u_left`` and ``v_right - v_left``,
        rectified pixels.
    """
    if downsample > 1:
        (sl, svl), (sr, svr) = _shrink(left, valid_left, downsample), _shrink(right, valid_right, downsample)
        pa, pb = sift_matches(sl, sr, svl, svr, max_features=max_features)
        pa, pb = pa * downsample, pb * downsample  # corner convention: coordinates scale exactly
    else:
        pa, pb = sift_matches(left, right, valid_left, valid_right, max_features=max_features)
    if len(pa) == 0:
        return np.zeros(0), np.zeros(0)
    pa = pa + np.asarray(origin_left, float)
    pb = pb + np.asarray(origin_right, float)
    dv = pb[:, 1] - pa[:, 1]
    keep = np.abs(dv - np.median(dv)) <= max_row_err_px
    return pb[keep, 0] - pa[keep, 0], dv[keep]


