"""The series: DTMs, dynamic mask, piles of every date with their neighbours' evidence, flags, the table."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.grid import Grid
from stockvol.piles import (
    PILE,
    ShapeParams,
)
from stockvol.stats import robust_std
from stockvol.volume.dtm import estimate_dtm
from stockvol.volume.mask import DynamicMask, dynamic_mask, static_walls, steeper_than, without_machinery
from stockvol.volume.measure import Neighbour, PileParams, measure_volume
from stockvol.volume.records import DateVolume

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DateQA:
    """Per-date quality figures written by the earlier stages (NaN / 0 when unknown).

    :ivar n_scenes: scenes of the date. :ivar n_pairs: stereo pairs merged.
    :ivar ba_rms_px: bundle-adjustment reprojection RMS, pixels.
    :ivar inter_pair_std_m: median per-cell std of the pair DSMs' heights, metres.
    """

    n_scenes: int = 0
    n_pairs: int = 0
    ba_rms_px: float = float("nan")
    inter_pair_std_m: float = float("nan")
    flags: tuple[str, ...] = ()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DateQA:
        """Tolerant reader: missing keys (or JSON nulls) keep their defaults; ``flag``/``flags`` are kept."""

        def num(key: str) -> float:
            v = d.get(key)
            return float(v) if v is not None else math.nan

        raw = d.get("flags") or []
        flags = [raw] if isinstance(raw, str) else list(raw)
        if d.get("flag"):
            flags.append(str(d["flag"]))
        return cls(int(d.get("n_scenes") or 0), int(d.get("n_pairs") or 0), num("ba_rms_px"), num("inter_pair_std_m"),
                   tuple(f for f in flags if f))  # fmt: skip


@dataclass(frozen=True)
class VolumeRow:
    """One row of ``volumes.csv`` (:data:`VOLUME_COLUMNS` order); volumes m^3, areas m^2."""

    date: str
    volume_m3: float
    uncertainty_m3: float
    area_m2: float
    n_scenes: int
    n_pairs: int
    coverage_pct: float
    ba_rms_px: float
    inter_pair_std_m: float
    shift_x_m: float
    shift_y_m: float
    shift_z_m: float
    flags: tuple[str, ...]
    volume_strict_m3: float
    n_piles: int
    noise_m: float
    uncertain_m3: float = math.nan
    left_out_m3: float = math.nan

    def values(self) -> list[Any]:
        return [";".join(self.flags) if k == "flags" else getattr(self, k) for k in VOLUME_COLUMNS]


VOLUME_COLUMNS = ("date", "volume_m3", "uncertainty_m3", "area_m2", "n_scenes", "n_pairs", "coverage_pct", "ba_rms_px",
                  "inter_pair_std_m", "shift_x_m", "shift_y_m", "shift_z_m", "flags", "volume_strict_m3", "n_piles",
                  "noise_m", "uncertain_m3", "left_out_m3")  # fmt: skip


@dataclass(frozen=True)
class SeriesResult:
    """Volumes of a whole series.

    :ivar dates: ``(T,)`` ISO dates. :ivar rows: the table. :ivar mask: the dynamic mask.
    :ivar volumes: per-date :class:`DateVolume` (piles carry stable ``track_id``).
    """

    dates: tuple[str, ...]
    rows: tuple[VolumeRow, ...]
    mask: DynamicMask
    volumes: tuple[DateVolume, ...]


def track_piles(label_maps: list[NDArrayi], min_overlap: float = 0.3) -> list[dict[int, int]]:
    """Stable pile ids across dates by footprint overlap.

    Each date's pile is matched, greedily by overlap area, to the track whose last seen footprint it
    overlaps most (overlap >= ``min_overlap`` x the smaller area); unmatched piles start new tracks.
    A split keeps the id on its largest overlap; a merge takes the id of its largest parent.

    :param label_maps: ``(H, W)`` int label rasters (0 = background), one per date.
    :returns: per date, ``{label: track_id}`` (ids from 1).
    """
    if not label_maps:
        return []
    last = np.zeros(label_maps[0].size, np.int32)  # last seen footprint of every track, flat
    next_id = 1
    out: list[dict[int, int]] = []
    for lab in label_maps:  # (on the labelled cells and the tracks' cells only: a few % of the grid)
        at = np.flatnonzero(lab)
        lab_at = lab.reshape(-1)[at]
        n = int(lab_at.max()) if at.size else 0
        on = np.flatnonzero(last)
        n_trk = int(last[on].max()) + 1 if on.size else 1
        mapping: dict[int, int] = {}
        area_cur = np.bincount(lab_at, minlength=n + 1)
        last_at = last[at]
        both = last_at > 0
        if n and both.any():
            code = lab_at[both].astype(np.int64) * n_trk + last_at[both]
            pairs, counts = np.unique(code, return_counts=True)
            cur, trk = pairs // n_trk, pairs % n_trk
            area_trk = np.bincount(last[on], minlength=n_trk)
            used: set[int] = set()
            for k in np.argsort(-counts):
                c, t = int(cur[k]), int(trk[k])
                if c in mapping or t in used:
                    continue
                if counts[k] >= min_overlap * min(area_cur[c], area_trk[t]):
                    mapping[c] = t
                    used.add(t)
        for c in range(1, n + 1):
            if c not in mapping:
                mapping[c] = next_id
                next_id += 1
            else:
                next_id = max(next_id, mapping[c] + 1)
        if n:
            lut = np.zeros(n + 1, np.int32)
            for c, t in mapping.items():
                lut[c] = t
            # tracks seen now replace their old footprint
            seen = np.zeros(max(n_trk - 1, int(lut.max())) + 1, bool)
            seen[lut[np.flatnonzero(area_cur)]] = True
            seen[0] = False
            last[on[seen[last[on]]]] = 0
            last[at] = lut[lab_at]
        out.append(mapping)
    return out


@dataclass(frozen=True)
class SeriesParams:
    """Series-level parameters (config ``volume:`` keys; see the schema). Heights in metres, shares 0-1."""

    dtm_method: str = "plane"
    dtm_percentile: float = 25.0
    std_threshold_m: float | None = None
    min_coverage_pct: float = 50.0
    mask_dilate_m: float = 5.0
    band_ratio_tol: float = 0.05
    jump_share: float = 0.10
    uncertain_share: float = 0.01
    min_pair_sigmas: float = 2.0
    piles: PileParams = PileParams()


def _usable(qa: DateQA | None, coverage_pct: float, date: str = "") -> bool:
    """A date takes part in the series unless an earlier stage said ``unusable`` or it has no DSM (logged)."""
    ok = coverage_pct > 0.0 and not (qa is not None and "unusable" in qa.flags)
    if not ok:
        log.warning("%s: unusable (%s): left out of the series", date,
                    "no DSM" if coverage_pct == 0 else "flagged by an earlier stage")  # fmt: skip
    return ok


def _neighbours(t: int, usable: list[bool]) -> tuple[int, ...]:
    """The nearest usable date before and after ``t``."""
    before = [k for k in range(t - 1, -1, -1) if usable[k]][:1]
    after = [k for k in range(t + 1, len(usable)) if usable[k]][:1]
    return tuple(before + after)


def series_flags(dates: list[str] | tuple[str, ...], vols: list[DateVolume | None], band_m3: NDArrayf,
                 p: SeriesParams) -> list[list[str]]:  # fmt: skip
    """Per-date flags of the volume series (README, "Flags"); ``None`` volumes are unusable dates.

    * ``kept_vs_band``: the counted volume over the band volume of the footprints counted on any
      date (``band_m3``) departs from the series' median ratio by more than ``band_ratio_tol`` (or
      3 robust std): stock counted on other dates was left out here, or something else was taken in.
    * ``volume_jump``: the volume moves by more than ``jump_share`` against both neighbours, the same
      way, while the band volume of those footprints does not move with it.
    * ``uncertain_classes``: components whose class is uncertain hold ``uncertain_share`` or more of the volume.
    * ``zero_volume``: nothing counted while a neighbour holds stock.
    """
    n = len(dates)
    out: list[list[str]] = [[] for _ in range(n)]
    ok = [v is not None for v in vols]
    vol = np.array([v.volume_m3 if v is not None else np.nan for v in vols])
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(band_m3 > 0, vol / band_m3, np.nan)
    fin = np.isfinite(ratio) & np.array(ok)
    if fin.sum() >= 2:
        med = float(np.median(ratio[fin]))
        tol = max(p.band_ratio_tol * med, 3.0 * robust_std(ratio[fin], 0.0))
        for t in np.nonzero(fin)[0]:
            if abs(ratio[t] - med) > tol:
                out[t].append("kept_vs_band")
                log.warning("%s: counted volume / band volume %.3f against %.3f on the series: flagged kept_vs_band",
                            dates[t], ratio[t], med)  # fmt: skip
    for t in range(n):
        v = vols[t]
        if v is None:
            continue
        nb = _neighbours(t, ok)
        if v.volume_m3 > 0 and v.uncertain_m3 >= p.uncertain_share * v.volume_m3:
            out[t].append("uncertain_classes")
        if v.volume_m3 == 0 and any(vol[k] > 0 for k in nb):
            out[t].append("zero_volume")
            log.warning("%s: no stock counted while a neighbouring date holds some: flagged zero_volume", dates[t])
        if len(nb) == 2 and all(vol[k] > 0 and band_m3[k] > 0 for k in nb) and band_m3[t] > 0:
            dv = [v.volume_m3 / vol[k] - 1.0 for k in nb]
            db = [band_m3[t] / band_m3[k] - 1.0 for k in nb]
            if (all(d > p.jump_share for d in dv) or all(d < -p.jump_share for d in dv)) and all(
                    abs(a - b) > p.jump_share for a, b in zip(dv, db)):  # fmt: skip
                out[t].append("volume_jump")
                log.warning("%s: volume %+.0f %% / %+.0f %% against its neighbours, band volume %+.0f %% / %+.0f %%: "
                            "flagged volume_jump", dates[t], 100 * dv[0], 100 * dv[1], 100 * db[0], 100 * db[1])  # fmt: skip
    return out


def volume_series(dsms: NDArrayf, dates: list[str] | tuple[str, ...], gsd_m: float = 1.0,
                  origin_xy_m: tuple[float, float] = (0.0, 0.0), qa: list[DateQA] | None = None,
                  shifts: list[Any] | None = None, params: SeriesParams = SeriesParams(), workers: int = 1,
                  aoi: NDArrayb | None = None, pair_std_m: NDArrayf | None = None) -> SeriesResult:  # fmt: skip
    """Dynamic mask, DTMs, piles and volumes of a series of aligned DSMs.

    A date is unusable -- a flagged row with unknown (NaN) volumes that takes no part in the dynamic
    mask or in its neighbours' evidence -- when an earlier stage flagged it ``unusable`` or it has no
    DSM.  A usable date below ``min_coverage_pct`` valid cells is flagged ``mostly_void`` and left out
    of the std (its volume is still computed, from what it has); a series with fewer than two usable
    dates gets the whole-AOI mask and every date is flagged ``whole_aoi_mask``.  After a first pass,
    each date whose candidates were rejected or in doubt is measured again with its neighbours'
    evidence (:func:`measure_volume`'s ``neighbours``), then the series flags (:func:`series_flags`).

    :param dsms: ``(T, H, W)`` aligned DSMs on the site grid, metres, NaN = void. :param dates: ``(T,)`` ISO dates.
    :param gsd_m: cell size, metres. :param origin_xy_m: UTM top-left corner of the grid.
    :param qa: per-date :class:`DateQA`; :param shifts: per-date :class:`~stockvol.align.AlignResult` (``None``: unknown).
    :param params: the :class:`SeriesParams`. :param workers: dates run at once (threads; the kernels release the GIL).
    :param aoi: ``(H, W)`` bool AOI cells (``None`` = the whole grid): coverage is measured and piles
        are counted inside it.
    :param pair_std_m: ``(T, H, W)`` each date's per-cell inter-pair std of its merged heights on the aligned
        grid, metres (NaN = none), or ``None``: change must exceed ``min_pair_sigmas`` times their mean
        (:func:`~stockvol.volume.mask.dynamic_mask`), and an unchanged component counted on its shape whose
        pairs disagree beyond ``max_pair_std_ratio`` times the date's changing piles is left out (:func:`measure_volume`).
    :returns: the :class:`SeriesResult`.
    """
    from concurrent.futures import ThreadPoolExecutor

    p = params
    dsms = np.asarray(dsms)
    if dsms.ndim != 3 or dsms.shape[0] != len(dates):
        raise ValueError(f"dsms {dsms.shape} does not match {len(dates)} dates")
    n_t, aoi = len(dates), (np.ones(dsms.shape[1:], bool) if aoi is None else np.asarray(aoi, bool))
    coverage = np.array([100.0 * float(np.isfinite(d[aoi]).mean()) if aoi.any() else 0.0 for d in dsms])
    usable = [_usable(qa[t] if qa is not None else None, float(coverage[t]), dates[t]) for t in range(n_t)]
    use = [t for t in range(n_t) if usable[t]]
    pool = ThreadPoolExecutor(max(1, workers))
    try:
        dtms, dm, no_dtm = _dtms_and_mask(pool, dsms, use, np.where(usable, coverage, 0.0), gsd_m, p, pair_std_m)
        for t, why in no_dtm.items():
            usable[t] = False
            log.error("%s: no DTM could be built (%s): the date is unusable, the other dates are measured", dates[t], why)
        static_h = _median_heights(dsms, dtms, use, pool) if len(use) > 1 else None

        def vol_of(t: int, neighbours: tuple[Neighbour, ...] = ()) -> DateVolume:
            ps = pair_std_m[t] if pair_std_m is not None else None
            return measure_volume(dsms[t], dtms[t], dm.mask, gsd_m, origin_xy_m, p.piles, aoi, neighbours, static_h, ps)

        vols: list[DateVolume | None] = [None] * n_t
        for t, v in zip(use, pool.map(vol_of, use)):
            vols[t] = v

        def revisit(t: int) -> DateVolume:
            nb = tuple(Neighbour(dates[k], vols[k].confident, vols[k].heights_m, vols[k].labels > 0)
                       for k in _neighbours(t, usable))  # fmt: skip
            return vol_of(t, nb)

        redo = [t for t in use if len(use) > 1 and _could_change(vols[t], [vols[k] for k in _neighbours(t, usable)])]
        for t, v in zip(redo, list(pool.map(revisit, redo))):
            changed = sum(a.counted != b.counted or a.cls != b.cls for a, b in zip(v.candidates, vols[t].candidates))
            if changed:
                log.info("%s: %d component(s) decided again with the neighbouring dates' evidence", dates[t], changed)
            vols[t] = v
    finally:
        pool.shutdown()
    flags_series = series_flags(dates, vols, _band_volumes(dsms, dtms, vols, aoi, use, gsd_m, p.piles), p)
    label_maps = [v.labels if v is not None else np.zeros(dsms.shape[1:], np.int32) for v in vols]
    tracks = track_piles(label_maps)
    empty = _empty_volume(dsms.shape[1:])
    final = [replace(v if v is not None else empty, piles=tuple(replace(pl, track_id=tr[pl.label])
                                                                for pl in (v.piles if v is not None else ())))
             for v, tr in zip(vols, tracks)]  # fmt: skip
    rows = []
    for t, date in enumerate(dates):
        q = qa[t] if qa is not None and qa[t] is not None else DateQA()
        flags = list(q.flags)
        if not usable[t]:
            flags += [] if "unusable" in flags else ["unusable"]
            if coverage[t] == 0.0:
                flags.append("no_dsm")
            elif t in no_dtm:
                flags.append("no_dtm")
        elif coverage[t] < p.min_coverage_pct:
            flags.append("mostly_void")
            log.warning("%s: only %.0f%% of the DSM is valid: flagged, left out of the std", date, coverage[t])
        if "whole_aoi_fallback" in dm.flags:
            flags.append("whole_aoi_mask")
        sh = shifts[t] if shifts is not None else None
        rows.append(_row(date, final[t], usable[t], q, sh, float(coverage[t]), flags + flags_series[t]))
    return SeriesResult(tuple(dates), tuple(rows), dm, tuple(final))


def _dtms_and_mask(pool: Any, dsms: NDArrayf, use: list[int], coverage_pct: NDArrayf, gsd_m: float,
                   p: SeriesParams, pair_std_m: NDArrayf | None = None) -> tuple[list[NDArrayf | None], DynamicMask, dict[int, str]]:  # fmt: skip
    """Each usable date's DTM (``None`` for the others) and the dynamic mask, the dates run on ``pool``.

    A date whose DTM cannot be built (no ground cells) is removed from ``use``, with the reason in the
    third value (``{date index: reason}``)."""
    dtms: list[NDArrayf | None] = [None] * len(dsms)
    failed: dict[int, str] = {}

    def dtm_of(t: int) -> NDArrayf | None:
        try:
            return estimate_dtm(dsms[t], gsd_m, p.dtm_method, p.dtm_percentile, blur_m=p.piles.shape.dsm_blur_m)
        except ValueError as exc:  # no ground to build it from: this date only is lost
            failed[t] = f"{exc} (dtm {p.dtm_method})"
            return None

    for t, d in zip(list(use), pool.map(dtm_of, list(use))):
        dtms[t] = d
        if d is None:
            use.remove(t)
    # moving machinery is change too, but not stock: it stays out of the std over time
    still = np.full(dsms.shape, np.nan, np.float32)
    for t, s in zip(use, pool.map(lambda t: without_machinery(dsms[t], dtms[t], gsd_m, p.piles.max_height_m), use)):
        still[t] = s
    # so do the walls of what stands all series long (mask.static_walls): steeper than any granular surface
    sh = p.piles.shape
    steep_or_void, n_valid = np.ones(dsms.shape[1:], bool), np.zeros(dsms.shape[1:], np.int16)

    def wall_evidence(t: int) -> tuple[NDArrayb, NDArrayb]:
        ok = np.isfinite(dsms[t])
        return steeper_than(dsms[t], gsd_m, p.piles.envelope_slope_deg, sh.smooth_m) | ~ok, ok

    for st, ok in pool.map(wall_evidence, use):
        steep_or_void &= st
        n_valid += ok
    still[:, static_walls(steep_or_void, n_valid, gsd_m, sh.dsm_blur_m)] = np.nan
    pair_mean = None
    if pair_std_m is not None:  # the used dates' mean inter-pair std (0 where none has one: no constraint)
        total, count = np.zeros(dsms.shape[1:], np.float64), np.zeros(dsms.shape[1:], np.int16)
        for t in use:
            ok = np.isfinite(pair_std_m[t])
            total += np.where(ok, pair_std_m[t], 0.0)
            count += ok
        pair_mean = (total / np.maximum(count, 1)).astype(np.float32)
    dm = dynamic_mask(still, coverage_pct, gsd_m, p.std_threshold_m, p.min_coverage_pct, dilate_m=p.mask_dilate_m,
                      pool=pool, pair_std_m=pair_mean, min_pair_sigmas=p.min_pair_sigmas)  # fmt: skip
    return dtms, dm, failed


def _row(
    date: str, v: DateVolume, usable: bool, q: DateQA, sh: Any, coverage_pct: float, flags: list[str]
) -> VolumeRow:
    """The table row of one date (NaN volumes when unusable); ``sh``: its alignment (or ``None``)."""
    nan = math.nan
    if sh is not None:
        flags = flags + [f if f.startswith("align_") else f"align_{f}" for f in sh.flags]
    if usable:
        vals = (v.volume_m3, v.uncertainty_m3, v.area_m2, v.volume_strict_m3, v.uncertain_m3,
                sum(c.volume_m3 for c in v.candidates if not c.counted))  # fmt: skip
    else:
        vals = (nan, nan, nan, nan, nan, nan)
    return VolumeRow(date, vals[0], vals[1], vals[2], q.n_scenes, q.n_pairs, coverage_pct, q.ba_rms_px,
                     q.inter_pair_std_m, sh.dx_m if sh else nan, sh.dy_m if sh else nan, sh.dz_m if sh else nan,
                     tuple(dict.fromkeys(flags)), vals[3], len(v.piles), v.noise_m, vals[4], vals[5])  # fmt: skip


def _could_change(v: DateVolume, neighbours: list[DateVolume]) -> bool:
    """Some candidate of ``v`` in doubt or rejected lies mostly on a neighbour's counted cells."""
    if v.candidate_labels is None or all(c.cls == PILE for c in v.candidates):
        return False
    size = np.bincount(v.candidate_labels.ravel(), minlength=len(v.candidates) + 1)
    for nb in neighbours:
        on = np.bincount(v.candidate_labels[nb.labels > 0], minlength=len(v.candidates) + 1)
        if any(c.cls != PILE and on[c.label] >= 0.5 * size[c.label] for c in v.candidates):
            return True
    return False


def _band_volumes(dsms: NDArrayf, dtms: list[NDArrayf | None], vols: list[DateVolume | None], aoi: NDArrayb,
                  use: list[int], gsd_m: float, p: PileParams) -> NDArrayf:  # fmt: skip
    """``(T,)`` band volume (3-30 m cells) of every footprint counted on some date, m^3: the
    classification-free reference of the flags (0 on the unusable dates)."""
    ever = np.zeros(dsms.shape[1:], bool)
    for v in vols:
        if v is not None:
            ever |= v.labels > 0
    ever &= aoi
    band_m3 = np.zeros(len(dsms))
    for t in use:
        h = dsms[t] - dtms[t]
        sel = ever & np.isfinite(h) & (h >= p.min_height_m) & (h <= p.max_height_m)
        band_m3[t] = float(np.sum(h[sel], dtype=np.float64)) * gsd_m * gsd_m
    return band_m3


def _median_heights(dsms: NDArrayf, dtms: list[NDArrayf | None], use: list[int], pool: Any = None,
                    rows_per_band: int = 16) -> NDArrayf:  # fmt: skip
    """``(H, W)`` per-cell median over the dates ``use`` of the heights above their DTMs (NaN: never valid).

    Where nothing changed it is the same surface measured ``len(use)`` times, with less noise than any
    one date; machinery present on a minority of the dates drops out.  (A sort along the dates, NaNs
    last, and the middle of the valid ones: the same as ``np.nanmedian``, several times faster; by bands
    of ``rows_per_band`` rows, on ``pool`` when given.)

    >>> d = np.array([[[1.0]], [[np.nan]], [[3.0]], [[10.0]]], np.float32)
    >>> float(_median_heights(d, [np.zeros((1, 1), np.float32)] * 4, [0, 1, 2, 3])[0, 0])
    3.0
    """

    def band(r: int) -> NDArrayf:
        rows = slice(r, r + rows_per_band)
        # the dates on the last axis: each cell's values contiguous for the sort
        stack = np.stack([dsms[t][rows] - dtms[t][rows] for t in use], axis=-1).astype(np.float32, copy=False)
        n = np.isfinite(stack).sum(axis=-1)
        stack.sort(axis=-1)
        lo = np.take_along_axis(stack, np.maximum(n - 1, 0)[..., None] // 2, -1)[..., 0]
        hi = np.take_along_axis(stack, (n // 2)[..., None], -1)[..., 0]
        return np.where(n > 0, 0.5 * (lo + hi), np.nan).astype(np.float32)

    starts = range(0, dsms.shape[1], max(1, rows_per_band))
    return np.concatenate(list((pool.map if pool is not None else map)(band, starts)), axis=0)


def _empty_volume(shape: tuple[int, ...]) -> DateVolume:
    """The :class:`DateVolume` of an unusable date: nothing measured."""
    z = np.zeros(shape, np.float32)
    return DateVolume(math.nan, math.nan, math.nan, math.nan, math.nan, np.full(shape, np.nan, np.float32),
                      np.zeros(shape, np.int32), z, (), band_outside_m3=(math.nan, math.nan))  # fmt: skip


VOLUME_KEYS = frozenset({"dtm", "dtm_percentile", "min_height_m", "max_height_m", "toe_tolerance_m", "std_threshold_m",
                         "max_void_share", "toe_max_m", "low_seed_m", "min_pile_area_m2", "mask_dilate_m", "static_piles", "classify",
                         "max_repose_deg", "dsm_blur_m", "min_dsm_blur_m", "envelope_slope_deg", "stereo_bias_pct", "band_ratio_tol",
                         "jump_share", "uncertain_share", "toe_ring", "max_void_fill_m2", "min_pair_sigmas",
                         "max_pair_std_ratio"})  # fmt: skip


def params_from_config(cfg: dict[str, Any]) -> SeriesParams:
    """The :class:`SeriesParams` of the workflow's validated ``volume:`` config section (schema defaults filled).

    ``std_threshold_m: 0`` and ``toe_tolerance_m: 0`` mean data-driven; ``max_void_share`` (0-1) sets
    the mostly-void limit.  Unknown keys are rejected; a missing key keeps the dataclass default,
    which equals the schema's (tested).
    """
    unknown = set(cfg) - VOLUME_KEYS
    if unknown:
        raise ValueError(f"unknown volume config key(s): {', '.join(sorted(unknown))}")
    d_s, d_p, d_sh = SeriesParams(), PileParams(), ShapeParams()

    def get(key: str, default: Any) -> Any:
        return type(default)(cfg[key]) if key in cfg else default

    thr = get("std_threshold_m", 0.0)
    toe = get("toe_tolerance_m", 0.0)
    shape = replace(d_sh, max_repose_deg=get("max_repose_deg", d_sh.max_repose_deg),
                    dsm_blur_m=get("dsm_blur_m", d_sh.dsm_blur_m),
                    min_dsm_blur_m=get("min_dsm_blur_m", d_sh.min_dsm_blur_m))  # fmt: skip
    piles = replace(d_p, min_height_m=get("min_height_m", d_p.min_height_m),
                    max_height_m=get("max_height_m", d_p.max_height_m), toe_tol_m=toe if toe > 0 else None,
                    toe_max_m=get("toe_max_m", d_p.toe_max_m), min_pile_area_m2=get("min_pile_area_m2", d_p.min_pile_area_m2),
                    low_seed_m=(low if (low := get("low_seed_m", d_p.low_seed_m or 0.0)) > 0 else None),
                    static_piles=get("static_piles", d_p.static_piles), classify=get("classify", d_p.classify),
                    envelope_slope_deg=get("envelope_slope_deg", d_p.envelope_slope_deg),
                    stereo_bias_pct=get("stereo_bias_pct", d_p.stereo_bias_pct),
                    toe_ring=get("toe_ring", d_p.toe_ring), max_void_fill_m2=get("max_void_fill_m2", d_p.max_void_fill_m2),
                    max_pair_std_ratio=get("max_pair_std_ratio", d_p.max_pair_std_ratio), shape=shape)  # fmt: skip
    return SeriesParams(dtm_method=get("dtm", d_s.dtm_method), dtm_percentile=get("dtm_percentile", d_s.dtm_percentile),
                        std_threshold_m=thr if thr > 0 else None,
                        min_coverage_pct=100.0 * (1.0 - get("max_void_share", 1.0 - d_s.min_coverage_pct / 100.0)),
                        mask_dilate_m=get("mask_dilate_m", d_s.mask_dilate_m),
                        band_ratio_tol=get("band_ratio_tol", d_s.band_ratio_tol),
                        jump_share=get("jump_share", d_s.jump_share),
                        uncertain_share=get("uncertain_share", d_s.uncertain_share),
                        min_pair_sigmas=get("min_pair_sigmas", d_s.min_pair_sigmas), piles=piles)  # fmt: skip


def series_from_config(dsms: NDArrayf, dates: list[str], grid: Grid, qa: list[DateQA], shifts: list[Any],
                       cfg: dict[str, Any], workers: int = 1, aoi: NDArrayb | None = None,
                       pair_std_m: NDArrayf | None = None) -> SeriesResult:  # fmt: skip
    """:func:`volume_series` with the workflow's ``volume:`` config section (:func:`params_from_config`)."""
    return volume_series(dsms, dates, grid.gsd_m, (grid.x0_m, grid.y0_m), qa, shifts, params_from_config(cfg),
                         workers=workers, aoi=aoi, pair_std_m=pair_std_m)  # fmt: skip
