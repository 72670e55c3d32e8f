"""Semi-global matching on a census cost, compiled: the matcher of s2p (MGM) and CARS (pandora + libsgm).

OpenCV's SGBM can only match on its Birchfield-Tomasi intensity cost; on the real Pléiades pair the
census cost (Zabih & Woodfill 1994: the Hamming distance between the bit strings "neighbour darker
than the centre" of two windows) is invariant to the views' different radiometry and its SGM
result is 0.23 m from s2p's DSM instead of SGBM's 0.31 m (BENCHMARKS "Stereo", session 5).

The semi-global aggregation is Hirschmüller's (2008) over 8 paths, with an optional intensity-adaptive
large-jump penalty; its loops are compiled (:mod:`stockvol.stereo.sgm_kernels`, numba): a skysat
tile of 1.1 Mpix x 64 disparities aggregates in about 1 s of CPU, 4 x faster than the numpy
row-at-a-time version it replaces (the same integers).

Disparity convention (the same as :func:`stockvol.stereo.matching.match_rectified`): ``d >= 0`` with
``left(x) ~ right(x - d)``.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.stereo.matching import image_noise_std
from stockvol.stereo.sgm_kernels import aggregate_paths, hamming_volume, valid_median, winners

log = logging.getLogger(__name__)

#: cost of a disparity whose right pixel is outside the image or invalid (above any census cost)
_INVALID_COST = 255
#: the same in the aggregation: above any census cost (at most 24 bits), it loses without dominating the sums
_CAPPED_COST = 33


def census_transform(img: NDArrayf, valid: NDArrayb, radius_px: int = 2) -> tuple[NDArrayi, NDArrayb]:
    """Census bit strings of the ``(2 r + 1)^2`` windows: bit set where the neighbour is darker than the centre.

    :param img: ``(rows, cols)`` image (any numeric dtype).
    :param valid: ``(rows, cols)`` valid pixels.
    :param radius_px: window radius ``r``, pixels (``(2 r + 1)^2 - 1 <= 32`` bits: ``r <= 2``).
    :returns: ``(codes (rows, cols) uint32, ok (rows, cols) bool)``: ``ok`` where the whole window is valid.

    >>> img = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], float)
    >>> codes, ok = census_transform(img, np.ones((3, 3), bool), radius_px=1)
    >>> int(codes[1, 1]), bool(ok[1, 1]), bool(ok[0, 0])   # the 4 darker neighbours come first
    (15, True, False)
    """
    r = int(radius_px)
    if (2 * r + 1) ** 2 - 1 > 32:
        raise ValueError(f"census radius {r}: more than 32 bits")
    rows, cols = img.shape
    x = np.pad(np.asarray(img, np.float32), r, mode="edge")
    v = np.pad(np.asarray(valid, bool), r, mode="constant", constant_values=False)
    centre = x[r : r + rows, r : r + cols]
    codes = np.zeros((rows, cols), np.uint32)
    ok = v[r : r + rows, r : r + cols].copy()
    bit = 0
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            nb = x[r + dy : r + dy + rows, r + dx : r + dx + cols]
            codes |= (nb < centre).astype(np.uint32) << np.uint32(bit)
            ok &= v[r + dy : r + dy + rows, r + dx : r + dx + cols]
            bit += 1
    return codes, ok


def census_cost_volume(
    codes_left: NDArrayi, ok_left: NDArrayb, codes_right: NDArrayi, ok_right: NDArrayb, num_disp: int
) -> NDArrayi:
    """Hamming distances ``C[row, col, d]`` between the left census at ``col`` and the right one at ``col - d``.

    :returns: ``(rows, cols, num_disp)`` uint8; :data:`_INVALID_COST` where either window is not valid.
    """
    return hamming_volume(codes_left, ok_left, codes_right, ok_right, int(num_disp), _INVALID_COST)


def sgm_aggregate(
    cost: NDArrayi, p1: int, p2: int, n_paths: int = 8, img: NDArrayf | None = None, p2_sigma: float = 0.0
) -> NDArrayi:
    """Sum over ``n_paths`` (4: the rows and columns both ways; 8: and the diagonals) of the path costs,
    each data cost counted once: ``S = sum_r L_r - (n_paths - 1) C`` (:mod:`stockvol.stereo.sgm_kernels`).

    :param cost: ``(rows, cols, num_disp)`` uint8 matching costs (:data:`_INVALID_COST` = no match).
    :param p1: penalty of a 1 px disparity change between neighbours, cost units.
    :param p2: penalty of a larger change, cost units.
    :param img: ``(rows, cols)`` image whose intensity steps lower ``p2`` (with ``p2_sigma > 0``).
    :param p2_sigma: intensity step along a path that halves ``p2``, image units (0 = constant ``p2``).
    :returns: ``(rows, cols, num_disp)`` int16 aggregated costs (at most ``n_paths (34 + p2)``).
    """
    if n_paths not in (4, 8):
        raise ValueError(f"n_paths {n_paths}: 4 or 8")
    if not 0 <= p1 <= p2 or n_paths * (_CAPPED_COST + 1 + p2) > np.iinfo(np.int16).max:
        raise ValueError(f"penalties p1 {p1}, p2 {p2}: 0 <= p1 <= p2 and the path sums within int16")
    if p2_sigma > 0 and (img is None or img.shape != cost.shape[:2]):
        raise ValueError("an adaptive p2 needs the image of the cost volume's shape")
    # an invalid cost counts as _CAPPED_COST: it loses, without dominating the sums
    c8 = np.ascontiguousarray(cost if int(cost.max(initial=0)) <= 33 else np.minimum(cost, np.uint8(_CAPPED_COST)))
    im = np.zeros((1, 1), np.float32) if p2_sigma <= 0 or img is None else np.ascontiguousarray(img, np.float32)
    return aggregate_paths(c8, im, int(p1), int(p2), float(p2_sigma), int(n_paths))


def edge_sigma(img: NDArrayf, valid: NDArrayb, steps: float) -> float:
    """``steps`` times the median absolute step between horizontally neighbouring valid pixels, image units:
    the scale of the adaptive penalty, relative to the image's own texture (any radiometry).

    >>> edge_sigma(np.array([[0.0, 1.0, 3.0, 6.0]]), np.ones((1, 4), bool), 2.0)
    4.0
    """
    both = valid[:, 1:] & valid[:, :-1]
    steps_i = np.abs(np.diff(np.asarray(img, np.float32), axis=1))[both]
    return float(steps * np.median(steps_i)) if steps_i.size else 0.0


def _wta_vfit(agg: NDArrayi, d: NDArrayi) -> tuple[NDArrayf, NDArrayb]:
    """The winner-take-all disparities ``d`` refined by the equiangular (V) sub-pixel fit;
    ``ok`` False at the range's ends."""
    num = agg.shape[2]
    inner = (d > 0) & (d < num - 1)
    dc = np.clip(d, 1, num - 2)
    c0 = np.take_along_axis(agg, d[..., None], 2)[..., 0].astype(np.float32)
    cm = np.take_along_axis(agg, (dc - 1)[..., None], 2)[..., 0].astype(np.float32)
    cp = np.take_along_axis(agg, (dc + 1)[..., None], 2)[..., 0].astype(np.float32)
    den = 2.0 * (np.maximum(cm, cp) - c0)
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den > 0, (cm - cp) / den, 0.0)
    return (d + np.where(inner, off, 0.0)).astype(np.float32), inner


def census_sgm(
    left: NDArrayf, right: NDArrayf, valid_left: NDArrayb, valid_right: NDArrayb, num_disp: int,
    p1: int = 8, p2: int = 32, n_paths: int = 8, census_radius_px: int = 2, lr_max_diff_px: float = 1.0,
    uniqueness_pct: float = 5.0, p2_edge_steps: float = 0.0, median_px: int = 0,
) -> NDArrayf:  # fmt: skip
    """Dense disparity ``d in [0, num_disp)`` with ``left(x) ~ right(x - d)`` by census + SGM, left-right checked.

    The right view's disparities come from the same aggregated volume (``S_right(x, d) = S(x + d, d)``).
    With CARS's penalties the smoothness outweighs the census costs more than SGBM's does: a 30 px
    band of the left image that the right one lacks keeps half of its pixels, at its neighbours'
    disparity (SGBM rejects over 70 % of it).

    :param left: ``(rows, cols)`` rectified left image.
    :param right: ``(rows, cols)`` rectified right image.
    :param p1: SGM penalty of a 1 px disparity change, census bits (CARS's default 8).
    :param p2: SGM penalty of a larger change, census bits (CARS's default 32).
    :param lr_max_diff_px: left-right consistency tolerance, pixels.
    :param uniqueness_pct: the best aggregated cost must beat the best one more than 1 px away by this
        margin, percent (OpenCV's ``uniquenessRatio``).
    :param p2_edge_steps: > 0: ``p2`` adapts to the left image (:func:`edge_sigma`): halved where the
        intensity step along a path is this many times the tile's median step; 0: constant.
    :param median_px: > 1: the kept disparities are replaced by the median of the kept ones in their
        ``median_px`` square window (:func:`~stockvol.stereo.sgm_kernels.valid_median`; CARS's and
        pandora's filter after SGM), pixels.
    :returns: float32 ``(rows, cols)`` disparities (V-fit sub-pixel), NaN where rejected: not unique, not
        left-right consistent, or a left window whose intensities differ by less than the image's noise
        (:func:`~stockvol.stereo.matching.image_noise_std`).
    """
    codes_l, ok_l = census_transform(left, valid_left, census_radius_px)
    codes_r, ok_r = census_transform(right, valid_right, census_radius_px)
    cost = hamming_volume(codes_l, ok_l, codes_r, ok_r, int(num_disp), _CAPPED_COST)
    sigma = edge_sigma(left, valid_left, p2_edge_steps) if p2_edge_steps > 0 else 0.0
    agg = sgm_aggregate(cost, p1, p2, n_paths, left, sigma)
    d_int, best, second, d_r = winners(agg)
    d_l, inner_l = _wta_vfit(agg, d_int)
    rows, cols, num = agg.shape
    jr = np.clip(np.rint(np.arange(cols)[None, :] - d_l).astype(np.int64), 0, cols - 1)
    back = d_r[np.arange(rows)[:, None], jr]
    matched = np.take_along_axis(cost, d_int[..., None], 2)[..., 0] != _CAPPED_COST
    unique = best.astype(np.float32) * np.float32(1.0 + uniqueness_pct / 100.0) < second.astype(np.float32)
    # a window whose intensities differ by less than the image's noise (a saturated or constant patch) carries no
    # census information: its winner is only what the aggregation carried in from the borders and invalid pixels
    # (the floor: float32 resampling's rounding on a constant image)
    k = np.ones((2 * census_radius_px + 1,) * 2, np.uint8)
    left32 = np.asarray(left, np.float32)
    floor = 1e-6 * (float(np.max(np.abs(left32), where=valid_left, initial=0.0)) + 1.0)
    textured = cv2.dilate(left32, k) - cv2.erode(left32, k) > max(image_noise_std(left32, valid_left), floor)
    ok = unique & inner_l & ok_l & matched & textured & (np.abs(d_l - back) <= lr_max_diff_px)
    log.debug("census SGM %d x %d x %d: %.1f %% matched", rows, cols, num, 100.0 * ok.mean())
    disp = np.where(ok, d_l, np.nan).astype(np.float32)
    return valid_median(disp, int(median_px) // 2) if median_px > 1 else disp
