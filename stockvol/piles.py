"""Is a component of the height band a stockpile?  Shape measurements and the evidence that decides.

Heights are metres above the DTM on the site grid (``(row, col)`` cells of ``gsd_m``); slopes are
degrees from the horizontal.

**The physics.**  Granular material cannot stand steeper than its angle of repose (30-45 deg for coal,
ores and aggregates; ``max_repose_deg``), except on a fresh reclaimer cut; walls of buildings, sheds,
domes, galleries and machines are vertical.  A stereo DSM blurs both: its heights are the true
surface seen through a low-pass filter of about ``dsm_blur_m`` (1 sigma; the workflow's merged DSMs
measure 1.5-1.75 m against the simulator's truth, ``bench/dsm_blur.py``).  A pile's flank is long,
so its mid-flank slope survives the blur; a wall of height ``H`` becomes a ramp whose slope
:func:`blurred_wall_slope_deg` gives -- steep for a tall wall, as gentle as a pile for a low one.

**The measurement** (:func:`flank_slopes`): the DSM is smoothed by ``smooth_m`` (1 sigma), its
gradient taken (Sobel), and each component's slope is the median gradient magnitude over its
mid-flank band (heights between ``band[0]`` and ``band[1]`` of its top, away from voids and
machinery).  The gradient magnitude is the same in every direction, so the slope does not depend on
the pile's orientation; its noise bias (``E|g + n|^2 = |g|^2 + 2 s^2``, median ``~ sqrt(|g|^2 + s^2)``)
is removed with the gradient noise ``s`` measured on the ground.  Its standard error comes from the
spread of the band's gradients and the number of independent cells in it.

**The decision** (:func:`classify`), component by component, every one recorded with its reason:

* ``narrow``: too high for its width -- its upper half rises more than ``tan(max_repose) x`` the
  largest distance inside its half-height contour (a gallery, a boom, a tower): no heap is that narrow.
  Or unchanged and holding too little material for its top (:func:`least_heap_share` below 1): blur
  keeps volume, so a blurred gallery, however heap-like its profile, holds less under its crest than
  the least heap at the repose limit could (stock on the yard zoo's development seeds: 5th percentile
  1.45; galleries: median 0.95).
* ``wall``: its flank is steeper than any angle of repose beyond its measurement error, and as steep
  as a blurred wall of its height would look.
* ``pile``: its flank is within the granular range.
* ``uncertain``: what the shape cannot settle, with ``counted`` saying which way it went:
  a flank steeper than repose but gentler than a wall of that height (a heap with cut faces?) is
  counted when it changed over the series; an unchanged one at the repose limit is counted when its
  profile narrows to a ridge or a point (volume below ``ridge_fullness`` of area x top: a cone fills a
  third; a box, a shed on walls or a dome more than half; a gallery blurred to a bump may too); a
  granular-looking one so low that a blurred wall would look the same is counted unless it is unchanged
  and flat-topped (a low roof).

Then the series votes (:func:`vouch`): a component that this date rejects or doubts but that a
neighbouring date counted as a ``pile`` over the same footprint, with heights that did not measurably
change, is a ``pile`` here too; one counted there in doubt is counted here in doubt when this date doubts it,
or when this date rejects it (or its pairs' disagreement left it out) and every neighbouring date counted it
(:func:`stockvol.volume.measure_volume`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields

import cv2
import numpy as np
from scipy.special import ndtri

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.stats import robust_std

log = logging.getLogger(__name__)

NOISE_Q95 = float(ndtri(0.95))  #: how many noises the 95th percentile of noisy heights stands above them
PILE, UNCERTAIN, WALL, NARROW, CONVEX, MACHINERY = "pile", "uncertain", "wall", "narrow", "convex", "machinery"


@dataclass(frozen=True)
class ShapeParams:
    """What the decision needs to know of physics and of the DSM (config ``volume:`` keys).

    :ivar max_repose_deg: steepest angle of repose of bulk material, degrees (30-45 in the literature).
    :ivar dsm_blur_m: the DSM's blur, 1-sigma Gaussian, metres.
    :ivar smooth_m: smoothing before the gradient, metres (1 sigma).
    :ivar band: lower and upper height of the mid-flank band, as shares of the component's top.
    :ivar roof_fullness: an unchanged component too low for its slope to tell, whose volume fills at least
        this share of its area x top, is roof-like (flat-topped): not counted.
    :ivar ridge_fullness: a component whose volume fills less than this share of its area x top narrows
        from its foot to a ridge or a point (a triangle fills half its bounding box, a cone a third): no
        walled object does (a box, a shed on walls, a dome all fill more), so at the repose limit it is a heap.
    :ivar convex_margin: a profile whose lower-band slope exceeds the upper band's by more than this share
        (and 3 standard errors) is convex -- a dome, or a roof on walls -- not a heap (in doubt when it changed).
    :ivar max_slope_sigma_deg: a slope measured worse than this (too few flank cells) decides nothing, degrees.
    :ivar corr_length_m: correlation length of the gradient field (independent cells for the error).
    :ivar min_dsm_blur_m: the least blur of the DSM, 1-sigma metres: a heap's crest loses at least
        ``0.8 tan(repose) x`` this (:attr:`Shape.material`).
    :ivar slope_accuracy_deg: the flank slope's systematic accuracy, degrees: orientation, 0.1-1 m of noise
        and the DSM's blur move it by up to about 2 deg (``tests/test_piles.py``), and the stereo as much (a
        44.8 deg cone of the rendered zoo reads 46.6-47.5 deg).  An unchanged component is a wall only
        beyond the repose limit by this plus 2 standard errors; closer, it is at the limit, in doubt.
    :ivar material_accuracy: the relative accuracy of :attr:`Shape.material`: the same unchanged component reads
        it within a median 4.1 % (90th percentile 10.9 %) from date to date on the rendered zoo's development
        yards (relative std over 60 components seen on 3-6 dates, BENCHMARKS #11 session 14), so two of those
        spreads.  A heap at the steepest repose holds just the least a heap of its top holds (1.0): an
        unchanged component is narrow only below 1 by this margin; within it, it is in doubt, not counted, its
        volume in the uncertainty.
    """

    max_repose_deg: float = 45.0
    dsm_blur_m: float = 1.6
    smooth_m: float = 1.0
    band: tuple[float, float] = (0.2, 0.6)
    roof_fullness: float = 0.7
    ridge_fullness: float = 0.5
    max_slope_sigma_deg: float = 5.0
    convex_margin: float = 0.5
    corr_length_m: float = 3.0
    min_dsm_blur_m: float = 1.0
    slope_accuracy_deg: float = 2.0
    material_accuracy: float = 0.1


@dataclass(frozen=True)
class Shape:
    """Measured shape of one component (arrays ``(n + 1,)``, index 0 unused)."""

    slope_deg: NDArrayf  #: noise-corrected median mid-flank slope (90 where there is no flank)
    slope_sigma_deg: NDArrayf  #: its standard error
    top_m: NDArrayf  #: 95th percentile of the heights
    wall_slope_deg: NDArrayf  #: slope a blurred vertical wall of this height would show
    ridge_deg: NDArrayf  #: atan(half the top / largest distance inside the half-height contour): a heap's <= repose
    fullness: NDArrayf  #: volume / (area x top): a cone 1/3, a ridged windrow ~0.45, a blurred flat roof ~0.7+
    convexity: NDArrayf  #: tan(slope) of the band's lower half over its upper half: ~1 or less for a heap
    convexity_sigma: NDArrayf  #: its standard error
    n_band: NDArrayi  #: cells of the mid-flank band
    grad_noise: float  #: gradient noise per component measured on the ground, m/m
    material: NDArrayf  #: cross-section per metre of crest over the least a heap of its top holds: >= 1 for a heap


def disk(radius_px: int) -> NDArrayf:
    """A filled disc structuring element (uint8) of radius ``radius_px`` cells."""
    r = max(int(radius_px), 0)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def granular_envelope(h_m: NDArrayf, gsd_m: float = 1.0, slope_deg: float = 55.0, radius_m: float = 8.0) -> NDArrayf:
    """Opening of a height field by a cone of slope ``tan(slope_deg)``: what granular material could form.

    Erosion then dilation by the cone ``-tan(slope) |y|`` (``|y| <= radius_m``, built as ``radius_m / gsd``
    iterations of its 3 x 3 chamfer step, borders replicated; :mod:`stockvol.piles_kernels`): a surface
    nowhere steeper than ``slope_deg`` is unchanged (a stockpile at its angle of repose), anything with
    steeper sides narrower than ``2 radius_m`` (booms, counterweights, machine bodies, building walls) is
    cut down to cones rising from its foot, so ``h_m - envelope`` is the part of the surface that no bulk material can hold.

    :param h_m: ``(H, W)`` heights, metres (no NaN).
    :param gsd_m: cell size, metres. :param slope_deg: the cone's slope, degrees.
    :param radius_m: the cone's radius, metres.
    :returns: ``(H, W)`` float32 envelope, metres, ``<= h_m``.
    """
    from stockvol.piles_kernels import cone_erosion  # numba's start-up (~0.7 s) only where an envelope is taken

    t = math.tan(math.radians(slope_deg)) * gsd_m
    n = max(1, int(math.ceil(radius_m / gsd_m)))
    h32 = np.ascontiguousarray(h_m, np.float32)
    out = cone_erosion(h32, n, t, t * math.sqrt(2.0))  # min(f, min_side f + t, min_diag f + t sqrt 2), n times
    out = cone_erosion(out, n, t, t * math.sqrt(2.0), True)  # the dilation by the same cone: -(erosion of -f), exactly
    return np.minimum(out, h32)


def _sorted_by_label(values: NDArrayf, labels: NDArrayi) -> tuple[NDArrayi, NDArrayf]:
    """``(labels, values)`` sorted by label, then by value: ``np.lexsort((values, labels))``'s order of values.

    For float32 values and labels below 2**31, one sort of 64-bit keys (the label above the value's bits
    made monotonic: the sign bit flipped for >= 0, all bits for < 0), 5-7 times faster than the lexsort.
    """
    lab = np.asarray(labels)
    if values.dtype != np.float32 or lab.size == 0 or int(lab.min()) < 0 or int(lab.max()) >= 2**31:
        order = np.lexsort((values, lab))
        return lab[order], values[order]
    bits = np.ascontiguousarray(values).view(np.uint32)
    key = (lab.astype(np.uint64) << np.uint64(32)) | (bits ^ np.where(bits >> np.uint32(31), np.uint32(0xFFFFFFFF),
                                                                      np.uint32(0x80000000)))  # fmt: skip
    key.sort()
    low = (key & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    val_s = np.where(low >> np.uint32(31), low ^ np.uint32(0x80000000), ~low).view(np.float32)
    return (key >> np.uint64(32)).astype(np.int64), val_s


def label_quantile(values: NDArrayf, labels: NDArrayi, n: int, q: float | tuple[float, ...]) -> NDArrayf:
    """Per-label ``q``-quantile (lower) of ``values`` for labels ``0..n``; NaN for empty labels.

    With a tuple of quantiles, one sort serves them all: the result is ``(len(q), n + 1)``.

    >>> label_quantile(np.array([3.0, 1.0, 2.0, 5.0]), np.array([1, 1, 1, 2]), 2, 0.5).tolist()[1:]
    [2.0, 5.0]
    >>> label_quantile(np.array([3.0, -1.0, -0.5, 5.0], np.float32), np.array([1, 1, 1, 2]), 2, 0.5).tolist()[1:]
    [-0.5, 5.0]
    """
    lab_s, val_s = _sorted_by_label(values, labels)
    counts = np.bincount(lab_s, minlength=n + 1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ok = counts > 0
    qs = (q,) if np.isscalar(q) else tuple(q)  # type: ignore[arg-type]
    out = np.full((len(qs), n + 1), np.nan)
    for i, qi in enumerate(qs):
        out[i, ok] = val_s[(starts + np.floor(qi * (counts - 1)).astype(np.int64))[ok]]
    return out[0] if np.isscalar(q) else out


def blurred_wall_slope_deg(height_m: NDArrayf | float, blur_m: float, band: tuple[float, float] = (0.2, 0.6)) -> NDArrayf:
    """Median slope, over the mid-flank band, of a vertical step of ``height_m`` blurred by a Gaussian.

    The step ``H Phi(x / b)`` has gradient ``H phi(x / b) / b``; over the cells (uniform in ``x``)
    whose height lies between ``band[0] H`` and ``band[1] H`` the median of ``phi`` is a constant
    ``c`` (0.38 for the default band), so the slope is ``atan(c H / b)``.

    >>> round(float(blurred_wall_slope_deg(10.0, 2.0)), 1)
    62.4
    """
    z = np.linspace(ndtri(band[0]), ndtri(band[1]), 2001)
    c = float(np.median(np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)))
    return np.degrees(np.arctan(c * np.asarray(height_m, np.float64) / max(blur_m, 1e-6)))


def gradient_magnitude(h_m: NDArrayf, gsd_m: float, smooth_m: float) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """``(|g|, gx, gy)`` of ``h_m`` smoothed by a Gaussian of ``smooth_m``; m/m, Sobel (isotropic to O(h^2))."""
    hs = np.ascontiguousarray(h_m, np.float32)
    if smooth_m > 0:
        hs = cv2.GaussianBlur(hs, (0, 0), smooth_m / gsd_m, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(hs, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / np.float32(8 * gsd_m)
    gy = cv2.Sobel(hs, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / np.float32(8 * gsd_m)
    return np.hypot(gx, gy), gx, gy


def gaussian_reach_px(sigma_px: float) -> int:
    """Cells a float Gaussian blur of ``sigma_px`` reaches on each side: OpenCV's kernel is
    ``round(8 sigma + 1) | 1`` cells wide (``cv::getGaussianKernel`` for ``CV_32F``); 0 for no blur.

    >>> gaussian_reach_px(1.0), gaussian_reach_px(0.0)
    (4, 0)
    """
    return (int(round(8.0 * sigma_px + 1.0)) | 1) // 2 if sigma_px > 0 else 0


#: columns of a window start and end on multiples of this: every cell is then computed by the same SIMD
#: lanes as on the whole grid (OpenCV's vector and scalar tails round differently), for 512-bit vectors too
WINDOW_COL_STEP = 64


def _runs(profile: NDArrayb, margin_px: int, step: int = 1) -> list[list[int]]:
    """``[start, stop)`` of the runs of a 1-D bool ``profile``, each widened by ``margin_px`` (start down
    and stop up to multiples of ``step``, within the profile), those that then overlap merged."""
    idx = np.flatnonzero(profile)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    out: list[list[int]] = []
    for a, b in zip(idx[np.r_[0, cut + 1]], idx[np.r_[cut, idx.size - 1]] + 1):
        a, b = max(0, (int(a) - margin_px) // step * step), min(profile.size, -(-(int(b) + margin_px) // step) * step)
        if out and a < out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


def support_windows(support: NDArrayb, margin_px: int, col_step: int = WINDOW_COL_STEP) -> list[tuple[slice, slice]]:
    """Disjoint windows ``(rows, cols)`` holding every ``support`` cell at ``margin_px`` or more from their
    edges (or at the grid's edge), such that the ``margin_px`` cells around each window hold no support
    cell either: bands of the rows that hold some, then in each band the columns that do, widened by
    ``margin_px`` (columns aligned to ``col_step``).  A filter of a field that is 0 outside the support,
    reaching at most ``margin_px / 2`` cells, is then the same on each window as on the whole grid (its
    border replicated: the same zeros), and 0 outside every window.

    >>> m = np.zeros((40, 300), bool); m[10:12, 5:8] = True; m[30, 200] = True; m[12:14, 60:70] = True
    >>> [(r.start, r.stop, c.start, c.stop) for r, c in support_windows(m, 4)]
    [(6, 18, 0, 128), (26, 35, 192, 256)]
    """
    return [(slice(r0, r1), slice(c0, c1)) for r0, r1 in _runs(np.any(support, axis=1), margin_px)
            for c0, c1 in _runs(np.any(support[r0:r1], axis=0), margin_px, col_step)]  # fmt: skip


def _windowed_gradient(h_m: NDArrayf, n: int, inside: NDArrayb, gsd_m: float,
                       smooth_m: float) -> tuple[NDArrayf, NDArrayf, NDArrayf, list[tuple[slice, slice]]]:  # fmt: skip
    """:func:`gradient_magnitude` of ``h_m`` and the :func:`support_windows` of the components ``1..n``
    (``inside``: their cells).  Where ``h_m`` is 0 outside them (the volume stage's heights: 0 outside the
    candidates), the gradient is computed on the windows only (a fifth of a yard's cells) and is 0
    elsewhere, as it is there on the whole grid: the same values to the bit.  Otherwise, on the whole
    grid (one window).  :returns: ``(|g|, gx, gy, windows)``."""
    if n == 0 or np.any((h_m != 0) & ~inside):
        return (*gradient_magnitude(h_m, gsd_m, smooth_m), [(slice(None), slice(None))])
    reach = gaussian_reach_px(smooth_m / gsd_m) + 1  # the blur, then the 3 x 3 Sobel
    wins = support_windows(inside, 2 * reach + 2)
    out = [np.zeros(h_m.shape, np.float32) for _ in range(3)]
    for win in wins:
        for full, part in zip(out, gradient_magnitude(h_m[win], gsd_m, smooth_m)):
            full[win] = part
    return out[0], out[1], out[2], wins


#: OpenCV gives a precise distance transform of fewer cells than this (or of any size on one thread) to IPP,
#: whose square roots are 1 ulp off in places, and not the same from call to call (measured with OpenCV
#: 5.1 on one thread); from this size on, on more threads, its own exact transform: a window is padded to it
IPP_DISTANCE_MAX_CELLS = 1 << 14


def distance_inside(cells: NDArrayb) -> NDArrayf:
    """``(H, W)`` float32 Euclidean distance, in cells, of each ``cells`` cell to the nearest cell outside
    (beyond the edges: outside), by OpenCV's precise transform of the array padded by a ring of outside cells.

    On a window of a larger grid that holds each component of ``cells`` with a ring of outside cells
    around its bounding box, the same values as on the grid: a cell's nearest outside cell lies within
    its component's bounding box + 1.  Zero rows below make the array as large as the grid is for
    OpenCV's choice between its own code and IPP's (:data:`IPP_DISTANCE_MAX_CELLS`).

    >>> distance_inside(np.ones((1, 3), bool)).tolist()
    [[1.0, 1.0, 1.0]]
    """
    pad = np.pad(np.asarray(cells, np.uint8), ((1, max(1, -(-IPP_DISTANCE_MAX_CELLS // (cells.shape[1] + 2))
                                                       - cells.shape[0] - 1)), (1, 1)))  # fmt: skip
    dist = cv2.distanceTransform(pad, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist[1 : 1 + cells.shape[0], 1:-1]


def distance_inside_windows(cells: NDArrayb, windows: list[tuple[slice, slice]]) -> NDArrayf:
    """:func:`distance_inside` of each window of ``cells`` (``(H, W)`` bool), 0 elsewhere, in one transform:
    the windows stacked, a row and a column of outside cells between and around them (the same values
    as one by one: each cell's nearest outside cell lies within its component's bounding box + 1).

    >>> c = np.zeros((9, 9), bool); c[1:4, 1:4] = True; c[6:9, 5:8] = True
    >>> w = [(slice(0, 5), slice(0, 5)), (slice(5, 9), slice(4, 9))]
    >>> bool(np.array_equal(distance_inside_windows(c, w), distance_inside(c)))
    True
    """
    h, w = cells.shape
    spans = [(win[0].indices(h)[:2], win[1].indices(w)[:2]) for win in windows]
    out = np.zeros((h, w), np.float32)
    if not spans:
        return out
    width = max(c1 - c0 for _, (c0, c1) in spans)
    rows = np.cumsum([0] + [r1 - r0 + 1 for (r0, r1), _ in spans])
    mosaic = np.zeros((int(rows[-1]) - 1, width), bool)  # the windows, one row of outside cells between them
    for k, ((r0, r1), (c0, c1)) in enumerate(spans):
        mosaic[rows[k] : rows[k] + r1 - r0, : c1 - c0] = cells[r0:r1, c0:c1]
    dist = distance_inside(mosaic)
    for k, ((r0, r1), (c0, c1)) in enumerate(spans):
        out[r0:r1, c0:c1] = dist[rows[k] : rows[k] + r1 - r0, : c1 - c0]
    return out


def flank_slopes(h_m: NDArrayf, labels: NDArrayi, n: int, surface: NDArrayb, ground: NDArrayb, gsd_m: float = 1.0,
                 params: ShapeParams = ShapeParams(), noise_m: float = 0.0) -> Shape:  # fmt: skip
    """Measure every component's shape (see the module docstring).

    :param h_m: ``(H, W)`` heights above the DTM, metres, no NaN (voids and machinery filled).
    :param labels: ``(H, W)`` components ``1..n``.
    :param surface: ``(H, W)`` bool, cells whose height is the component's own (not void, not machinery).
    :param ground: ``(H, W)`` bool, bare-ground cells (for the gradient noise).
    :param noise_m: the heights' noise, metres (the top, a 95th percentile, may stand that much higher).
    :returns: the :class:`Shape`.
    """
    inside = labels > 0
    grad, gx, gy, wins = _windowed_gradient(h_m, n, inside, gsd_m, params.smooth_m)
    g_noise = math.hypot(robust_std(gx[ground], 0.0), robust_std(gy[ground], 0.0)) / math.sqrt(2.0)
    own = inside & surface
    # a cell within reach of the smoothing of a void or machinery has a gradient that is not the pile's
    reach = max(1, int(math.ceil(2 * params.smooth_m / gsd_m)))
    clean = own & ~cv2.dilate((inside & ~surface).astype(np.uint8), np.ones((2 * reach + 1,) * 2, np.uint8)).astype(bool)
    at_own = np.flatnonzero(own)  # the own cells, in the grid's order
    lab_own, h_own = labels.reshape(-1)[at_own], h_m.reshape(-1)[at_own]
    top = label_quantile(h_own, lab_own, n, 0.95) if n else np.full(1, np.nan)
    top = np.nan_to_num(top)
    blur = math.hypot(params.dsm_blur_m, params.smooth_m)
    at = np.flatnonzero(clean)  # the clean cells, in the grid's order
    lab_c, h_c, grad_c = labels.reshape(-1)[at], h_m.reshape(-1)[at], grad.reshape(-1)[at]
    top_c = top[lab_c]

    def band_slope(f_lo: float, f_hi: float) -> tuple[NDArrayf, NDArrayf, NDArrayi]:
        """Noise-corrected median tan(slope) of the cells between ``f_lo`` and ``f_hi`` of the top, its error."""
        sel = (h_c >= f_lo * top_c) & (h_c <= f_hi * top_c)
        cnt = np.bincount(lab_c[sel], minlength=n + 1)
        if not sel.any():
            return np.zeros(n + 1), np.full(n + 1, np.inf), cnt
        q25, med, q75 = label_quantile(grad_c[sel], lab_c[sel], n, (0.25, 0.5, 0.75))
        tan_s = np.sqrt(np.maximum(np.nan_to_num(med) ** 2 - g_noise**2, 0.0))
        n_eff = cnt * gsd_m**2 / params.corr_length_m**2
        # standard error of a median: 1.253 sigma / sqrt(n), sigma from the interquartile range -- which
        # fewer than 4 independent cells do not measure (one cell, or a few alike, give an IQR of 0)
        se = 1.253 * (np.nan_to_num(q75 - q25) / 1.349) / np.sqrt(np.maximum(n_eff, 1.0))
        return tan_s, np.where(n_eff >= 4.0, se, np.inf), cnt

    lo, hi = params.band
    tan_s, se_tan, n_band = band_slope(lo, hi)
    slope = np.where(n_band > 0, np.degrees(np.arctan(tan_s)), 90.0)
    slope_se = np.where(n_band > 0, np.degrees(se_tan / (1.0 + tan_s**2)), 90.0)
    mid = 0.5 * (lo + hi)
    t_lo, se_lo, _ = band_slope(lo, mid)
    t_hi, se_hi, _ = band_slope(mid, hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        convexity = np.where(t_hi > 0, t_lo / t_hi, np.inf)
        convexity_se = np.abs(convexity) * np.hypot(se_lo / np.maximum(t_lo, 1e-9), se_hi / np.maximum(t_hi, 1e-9))
    wall = blurred_wall_slope_deg(top, blur, params.band)
    # height over width at half height: the upper half of a heap rises at most tan(repose) x the largest
    # distance inside its half-height contour (the blur only lowers its top and widens it); a gallery, a
    # tower or a boom, blurred to a bump as wide as the blur, rises faster
    up = h_own >= 0.5 * top[lab_own]
    upper_half = np.zeros(own.shape, bool)
    upper_half.reshape(-1)[at_own[up]] = True
    # the distance to the nearest cell outside the upper half, on windows around its components (each
    # upper cell's nearest outside cell lies within its component's bounding box + 1): as on the whole grid
    dist = distance_inside_windows(upper_half, support_windows(upper_half, 1, 1))
    d_half = np.zeros(n + 1)
    if n:
        np.maximum.at(d_half, lab_own[up], dist.reshape(-1)[at_own[up]] * gsd_m)
    ridge = np.degrees(np.arctan2(0.5 * top, d_half + 0.5 * gsd_m))
    vol = np.bincount(labels[inside], weights=h_m[inside].astype(np.float64), minlength=n + 1)
    area = np.bincount(labels[inside], minlength=n + 1)
    fullness = vol / np.maximum(area * top, 1e-9)
    s_half = np.bincount(lab_own[up], minlength=n + 1) * gsd_m * gsd_m
    # the distance transform's largest value in a band of w cells is (w + 1) / 2 cells
    material = least_heap_share(vol * gsd_m * gsd_m, s_half, np.maximum(d_half - 0.5 * gsd_m, 0.5 * gsd_m), top,
                                params, noise_m)  # fmt: skip
    return Shape(slope, slope_se, top, wall, ridge, fullness, convexity, convexity_se, n_band, g_noise, material)


def least_heap_share(volume_m3: NDArrayf, half_area_m2: NDArrayf, half_width_m: NDArrayf, top_m: NDArrayf,
                     params: ShapeParams = ShapeParams(), noise_m: float = 0.0) -> NDArrayf:  # fmt: skip
    """How much material stands under each component's top, as a share of the least that a heap holds.

    Blur moves volume but keeps it, and lowers a crest.  A heap whose flanks are no steeper than
    ``s = tan(max_repose_deg)`` holds, per metre of crest, at least ``H**2 / s`` of cross-section
    under a crest of true height ``H``; through a Gaussian blur ``b`` a ridge's crest shows ``H - 0.8 s b``
    (``s b sqrt(2 / pi)``; a cone's loses more), so ``H >= top + 0.8 s b`` with ``b`` at least
    ``min_dsm_blur_m``; ``top`` (a 95th percentile) is taken ``1.645 noise_m`` lower, as high as noise
    can lift it.  The crest's length is the half-height footprint over its width
    (``half_area_m2 / (2 half_width_m)``; ``pi half_width_m / 2`` for a cone, which passes easily).
    A gallery, a wall, a boom or a mast, however blurred, holds less than that for its top: a 4 m
    wide, 7 m high gallery blurred by 1.6 m shows a 5.5 m top over 28 m2 of cross-section, where the
    least 45 deg heap holds 40 m2.

    >>> s = ShapeParams()
    >>> tent = least_heap_share(np.array([100 * 36 / 0.839]), np.array([100 * 7.2]), np.array([3.6]),
    ...                         np.array([5.3]), s)  # a 6 m, 40 deg windrow 100 m long, seen through 1 m of blur
    >>> box = least_heap_share(np.array([100 * 28.0]), np.array([100 * 5.0]), np.array([2.5]), np.array([5.5]), s)
    >>> bool(tent[0] > 1.0), bool(box[0] < 1.0)
    (True, True)
    """
    s = math.tan(math.radians(params.max_repose_deg))
    crest_m = np.maximum(half_area_m2 / np.maximum(2.0 * half_width_m, 1e-9), 1e-9)
    crest = np.maximum(np.asarray(top_m, np.float64) - NOISE_Q95 * max(noise_m, 0.0), 0.0)
    least = (crest + math.sqrt(2.0 / math.pi) * s * params.min_dsm_blur_m) ** 2 / s
    return np.where(top_m > 0, volume_m3 / crest_m / np.maximum(least, 1e-9), np.inf)


def merge_shapes(a: Shape, b: Shape, take_b: NDArrayb) -> Shape:
    """The :class:`Shape` of ``b`` for the components where ``take_b`` (``(n + 1,)`` bool), else of ``a``."""
    out = {f.name: (np.where(take_b, getattr(b, f.name), getattr(a, f.name)) if f.name != "grad_noise"
                    else a.grad_noise) for f in fields(Shape)}  # fmt: skip
    return Shape(**out)


@dataclass(frozen=True)
class Verdict:
    """The decision on each component (arrays ``(n + 1,)``, index 0 unused)."""

    cls: tuple[str, ...]  #: :data:`PILE`, :data:`UNCERTAIN`, :data:`WALL` or :data:`NARROW`
    counted: NDArrayb  #: in the volume
    reason: tuple[str, ...]


def classify(shape: Shape, dynamic: NDArrayb, params: ShapeParams = ShapeParams()) -> Verdict:
    """Class, counted or not, and reason of every component from its :class:`Shape` (module docstring).

    A flank steeper than ``max_repose_deg`` by more than 2 standard errors is not granular: a wall,
    unless the component changed and is still gentler than a blurred wall of its height (a heap with
    cut faces: ``uncertain``, counted).  An unchanged component must show that it is granular (its
    flank gentler than the repose limit by 2 standard errors); within them it is ``uncertain``, not counted
    (the simulator's 8 m buildings measure 44-48 deg through the stereo, far below the 60 deg a
    Gaussian-blurred wall would show: near walls the DSM is softer than its blur, so a tall component at
    the repose limit is not safely a heap).  A granular flank is a heap when a wall of the component's
    height would look clearly steeper through the DSM's blur (``separable``: its
    :attr:`Shape.wall_slope_deg` beyond the repose limit by 4 standard errors and 2 deg) or when the
    component changed; otherwise (a low, unchanged object) it is ``uncertain``, counted unless its
    top is roof-like.

    :param dynamic: ``(n + 1,)`` bool, the component changed over the series (dynamic mask).
    """
    n = shape.slope_deg.size - 1
    cls, reason = ["-"], ["-"]
    counted = np.zeros(n + 1, bool)
    rep = params.max_repose_deg
    # a convex profile is only measurable where the crest's rounding does not reach the band's upper half
    blur = math.hypot(params.dsm_blur_m, params.smooth_m)
    h_convex = 2.5 * blur * math.tan(math.radians(rep)) / (0.5 * (params.band[0] + params.band[1]))
    for k in range(1, n + 1):
        s, se, wall, ridge = shape.slope_deg[k], shape.slope_sigma_deg[k], shape.wall_slope_deg[k], shape.ridge_deg[k]
        tol = 2.0 * se
        cvx, cvx_se = shape.convexity[k], shape.convexity_sigma[k]
        desc = (f"flank {s:.1f}+-{se:.1f} deg, a blurred wall of its {shape.top_m[k]:.1f} m would show {wall:.1f}, "
                f"height/width {ridge:.1f} deg, lower/upper flank {cvx:.2f}, fullness {shape.fullness[k]:.2f}, "
                f"material {shape.material[k]:.2f}, "
                f"{'changed' if dynamic[k] else 'unchanged'}")  # fmt: skip
        separable = wall - rep > 2.0 * tol + 2.0
        if ridge > rep + 2.0:
            c, ok, why = NARROW, False, f"too narrow for a heap of its height ({desc})"
        elif not dynamic[k] and shape.material[k] < 1.0 - params.material_accuracy:
            c, ok, why = NARROW, False, (f"unchanged, and {shape.material[k]:.2f} of the least material a heap of its "
                                         f"top holds: a gallery, a wall or a mast ({desc})")  # fmt: skip
        elif not dynamic[k] and shape.material[k] < 1.0:
            c, ok, why = UNCERTAIN, False, (f"unchanged, and {shape.material[k]:.2f} of the least material a heap of "
                                            f"its top holds, within the measure's accuracy of a heap at the steepest "
                                            f"repose: a gallery or a wall, or a steep heap ({desc})")  # fmt: skip
        elif shape.n_band[k] == 0:
            c, ok, why = WALL, False, f"no flank: it rises from the ground to its top within the DSM's blur ({desc})"
        elif se > params.max_slope_sigma_deg:
            c, ok, why = UNCERTAIN, bool(dynamic[k]), f"too few flank cells to measure its slope ({desc})"
        elif shape.top_m[k] >= h_convex and cvx > 1.0 + max(params.convex_margin, 3.0 * cvx_se):
            if dynamic[k]:
                c, ok, why = UNCERTAIN, True, f"steeper at its foot than above, but changing ({desc})"
            else:
                c, ok, why = CONVEX, False, f"steeper at its foot than above: a dome or a roof on walls ({desc})"
        elif (s > rep + tol + params.slope_accuracy_deg and not dynamic[k]) or (s > rep + tol and s >= wall - tol):
            c, ok, why = WALL, False, f"steeper than any angle of repose ({desc})"
        elif s > rep + tol and dynamic[k]:
            c, ok, why = UNCERTAIN, True, f"steeper than repose but gentler than a wall, and changed: cut faces? ({desc})"
        elif not dynamic[k] and s > rep - tol and shape.fullness[k] < params.ridge_fullness:
            c, ok, why = UNCERTAIN, True, (f"unchanged, at the repose limit, and less than {params.ridge_fullness:g} "
                                           f"full: a ridge or a cone, which no walled object is, or a blurred gallery "
                                           f"({desc})")  # fmt: skip
        elif not dynamic[k] and s > rep - tol:
            # nothing but its shape says an unchanged component is stock: the shape must show it
            c, ok, why = UNCERTAIN, False, f"unchanged and not clearly gentler than any angle of repose ({desc})"
        elif separable or dynamic[k]:
            c, ok, why = PILE, True, f"granular ({desc})"
        elif shape.fullness[k] >= params.roof_fullness:
            c, ok, why = UNCERTAIN, False, f"low, unchanged and flat-topped: a blurred roof looks the same ({desc})"
        else:
            c, ok, why = UNCERTAIN, True, f"granular, unchanged, too low for the slope to rule out a wall ({desc})"
        cls.append(c)
        reason.append(why)
        counted[k] = ok
    return Verdict(tuple(cls), counted, tuple(reason))


def same_heap(h_here: NDArrayf, h_there: NDArrayf, region: NDArrayb, noise_m: float, k_sigma: float = 3.0,
              min_tol_m: float = 0.5) -> tuple[bool, float]:  # fmt: skip
    """Did the heights over ``region`` not measurably change between two dates?

    The median absolute height difference over the region against ``max(k_sigma * noise * sqrt 2, min_tol_m)``
    (two independent noisy surfaces; a stockyard operation moves metres of material).

    :returns: ``(unchanged, median |dh| in metres)``.
    """
    dh = np.abs(np.asarray(h_here, np.float64)[region] - np.asarray(h_there, np.float64)[region])
    dh = dh[np.isfinite(dh)]
    if dh.size == 0:
        return False, float("nan")
    med = float(np.median(dh))
    tol = max(k_sigma * math.sqrt(2.0) * (noise_m if math.isfinite(noise_m) else 0.0), min_tol_m)
    return med <= tol, med


def footprint_overlap(region: NDArrayb, other_piles: NDArrayb) -> float:
    """Share of ``region``'s cells that are pile cells of another date."""
    size = int(region.sum())
    return float((region & other_piles).sum()) / size if size else 0.0
