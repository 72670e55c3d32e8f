"""One DSM per date: merge of the pair DSMs and hole filling (paper section 3.2).

The pair DSMs of a date are registered by construction (refined RPCs), so they are merged by
the NaN-aware **mean** at each cell of the site grid; the **count** and the **standard
deviation** rasters come with it (the std is the inter-pair disagreement, the paper's Fig. 2c).
Pairs flagged by :func:`stockvol.stereo.pair_dsm` (too few matches, empty) are dropped.

Hole filling: a 5 x 5 median of the valid neighbours fills the cells of small holes, then
cubic interpolation (``scipy.interpolate.griddata``, Clough-Tocher, on the valid cells
bordering the holes) fills the rest of every hole up to ``max_hole_area_m2``.  Larger voids
(including the area outside the coverage) stay NaN; their area is reported.
"""

from __future__ import annotations

import concurrent.futures
import logging
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.interpolate
import scipy.ndimage

from stockvol import pairs, stereo
from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.grid import Grid
from stockvol.stereo import StereoParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MergeParams:
    """Parameters of the merge (config ``merge:``; the schema's defaults, checked by a test).

    :ivar max_hole_area_m2: holes of the merged DSM up to this area are filled (5 x 5 median, then
        cubic); larger voids stay NaN, square metres.
    """

    max_hole_area_m2: float = 400.0

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> MergeParams:
        """The params of the validated ``merge:`` config section (keys missing take the defaults)."""
        return cls(**dict(cfg))


@dataclass(frozen=True)
class MergedDSM:
    """The merge of a date's pair DSMs on the site grid.

    :ivar mean: ``(H, W)`` mean height, metres, NaN where no pair has data.
    :ivar count: ``(H, W)`` number of pairs with data (int).
    :ivar std: ``(H, W)`` population standard deviation of the pair heights, metres, NaN where
        ``count < 2``.
    :ivar used: indices of the pair DSMs that were merged.
    :ivar dropped: ``(index, reason)`` of the pair DSMs left out.
    """

    mean: NDArrayf
    count: NDArrayf
    std: NDArrayf
    used: tuple[int, ...]
    dropped: tuple[tuple[int, str], ...]


def merge_pair_dsms(
    dsms: list[NDArrayf], flags: list[tuple[str, ...]] | None = None, min_valid_cells: int = 1,
    pool: Executor | None = None, rows_per_band: int = 64,
) -> MergedDSM:  # fmt: skip
    """NaN-aware mean, count and std of pair DSMs on the same grid.

    The std is taken about the mean (a second pass over the pairs), not from the sum of squares: heights are
    ~1e3 m and their spread ~0.1 m.  Both passes run band by band (``rows_per_band`` rows, all the pairs'
    rows of a band while they are in the cache), the bands on ``pool``'s threads when given (numpy releases
    the GIL); each cell sums its pairs in the order given, so any band height and any number of threads give
    the same bits.

    :param dsms: pair DSMs, each ``(H, W)`` metres, NaN = no data.
    :param flags: per-pair flags (``PairDSMInfo.flags``); a pair with any flag is dropped.
    :param min_valid_cells: pairs with fewer valid cells are dropped too.
    :param pool: threads for the per-pair valid counts and for the bands; ``None``: this thread.
    :param rows_per_band: rows of a band.
    :returns: the merge; ``mean`` is all NaN when no pair remains.

    >>> a = np.array([[1.0, np.nan, 5.0]])
    >>> m = merge_pair_dsms([a, np.array([[3.0, 2.0, np.nan]])])
    >>> m.mean.tolist(), m.count.tolist(), np.nan_to_num(m.std, nan=-1.0).tolist()
    ([[2.0, 2.0, 5.0]], [[2, 1, 1]], [[1.0, -1.0, -1.0]])
    """
    if not dsms:
        raise ValueError("no pair DSM to merge")
    shape = np.shape(dsms[0])
    flags = flags or [()] * len(dsms)
    for i, d in enumerate(dsms):
        if np.shape(d) != shape:
            raise ValueError(f"pair DSM {i} has shape {np.shape(d)}, expected {shape}")
    n_valid = list((pool.map if pool is not None else map)(lambda d: int(np.count_nonzero(np.isfinite(d))), dsms))
    used, dropped = [], []
    for i, (n, f) in enumerate(zip(n_valid, flags)):
        if f:
            dropped.append((i, "flagged: " + ", ".join(f)))
        elif n < min_valid_cells:
            dropped.append((i, f"{n} valid cells < {min_valid_cells}"))
        else:
            used.append(i)
    for i, why in dropped:
        log.warning("pair DSM %d dropped from the merge (%s)", i, why)
    mean = np.empty(shape)
    count = np.empty(shape, np.int64)
    std = np.empty(shape)
    pair_dsms = [np.asarray(dsms[i], np.float64) for i in used]

    def band(r: int) -> None:
        rows = slice(r, r + max(1, rows_per_band))
        _merge_band([d[rows] for d in pair_dsms], mean[rows], count[rows], std[rows])

    list((pool.map if pool is not None else map)(band, range(0, shape[0], max(1, rows_per_band))))
    return MergedDSM(mean, count, std, tuple(used), tuple(dropped))


def _merge_band(pair_dsms: list[NDArrayf], mean: NDArrayf, count: NDArrayi, std: NDArrayf) -> None:
    """Mean, count and std of one band of the pair DSMs, written into ``mean``, ``count`` and ``std`` (views).

    Each cell sums its valid heights in the pairs' order, then the squared deviations from the mean (NaN
    taken as 0) in the same order; the invalid cells add nothing (the sums, from +0.0, are never -0.0,
    so skipping a +0.0 is the same as adding it).
    """
    total = np.zeros(mean.shape)
    count[...] = 0
    valid = []
    for d in pair_dsms:
        ok = np.isfinite(d)
        np.add(total, d, out=total, where=ok)
        count += ok
        valid.append(ok)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.divide(total, np.maximum(count, 1), out=mean)
        mean[count == 0] = np.nan
        centre = np.nan_to_num(mean)
        var = np.zeros(mean.shape)
        dev = np.empty(mean.shape)
        for d, ok in zip(pair_dsms, valid):
            np.subtract(d, centre, out=dev)
            np.multiply(dev, dev, out=dev)
            np.add(var, dev, out=var, where=ok)
        np.divide(var, np.maximum(count, 1), out=var)
        np.sqrt(var, out=std)
        std[count < 2] = np.nan


def inter_pair_std(merged: MergedDSM, min_count: int = 2) -> tuple[float, int]:
    """Median inter-pair std over the overlaps (cells seen by ``>= min_count`` pairs).

    :returns: ``(median std metres (NaN without overlap), number of overlap cells)``.
    """
    sel = (merged.count >= min_count) & np.isfinite(merged.std)
    n = int(np.count_nonzero(sel))
    # the median partitions the selection (a copy already) in place
    return (float(np.median(merged.std[sel], overwrite_input=True)) if n else float("nan")), n


@dataclass(frozen=True)
class FillInfo:
    """What the hole filling did.

    :ivar n_filled_median: cells filled by the 5 x 5 median.
    :ivar n_filled_cubic: cells filled by cubic interpolation.
    :ivar n_large_voids: NaN components left (too large, or not reachable by the interpolation).
    :ivar void_area_m2: area left NaN, square metres.
    :ivar max_void_area_m2: area of the largest void left, square metres.
    """

    n_filled_median: int
    n_filled_cubic: int
    n_large_voids: int
    void_area_m2: float
    max_void_area_m2: float


def fill_holes(
    dsm: NDArrayf, gsd_m: float, max_hole_area_m2: float, median_size: int = 5, min_median_support: int = 8
) -> tuple[NDArrayf, FillInfo]:
    """Fill the small holes of a DSM: 5 x 5 median of valid neighbours, then cubic interpolation.

    A hole is a 4-connected component of NaN cells with an area ``<= max_hole_area_m2``.  Its cells with at least ``min_median_support`` valid cells
    in their ``median_size`` window take the median of those; the others are interpolated
    cubically from the valid cells bordering the holes.

    :param dsm: ``(H, W)`` heights, metres, NaN = no data.
    :param gsd_m: cell size, metres.
    :returns: ``(filled copy, info)``.
    """
    out = np.array(dsm, dtype=np.float64, copy=True)
    nan = ~np.isfinite(out)
    cell_m2 = gsd_m * gsd_m
    if not nan.any() or nan.all():
        area = float(nan.sum() * cell_m2)
        return out, FillInfo(0, 0, int(nan.any()), area, area)
    lab, n = scipy.ndimage.label(nan)
    # the NaN cells' rows and columns (row-major); the holes' cells are these of the small components
    ni, nj = np.nonzero(nan)
    nan_lab = lab[ni, nj]
    sizes = np.bincount(nan_lab, minlength=n + 1)
    small = sizes * cell_m2 <= max_hole_area_m2
    small[0] = False
    in_hole = small[nan_lab]
    ii, jj = ni[in_hole], nj[in_hole]
    # 1. median of the valid neighbours
    r = median_size // 2
    pad = np.pad(out, r, constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(pad, (median_size, median_size))
    vals = win[ii, jj].reshape(len(ii), median_size * median_size)  # (no small hole: 0 rows, not an error)
    support = np.isfinite(vals).sum(axis=1)
    ok = support >= min_median_support
    n_med = int(ok.sum())
    if n_med:
        with np.errstate(all="ignore"):
            out[ii[ok], jj[ok]] = np.nanmedian(vals[ok], axis=1)
    # 2. cubic interpolation of what remains of the small holes, from their valid border ring
    rest = ~np.isfinite(out[ii, jj])
    ti, tj = ii[rest], jj[rest]
    n_cub = 0
    if len(ti):
        ring = _chebyshev_dilation(ti, tj, out.shape, 2) & np.isfinite(out)
        ri, rj = np.nonzero(ring)
        if len(ri) >= 4:
            z = scipy.interpolate.griddata((ri, rj), out[ri, rj], (ti, tj), method="cubic")
            good = np.isfinite(z)
            out[ti[good], tj[good]] = z[good]
            n_cub = int(good.sum())
    # the voids left: the large components whole, and the pieces of the small ones neither step reached (NaN
    # components are not 4-adjacent, so the pieces of one small hole cannot touch another component's cells)
    large = sizes[1:][~small[1:]]
    still = ~np.isfinite(out[ti, tj])
    piece_sizes = np.zeros(0, np.int64)
    if still.any():
        pieces = np.zeros(out.shape, bool)
        pieces[ti[still], tj[still]] = True
        piece_lab, n_pieces = scipy.ndimage.label(pieces)
        piece_sizes = np.bincount(piece_lab[ti[still], tj[still]], minlength=n_pieces + 1)[1:]
    void_sizes = np.concatenate([large, piece_sizes])
    n2 = len(void_sizes)
    info = FillInfo(n_med, n_cub, int(n2), float(void_sizes.sum() * cell_m2),
                    float(void_sizes.max() * cell_m2) if n2 else 0.0)  # fmt: skip
    log.info("hole filling: %d cells by median, %d by cubic interpolation; %d voids left (%.0f m2)",
             n_med, n_cub, n2, info.void_area_m2)  # fmt: skip
    return out, info


def _chebyshev_dilation(rows: NDArrayi, cols: NDArrayi, shape: tuple[int, int], radius: int) -> NDArrayb:
    """``shape`` boolean mask of the cells within ``radius`` cells (Chebyshev: a square) of the given cells.

    The same cells as ``scipy.ndimage.binary_dilation`` of their mask by a 3 x 3 square, ``radius`` times, at the
    cost of the given cells instead of the whole grid.

    >>> _chebyshev_dilation(np.array([0]), np.array([1]), (3, 4), 1).astype(int).tolist()
    [[1, 1, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0]]
    """
    mask = np.zeros(shape, bool)
    for di in range(-radius, radius + 1):
        r = rows + di
        for dj in range(-radius, radius + 1):
            c = cols + dj
            inside = (r >= 0) & (r < shape[0]) & (c >= 0) & (c < shape[1])
            mask[r[inside], c[inside]] = True
    return mask


@dataclass(frozen=True)
class DateDSMInfo:
    """Summary of a date's merged DSM (JSON-able via :meth:`to_dict`).

    :ivar n_pairs: pair DSMs given.
    :ivar used: indices of the merged ones.
    :ivar dropped: ``(index, reason)`` of the dropped ones.
    :ivar n_valid_cells: valid cells of the merged DSM before filling.
    :ivar n_valid_filled: valid cells after filling.
    :ivar inter_pair_std_m: median inter-pair std over overlaps, metres (NaN if none).
    :ivar n_overlap_cells: cells seen by at least two pairs.
    :ivar fill: what the hole filling did.
    :ivar flag: empty when the date has a DSM, otherwise why not.
    """

    n_pairs: int
    used: tuple[int, ...]
    dropped: tuple[tuple[int, str], ...]
    n_valid_cells: int
    n_valid_filled: int
    inter_pair_std_m: float
    n_overlap_cells: int
    fill: FillInfo | None
    flag: str

    def to_dict(self) -> dict[str, object]:
        return {"n_pairs": self.n_pairs, "used": list(self.used), "dropped": [list(d) for d in self.dropped],
                "n_valid_cells": self.n_valid_cells, "n_valid_filled": self.n_valid_filled,
                "inter_pair_std_m": self.inter_pair_std_m, "n_overlap_cells": self.n_overlap_cells,
                "fill": None if self.fill is None else self.fill.__dict__, "flag": self.flag}  # fmt: skip


def date_dsm(
    dsms: list[NDArrayf],
    flags: list[tuple[str, ...]] | None,
    gsd_m: float,
    params: MergeParams | None = None,
    min_valid_cells: int = 1,
    pool: Executor | None = None,
) -> tuple[MergedDSM | None, NDArrayf | None, DateDSMInfo]:
    """Merge, measure and fill one date.

    :param dsms: the pair DSMs, ``(H, W)`` metres, NaN = no data.
    :param flags: their ``PairDSMInfo.flags`` (a flagged pair is dropped), or ``None``.
    :param gsd_m: cell size, metres.
    :param params: :class:`MergeParams` (the defaults when ``None``).
    :param pool: threads for the merge (:func:`merge_pair_dsms`; the same bits on any number), the inter-pair
        std beside the hole filling; ``None``: this thread.

    :returns: ``(merge or None, filled DSM or None, info)``; ``None`` and a ``flag`` when no
        usable pair DSM remains (no pair, all flagged, all empty).
    """
    if not dsms:
        info = DateDSMInfo(0, (), (), 0, 0, float("nan"), 0, None, "no pair DSM for this date")
        log.warning("date DSM: %s", info.flag)
        return None, None, info
    merged = merge_pair_dsms(dsms, flags, min_valid_cells, pool)
    n_valid = int(np.count_nonzero(np.isfinite(merged.mean)))
    if not merged.used or n_valid == 0:
        info = DateDSMInfo(len(dsms), merged.used, merged.dropped, 0, 0, float("nan"), 0, None,
                           "no usable pair DSM (all dropped or empty)")  # fmt: skip
        log.warning("date DSM: %s", info.flag)
        return merged, None, info
    overlap = pool.submit(inter_pair_std, merged) if pool is not None else None  # beside the filling
    filled, fill = fill_holes(merged.mean, gsd_m, (params or MergeParams()).max_hole_area_m2)
    std, n_ov = overlap.result() if overlap is not None else inter_pair_std(merged)
    info = DateDSMInfo(len(dsms), merged.used, merged.dropped, n_valid, int(np.count_nonzero(np.isfinite(filled))),
                       std, n_ov, fill, "")  # fmt: skip
    return merged, filled, info


@dataclass(frozen=True)
class DateStereoResult:
    """Everything :func:`stereo_date` produced for one date.

    :ivar selection: the pair selection.
    :ivar pair_dsms: ``pair name -> (H, W)`` DSM of each kept pair, metres.
    :ivar pair_infos: ``pair name -> PairDSMInfo``.
    :ivar merged: the merge (``None`` when no pair DSM).
    :ivar filled: the hole-filled DSM (``None`` when the date has no DSM).
    :ivar info: the date summary.
    """

    selection: pairs.PairSelection
    pair_dsms: dict[str, NDArrayf]
    pair_infos: dict[str, stereo.PairDSMInfo]
    merged: MergedDSM | None
    filled: NDArrayf | None
    info: DateDSMInfo


def stereo_date(
    images: dict[str, NDArrayf], scenes: list[pairs.Scene], aoi_lonlat: NDArrayf, ground_alt_m: float,
    alt_range_m: tuple[float, float], grid: Grid, params: StereoParams | None = None,
    merge_params: MergeParams | None = None, min_angle_deg: float = 5.0, max_angle_deg: float = 35.0,
    min_overlap_m: float = 200.0, n_workers: int = 1, refined_rpcs: bool = False, max_pairs: int = 0,
) -> DateStereoResult:  # fmt: skip
    """Pair selection, every pair DSM and the merge of one date, in memory (bench and tests).

    :param images: ``scene name -> image`` arrays.
    :param scenes: :class:`stockvol.pairs.Scene` of the date (RPCs refined or not).
    :param aoi_lonlat: ``(n, 2)`` AOI polygon, degrees.
    :param ground_alt_m: ground height for the footprints, metres.
    :param alt_range_m: scene heights bounding the disparity search, metres (ellipsoid).
    :param grid: the site :class:`~stockvol.grid.Grid`.
    :param min_angle_deg, max_angle_deg, min_overlap_m: pair selection thresholds (degrees, metres).
    :param max_pairs: at most this many pairs, the most informative (:func:`stockvol.pairs.select_pairs`);
        0 (the default here) every pair passing the thresholds.
    :param n_workers: pairs processed concurrently (threads).
    :param params: the stereo :class:`~stockvol.stereo.StereoParams` of every pair.
    :param merge_params: the :class:`MergeParams` of the merge.
    :param refined_rpcs: the scenes' RPCs are the bundle's (see :func:`stockvol.stereo.pair_dsm`).
    """
    sel = pairs.select_pairs(scenes, aoi_lonlat, ground_alt_m, min_angle_deg, max_angle_deg, min_overlap_m, max_pairs)
    by_name = {s.name: s for s in scenes}

    def one(p: pairs.PairCandidate) -> tuple[NDArrayf, stereo.PairDSMInfo] | None:
        sa, sb = by_name[p.a], by_name[p.b]
        roi = pairs.roi_in_image(sa.rpc, np.array(p.polygon_lonlat), alt_range_m, sa.width, sa.height)
        try:
            return stereo.pair_dsm(images[p.a], images[p.b], sa.rpc, sb.rpc, roi, alt_range_m, grid, params, refined_rpcs)
        except stereo.StereoError as exc:
            log.warning("pair %s: %s", p.name, exc)
            return None

    # OpenCV and the large numpy operations release the GIL: threads share the images
    with concurrent.futures.ThreadPoolExecutor(max(int(n_workers), 1)) as pool:
        results = list(pool.map(one, sel.kept))
    dsms, infos = {}, {}
    for p, r in zip(sel.kept, results):
        if r is not None:
            dsms[p.name], infos[p.name] = r
    names = list(dsms)
    merged, filled, info = date_dsm([dsms[n] for n in names], [infos[n].flags for n in names], grid.gsd_m,
                                    merge_params)  # fmt: skip
    return DateStereoResult(sel, dsms, infos, merged, filled, info)
