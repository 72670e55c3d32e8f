"""The DSM of one RPC pair: tiling of image A, and per tile rectification, matching, triangulation.

Paper section 3.2.  The pair ``(A, B)`` is processed on the region of interest of image A (the part
of A over the AOI and B's footprint), split into tiles of at most ``tile_size_px``
(:func:`split_roi`).  Per tile (:func:`_tile_points`):

1. affine epipolar rectification from the RPCs (:mod:`stockvol.stereo.rectify`); SIFT matches between
   the rectified A tile and a B window widened by ``max_offset_px`` measure the residual row offset
   (the relative pointing error, which refined RPCs remove: tens of pixels with the delivered ones),
   which shifts B, and check the disparity range (:func:`~stockvol.stereo.rectify.search_range`);
2. semi-global matching both ways, left-right check, sub-pixel refinement
   (:mod:`stockvol.stereo.matching`);
3. the matches of the tile's core are triangulated with the two RPCs on a lattice of the rectified
   frame and disparity (:mod:`stockvol.stereo.triangulate`); points whose ray miss departs from
   the tile's median, or whose height lies outside the searched range, are dropped.

The points of all tiles are rasterised on the site grid (mean per cell, NaN = no data).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.camera import triangulate_rpc
from stockvol.grid import Grid
from stockvol.rpc import RPCModel
from stockvol.stereo.matching import match_rectified, rectified_sift, refine_disparity, sift_matches
from stockvol.stereo.params import StereoError, StereoParams
from stockvol.stereo.rectify import (
    Rectification,
    apply_affine,
    frame,
    rectify_affine,
    search_range,
    to_uint8,
    warp,
    with_row_offset,
)
from stockvol.stereo.triangulate import RectifiedLattice, rasterize_points

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TileInfo:
    """What happened on one tile.

    :ivar roi_a: ``(col0, row0, width, height)`` in A, pixels.
    :ivar disp_range_px: search range used, ``u_b - u_a`` rectified pixels (margins included).
    :ivar row_rms_px: affine rectification row error on RPC correspondences, pixels.
    :ivar row_offset_px: SIFT row correction applied to B, pixels.
    :ivar n_sift: SIFT matches consistent with the row offset (0 without SIFT correction).
    :ivar n_matched: pixels surviving the left-right check and speckle filter.
    :ivar n_points: triangulated points kept (ray miss and height range filters).
    """

    roi_a: tuple[float, float, float, float]
    disp_range_px: tuple[float, float]
    row_rms_px: float
    row_offset_px: float
    n_sift: int
    n_matched: int
    n_points: int


@dataclass(frozen=True)
class PairDSMInfo:
    """Summary of one pair DSM (JSON-able via :meth:`to_dict`).

    :ivar n_valid_cells: cells with at least one point.
    :ivar valid_fraction: ``n_valid_cells`` over the cells of the region of interest's footprint.
    :ivar n_points: triangulated points used.
    :ivar alt_range_m: height range given, metres.
    :ivar disp_range_px: overall ``(min, max)`` disparity searched (``u_b - u_a``), pixels.
    :ivar median_ray_miss_m: median distance between the two rays at the intersection, metres.
    :ivar seconds: wall time, seconds.
    :ivar tiles: per-tile details.
    :ivar flags: problems found (empty when all went well), e.g. ``"few_matches"``.
    """

    n_valid_cells: int
    valid_fraction: float
    n_points: int
    alt_range_m: tuple[float, float]
    disp_range_px: tuple[float, float]
    median_ray_miss_m: float
    seconds: float
    tiles: tuple[TileInfo, ...] = field(default_factory=tuple)
    flags: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, object]:
        return {
            "n_valid_cells": self.n_valid_cells, "valid_fraction": self.valid_fraction, "n_points": self.n_points,
            "alt_range_m": list(self.alt_range_m), "disp_range_px": list(self.disp_range_px),
            "median_ray_miss_m": self.median_ray_miss_m, "seconds": self.seconds, "flags": list(self.flags),
            "tiles": [t.__dict__ for t in self.tiles],
        }  # fmt: skip


def split_roi(roi: tuple[float, float, float, float], tile_size_px: int) -> list[tuple[int, int, int, int]]:
    """Split ``(col0, row0, width, height)`` into tiles of at most ``tile_size_px`` (integer pixels).

    >>> split_roi((0, 0, 1000, 400), 600)
    [(0, 0, 500, 400), (500, 0, 500, 400)]
    """
    c0, r0, w, h = (int(math.floor(roi[0])), int(math.floor(roi[1])), int(math.ceil(roi[2])), int(math.ceil(roi[3])))
    nx, ny = max(1, math.ceil(w / tile_size_px)), max(1, math.ceil(h / tile_size_px))
    xs = np.linspace(c0, c0 + w, nx + 1).round().astype(int)
    ys = np.linspace(r0, r0 + h, ny + 1).round().astype(int)
    return [(int(xs[i]), int(ys[j]), int(xs[i + 1] - xs[i]), int(ys[j + 1] - ys[j])) for j in range(ny) for i in range(nx)]

@dataclass(frozen=True)
class _Pair:
    """What every tile of a pair shares: images, RPCs, searched heights, the output's UTM zone, params."""

    img_a: NDArrayf
    img_b: NDArrayf
    rpc_a: RPCModel
    rpc_b: RPCModel
    alt_range_m: tuple[float, float]
    epsg: int
    params: StereoParams
    use_sift: bool


def _tile_rectification(pair: _Pair, roi: tuple[int, int, int, int]) -> tuple[Rectification, tuple[float, float], int]:
    """The tile's rectification, its disparity search range (``u_b - u_a``, no margin) and the
    number of SIFT matches that corrected them (0 without the SIFT check)."""
    p = pair.params
    rect = rectify_affine(pair.rpc_a, pair.rpc_b, roi, pair.alt_range_m)
    drange = rect.disp_range_px
    if not pair.use_sift:
        return rect, drange, 0
    # A on its frame, B on the frame widened by max_offset_px (pointing errors of tens of px)
    u0, v0, wu, hv = frame(rect, roi, p.margin_px)
    off_px = p.max_offset_px
    la, va = warp(pair.img_a, rect.h_a, (u0, v0), (hv, wu))
    ob = (u0 + math.floor(drange[0]) - off_px, v0 - off_px)
    sb = (hv + 2 * off_px, wu + math.ceil(drange[1]) - math.floor(drange[0]) + 2 * off_px)
    lb, vb = warp(pair.img_b, rect.h_b, ob, sb)
    disp_s, dv = rectified_sift(to_uint8(la, va), to_uint8(lb, vb), va, vb, (u0, v0), ob)
    n_sift = len(dv)
    if n_sift < 10:
        log.debug("tile %s: %d SIFT matches, RPC geometry kept", roi, n_sift)
        return rect, drange, n_sift
    off = float(np.median(dv))
    rect = with_row_offset(rect, off)
    drange = search_range(rect.disp_range_px, disp_s)
    log.debug("tile %s: SIFT row offset %.2f px, disparity %s -> %s (%d matches)", roi, off, rect.disp_range_px,
              drange, n_sift)  # fmt: skip
    return rect, drange, n_sift


def _tile_matches(
    pair: _Pair, roi: tuple[int, int, int, int], rect: Rectification, dmin: float, dmax: float
) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """Matches of the tile's core: ``(u, v, d)`` rectified pixel of A and disparity ``d = u_a - u_b``.

    SGBM's disparity is ``d' = (u_a - u_b) + dmax >= 0``: B is warped with ``u' = u_b - dmax``.
    """
    p = pair.params
    u0, v0, wu, hv = frame(rect, roi, p.margin_px)
    # SGBM needs a multiple of 16 disparities; the census matcher the range and one more at its end (its
    # sub-pixel fit rejects the range's ends): 15 % fewer disparities to aggregate on a skysat date
    span = math.ceil(dmax - dmin)
    num = span + 2 if p.matcher == "census_sgm" else int(16 * math.ceil(span / 16))
    shift = -dmax  # u_b -> u_b + shift puts every d' in [0, num)
    pad = num + 2
    origin = (u0 - pad, v0)
    shape = (hv, wu + 2 * pad)
    hb = rect.h_b.copy()
    hb[0, 2] += shift
    la, va = warp(pair.img_a, rect.h_a, origin, shape)
    lb, vb = warp(pair.img_b, hb, origin, shape)
    if p.matcher == "census_sgm":  # on the float images: the census needs no stretch
        from stockvol.stereo.census import census_sgm  # here: numba's start-up (~1 s) only for this matcher

        disp = census_sgm(la, lb, va, vb, num, p.p1, p.p2, lr_max_diff_px=p.lr_max_diff_px,
                          uniqueness_pct=p.uniqueness_pct, p2_edge_steps=p.sgm_p2_edge_steps,
                          median_px=p.census_median_px)
    else:
        disp = match_rectified(to_uint8(la, va), to_uint8(lb, vb), va, vb, num, p)
    if p.refine_iters > 0:
        disp = refine_disparity(la, lb, disp, vb, p.refine_window_px, p.refine_iters, smooth_px=p.refine_smooth_px,
                                guided_eps_px=p.refine_guided_eps_px, smooth_fit=p.refine_smooth_fit,
                                weighting=p.refine_weighting, model=p.refine_model,
                                interpolation=p.refine_interpolation)
    # keep the tile's core only (the margin and the padding are context for the matcher)
    from stockvol.stereo.match_kernels import core_matches  # numba: loaded by the stereo jobs only

    return core_matches(disp, origin, np.linalg.inv(rect.h_a), roi, disp.dtype.type(shift))  # d as numpy adds


def _tile_points(
    pair: _Pair, roi: tuple[int, int, int, int]
) -> tuple[tuple[NDArrayf, NDArrayf, NDArrayf], NDArrayf, TileInfo]:
    """Match and triangulate one tile: ``((x_m, y_m, h_m) (n,) each, UTM metres and height; miss_m (n,); info)``."""
    p = pair.params
    rect, drange, n_sift = _tile_rectification(pair, roi)
    dmin, dmax = drange[0] - p.disp_margin_px, drange[1] + p.disp_margin_px
    u, v, d = _tile_matches(pair, roi, rect, dmin, dmax)
    n_matched = len(u)

    def info(n_points: int) -> TileInfo:
        return TileInfo(roi, (dmin, dmax), rect.row_rms_px, rect.row_offset_px, n_sift, n_matched, n_points)

    if n_matched == 0:
        return (np.zeros(0), np.zeros(0), np.zeros(0)), np.zeros(0), info(0)
    # heights reachable by the searched range (the RPC range maps onto alt_range_m)
    slope = rect.disp_per_m if abs(rect.disp_per_m) > 1e-9 else 1e-9
    ext_m = max(rect.disp_range_px[0] - dmin, dmax - rect.disp_range_px[1], 0.0) / abs(slope) + 1.0
    alt_ok = (min(pair.alt_range_m) - ext_m, max(pair.alt_range_m) + ext_m)
    bounds = ((float(v.min()), float(v.max())), (float(u.min()), float(u.max())), (float(d.min()), float(d.max())))
    lattice = RectifiedLattice.build(pair.rpc_a, pair.rpc_b, np.linalg.inv(rect.h_a), np.linalg.inv(rect.h_b), bounds,
                                     p.ray_step_px, (alt_ok[0] - 10.0, alt_ok[1] + 10.0), pair.epsg)  # fmt: skip
    x, y, alt, miss = lattice.points(u, v, d)
    # the miss distance is systematic (the row offset applied to B when the RPCs are biased)
    keep = np.abs(miss - float(np.median(miss))) <= p.max_ray_miss_m
    keep &= (alt >= alt_ok[0]) & (alt <= alt_ok[1])
    return (x[keep], y[keep], alt[keep]), miss[keep], info(int(keep.sum()))


def _clip_roi(roi_a: tuple[float, float, float, float], shape: tuple[int, int]) -> tuple[float, float, float, float]:
    """``roi_a`` clipped to image A of ``shape = (rows, cols)``; :class:`StereoError` when too small."""
    rows_a, cols_a = shape
    c0, r0 = max(float(roi_a[0]), 0.0), max(float(roi_a[1]), 0.0)
    w, h = min(float(roi_a[0]) + roi_a[2], cols_a) - c0, min(float(roi_a[1]) + roi_a[3], rows_a) - r0
    if w < 16 or h < 16:
        raise StereoError(f"region of interest {roi_a} has no usable part in image A ({cols_a} x {rows_a})")
    return c0, r0, w, h


def pair_dsm(
    img_a: NDArrayf, img_b: NDArrayf, rpc_a: RPCModel, rpc_b: RPCModel, roi_a: tuple[float, float, float, float],
    alt_range_m: tuple[float, float], grid: Grid, params: StereoParams | None = None, refined_rpcs: bool = False,
) -> tuple[NDArrayf, PairDSMInfo]:  # fmt: skip
    """DSM of the pair ``(A, B)`` over ``roi_a``, on ``grid``.

    :param img_a: image A ``(rows, cols)`` (DN, any numeric dtype).
    :param img_b: image B.
    :param rpc_a: RPC of A (refined, in the pipeline).
    :param rpc_b: RPC of B.
    :param roi_a: ``(col0, row0, width, height)`` region of interest in A, pixels (corner convention).
    :param alt_range_m: ``(min, max)`` scene heights (e.g. the date's tie points), metres above the
        ellipsoid; widened by ``params.alt_margin_m`` on both sides; bounds the disparity search.
    :param grid: site-wide UTM grid of the output.
    :param params: :class:`~stockvol.stereo.params.StereoParams` (the defaults when ``None``).
    :param refined_rpcs: the RPCs come from the date's bundle adjustment: with
        ``params.sift_correction == "delivered"`` the tiles skip the SIFT row-offset check (the
        residual offsets are below 0.01 px after the adjustment, BENCHMARKS "Stereo").
    :returns: ``(dsm (grid.height, grid.width) float64, NaN = no data; info)``.
    :raises StereoError: when the ROI misses image A or the views are parallel.
    """
    t0 = time.perf_counter()
    p = params or StereoParams()
    c0, r0, w, h = _clip_roi(roi_a, img_a.shape)
    alts = (float(min(alt_range_m)) - p.alt_margin_m, float(max(alt_range_m)) + p.alt_margin_m)
    use_sift = p.sift_correction == "always" or (p.sift_correction == "delivered" and not refined_rpcs)
    pair = _Pair(img_a, img_b, rpc_a, rpc_b, alts, grid.epsg, p, use_sift)
    xyh_all, miss_all, tiles = [], [], []
    all_tiles = split_roi((c0, r0, w, h), p.tile_size_px)
    for k, tile in enumerate(all_tiles, start=1):
        xyh, miss, info = _tile_points(pair, tile)
        xyh_all.append(xyh)
        miss_all.append(miss)
        tiles.append(info)
        log.info("tile %d/%d %s: %d matched, %d points (%.0f s)", k, len(all_tiles), tile, info.n_matched,
                 info.n_points, time.perf_counter() - t0)  # progress in the rule's log
    x_m, y_m, h_m = (np.concatenate([xyh[k] for xyh in xyh_all]) for k in range(3))
    miss = np.concatenate(miss_all)
    dsm, _ = rasterize_points(x_m, y_m, h_m, grid, p.fill_empty_cells)
    n_valid = int(np.isfinite(dsm).sum())
    # footprint of the ROI on the grid (at the mean height) to normalise the valid count
    frac = n_valid / max(_roi_area_cells(rpc_a, (c0, r0, w, h), float(np.mean(alts)), grid), 1)
    flags = (["empty"] if n_valid == 0 else []) + (["few_matches"] if frac < p.min_valid_share else [])
    if "few_matches" in flags:
        log.warning("pair DSM has only %d valid cells (%.1f %% of the ROI footprint)", n_valid, 100 * frac)
    drng = (min(t.disp_range_px[0] for t in tiles), max(t.disp_range_px[1] for t in tiles))
    miss_med = float(np.median(miss)) if len(miss) else float("nan")
    info = PairDSMInfo(n_valid, float(frac), len(miss), alts, drng, miss_med, time.perf_counter() - t0,
                       tuple(tiles), tuple(flags))  # fmt: skip
    log.info("pair DSM: %d valid cells (%.1f %%), %d points, %.1f s", n_valid, 100 * frac, info.n_points, info.seconds)
    return dsm, info


def _roi_area_cells(rpc: RPCModel, roi: tuple[float, float, float, float], alt_m: float, grid: Grid) -> int:
    """Number of grid cells covered by the ground footprint of ``roi`` at ``alt_m`` (clipped to grid)."""
    c0, r0, w, h = roi
    t = np.linspace(0.0, 1.0, 9)
    cols = np.concatenate([c0 + w * t, np.full(9, c0 + w), c0 + w * t[::-1], np.full(9, c0)])
    rows = np.concatenate([np.full(9, r0), r0 + h * t, np.full(9, r0 + h), r0 + h * t[::-1]])
    lon, lat = rpc.localization(cols, rows, np.full(cols.shape, alt_m))
    x, y = geo.lonlat_to_utm(lon, lat, grid.epsg)
    gx, gy = grid.cell_centers()
    poly = np.stack([(x - grid.x0_m) / grid.gsd_m, (grid.y0_m - y) / grid.gsd_m], -1).astype(np.float32)
    mask = np.zeros(grid.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 1, shift=4)
    return int(mask.sum())


def alt_range_from_sift(
    img_a: NDArrayf, img_b: NDArrayf, rpc_a: RPCModel, rpc_b: RPCModel, roi_a: tuple[float, float, float, float],
    coarse_alt_range_m: tuple[float, float], percentiles: tuple[float, float] = (0.5, 99.5),
    max_ray_miss_m: float = 5.0,
) -> tuple[float, float]:  # fmt: skip
    """Scene height range from triangulated SIFT matches on the ROI (like s2p's ``"sift"`` method).

    Used where no tie points are available (the real-data test and bench); the pipeline passes the
    height range of the date's tie points instead.

    :param coarse_alt_range_m: a generous bracket (e.g. the RPC's height offset +- scale), metres.
    :returns: ``(min, max)`` heights, metres (percentiles of the matches' heights).
    :raises StereoError: when fewer than 10 consistent matches are found.
    """
    rect = rectify_affine(rpc_a, rpc_b, roi_a, coarse_alt_range_m)
    c0, r0, w, h = roi_a
    corners = np.array([[c0, r0], [c0 + w, r0], [c0, r0 + h], [c0 + w, r0 + h]], float)
    uv = apply_affine(rect.h_a, corners)
    u0, v0 = math.floor(uv[:, 0].min()), math.floor(uv[:, 1].min())
    dmin, dmax = rect.disp_range_px
    shape = (math.ceil(uv[:, 1].max()) - v0, math.ceil(uv[:, 0].max() - u0 + dmax - dmin))
    la, va = warp(img_a, rect.h_a, (u0 + min(dmin, 0), v0), shape)
    lb, vb = warp(img_b, rect.h_b, (u0 + min(dmin, 0), v0), shape)
    pa, pb = sift_matches(to_uint8(la, va), to_uint8(lb, vb), va, vb)
    if len(pa) < 10:
        raise StereoError(f"only {len(pa)} SIFT matches to estimate the height range")
    org = np.array([u0 + min(dmin, 0), v0])
    qa = apply_affine(np.linalg.inv(rect.h_a), pa + org)
    qb = apply_affine(np.linalg.inv(rect.h_b), pb + org)
    xyz, miss = triangulate_rpc([rpc_a, rpc_b], np.stack([qa[:, 0], qb[:, 0]], 1), np.stack([qa[:, 1], qb[:, 1]], 1),
                                coarse_alt_range_m)  # fmt: skip
    ok = miss <= max(max_ray_miss_m, 3 * float(np.median(miss)))
    if ok.sum() < 10:
        raise StereoError(f"only {int(ok.sum())} consistent SIFT matches to estimate the height range")
    alt = geo.ecef_to_lonlatalt(xyz[ok, 0], xyz[ok, 1], xyz[ok, 2])[2]
    lo, hi = np.percentile(alt, percentiles)
    return float(lo), float(hi)
