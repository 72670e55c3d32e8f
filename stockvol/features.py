"""SIFT keypoints per scene and pairwise matching (paper §3.1, feature tracks; the pairs: :mod:`stockvol.pairs`).

Pixel convention (as :mod:`stockvol.rpc`): ``(col, row)`` floats with ``(0, 0)`` at the top-left
**corner** of the top-left pixel.  OpenCV's ``KeyPoint.pt`` puts ``(0, 0)`` at the centre of that
pixel (+0.5 px), but its SIFT also reports every keypoint 0.25 px too far right and down: the
first octave is the image up-sampled x2 by a centre-aligned resize (up-sampled pixel ``i`` is
input ``i / 2 - 0.25``) and the coordinates are only halved.  Measured on Gaussian blobs of
several sizes and sub-pixel positions (tests/test_features.py), so :func:`detect_sift` adds
``0.5 - 0.25 = 0.25`` px.

Matching follows the paper: Lowe's ratio test at 0.6, then RANSAC fundamental-matrix filtering.
In the default ``"epipolar"`` mode each keypoint is only compared with the keypoints of the other
image lying within ``band_px`` of its predicted epipolar segment (its RPC ray between the minimum
and maximum scene heights, projected into the other image): faster than the exhaustive search
and robust on repetitive texture.  ``"exhaustive"`` compares every pair of descriptors.
"""

from __future__ import annotations

import concurrent.futures
import logging
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.aoi import AOI
from stockvol.params import FeaturesParams, MatchingParams
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)

#: OpenCV SIFT ``pt`` -> stockvol (col, row): +0.5 (centre -> corner origin) -0.25 (SIFT's x2 octave bias).
OPENCV_SIFT_TO_CORNER_PX = 0.25

#: :func:`detect_sift` runs SIFT on a window whose origin is a multiple of this, pixels: OpenCV's octave
#: ``o >= 0`` keeps every ``2**o``-th pixel from the window's origin, so octaves -1..6 sample the image's own
#: grid (a 1349 px high scene has 10, octave 6 held no kept keypoint on the SkySat scenes; 3 of 8000 in 5).
SIFT_WINDOW_ALIGN_PX = 64
#: Margin of that window beyond the mask's bounding box, pixels.  OpenCV blurs by truncated Gaussians (radius
#: 4 sigma), so a keypoint of octave ``o`` reads the image up to 77 * 2**o - 6 px away (the blurs up to its
#: scale, then the 38 octave-px radius of its descriptor): 32 / 71 / 148 / 302 px for octaves -1 / 0 / 1 / 2.
#: With 128, octaves -1 and 0 (86 % of the keypoints kept on SkySat) are the whole image's to the bit, octave 1
#: (8 %) too but within 20 px of the bounding box; larger ones may differ near a window edge inside the image.
SIFT_WINDOW_MARGIN_PX = 128
#: OpenCV keeps its ``nfeatures`` strongest keypoints of the whole window *before* the mask: asked for this
#: many times ``max_keypoints`` over the mask's share of the window (0.85-0.89 needed on the SkySat scenes), it
#: computes the descriptors of few more than are kept.  Fewer than ``max_keypoints`` in the mask and the
#: weakest of them clearly above SIFT's own floor on the response (``contrastThreshold / nOctaveLayers``;
#: 1.0001-1.004 times it when nothing was cut, 1.3-7 when cut, on the simulated sites): SIFT runs again, uncut.
SIFT_NFEATURES_FACTOR = 1.5


@dataclass(frozen=True)
class Keypoints:
    """SIFT keypoints of one scene.

    :ivar xy_colrow: ``(n, 2)`` float64 ``(col, row)`` pixels, top-left-corner convention.
    :ivar descriptors: ``(n, 128)`` float32 SIFT descriptors.
    :ivar response: ``(n,)`` detector response (keypoints are sorted by decreasing response).
    :ivar size_px: ``(n,)`` keypoint diameter, pixels.
    :ivar angle_deg: ``(n,)`` keypoint orientation, degrees.
    :ivar image_shape: ``(height, width)`` of the scene, pixels.
    """

    xy_colrow: NDArrayf
    descriptors: NDArrayf
    response: NDArrayf
    size_px: NDArrayf
    angle_deg: NDArrayf
    image_shape: tuple[int, int]

    def __len__(self) -> int:
        return int(self.xy_colrow.shape[0])


@dataclass(frozen=True)
class PairMatches:
    """Matches between scenes ``i`` and ``j`` of one date.

    :ivar i: index of the first scene.
    :ivar j: index of the second scene.
    :ivar idx: ``(k, 2)`` int keypoint indices ``(in i, in j)`` of the RANSAC inliers.
    :ivar n_candidates: matches passing the ratio test (before RANSAC).
    """

    i: int
    j: int
    idx: NDArrayi
    n_candidates: int

    def to_dict(self) -> dict[str, int]:
        return {"i": self.i, "j": self.j, "n_matches": int(len(self.idx)), "n_candidates": self.n_candidates}


def stretch_to_uint8(
    image: NDArrayf, mask: NDArrayb | None = None, low_pct: float = 0.5, high_pct: float = 99.5
) -> NDArrayf:
    """Robust linear stretch of a (uint16) image to uint8 between two percentiles.

    :param image: ``(h, w)`` DN array.
    :param mask: ``(h, w)`` bool, pixels used to compute the percentiles (default: all non-zero).
    :returns: ``(h, w)`` uint8.
    """
    image = np.asarray(image)
    sel = mask if mask is not None else image > 0
    values = image[sel] if np.any(sel) else image.ravel()
    lo, hi = np.percentile(values.astype(np.float32), [low_pct, high_pct])
    scale = 255.0 / max(float(hi - lo), 1e-6)
    if image.dtype in (np.uint8, np.uint16):  # a look-up table of the same float32 arithmetic: same bytes, 10x faster
        lut = np.clip((np.arange(1 << (8 * image.dtype.itemsize), dtype=np.float32) - lo) * scale, 0, 255)
        return lut.astype(np.uint8)[image]
    return np.clip((image.astype(np.float32) - lo) * scale, 0, 255).astype(np.uint8)


def polygon_mask(shape: tuple[int, int], polygon_colrow: NDArrayf, margin_px: float = 0.0) -> NDArrayb:
    """Boolean mask of the pixels whose centre lies inside a polygon (to within a pixel; optionally dilated).

    :param shape: ``(height, width)`` of the image.
    :param polygon_colrow: ``(n, 2)`` vertices ``(col, row)``, pixels, top-left-corner convention.
    :param margin_px: the mask grows to the pixels within this Euclidean distance of it, pixels.
    :returns: ``(h, w)`` bool.
    """
    # cv2.fillPoly addresses pixel centres at integer coordinates: corner -> centre convention.
    # Sub-pixel vertices (4 fractional bits); pixels whose centre is within ~half a pixel of the
    # boundary may be included.
    shift = 4
    pts = np.round((np.asarray(polygon_colrow, dtype=np.float64) - 0.5) * (1 << shift)).astype(np.int32)
    m = np.zeros(shape, dtype=np.uint8)
    cv2.fillPoly(m, [pts.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=shift)
    if margin_px > 0 and m.any():
        # Euclidean distance to the polygon: a cost per pixel independent of the margin (an elliptical
        # dilation grows with its radius squared: 19 s a scene at 400 px)
        return cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= margin_px
    return m.astype(bool)


def aoi_pixel_polygon(rpc: RPCModel, aoi_lonlat: NDArrayf, alt_m: float | None = None) -> NDArrayf:
    """Project an AOI polygon (WGS84 ``lon, lat`` degrees, ``(n, 2)``) into an image at one height.

    :param alt_m: height of the AOI, metres (default: the RPC's height offset).
    :returns: ``(n, 2)`` ``(col, row)`` pixels.
    """
    aoi = np.asarray(aoi_lonlat, dtype=np.float64)
    alt = rpc.alt_off if alt_m is None else alt_m
    col, row = rpc.projection(aoi[:, 0], aoi[:, 1], np.full(len(aoi), alt))
    return np.stack([col, row], axis=1)


def sift_window(
    mask: NDArrayb, margin_px: int = SIFT_WINDOW_MARGIN_PX, align_px: int = SIFT_WINDOW_ALIGN_PX
) -> tuple[slice, slice] | None:
    """The window of an image that :func:`detect_sift` runs SIFT on: the mask's bounding box plus ``margin_px``,
    its origin rounded down to a multiple of ``align_px``, clipped to the image.

    :param mask: ``(h, w)`` bool.
    :returns: ``(rows, cols)`` slices, or ``None`` for an empty mask.

    >>> m = np.zeros((1000, 2000), bool)
    >>> m[300:400, 700:900] = True
    >>> sift_window(m, 128, 64)
    (slice(128, 528, None), slice(512, 1028, None))
    """
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    r0, c0 = (max(int(v) - margin_px, 0) // align_px * align_px for v in (rows[0], cols[0]))
    r1, c1 = (min(int(v) + 1 + margin_px, n) for v, n in ((rows[-1], mask.shape[0]), (cols[-1], mask.shape[1])))
    return slice(r0, r1), slice(c0, c1)


def _empty_keypoints(shape: tuple[int, int]) -> Keypoints:
    empty = np.zeros(0)
    return Keypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32), empty, empty, empty, shape)


def detect_sift(
    image: NDArrayf,
    mask: NDArrayb | NDArrayf | None = None,
    max_keypoints: int = FeaturesParams.max_keypoints,
    low_pct: float = 0.5,
    high_pct: float = 99.5,
    contrast_threshold: float = 0.02,
    window_margin_px: int | None = SIFT_WINDOW_MARGIN_PX,
) -> Keypoints:
    """SIFT keypoints of one scene, restricted to a mask, strongest ``max_keypoints`` kept.

    SIFT runs on :func:`sift_window` of the mask only (OpenCV builds its pyramid over all it is given, the first
    octave up-sampled x2, whatever the mask): the keypoints are the whole image's but for large ones near a
    window edge inside the image (:data:`SIFT_WINDOW_MARGIN_PX`).  The 8-bit stretch reads the mask's pixels, as
    on the whole image.  OpenCV's octave count, ``round(log2(2 * min(h, w)) - 2) + 1``, is the image's while
    the window's smaller side is >= 725 px (10 for SkySat's 1349 px); a smaller window only leaves out octaves
    under 3 px wide in it, where SIFT's 5 px border leaves no keypoint.

    :param image: ``(h, w)`` uint16 (or any numeric) scene.
    :param mask: ``(h, w)`` bool array, or a polygon ``(n, 2)`` in ``(col, row)`` pixels
        (top-left-corner convention); default the whole image.
    :param max_keypoints: cap on the number of keypoints (largest detector responses).
    :param low_pct: lower percentile of the 8-bit stretch.
    :param high_pct: upper percentile of the 8-bit stretch.
    :param contrast_threshold: OpenCV SIFT ``contrastThreshold``.
    :param window_margin_px: margin of the window beyond the mask's bounding box, pixels
        (:data:`SIFT_WINDOW_MARGIN_PX`); ``None``: SIFT on the whole image.
    :returns: the keypoints in the whole image's frame, sorted by decreasing response (ties: by angle, col, row).
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"detect_sift expects a single-band image, got shape {image.shape}")
    shape = (int(image.shape[0]), int(image.shape[1]))
    if mask is None:
        mask_b = np.ones(image.shape, dtype=bool)
    elif np.asarray(mask).dtype == bool:
        mask_b = np.asarray(mask)
        if mask_b.shape != image.shape:
            raise ValueError(f"mask shape {mask_b.shape} differs from image shape {image.shape}")
    else:
        mask_b = polygon_mask(image.shape, np.asarray(mask, dtype=np.float64))
    win = sift_window(mask_b, max(shape) if window_margin_px is None else window_margin_px)
    if win is None:
        log.info("no SIFT keypoint: the mask is empty")
        return _empty_keypoints(shape)
    image_w, mask_w = image[win], np.ascontiguousarray(mask_b[win])
    img8 = stretch_to_uint8(image_w, mask_w & (image_w > 0), low_pct, high_pct)  # the mask's pixels: as the whole
    mask8 = mask_w.astype(np.uint8) * 255
    nfeatures = int(np.ceil(SIFT_NFEATURES_FACTOR * max_keypoints * mask_w.size / max(int(mask_w.sum()), 1)))
    sift = cv2.SIFT_create(nfeatures=nfeatures, contrastThreshold=contrast_threshold)
    kps, desc = sift.detectAndCompute(img8, mask8)
    floor = contrast_threshold / sift.getNOctaveLayers()  # OpenCV drops the extrema of a lower |DoG| response
    if len(kps) < max_keypoints and not mask_w.all() and min((k.response for k in kps), default=np.inf) > 1.05 * floor:
        log.info("%d SIFT keypoints in the mask, the weakest above %.4f: cut by nfeatures %d; again, uncut",
                 len(kps), 1.05 * floor, nfeatures)  # fmt: skip
        kps, desc = cv2.SIFT_create(nfeatures=0, contrastThreshold=contrast_threshold).detectAndCompute(img8, mask8)
    n = len(kps)
    if n == 0:
        log.info("no SIFT keypoint found in the mask (%d pixels)", int(mask_w.sum()))
        return _empty_keypoints(shape)
    r0, c0 = win[0].start, win[1].start
    xy = np.array([k.pt for k in kps], dtype=np.float64) + OPENCV_SIFT_TO_CORNER_PX + [c0, r0]
    resp = np.array([k.response for k in kps], dtype=np.float64)
    size = np.array([k.size for k in kps], dtype=np.float64)
    ang = np.array([k.angle for k in kps], dtype=np.float64)
    # one orientation per row, several rows per extremum, of the same response: OpenCV's order of these
    # depends on the whole set it ranked (nth_element), the window's or the image's; ours does not
    order = np.lexsort((xy[:, 1], xy[:, 0], ang, -resp))[:max_keypoints]
    log.info("%d SIFT keypoints detected in the %d x %d px window at (col %d, row %d), %d kept",
             n, img8.shape[1], img8.shape[0], c0, r0, len(order))  # fmt: skip
    return Keypoints(xy[order], np.asarray(desc, dtype=np.float32)[order], resp[order], size[order], ang[order], shape)


# -------------------------------------------------------------------------------- matching
def _ratio_exhaustive(d1: NDArrayf, d2: NDArrayf, ratio: float, chunk: int = 1024) -> NDArrayi:
    """Lowe's ratio test of every descriptor of ``d1`` against all of ``d2``: ``(k, 2)`` indices ``(in d1, in d2)``.

    The squared distances are ``|a|^2 + |b|^2 - 2 a.b`` by one float32 matrix product per ``chunk`` rows
    (BLAS): OpenCV's SIFT descriptors are integers below 256, so every sum is an exact integer below
    2^24 and the test decides as OpenCV's brute-force ``knnMatch`` (k = 2) does, several times faster.
    """
    a_all, b = np.asarray(d1, np.float32), np.asarray(d2, np.float32)
    if len(a_all) == 0 or len(b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    nb = np.einsum("ij,ij->i", b, b)
    out = []
    for s0 in range(0, len(a_all), chunk):
        a = a_all[s0 : s0 + chunk]
        # |a - b|^2 - |a|^2 = |b|^2 - 2 a.b, in place in the product (an IEEE difference is the sum with the
        # negation: the same bits as the two temporaries of nb - 2.0 * (a @ b.T), without their 2 x 10 MB of
        # fresh pages for 300 x 8000)
        sq = np.matmul(a, b.T)
        np.multiply(sq, -2.0, out=sq)
        np.add(sq, nb[None, :], out=sq)
        # the two smallest by two argmin passes (a tie between them fails the ratio test, one with the third
        # gives the same second distance): the same pairs as argpartition's, at a third of its cost
        rows = np.arange(len(a))
        i1 = np.argmin(sq, axis=1)
        v1 = sq[rows, i1].copy()
        sq[rows, i1] = np.inf
        two = np.stack([i1, np.argmin(sq, axis=1)], axis=1)
        sq[rows, i1] = v1
        v = np.take_along_axis(sq, two, axis=1) + np.einsum("ij,ij->i", a, a)[:, None]
        first = np.argmin(v, axis=1)
        dist = np.sqrt(np.maximum(v, 0.0)).astype(np.float64)
        best_d, second_d = dist[rows, first], dist[rows, 1 - first]
        ok = best_d < ratio * second_d
        out.append(np.stack([s0 + rows[ok], two[rows, first][ok]], axis=1))
    return np.concatenate(out).astype(np.int64)


def ray_ends_lonlat(kp_xy: NDArrayf, rpc: RPCModel, alt_range: tuple[float, float]) -> NDArrayf:
    """Localise keypoints at the two heights of ``alt_range``: ``(2, n, 2)`` lon/lat degrees."""
    out = []
    for alt in alt_range:
        lon, lat = rpc.localization(kp_xy[:, 0], kp_xy[:, 1], np.full(len(kp_xy), float(alt)))
        out.append(np.stack([lon, lat], axis=1))
    return np.stack(out)


def epipolar_segments(
    kp_xy: NDArrayf,
    rpc_src: RPCModel,
    rpc_dst: RPCModel,
    alt_range: tuple[float, float],
    ends_lonlat: NDArrayf | None = None,
) -> tuple[NDArrayf, NDArrayf]:
    """Project the rays of keypoints of one image, between two heights, into another image.

    :param kp_xy: ``(n, 2)`` ``(col, row)`` in the source image.
    :param alt_range: ``(min, max)`` scene heights, metres.
    :param ends_lonlat: the keypoints localised at both heights (:func:`ray_ends_lonlat`), if known.
    :returns: ``(a, b)`` ``(n, 2)`` ``(col, row)`` segment ends in the destination image.
    """
    if ends_lonlat is None:
        ends_lonlat = ray_ends_lonlat(kp_xy, rpc_src, alt_range)
    ends = []
    for k, alt in enumerate(alt_range):
        h = np.full(len(kp_xy), float(alt))
        ends.append(np.stack(rpc_dst.projection(ends_lonlat[k, :, 0], ends_lonlat[k, :, 1], h), axis=1))
    return ends[0], ends[1]


def _band_candidates(
    xy_dst: NDArrayf, a: NDArrayf, b: NDArrayf, band_px: float, cell_px: float = 4.0
) -> tuple[NDArrayi, NDArrayi]:
    """The points of ``xy_dst`` near a rectangle about each segment ``a-b`` that holds its band of ``band_px``.

    The rectangles are aligned with the mean direction ``u`` of the segments: a pair's epipolar segments are
    nearly parallel, so each is ``length + 2 band`` by little more than ``2 band`` (on SkySat 0.8 of the
    candidates are in the band, against 0.65 for the circle about the segment's middle).  The points are
    binned in cells of ``cell_px`` along and across ``u`` and sorted by cell, row of cells by row; a rectangle
    is one run of sorted points per row of cells it crosses, from its first to its last cell (a look-up in the
    cumulative cell counts).  The cells are widened by a few micro-pixels beyond the band: they hold every
    point the exact test of :func:`_ratio_epipolar` keeps (the rounding of the projections on ``u`` is
    ~1e-15 of the coordinates; floor and division are monotone, so a point in a rectangle is in its cells).

    :param xy_dst: ``(m, 2)`` ``(col, row)`` points of the destination image, pixels.
    :param a: ``(n, 2)`` first ends of the segments, pixels (same frame).
    :param b: ``(n, 2)`` second ends, pixels.
    :param band_px: half-width of the band, pixels.
    :param cell_px: side of the cells, pixels (larger when the points spread over more than 64 cells each).
    :returns: ``(q, t)`` int64: segment ``q[k]`` and point ``t[k]`` of each candidate, ``q`` non-decreasing
        (the points of one segment in no particular order); segments or points with a non-finite
        coordinate have none.

    >>> xy = np.array([[0.0, 0.0], [5.0, 1.0], [5.0, 30.5], [40.0, 0.0]])
    >>> q, t = _band_candidates(xy, np.array([[0.0, 0.0]]), np.array([[10.0, 0.0]]), 2.0)
    >>> sorted(t.tolist())
    [0, 1]
    """
    empty = np.zeros(0, dtype=np.int64)
    seg = b - a
    ok_q = np.isfinite(seg).all(axis=1) & np.isfinite(a).all(axis=1)
    ok_t = np.flatnonzero(np.isfinite(xy_dst).all(axis=1))
    if not ok_q.any() or ok_t.size == 0:
        return empty, empty
    mean = seg[ok_q].sum(axis=0)
    norm = float(np.hypot(mean[0], mean[1]))
    u_col, u_row = (float(mean[0]) / norm, float(mean[1]) / norm) if norm > 0 else (1.0, 0.0)

    def along_across(xy: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        return xy[:, 0] * u_col + xy[:, 1] * u_row, xy[:, 1] * u_col - xy[:, 0] * u_row

    xy_ok = xy_dst[ok_t]
    s_pt, w_pt = along_across(xy_ok)
    s_a, w_a = along_across(a)
    s_b, w_b = along_across(b)
    scale = max(float(np.abs(xy_ok).max()), float(np.abs(a[ok_q]).max()), float(np.abs(b[ok_q]).max()))
    margin = band_px + 1e-9 * (1.0 + scale)
    s0, w0 = float(s_pt.min()), float(w_pt.min())
    extent_s, extent_w = float(s_pt.max()) - s0, float(w_pt.max()) - w0
    cell_px = max(cell_px, float(np.sqrt(extent_s * extent_w / (64.0 * s_pt.size + 65536.0))))  # cells: a few MB
    n_s = int(np.floor(extent_s / cell_px)) + 1
    n_w = int(np.floor(extent_w / cell_px)) + 1
    cell = np.floor((w_pt - w0) / cell_px).astype(np.int64) * n_s + np.floor((s_pt - s0) / cell_px).astype(np.int64)
    order = ok_t[np.argsort(cell)]
    first_of_cell = np.r_[0, np.cumsum(np.bincount(cell, minlength=n_w * n_s))]

    def cells(lo: NDArrayf, hi: NDArrayf, origin: float, n: int) -> tuple[NDArrayi, NDArrayi]:
        """First and last cell index of ``[lo, hi]`` (clipped to the cells), 0 and -1 for a non-finite one."""
        c_lo = np.where(ok_q, np.clip(np.floor((lo - origin) / cell_px), 0, n), 0).astype(np.int64)
        c_hi = np.where(ok_q, np.clip(np.floor((hi - origin) / cell_px), -1, n - 1), -1).astype(np.int64)
        return c_lo, c_hi

    s_lo, s_hi = cells(np.fmin(s_a, s_b) - margin, np.fmax(s_a, s_b) + margin, s0, n_s)
    w_lo, w_hi = cells(np.fmin(w_a, w_b) - margin, np.fmax(w_a, w_b) + margin, w0, n_w)
    n_rows = np.where(s_hi >= s_lo, np.maximum(w_hi - w_lo + 1, 0), 0)
    seg_of = np.repeat(np.arange(len(a)), n_rows)  # one entry per row of cells a rectangle crosses
    row = np.repeat(w_lo, n_rows) + np.arange(seg_of.size) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows)
    lo = first_of_cell[row * n_s + s_lo[seg_of]]
    count = first_of_cell[row * n_s + s_hi[seg_of] + 1] - lo
    q = np.repeat(seg_of, count)
    pos = np.arange(q.size) - np.repeat(np.cumsum(count) - count - lo, count)  # lo .. lo + count - 1 of each run
    return q, np.take(order, pos)


def _ratio_epipolar(
    kp1: Keypoints, kp2: Keypoints, a: NDArrayf, b: NDArrayf, band_px: float, ratio: float, chunk: int = 4096
) -> NDArrayi:
    """Ratio test among the keypoints of image 2 within ``band_px`` of each segment ``a-b``.

    The candidates are :func:`_band_candidates`, kept by their exact point-to-segment distance.  Each
    keypoint's best candidate is its nearest descriptor, the lowest keypoint index among equal distances
    (a stable sort by distance of the candidates in index order); the two smallest of each keypoint are
    found as the minimum of one 64-bit key per candidate (distance bits, then index), twice.
    """
    q, t = _band_candidates(kp2.xy_colrow, a, b, band_px)
    if q.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # Exact point-to-segment distance (np.take: the rows fancy indexing gathers, in a third less time).
    a_q = np.take(a, q, axis=0)
    ab = np.take(b, q, axis=0) - a_q
    ap = np.take(kp2.xy_colrow, t, axis=0) - a_q
    s = np.clip(np.einsum("ij,ij->i", ap, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(ap - s[:, None] * ab, axis=1)
    keep = dist <= band_px
    q, t = q[keep], t[keep]
    if q.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    d1 = np.asarray(kp1.descriptors, np.float32)
    d2 = np.asarray(kp2.descriptors, np.float32)
    desc_d = np.empty(q.size, dtype=np.float32)
    for s0 in range(0, q.size, chunk):  # chunks of 2 MB, which stay in the cache: 6x faster than 250 MB
        sl = slice(s0, s0 + chunk)
        diff = np.take(d2, t[sl], axis=0)
        np.subtract(np.take(d1, q[sl], axis=0), diff, out=diff)
        desc_d[sl] = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    # Best and second best per query (q is non-decreasing): a distance >= 0 orders as its float32 bits.
    first = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
    counts = np.diff(np.r_[first, q.size])
    key = (desc_d.view(np.uint32).astype(np.uint64) << np.uint64(32)) | t.astype(np.uint64)
    best = np.minimum.reduceat(key, first)
    key[key == np.repeat(best, counts)] = np.iinfo(np.uint64).max  # keys are unique: the best only
    second = np.minimum.reduceat(key, first)

    def distance(k: NDArrayi) -> NDArrayf:
        return (k >> np.uint64(32)).astype(np.uint32).view(np.float32)

    best_d = distance(best)
    second_d = np.where(counts > 1, distance(second), np.inf)
    ok = best_d < ratio * second_d
    return np.stack([q[first][ok], (best[ok] & np.uint64(0xFFFFFFFF)).astype(np.int64)], axis=1)


def _epipolar_offset(
    kp1: Keypoints, kp2: Keypoints, a: NDArrayf, b: NDArrayf, band_px: float, ratio: float, n: int,
    min_matches: int = 10,
) -> NDArrayf | None:
    """Median ``(dcol, drow)`` offset, pixels, of coarse matches from their predicted segments.

    The ``n`` strongest keypoints of image 1 are matched exhaustively (ratio test); matches lying
    farther than ``band_px`` from their predicted segment are ignored.
    """
    if band_px <= 0 or n <= 0:
        return None
    m = _ratio_exhaustive(kp1.descriptors[:n], kp2.descriptors, ratio)
    if len(m) < min_matches:
        return None
    aa, bb, p = a[m[:, 0]], b[m[:, 0]], kp2.xy_colrow[m[:, 1]]
    ab = bb - aa
    s = np.clip(np.einsum("ij,ij->i", p - aa, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    off = p - (aa + s[:, None] * ab)
    off = off[np.hypot(off[:, 0], off[:, 1]) <= band_px]
    if len(off) < min_matches:
        return None
    return np.asarray(np.median(off, axis=0))


def match_pair(
    kp1: Keypoints,
    kp2: Keypoints,
    rpc1: RPCModel | None = None,
    rpc2: RPCModel | None = None,
    alt_range: tuple[float, float] | None = None,
    mode: Literal["epipolar", "exhaustive"] = "epipolar",
    ratio: float = MatchingParams.ratio,
    band_px: float = MatchingParams.epipolar_band_px,
    ransac_px: float = MatchingParams.ransac_px,
    ransac_confidence: float = 0.9999,
    coarse_band_px: float = MatchingParams.coarse_band_px,
    n_coarse: int = 300,
    ends_lonlat: NDArrayf | None = None,
    min_matches: int = 10,
    seed: int = 0,
    i: int = 0,
    j: int = 1,
) -> PairMatches:
    """Match the keypoints of two scenes: ratio test, then RANSAC fundamental-matrix filter.

    :param kp1: keypoints of scene ``i``.
    :param kp2: keypoints of scene ``j``.
    :param rpc1: RPC of scene ``i`` (needed by the ``"epipolar"`` mode).
    :param rpc2: RPC of scene ``j``.
    :param alt_range: ``(min, max)`` scene heights, metres, bounding the epipolar segments.
    :param mode: ``"epipolar"`` (search along the RPC-predicted epipolar segment) or ``"exhaustive"``.
    :param ratio: Lowe ratio (best / second-best descriptor distance).
    :param band_px: half-width of the epipolar search band, pixels, around the segments corrected
        by the coarse offset (covers the residual RPC errors and relief outside ``alt_range``).
    :param coarse_band_px: half-width of the band of the first, coarse pass on the ``n_coarse``
        strongest keypoints, pixels: it must cover the relative pointing error of the input RPCs.
        Its matches give the median offset between predicted and found positions, applied to the
        segments before the fine pass.  ``0`` skips the coarse pass.
    :param ransac_px: RANSAC threshold on the distance to the epipolar line, pixels.
    :param min_matches: fewer ratio-test matches than this: no match is returned.
    :param seed: OpenCV RNG seed (deterministic RANSAC).
    :param ends_lonlat: ``kp1`` localised at both heights (:func:`ray_ends_lonlat`), to reuse.
    :returns: the inlier matches.
    """
    if len(kp1) < 2 or len(kp2) < 2:
        return PairMatches(i, j, np.zeros((0, 2), dtype=np.int64), 0)
    if mode == "exhaustive":
        cand = _ratio_exhaustive(kp1.descriptors, kp2.descriptors, ratio)
    elif mode == "epipolar":
        if rpc1 is None or rpc2 is None or alt_range is None:
            raise ValueError("the epipolar matching mode needs both RPCs and alt_range")
        a, b = epipolar_segments(kp1.xy_colrow, rpc1, rpc2, alt_range, ends_lonlat)
        shift = _epipolar_offset(kp1, kp2, a, b, coarse_band_px, ratio, n_coarse)
        if shift is not None:
            log.debug("pair (%d, %d): RPC relative offset (%.1f, %.1f) px", i, j, shift[0], shift[1])
            a, b = a + shift, b + shift
        cand = _ratio_epipolar(kp1, kp2, a, b, band_px, ratio)
    else:
        raise ValueError(f"unknown matching mode {mode!r} (expected 'epipolar' or 'exhaustive')")
    # A keypoint of image 2 claimed by several keypoints of image 1: keep none (ambiguous).
    if len(cand):
        _, inv, cnt = np.unique(cand[:, 1], return_inverse=True, return_counts=True)
        cand = cand[cnt[inv] == 1]
    n_cand = int(len(cand))
    if n_cand < max(min_matches, 8):
        log.info("pair (%d, %d): only %d ratio-test matches, none kept", i, j, n_cand)
        return PairMatches(i, j, np.zeros((0, 2), dtype=np.int64), n_cand)
    cv2.setRNGSeed(seed)
    p1 = kp1.xy_colrow[cand[:, 0]].astype(np.float64)
    p2 = kp2.xy_colrow[cand[:, 1]].astype(np.float64)
    _, inl = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, ransac_px, ransac_confidence, 10000)
    if inl is None:
        log.info("pair (%d, %d): RANSAC found no fundamental matrix", i, j)
        return PairMatches(i, j, np.zeros((0, 2), dtype=np.int64), n_cand)
    idx = cand[inl.ravel().astype(bool)]
    log.info("pair (%d, %d): %d ratio-test matches, %d RANSAC inliers", i, j, n_cand, len(idx))
    return PairMatches(i, j, idx, n_cand)


def match_date(
    keypoints: list[Keypoints],
    rpcs: list[RPCModel],
    pairs: list[tuple[int, int]],
    alt_range: tuple[float, float],
    mode: Literal["epipolar", "exhaustive"] = "epipolar",
    ratio: float = MatchingParams.ratio,
    band_px: float = MatchingParams.epipolar_band_px,
    ransac_px: float = MatchingParams.ransac_px,
    min_matches: int = 10,
    seed: int = 0,
    coarse_band_px: float = MatchingParams.coarse_band_px,
    workers: int = 1,
) -> list[PairMatches]:
    """:func:`match_pair` over the pairs ``(i, j)`` of one date (same parameters), on ``workers`` threads
    (numpy, BLAS and OpenCV release the GIL; each pair's RANSAC is seeded on its own thread, whose OpenCV
    random generator is the thread's own: the same matches as on one thread).

    The keypoints of each first scene ``i`` are localised at both heights once (:func:`ray_ends_lonlat`), on
    the threads too: each a task queued before the first pair that needs it, which waits for it.
    """

    def ends_of(i: int) -> NDArrayf | None:
        return ray_ends_lonlat(keypoints[i].xy_colrow, rpcs[i], alt_range) if mode == "epipolar" else None

    def one(p: tuple[int, int], ends_i: NDArrayf | None) -> PairMatches:
        i, j = int(p[0]), int(p[1])
        return match_pair(
            keypoints[i], keypoints[j], rpcs[i], rpcs[j], alt_range, mode, ratio, band_px, ransac_px,
            coarse_band_px=coarse_band_px, min_matches=min_matches, seed=seed, i=i, j=j, ends_lonlat=ends_i,
        )  # fmt: skip

    if workers > 1 and len(pairs) > 1:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            # the pool starts its tasks in the order queued: a pair's localisation is running or done when the
            # pair starts and waits for it, so no thread waits for a task that no thread runs
            ends: dict[int, concurrent.futures.Future[NDArrayf | None]] = {}
            queued = []
            for p in pairs:
                i = int(p[0])
                if i not in ends:
                    ends[i] = pool.submit(ends_of, i)
                queued.append(pool.submit(lambda p, e: one(p, e.result()), p, ends[i]))
            return [f.result() for f in queued]
    known = {i: ends_of(i) for i in sorted({int(p[0]) for p in pairs})}
    return [one(p, known[int(p[0])]) for p in pairs]


def aoi_mask(
    rpc: RPCModel, shape: tuple[int, int], aoi_lonlat: AOI | NDArrayf, alt_m: float,
    margin_px: float = FeaturesParams.aoi_margin_px,
) -> NDArrayb:  # fmt: skip
    """The AOI (or one lon/lat ring ``(n, 2)``) projected into a scene at ``alt_m``, dilated by ``margin_px``.

    The margin covers the scene's relief and the RPC pointing error (tens of pixels for SkySat).
    An AOI's holes and the gaps between its parts are left out before the margin is added.

    :param shape: ``(height, width)`` of the scene, pixels.
    :returns: ``(h, w)`` bool mask.
    """
    if not isinstance(aoi_lonlat, AOI):
        return polygon_mask(shape, aoi_pixel_polygon(rpc, aoi_lonlat, alt_m), margin_px)
    inside = aoi_lonlat.rings_mask(lambda ring: polygon_mask(shape, aoi_pixel_polygon(rpc, ring, alt_m)))
    if margin_px > 0 and inside.any():  # as polygon_mask: Euclidean distance, a cost independent of the margin
        return cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= margin_px
    return inside


def detect_in_aoi(
    image: NDArrayf,
    rpc: RPCModel,
    aoi_lonlat: NDArrayf,
    alt_m: float,
    max_keypoints: int = FeaturesParams.max_keypoints,
    aoi_margin_px: float = FeaturesParams.aoi_margin_px,
) -> Keypoints:
    """:func:`detect_sift` restricted to the AOI footprint (:func:`aoi_mask`), the ``features:`` stage.

    :param aoi_lonlat: ``(n, 2)`` AOI polygon, lon/lat degrees. :param alt_m: its height, metres (ellipsoid).
    :param max_keypoints: keypoints kept (strongest). :param aoi_margin_px: dilation of the AOI footprint, pixels.
    """
    mask = aoi_mask(rpc, np.shape(image), aoi_lonlat, alt_m, aoi_margin_px)
    if not np.any(mask):
        log.warning("%s: the AOI does not project into the image; no keypoint", rpc.source)
    return detect_sift(image, mask=mask, max_keypoints=max_keypoints)
