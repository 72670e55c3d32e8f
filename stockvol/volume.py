"""Dynamic mask, DTM, nDSM, pile segmentation and volumes of a series of aligned DSMs (paper §3.3).

Heights are metres on the site grid (NaN = void); volumes are m^3, areas m^2.

* **Dynamic mask** (:func:`dynamic_mask`): per-cell std of the aligned heights over the dates that are
  not mostly void.  Default threshold (data-driven): 3 x the static noise floor, the median std of the
  cells below Otsu's threshold of the std histogram (Otsu separates the static cells from the changing
  ones; the noise floor of the static ones sets the threshold, so moderate changes are kept and a
  series without change does not split its own noise).  Clean-up: opening, closing, hole filling, removal of small
  components, then a dilation (``dilate_m``) so the unchanged toes of changing piles stay inside.
  With fewer than two usable dates there is no std: the mask is the whole AOI, flagged.
* **DTM** (:func:`estimate_dtm`): ``"percentile"`` = the paper's plane at the 25th percentile of the
  heights; ``"plane"`` (default) = a robust least-squares plane on the ground cells (iterated from
  the percentile plane; unbiased by noise, handles a tilted planar site); ``"morph"`` = progressive
  morphological ground filter (Zhang et al. 2003) and ``"csf"`` = cloth simulation filter (Zhang et
  al. 2016, PyPI ``cloth-simulation-filter``), both for non-planar sites: their ground cells are
  interpolated under the piles by a harmonic (Laplace) fill on a coarse grid, exact for planes.
* **Piles and volume** (:func:`measure_volume`): the paper's 3-30 m band *finds* the piles: its
  connected components (small ones removed) with at least ``min_mask_share`` of their cells in the
  dynamic mask are piles, whole -- a pile whose middle did not change over the series is not cut to
  its changing ends; so are (``static_piles``) the components outside the mask, since a pile left
  untouched all series long is still stock.  Every pile must be granular: its mean flank slope from
  the toe to half its height (:func:`flank_slope`) no steeper than ``max_flank_slope_deg``, where
  buildings, bunkers and machine parts have vertical walls.  Machinery is what stands above 30 m or
  above the :func:`granular_envelope` (the surface no steeper than that slope) by more than
  ``steep_excess_m``: booms, jibs, counterweights, galleries.  Each pile is grown to its toe through
  the cells whose height above the DTM exceeds ``toe_tol_m`` (default: twice the ground noise; at most
  ``toe_max_m`` away), never
  into machinery or next to it; holes enclosed by a pile (voids, machinery) and machinery crossing a
  pile (a boom or a machine body up to ``bridge_m`` wide, closed over) are filled by interpolating
  the pile's heights.  ``volume_m3``
  integrates the full height above the DTM over the grown piles; ``volume_strict_m3`` is the
  paper's strict clipping (sum of the nDSM cells within 3-30 m inside the mask), which drops the toes.
* **Below the band** (``low_seed_m``): components from ``low_seed_m`` (and 4 ground noises) up that
  hold no band core are candidates too (a low heap whose blurred top barely reaches 3 m); an unchanged
  one is only counted on a neighbour's evidence.  **Unchanged components** are measured on the series'
  per-cell median heights (:func:`_median_heights`), which carry less noise than any one date.
* **Uncertainty** (documented in :func:`volume_uncertainty`): random height noise over the piles'
  area with a correlation length, plus each pile's local DTM error measured on a ground ring around it.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.grid import Grid
from stockvol.piles import (
    MACHINERY,
    PILE,
    label_quantile,
    UNCERTAIN,
    ShapeParams,
    classify,
    flank_slopes,
    footprint_overlap,
    merge_shapes,
    robust_std,
    same_heap,
)

log = logging.getLogger(__name__)

DTM_METHODS = ("percentile", "plane", "morph", "csf")


# --- quality inputs ---------------------------------------------------------------------------------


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


# --- dynamic mask -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DynamicMask:
    """The dynamic-area mask of a series.

    :ivar mask: ``(H, W)`` bool, True where stockpiles may change.
    :ivar std_m: ``(H, W)`` float32 per-cell std of the heights over the used dates (NaN if < 2 values).
    :ivar threshold_m: std threshold used, metres (NaN for the whole-AOI fallback).
    :ivar used: ``(T,)`` bool, dates that entered the std.
    :ivar flags: ``"whole_aoi_fallback"`` when fewer than two dates were usable.
    """

    mask: NDArrayb
    std_m: NDArrayf
    threshold_m: float
    used: NDArrayb
    flags: tuple[str, ...] = ()


def _disk(radius_px: int) -> NDArrayf:
    r = max(int(radius_px), 0)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def otsu_threshold(values: NDArrayf, bins: int = 256) -> float:
    """Otsu's threshold of a 1-D sample (between-class variance maximum)."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan")
    hist, edges = np.histogram(v, bins=bins)
    centers = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(float)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centers)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu0 = m0 / w0
        mu1 = (m0[-1] - m0) / w1
        between = w0 * w1 * (mu0 - mu1) ** 2
    between[~np.isfinite(between)] = -1
    return float(edges[int(np.argmax(between)) + 1])


def height_std(dsms: NDArrayf, used: NDArrayb) -> NDArrayf:
    """Per-cell std (ddof 0) of the heights over the ``used`` dates; NaN where < 2 finite values.

    :param dsms: ``(T, H, W)`` aligned DSMs, metres. :param used: ``(T,)`` bool.
    :returns: ``(H, W)`` float32 std, metres.
    """
    h, w = dsms.shape[1:]
    n = np.zeros((h, w), np.float32)
    s = np.zeros((h, w), np.float64)
    s2 = np.zeros((h, w), np.float64)
    ref = np.zeros((h, w), np.float64)  # shift for numerical stability: first finite value
    have = np.zeros((h, w), bool)
    for t in np.nonzero(used)[0]:
        z = dsms[t]
        ok = np.isfinite(z)
        new = ok & ~have
        ref[new] = z[new]
        have |= ok
        d = np.where(ok, z - ref, 0.0)
        n += ok
        s += d
        s2 += d * d
    with np.errstate(invalid="ignore", divide="ignore"):
        var = s2 / n - (s / n) ** 2
    std = np.sqrt(np.maximum(var, 0)).astype(np.float32)
    std[n < 2] = np.nan
    return std


def dynamic_mask(
    dsms: NDArrayf,
    coverage_pct: NDArrayf | None = None,
    gsd_m: float = 1.0,
    threshold_m: float | None = None,
    min_coverage_pct: float = 50.0,
    open_m: float = 3.0,
    close_m: float = 5.0,
    min_area_m2: float = 200.0,
    dilate_m: float = 5.0,
    min_threshold_m: float = 0.5,
) -> DynamicMask:
    """Mask of the dynamic parts of the site from the per-cell std of the aligned heights.

    :param dsms: ``(T, H, W)`` aligned DSMs, metres, NaN = void.
    :param coverage_pct: ``(T,)`` valid-cell share of each DSM, percent (computed when ``None``).
    :param gsd_m: cell size, metres.
    :param threshold_m: std threshold, metres; ``None`` = data-driven default (module docstring).
    :param min_coverage_pct: dates below this coverage are mostly void and excluded from the std.
    :param open_m: opening radius, metres: removes speckle and the thin rings of high std along the
        edges of static structures (walls, galleries), which the closing would otherwise close and fill.
    :param close_m: closing radius (bridges gaps), metres.
    :param min_area_m2: smaller components are dropped.
    :param dilate_m: final dilation radius, metres.
    :param min_threshold_m: floor of the data-driven threshold, metres (a stockpile operation moves
        metres of material; sub-metre std is stereo noise and edge effects).
    :returns: the :class:`DynamicMask`.
    """
    t, h, w = dsms.shape
    if coverage_pct is None:
        coverage_pct = np.array([100.0 * np.isfinite(d).mean() for d in dsms])
    used = np.asarray(coverage_pct) >= min_coverage_pct
    if used.sum() < 2:
        log.warning("%d usable date(s): no height std over time, the dynamic mask is the whole AOI", used.sum())
        return DynamicMask(np.ones((h, w), bool), np.full((h, w), np.nan, np.float32), float("nan"), used,
                           ("whole_aoi_fallback",))  # fmt: skip
    std = height_std(dsms, used)
    if threshold_m is None:
        finite = std[np.isfinite(std)][:: max(1, int(np.isfinite(std).sum()) // 500_000)]
        otsu = otsu_threshold(np.clip(finite, 0, np.percentile(finite, 99)))
        static = finite[finite < otsu]
        threshold_m = max(3.0 * float(np.median(static)) if static.size else otsu, min_threshold_m)
    raw = np.nan_to_num(std, nan=0.0) > threshold_m
    m = raw.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(round(open_m / gsd_m)))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(round(close_m / gsd_m)))
    filled = fill_holes(m.astype(bool))
    lab, n = ndi.label(filled)
    if n:
        areas = np.bincount(lab.ravel()) * gsd_m**2
        keep = areas >= min_area_m2
        keep[0] = False
        filled = keep[lab]
    mask = cv2.dilate(filled.astype(np.uint8), _disk(round(dilate_m / gsd_m))).astype(bool)
    log.info("dynamic mask: std threshold %.2f m, %.1f%% of the AOI, %d/%d dates used", threshold_m,
             100 * mask.mean(), used.sum(), t)  # fmt: skip
    return DynamicMask(mask, std, float(threshold_m), used)


# --- DTM --------------------------------------------------------------------------------------------


def dtm_percentile(dsm: NDArrayf, percentile: float = 25.0) -> NDArrayf:
    """The paper's flat-site DTM: a horizontal plane at the ``percentile`` of the valid heights.

    >>> float(dtm_percentile(np.array([[1.0, 2.0], [3.0, np.nan]]), 50)[0, 0])
    2.0
    """
    return np.full(dsm.shape, np.nanpercentile(dsm, percentile), np.float32)


def dtm_plane(dsm: NDArrayf, percentile: float = 25.0, n_iter: int = 8, tol_min_m: float = 0.3,
              tol_k: float = 3.0, max_samples: int = 100_000) -> NDArrayf:  # fmt: skip
    """Robust plane through the ground cells, iterated from the percentile plane.

    Each round keeps the cells within ``max(tol_k * robust std, tol_min_m)`` of the current plane
    (the first round: within 1 m) and refits the plane to them.  With noise the ground cells are
    symmetric about the true plane, so unlike the percentile plane this is unbiased.  The rounds run
    on a regular subsample of at most ``max_samples`` cells.

    :param dsm: ``(H, W)`` heights, metres. :returns: ``(H, W)`` float32 plane heights.
    """
    h, w = dsm.shape
    step = max(1, int(math.sqrt(h * w / max_samples)))
    rr, cc = np.mgrid[0:h:step, 0:w:step]
    z = dsm[::step, ::step].astype(np.float64).ravel()
    rr, cc = rr.ravel().astype(np.float64), cc.ravel().astype(np.float64)
    ok = np.isfinite(z)
    z, rr, cc = z[ok], rr[ok], cc[ok]
    if z.size < 3:
        return dtm_percentile(dsm, percentile)
    k = np.array([np.percentile(z, percentile), 0.0, 0.0])
    tol = 1.0
    for _ in range(n_iter):
        res = z - (k[0] + k[1] * cc + k[2] * rr)
        sel = np.abs(res) <= tol
        if sel.sum() < 3:
            break
        design = np.c_[np.ones(int(sel.sum())), cc[sel], rr[sel]]
        new = np.linalg.lstsq(design, z[sel], rcond=None)[0]
        res = z[sel] - design @ new
        new_tol = max(tol_k * 1.4826 * float(np.median(np.abs(res - np.median(res)))), tol_min_m)
        converged = np.allclose(new, k, atol=1e-4) and abs(new_tol - tol) < 1e-3
        k, tol = new, new_tol
        if converged:
            break
    cols = np.arange(w, dtype=np.float32)[None, :]
    rows = np.arange(h, dtype=np.float32)[:, None]
    return (np.float32(k[0]) + np.float32(k[1]) * cols + np.float32(k[2]) * rows).astype(np.float32)


def harmonic_fill(coarse: NDArrayf) -> NDArrayf:
    """Fill the NaNs of a 2-D array with the harmonic (Laplace) interpolant of the known cells.

    Exact for planes (the discrete Laplacian of a linear function is 0); borders are free (Neumann).
    """
    out = np.array(coarse, np.float64)
    unknown = ~np.isfinite(out)
    if not unknown.any() or unknown.all():
        return out
    h, w = out.shape
    idx = -np.ones((h, w), np.int64)
    idx[unknown] = np.arange(unknown.sum())
    n = int(unknown.sum())
    rows_u, cols_u = np.nonzero(unknown)
    diag = np.zeros(n)
    rhs = np.zeros(n)
    i_list, j_list = [], []
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        rr, cc = rows_u + dr, cols_u + dc
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        diag[inside] += 1
        rr_i, cc_i, me = rr[inside], cc[inside], np.nonzero(inside)[0]
        nb_unknown = unknown[rr_i, cc_i]
        i_list.append(me[nb_unknown])
        j_list.append(idx[rr_i[nb_unknown], cc_i[nb_unknown]])
        np.add.at(rhs, me[~nb_unknown], out[rr_i[~nb_unknown], cc_i[~nb_unknown]])
    ii = np.concatenate(i_list)
    jj = np.concatenate(j_list)
    lap = sp.csr_matrix((np.r_[diag, -np.ones(ii.size)], (np.r_[np.arange(n), ii], np.r_[np.arange(n), jj])),
                        shape=(n, n))  # fmt: skip
    # components with no known neighbour are singular: tie them weakly to the mean of the known cells
    lap = lap + sp.identity(n) * 1e-9
    rhs += 1e-9 * float(np.nanmean(out))
    out[unknown] = spla.spsolve(lap.tocsc(), rhs)
    return out


def surface_from_ground(dsm: NDArrayf, ground: NDArrayb, gsd_m: float = 1.0, cell_m: float = 4.0) -> NDArrayf:
    """DTM from ground cells: block medians on a ``cell_m`` coarse grid, harmonic fill, bilinear up.

    :param dsm: ``(H, W)`` heights, metres. :param ground: ``(H, W)`` bool ground cells.
    :returns: ``(H, W)`` float32 DTM.
    """
    h, w = dsm.shape
    k = max(1, int(round(cell_m / gsd_m)))
    hp, wp = -(-h // k) * k, -(-w // k) * k
    z = np.full((hp, wp), np.nan, np.float32)
    z[:h, :w] = np.where(ground & np.isfinite(dsm), dsm, np.nan)
    blocks = z.reshape(hp // k, k, wp // k, k).transpose(0, 2, 1, 3).reshape(hp // k, wp // k, k * k)
    enough = np.isfinite(blocks).sum(axis=2) >= max(1, (k * k) // 4)
    coarse = np.full(enough.shape, np.nan)
    if enough.any():
        coarse[enough] = np.nanmedian(blocks[enough], axis=1)
    else:
        raise ValueError("no ground cells to build the DTM from")
    coarse = harmonic_fill(coarse)
    up = cv2.resize(coarse.astype(np.float32), (wp, hp), interpolation=cv2.INTER_LINEAR)
    return up[:h, :w]


def ground_morph(dsm: NDArrayf, gsd_m: float = 1.0, max_window_m: float = 80.0, slope: float = 0.15,
                 dh0_m: float = 0.5, dh_max_m: float = 3.0) -> NDArrayb:  # fmt: skip
    """Progressive morphological ground filter (Zhang et al. 2003) on the raster.

    Openings with square windows doubling up to ``max_window_m``; a cell is non-ground once it stands
    above the opened surface by more than ``min(dh0_m + slope * (w_k - w_{k-1}), dh_max_m)``.  The
    largest window must exceed the widest pile.  Openings preserve planes, so tilted ground stays ground.

    :returns: ``(H, W)`` bool ground cells.
    """
    valid = np.isfinite(dsm)
    fill = float(np.nanmax(dsm)) if valid.any() else 0.0
    z = np.where(valid, dsm, fill).astype(np.float32)  # voids high: never ground
    ground = valid.copy()
    prev_w, surf = 1.0, z
    w_px = 3
    while True:
        k = np.ones((w_px, 1), np.uint8), np.ones((1, w_px), np.uint8)
        er = cv2.erode(cv2.erode(surf, k[0]), k[1])
        op = cv2.dilate(cv2.dilate(er, k[0]), k[1])
        dh = min(dh0_m + slope * (w_px - prev_w) * gsd_m, dh_max_m)
        ground &= (z - op) <= dh
        surf, prev_w = op, w_px
        if w_px * gsd_m >= max_window_m:
            break
        w_px = min(2 * w_px - 1, int(math.ceil(max_window_m / gsd_m)) | 1)
    return ground


def ground_csf(dsm: NDArrayf, gsd_m: float = 1.0, cloth_resolution_m: float = 2.0, rigidness: int = 3,
               class_threshold_m: float = 0.5, slope_smooth: bool = True) -> NDArrayb:  # fmt: skip
    """Cloth simulation ground filter (Zhang et al. 2016) via PyPI ``cloth-simulation-filter``.

    The DSM cells become a point cloud (cell centres, heights); the cloth is dropped on the inverted
    surface.  (The library prints its progress on stdout.)

    :returns: ``(H, W)`` bool ground cells.
    """
    try:
        import CSF  # type: ignore[import-not-found]
    except ImportError as exc:  # pragma: no cover - dependency declared in pyproject
        raise ImportError("dtm method 'csf' needs the PyPI package cloth-simulation-filter") from exc
    valid = np.isfinite(dsm)
    rows, cols = np.nonzero(valid)
    pts = np.c_[cols * gsd_m, -rows * gsd_m, dsm[rows, cols]].astype(np.float64)
    csf = CSF.CSF()
    csf.params.bSloopSmooth = bool(slope_smooth)
    csf.params.cloth_resolution = float(cloth_resolution_m)
    csf.params.rigidness = int(rigidness)
    csf.params.class_threshold = float(class_threshold_m)
    csf.setPointCloud(pts)
    g_idx, ng_idx = CSF.VecInt(), CSF.VecInt()
    csf.do_filtering(g_idx, ng_idx, False)
    ground = np.zeros(dsm.shape, bool)
    gi = np.asarray(list(g_idx), np.int64)
    ground[rows[gi], cols[gi]] = True
    return ground


def _buffered(ground: NDArrayb, dsm: NDArrayf, gsd_m: float, buffer_m: float) -> NDArrayb:
    """Ground cells farther than ``buffer_m`` from any object (opened non-ground component)."""
    objects = cv2.morphologyEx((~ground & np.isfinite(dsm)).astype(np.uint8), cv2.MORPH_OPEN, _disk(1))
    near = cv2.dilate(objects, _disk(round(buffer_m / gsd_m))).astype(bool)
    return ground & ~near


def estimate_dtm(dsm: NDArrayf, gsd_m: float = 1.0, method: str = "plane", percentile: float = 25.0,
                 max_window_m: float = 80.0, cell_m: float = 4.0, refine_tol_m: float = 0.5,
                 refine_iter: int = 2, ground_buffer_m: float = 5.0) -> NDArrayf:  # fmt: skip
    """DTM of one date's DSM by ``method`` in :data:`DTM_METHODS` (see the module docstring).

    For ``"morph"`` and ``"csf"`` the filters keep the lower toes of the piles as ground: the ground
    cells within ``ground_buffer_m`` of an object (non-ground component wider than 3 cells) are
    dropped before the interpolation, and the ground is re-classified ``refine_iter`` times as the
    cells within ``refine_tol_m`` of the interpolated DTM (again buffered).

    :param dsm: ``(H, W)`` heights, metres, NaN = void.
    :param gsd_m: cell size, metres.
    :param method: one of :data:`DTM_METHODS`.
    :param percentile: percentile of the paper's plane.
    :param max_window_m: largest window of the morphological filter (wider than the widest pile).
    :param cell_m: coarse cell of the ground interpolation, metres.
    :returns: ``(H, W)`` float32 DTM heights, metres.
    """
    if method == "percentile":
        return dtm_percentile(dsm, percentile)
    if method == "plane":
        return dtm_plane(dsm, percentile)
    if method in ("morph", "csf"):
        ground = ground_morph(dsm, gsd_m, max_window_m) if method == "morph" else ground_csf(dsm, gsd_m)
        dtm = surface_from_ground(dsm, _buffered(ground, dsm, gsd_m, ground_buffer_m), gsd_m, cell_m)
        for _ in range(refine_iter):
            ground = np.abs(dsm - dtm) <= refine_tol_m
            dtm = surface_from_ground(dsm, _buffered(ground, dsm, gsd_m, ground_buffer_m), gsd_m, cell_m)
        return dtm
    raise ValueError(f"unknown DTM method {method!r} (choose from {', '.join(DTM_METHODS)})")


# --- piles and volume -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pile:
    """One counted stockpile of one date (a connected component of the grown pile region).

    :ivar label: component label in :attr:`DateVolume.labels` (1..n).
    :ivar volume_m3: full-height volume above the DTM. :ivar area_m2: footprint.
    :ivar max_height_m: highest cell above the DTM. :ivar centroid_x_m, centroid_y_m: volume-weighted
        centroid, UTM metres (cell centres). :ivar dtm_bias_m: median height above the DTM of the ground
        ring around the pile (its local DTM error). :ivar track_id: id stable across dates (0 = untracked).
    :ivar dynamic: found through the dynamic mask (``False``: a static, pile-shaped component).
    :ivar cls: :data:`stockvol.piles.PILE` or :data:`~stockvol.piles.UNCERTAIN` (counted, in doubt).
    :ivar reason: why it was counted, with its measured shape.
    """

    label: int
    volume_m3: float
    area_m2: float
    max_height_m: float
    centroid_x_m: float
    centroid_y_m: float
    dtm_bias_m: float
    ring_std_m: float
    ring_n: int
    track_id: int = 0
    dynamic: bool = True
    cls: str = PILE
    reason: str = ""
    candidate: int = 0  #: label of its :class:`Candidate` in :attr:`DateVolume.candidate_labels`


@dataclass(frozen=True)
class Candidate:
    """A component of the height band, kept or not, with its measured shape (JSON, GeoJSON, log).

    :ivar cls: ``pile``, ``uncertain``, ``wall``, ``narrow`` (see :mod:`stockvol.piles`).
    :ivar counted: in the date's volume. :ivar reason: the decision, with the measured features.
    :ivar volume_m3: its full-height volume above the DTM (counted or not), m^3.
    :ivar label: its label in :attr:`DateVolume.candidate_labels`.
    """

    label: int
    cls: str
    counted: bool
    reason: str
    volume_m3: float
    area_m2: float
    top_m: float
    slope_deg: float
    slope_sigma_deg: float
    wall_slope_deg: float
    ridge_deg: float
    fullness: float
    convexity: float
    dynamic: bool
    centroid_x_m: float
    centroid_y_m: float


@dataclass(frozen=True)
class DateVolume:
    """Volume of one date.

    :ivar volume_m3: full-height volume of the counted piles grown to their toes.
    :ivar volume_strict_m3: the paper's strict volume (mask x nDSM cells within the band only).
    :ivar area_m2: total pile footprint. :ivar uncertainty_m3: 1-sigma volume uncertainty.
    :ivar noise_m: per-cell height noise used for the uncertainty, metres.
    :ivar ndsm: ``(H, W)`` float32 heights above the DTM inside the piles, 0 elsewhere, NaN on voids.
    :ivar labels: ``(H, W)`` int32 pile labels (0 = no pile). :ivar dtm: ``(H, W)`` float32 DTM.
    :ivar piles: per-pile figures.
    :ivar candidates: every component of the band, kept or rejected, and why.
    :ivar candidate_labels: ``(H, W)`` int32 labels of the candidates (0 = none).
    :ivar uncertain_m3: volume of the components whose class is uncertain (counted or not), m^3.
    :ivar heights_m: ``(H, W)`` float32 heights above the DTM, voids and machinery inside candidates filled.
    """

    volume_m3: float
    volume_strict_m3: float
    area_m2: float
    uncertainty_m3: float
    noise_m: float
    ndsm: NDArrayf
    labels: NDArrayi
    dtm: NDArrayf
    piles: tuple[Pile, ...]
    candidates: tuple[Candidate, ...] = ()
    candidate_labels: NDArrayi | None = None
    uncertain_m3: float = 0.0
    heights_m: NDArrayf | None = None

    @property
    def confident(self) -> NDArrayb:
        """``(H, W)`` bool, the cells of the candidates counted as ``pile`` (not in doubt)."""
        if self.candidate_labels is None:
            return self.labels > 0
        ok = np.zeros(len(self.candidates) + 1, bool)
        for c in self.candidates:
            ok[c.label] = c.cls == PILE
        return ok[self.candidate_labels]


def fill_holes(region: NDArrayb) -> NDArrayb:
    """``region`` plus the background components (4-connected) that do not touch the border."""
    return ndi.binary_fill_holes(region)


def _geodesic_grow(seed: NDArrayb, allowed: NDArrayb, n_steps: int) -> NDArrayb:
    """Dilate ``seed`` (8-connected) at most ``n_steps`` times, staying inside ``allowed``."""
    grown = seed.astype(np.uint8)
    ok = (allowed | seed).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(max(0, n_steps)):
        nxt = cv2.dilate(grown, kernel) & ok
        if np.array_equal(nxt, grown):
            break
        grown = nxt
    return grown.astype(bool)


def _fill_by_interpolation(h: NDArrayf, known: NDArrayb, todo: NDArrayb) -> NDArrayf:
    """Fill ``todo`` cells of ``h`` from the ``known`` ones by normalised convolution of growing sigma."""
    out = np.array(h, np.float32)
    remaining = todo & ~known
    val = np.where(known, h, 0).astype(np.float32)
    wt = known.astype(np.float32)
    sigma = 1.5
    while remaining.any() and sigma < 4096:
        num = cv2.GaussianBlur(val, (0, 0), sigma)
        den = cv2.GaussianBlur(wt, (0, 0), sigma)
        ok = remaining & (den > 1e-3)
        out[ok] = num[ok] / den[ok]
        remaining &= ~ok
        sigma *= 2
    out[remaining] = 0.0
    return out


def granular_envelope(h_m: NDArrayf, gsd_m: float = 1.0, slope_deg: float = 55.0, radius_m: float = 8.0) -> NDArrayf:
    """Opening of a height field by a cone of slope ``tan(slope_deg)``: what granular material could form.

    Erosion then dilation by the cone ``-tan(slope) |y|`` (``|y| <= radius_m``, built as ``radius_m / gsd``
    iterations of its 3 x 3 chamfer step): a surface nowhere steeper than ``slope_deg`` is unchanged (a
    stockpile at its angle of repose), anything with steeper sides narrower than ``2 radius_m`` (booms,
    counterweights, machine bodies, building walls) is cut down to cones rising from its foot, so
    ``h_m - envelope`` is the part of the surface that no bulk material can hold.

    :param h_m: ``(H, W)`` heights, metres (no NaN).
    :param gsd_m: cell size, metres. :param slope_deg: the cone's slope, degrees.
    :param radius_m: the cone's radius, metres.
    :returns: ``(H, W)`` float32 envelope, metres, ``<= h_m``.
    """
    t = math.tan(math.radians(slope_deg)) * gsd_m
    t_diag = t * math.sqrt(2.0)
    k_side = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], np.uint8)  # the 3 x 3 step, as two flat kernels
    k_diag = np.array([[1, 0, 1], [0, 0, 0], [1, 0, 1]], np.uint8)
    out = np.ascontiguousarray(h_m, np.float32)
    n = max(1, int(math.ceil(radius_m / gsd_m)))
    rep = cv2.BORDER_REPLICATE
    for _ in range(n):  # erosion: min(f, min_side f + t, min_diag f + t sqrt 2)
        out = np.minimum(np.minimum(out, cv2.erode(out, k_side, borderType=rep) + t),
                         cv2.erode(out, k_diag, borderType=rep) + t_diag)  # fmt: skip
    for _ in range(n):  # dilation by the same cone
        out = np.maximum(np.maximum(out, cv2.dilate(out, k_side, borderType=rep) - t),
                         cv2.dilate(out, k_diag, borderType=rep) - t_diag)  # fmt: skip
    return np.minimum(out, np.asarray(h_m, np.float32))


@dataclass(frozen=True)
class PileParams:
    """Parameters of the pile measurement of one date (config ``volume:`` keys; see the schema).

    Heights and distances in metres, areas in m^2, angles in degrees.
    """

    min_height_m: float = 3.0
    max_height_m: float = 30.0
    toe_tol_m: float | None = None
    toe_max_m: float = 10.0
    low_seed_m: float | None = 1.5
    seed_open_m: float = 1.0
    min_pile_area_m2: float = 50.0
    min_mask_share: float = 0.2
    static_piles: bool = True
    classify: bool = True
    envelope_slope_deg: float = 55.0
    machinery_buffer_m: float = 1.0
    steep_excess_m: float = 1.0
    steep_radius_m: float = 8.0
    bridge_m: float = 14.0
    ring_m: float = 5.0
    noise_m: float | None = None
    corr_length_m: float = 3.0
    stereo_bias_pct: float = 1.0
    toe_ring: bool = True
    shape: ShapeParams = ShapeParams()


@dataclass(frozen=True)
class Neighbour:
    """A neighbouring date's evidence for :func:`measure_volume`: its confident pile cells and heights."""

    date: str
    confident: NDArrayb
    heights_m: NDArrayf
    counted: NDArrayb | None = None  #: all its counted cells, confident or in doubt (``None``: ``confident``)


def _machinery(h0: NDArrayf, valid: NDArrayb, gsd_m: float, p: PileParams) -> NDArrayb:
    """Cells above ``max_height_m`` or above the granular envelope by ``steep_excess_m``, buffered."""
    high = valid & (h0 > p.max_height_m)
    if p.classify and p.steep_excess_m > 0:
        # voids count as high (a void's rim must not look like a peak standing above a pit)
        top = np.where(valid, np.clip(h0, 0.0, p.max_height_m), p.max_height_m)
        envelope = granular_envelope(top, gsd_m, p.envelope_slope_deg, p.steep_radius_m)
        high |= valid & (np.minimum(h0, p.max_height_m) - envelope > p.steep_excess_m)
    buf = int(round(p.machinery_buffer_m / gsd_m))
    return cv2.dilate(high.astype(np.uint8), _disk(buf)).astype(bool) if buf > 0 else high


def _grow_region(seeds: NDArrayb, hgt: NDArrayf, valid: NDArrayb, machinery: NDArrayb, toe_tol_m: float,
                 gsd_m: float, p: PileParams) -> tuple[NDArrayb, NDArrayb]:  # fmt: skip
    """Seeds grown to their toes, then bridged over machinery crossing them and hole-filled: ``(grown, region)``."""
    allowed = valid & (hgt > toe_tol_m) & ~machinery
    grown = _geodesic_grow(seeds, allowed, int(math.ceil(p.toe_max_m / gsd_m)))
    # machinery crossing a pile (a boom) cuts it: bridge the cut where the pile closes over it
    bridge_px = int(round(p.machinery_buffer_m / gsd_m)) + int(math.ceil(p.bridge_m / (2 * gsd_m)))
    closed = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_CLOSE, _disk(bridge_px)).astype(bool)
    return grown, fill_holes(grown | (closed & machinery))


def _territories(seed_labels: NDArrayi, region: NDArrayb) -> tuple[NDArrayi, int]:
    """Split ``region`` among the seed components it holds: each cell takes the label of the nearest
    seed by geodesic (8-connected) distance inside the region; labels renumbered ``1..n``.
    Parts of the region without a seed keep a label of their own."""
    ids = np.unique(seed_labels[seed_labels > 0])
    lut = np.zeros(int(seed_labels.max()) + 1 if seed_labels.size else 1, np.int32)
    lut[ids] = np.arange(1, ids.size + 1, dtype=np.int32)
    cur = np.where(region, lut[seed_labels], 0).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    todo = region & (cur == 0)
    while todo.any():
        grown = cv2.dilate(cur, kernel)
        new = todo & (grown > 0)
        if not new.any():
            break
        cur[new] = grown[new]
        todo &= ~new
    out = cur.astype(np.int32)
    n = int(ids.size)
    if todo.any():  # seedless pieces (cannot happen for grown seeds; kept for safety)
        extra, k = ndi.label(todo, structure=np.ones((3, 3)))
        out = np.where(todo, extra + n, out).astype(np.int32)
        n += k
    return out, n


def _vouched(region: NDArrayb, heights: NDArrayf, neighbours: tuple[Neighbour, ...], noise_m: float,
             confident: bool = True, window: tuple[slice, ...] | None = None) -> list[str]:  # fmt: skip
    """The neighbours that counted this footprint (as a ``pile`` when ``confident``, else in any class)
    with the same heights: ``"date (median |dh|)"`` each.  ``region`` and ``heights`` are cut to ``window``
    (the slice of the grid that holds the component), the neighbours' full grids are cut here."""
    w = window if window is not None else (slice(None),) * region.ndim
    reg, h = region, heights
    out = []
    for nb in neighbours:
        cells = (nb.confident if confident or nb.counted is None else nb.counted)[w]
        if footprint_overlap(reg, cells) >= 0.5:
            same, med = same_heap(h, nb.heights_m[w], reg & cells, noise_m)
            if same:
                out.append(f"{nb.date} (median |dh| {med:.2f} m)")
    return out


def _candidates(lab: NDArrayi, n: int, shape_h: NDArrayf, heights: NDArrayf, surface: NDArrayb, ground: NDArrayb,
                machinery: NDArrayb, dynamic: NDArrayb,
                gsd_m: float, origin_xy_m: tuple[float, float], p: PileParams, neighbours: tuple[Neighbour, ...],
                noise_m: float, static: tuple[NDArrayf, NDArrayb, NDArrayb] | None = None,
                low: NDArrayb | None = None) -> tuple[Candidate, ...]:  # fmt: skip
    """Shape, class and reason of every component ``1..n`` of ``lab`` (:mod:`stockvol.piles`).

    ``static``: ``(heights, surface, ground)`` of the series' median heights, on which the unchanged
    components are measured.  ``low``: ``(n + 1,)`` bool, components below the height band."""
    if not n:
        return ()
    shape = flank_slopes(shape_h, lab, n, surface, ground, gsd_m, p.shape)
    if static is not None and not dynamic[1:].all():
        # an unchanged component looks the same on every date: its shape is measured on the series'
        # median heights, whose noise is the dates' noise over about sqrt(T)
        # (only where this date has the same heights: machinery left out of the change mask, or a pile
        # standing there on most dates, is not this component)
        pooled = flank_slopes(static[0], lab, n, static[1], static[2], gsd_m, p.shape)
        both = surface & static[1] & (lab > 0)
        dh = label_quantile(np.abs(static[0] - shape_h)[both], lab[both], n, 0.5)
        same = np.nan_to_num(dh, nan=np.inf) <= max(3.0 * math.sqrt(2.0) * noise_m, 0.5)
        shape = merge_shapes(shape, pooled, ~dynamic & same)
    if p.classify:
        verdict = classify(shape, dynamic, p.shape)
        cls, counted, reason = list(verdict.cls), verdict.counted.copy(), list(verdict.reason)
        # a component most of which stands above the granular envelope is the machine or structure itself,
        # with a skirt of blurred heights around it, not a pile that machinery crosses
        share = np.bincount(lab[machinery], minlength=n + 1) / np.maximum(np.bincount(lab.ravel(), minlength=n + 1), 1)
        for k in np.nonzero(share > 0.5)[0]:
            if k:
                cls[k], counted[k] = MACHINERY, False
                reason[k] = f"{100 * share[k]:.0f} % of it stands above the granular envelope: machinery or a structure"
        # below the paper's band only change says stock: an unchanged low mound (a berm, an embankment,
        # rail ballast) looks like a blurred low heap, and is left out in doubt
        for k in np.nonzero(low & ~dynamic & counted)[0] if low is not None else ():
            cls[k], counted[k] = UNCERTAIN, False
            reason[k] = f"below the {p.min_height_m:g} m band and unchanged: nothing says it is stock; {reason[k]}"
    else:  # the paper: every band component is stock
        cls, counted, reason = [PILE] * (n + 1), np.ones(n + 1, bool), ["not classified (volume.classify: false)"] * (n + 1)
    cell = gsd_m * gsd_m
    vol = np.bincount(lab.ravel(), weights=heights.ravel().astype(np.float64), minlength=n + 1) * cell
    area = np.bincount(lab.ravel(), minlength=n + 1) * cell
    w = np.maximum(vol / cell, 1e-9)
    rr, cc = np.indices(lab.shape)
    cx = origin_xy_m[0] + np.bincount(lab.ravel(), (heights * (cc + 0.5)).ravel(), n + 1) / w * gsd_m
    cy = origin_xy_m[1] - np.bincount(lab.ravel(), (heights * (rr + 0.5)).ravel(), n + 1) / w * gsd_m
    out = []
    boxes = ndi.find_objects(lab, max_label=n) if neighbours else []
    for k in range(1, n + 1):
        if cls[k] != PILE and neighbours:
            win = boxes[k - 1]
            by = _vouched(lab[win] == k, heights[win], neighbours, noise_m, window=win) if win else []
            if by and cls[k] == UNCERTAIN:  # the neighbour's clear verdict settles this date's doubt
                cls[k], counted[k] = PILE, True
                reason[k] = f"counted as a pile on {', '.join(by)} over the same footprint; here: {reason[k]}"
            elif by:  # the same heights, a clear pile there and a clear rejection here: in doubt, not dropped
                cls[k], counted[k] = UNCERTAIN, True
                reason[k] = f"a pile on {', '.join(by)} with the same heights, but here: {reason[k]}"
            elif cls[k] == UNCERTAIN and not counted[k]:
                by = _vouched(lab[win] == k, heights[win], neighbours, noise_m, confident=False, window=win)
                if by:  # counted there, in doubt, with the same heights: not dropped here
                    counted[k] = True
                    reason[k] = f"counted on {', '.join(by)} with the same heights; here: {reason[k]}"
        out.append(Candidate(k, cls[k], bool(counted[k]), reason[k], float(vol[k]), float(area[k]),
                             float(shape.top_m[k]), float(shape.slope_deg[k]), float(shape.slope_sigma_deg[k]),
                             float(shape.wall_slope_deg[k]), float(shape.ridge_deg[k]), float(shape.fullness[k]),
                             float(shape.convexity[k]),
                             bool(dynamic[k]), float(cx[k]), float(cy[k])))  # fmt: skip
    return tuple(out)


def measure_volume(dsm: NDArrayf, dtm: NDArrayf, mask: NDArrayb, gsd_m: float = 1.0,
                   origin_xy_m: tuple[float, float] = (0.0, 0.0), params: PileParams = PileParams(),
                   aoi: NDArrayb | None = None, neighbours: tuple[Neighbour, ...] = (),
                   static_h: NDArrayf | None = None) -> DateVolume:  # fmt: skip
    """Piles and volumes of one date (see the module docstring and :mod:`stockvol.piles`).

    Steps: the band 3-30 m finds the candidates (opened by ``seed_open_m``, at least
    ``min_pile_area_m2``, mostly inside the AOI; dynamic when ``min_mask_share`` of it is in the
    mask); machinery (above 30 m or above the granular envelope) is cut out; each candidate grows to
    its toe (down to ``toe_tol_m`` above the DTM, by default twice the ground noise, at most
    ``toe_max_m``), is bridged over machinery up to ``bridge_m`` wide and hole-filled; its voids and
    machinery are filled by interpolating its heights; its shape is measured and classified, and the
    neighbouring dates may vouch for it.  The counted candidates are the piles.

    :param dsm: ``(H, W)`` aligned DSM, metres, NaN = void.
    :param dtm: ``(H, W)`` DTM, metres.
    :param mask: ``(H, W)`` bool dynamic mask.
    :param gsd_m: cell size, metres.
    :param origin_xy_m: UTM ``(x, y)`` of the grid's top-left corner (for the centroids).
    :param params: the :class:`PileParams`.
    :param aoi: ``(H, W)`` bool, the AOI's cells (``None`` = all): a candidate is counted when most of
        its band lies inside; the grid's margin beyond the AOI only gives shifted dates room.
    :param neighbours: evidence of the neighbouring dates (:class:`Neighbour`).
    :param static_h: ``(H, W)`` the series' per-cell median of the heights above each date's DTM
        (NaN where never valid): the shape of a component that did not change is measured on it.
    :returns: the :class:`DateVolume`.
    """
    p = params
    valid = np.isfinite(dsm)
    aoi = np.ones(dsm.shape, bool) if aoi is None else np.asarray(aoi, bool)
    hgt = np.where(valid, dsm - dtm, np.nan).astype(np.float32)
    cell = gsd_m * gsd_m
    in_band = valid & (hgt >= p.min_height_m) & (hgt <= p.max_height_m)
    band = in_band & mask & aoi
    volume_strict = float(np.sum(hgt[band], dtype=np.float64) * cell)
    h0 = np.nan_to_num(hgt, nan=0.0).astype(np.float32)
    machinery = _machinery(h0, valid, gsd_m, p)
    seeds = cv2.morphologyEx((in_band & ~machinery).astype(np.uint8), cv2.MORPH_OPEN,
                             _disk(round(p.seed_open_m / gsd_m))).astype(bool)  # fmt: skip
    lab, n = ndi.label(seeds, structure=np.ones((3, 3)))
    dynamic = np.zeros(n + 1, bool)
    n_band = n
    if n:  # candidates: band components large enough and mostly in the AOI
        size = np.bincount(lab.ravel(), minlength=n + 1)
        inside = np.bincount(lab.ravel(), weights=mask.ravel().astype(np.float64), minlength=n + 1)
        in_aoi = np.bincount(lab.ravel(), weights=aoi.ravel().astype(np.float64), minlength=n + 1)
        big = (size * cell >= p.min_pile_area_m2) & (in_aoi >= 0.5 * size)
        dynamic = big & (inside >= p.min_mask_share * np.maximum(size, 1))
        big[0] = dynamic[0] = False
        seeds = (big if p.static_piles else dynamic)[lab]
    near_band = cv2.dilate(in_band.astype(np.uint8), _disk(max(1, round(p.toe_max_m / gsd_m)))).astype(bool)
    sigma = robust_std(h0[valid & ~near_band & ~machinery & (np.abs(h0) < 1.0)], 0.15)
    toe_tol_m = p.toe_tol_m
    if toe_tol_m is None:
        toe_tol_m = max(0.1, 2.0 * sigma)
        log.debug("toe tolerance %.2f m (ground noise %.3f m)", toe_tol_m, sigma)
    if p.low_seed_m is not None and p.low_seed_m < p.min_height_m:
        # a heap lower than the band (a remnant, a new heap, a low pile whose blurred top barely reaches
        # the band) is stock too: a component from low_seed_m up (and 4 ground noises up: no noise blob
        # gets there) is a candidate, changed or (static_piles) not
        low_m = max(p.low_seed_m, 4.0 * sigma)
        low = valid & (hgt >= low_m) & (hgt <= p.max_height_m) & (mask | p.static_piles) & aoi & ~machinery
        low = cv2.morphologyEx(low.astype(np.uint8), cv2.MORPH_OPEN, _disk(round(p.seed_open_m / gsd_m))).astype(bool)
        llab, ln = ndi.label(low | seeds, structure=np.ones((3, 3)))
        if ln:
            lsize = np.bincount(llab.ravel(), minlength=ln + 1)
            touches = np.zeros(ln + 1, bool)
            touches[np.unique(llab[seeds])] = True  # the skirt of a band seed grows with it anyway
            new_low = (lsize * cell >= p.min_pile_area_m2) & ~touches
            new_low[0] = False
            add = new_low[llab] & low
            if add.any():
                alab, an = ndi.label(add, structure=np.ones((3, 3)))
                log.debug("%d low component(s) from %.1f m", an, low_m)
                lab = np.where(add, alab + n, lab).astype(lab.dtype)
                share = np.bincount(alab.ravel(), mask.ravel().astype(np.float64), an + 1)[1:]
                size = np.bincount(alab.ravel(), minlength=an + 1)[1:]
                dynamic = np.r_[dynamic, share >= p.min_mask_share * np.maximum(size, 1)]
                n += an
                seeds = seeds | add
    grown, region = _grow_region(seeds, hgt, valid, machinery, toe_tol_m, gsd_m, p)
    bad = region & (~valid | machinery)  # enclosed voids and machinery: interpolate the pile's heights
    heights = np.where(region, h0, 0.0).astype(np.float32)
    if bad.any():
        heights = _fill_by_interpolation(heights, region & ~bad, bad)
        heights[~region] = 0.0
    heights = np.clip(heights, 0.0, None)
    ground = valid & ~region & ~machinery & (np.abs(hgt) < 2.0)
    noise_m = robust_std(hgt[ground]) if p.noise_m is None else p.noise_m
    # one candidate per band component: each grows its own territory, so that objects whose toes
    # touch (a dome beside a gallery, two neighbouring heaps) are measured and decided one by one
    clab, cn = _territories(np.where(seeds, lab, 0), region)
    c_dyn, c_low = np.zeros(cn + 1, bool), np.zeros(cn + 1, bool)
    if cn:
        np.logical_or.at(c_dyn, clab[seeds], dynamic[lab[seeds]])
        np.logical_or.at(c_low, clab[seeds], lab[seeds] > n_band)
    quiet = ground & (np.abs(hgt) < 1.0)
    # the shape is measured on the DSM's own heights: walls cut as machinery belong to their object,
    # only what stands above the component's top (a boom, a mast over a pile) is left out
    own_top = label_quantile(h0[region & ~bad], clab[region & ~bad], cn, 0.95) if cn else np.zeros(1)
    own = region & valid & ~(machinery & (h0 > np.nan_to_num(own_top)[clab] + 0.5))
    shape_h = np.where(own, h0, heights).astype(np.float32)
    static = None
    if static_h is not None:
        s_ok = np.isfinite(static_h)
        s_own = own | (region & s_ok & ~machinery)
        # a cell whose median differs from this date's heights (machinery kept out of the change mask,
        # something standing there on most dates) keeps this date's height
        tol_m = max(3.0 * math.sqrt(2.0) * float(noise_m), 0.5)
        s_ok &= np.abs(np.nan_to_num(static_h) - shape_h) <= tol_m
        s_h = np.where(s_own & s_ok, np.nan_to_num(static_h), shape_h).astype(np.float32)
        static = (s_h, s_own, ground & s_ok & (np.abs(np.nan_to_num(static_h)) < 1.0))
    cands = _candidates(clab, cn, shape_h, heights, own, quiet, machinery & region, c_dyn, gsd_m, origin_xy_m, p,
                        neighbours, noise_m, static, c_low)  # fmt: skip
    filled = np.where(clab > 0, heights, h0).astype(np.float32)
    keep = np.zeros(cn + 1, bool)
    for c in cands:
        keep[c.label] = c.counted
    region &= keep[clab]
    labels, n = ndi.label(region, structure=np.ones((3, 3)))
    labels = labels.astype(np.int32)
    heights = np.where(region, heights, 0.0).astype(np.float32)
    if n and p.toe_ring:
        # below the growth tolerance lies the rest of the toe, spread by the DSM's blur: integrate the
        # heights as they are (noise averages out) over a ring as wide as that foot
        ring_m = toe_tol_m / math.tan(math.radians(30.0)) + 2.0 * p.shape.dsm_blur_m
        near = cv2.dilate(labels.astype(np.float32), _disk(max(1, round(ring_m / gsd_m)))).astype(np.int32)
        ring = (near > 0) & ~region & valid & ~machinery & (clab == 0) & (h0 <= toe_tol_m)
        labels = np.where(ring, near, labels).astype(np.int32)
        heights = np.where(ring, h0, heights).astype(np.float32)
        region = region | ring
    cand_of_pile = np.zeros(n + 1, np.int64)
    if n:
        np.maximum.at(cand_of_pile, labels[region], clab[region])
    by_label = {c.label: c for c in cands}
    piles = _pile_records(labels, n, heights, hgt, ground, gsd_m, origin_xy_m, p.ring_m,
                          [by_label[int(k)] for k in cand_of_pile[1:]])  # fmt: skip
    volume = float(np.sum(heights, dtype=np.float64) * cell)
    area_total = float(region.sum() * cell)
    uncertain_m3 = float(sum(c.volume_m3 for c in cands if c.cls == UNCERTAIN))
    unc = volume_uncertainty(piles, area_total, float(noise_m), gsd_m, p.corr_length_m, volume_m3=volume,
                             stereo_bias_pct=p.stereo_bias_pct, uncertain_m3=uncertain_m3)  # fmt: skip
    ndsm = np.where(region, heights, 0.0).astype(np.float32)
    ndsm[~valid & ~region] = np.nan
    for c in cands:
        if not c.counted and c.volume_m3 >= 0.01 * max(volume, 1.0):
            log.info("left out: %s at (%.0f, %.0f) holding %.0f m3 (%.1f %% of the date): %s", c.cls, c.centroid_x_m,
                     c.centroid_y_m, c.volume_m3, 100 * c.volume_m3 / max(volume, 1.0), c.reason)  # fmt: skip
        elif c.cls == UNCERTAIN:
            log.info("counted in doubt: %.0f m3 at (%.0f, %.0f): %s", c.volume_m3, c.centroid_x_m, c.centroid_y_m, c.reason)
    log.info("volume %.0f m3 (strict %.0f m3) +- %.0f m3 in %d piles, %.0f m2; %d candidates, %.0f m3 uncertain",
             volume, volume_strict, unc, n, area_total, len(cands), uncertain_m3)  # fmt: skip
    return DateVolume(volume, volume_strict, area_total, unc, float(noise_m), ndsm, labels,
                      np.asarray(dtm, np.float32), piles, cands, clab, uncertain_m3, filled)  # fmt: skip


def _pile_records(labels: NDArrayi, n: int, heights: NDArrayf, hgt: NDArrayf, ground: NDArrayb, gsd_m: float,
                  origin_xy_m: tuple[float, float], ring_m: float, cands: list[Candidate]) -> tuple[Pile, ...]:  # fmt: skip
    """Per-pile volume, area, height, centroid and the DTM error measured on a ground ring around it."""
    if not n:
        return ()
    cell = gsd_m * gsd_m
    idx = np.arange(1, n + 1)
    r_idx, c_idx = np.nonzero(labels > 0)
    lab_r = labels[r_idx, c_idx]
    h_r = heights[r_idx, c_idx].astype(np.float64)
    w_sum = np.bincount(lab_r, h_r, n + 1)[1:]
    vol = w_sum * cell
    area = np.bincount(lab_r, minlength=n + 1)[1:] * cell
    hmax = np.zeros(n + 1, np.float64)
    np.maximum.at(hmax, lab_r, h_r)
    w_sum = np.maximum(w_sum, 1e-9)
    cx = origin_xy_m[0] + (np.bincount(lab_r, h_r * (c_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
    cy = origin_xy_m[1] - (np.bincount(lab_r, h_r * (r_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
    # ground ring of each pile: the ground cells within ring_m of it (label spread by a dilation)
    near = cv2.dilate(labels.astype(np.float32), _disk(max(1, round(ring_m / gsd_m)))).astype(np.int64)
    ring = ground & (near > 0)
    ring_lab, ring_h = near[ring], hgt[ring].astype(np.float64)
    order = np.argsort(ring_lab, kind="stable")
    ring_lab, ring_h = ring_lab[order], ring_h[order]
    starts, ends = np.searchsorted(ring_lab, idx, "left"), np.searchsorted(ring_lab, idx, "right")
    piles = []
    for k, lbl in enumerate(idx):
        vals = ring_h[starts[k] : ends[k]]
        med = float(np.median(vals)) if vals.size else float("nan")
        rstd = robust_std(vals)
        c = cands[k]
        piles.append(Pile(int(lbl), float(vol[k]), float(area[k]), float(hmax[k + 1]), float(cx[k]), float(cy[k]),
                          med, rstd, int(vals.size), dynamic=c.dynamic, cls=c.cls, reason=c.reason,
                          candidate=c.label))  # fmt: skip
    return tuple(piles)


def volume_uncertainty(piles: list[Pile] | tuple[Pile, ...], area_m2: float, noise_m: float, gsd_m: float = 1.0,
                       corr_length_m: float = 3.0, volume_m3: float = 0.0, stereo_bias_pct: float = 0.0,
                       uncertain_m3: float = 0.0) -> float:  # fmt: skip
    """1-sigma volume uncertainty of a date, m^3.

    ``sigma_V**2 = sigma_rand**2 + (sum_i A_i * sigma_dtm_i)**2 + (b V)**2 + U**2`` where

    * ``sigma_rand = noise_m * sqrt(area_m2 * L**2)`` (``L = max(corr_length_m, gsd_m)``): the cell
      heights' random noise, averaging over independent patches of ``L x L``;
    * ``sigma_dtm_i = sqrt(b_i**2 + (s_i / sqrt(n_i / L**2))**2)``: pile ``i``'s DTM error, with ``b_i``
      the median and ``s_i`` the robust std of the heights above the DTM on its ground ring (``n_i``
      cells); a systematic offset, summed linearly over the piles (conservative: the DTM is shared);
    * ``b = stereo_bias_pct / 100``: the stereo's systematic height error, shared by every pair of a
      date (the merged DSMs' heights on the true pile footprints are 0.3-2.0 % low on the simulator);
    * ``U = uncertain_m3``: the volume of the components whose class is uncertain, counted or not.

    >>> round(volume_uncertainty([], 0.0, 0.0, volume_m3=1000.0, stereo_bias_pct=1.0, uncertain_m3=0.0), 6)
    10.0
    """
    length = max(corr_length_m, gsd_m)
    noise = noise_m if np.isfinite(noise_m) else 0.0
    rand = noise * math.sqrt(max(area_m2, 0.0) * length**2)
    sys_sum = 0.0
    for p in piles:
        if p.ring_n == 0 or not np.isfinite(p.dtm_bias_m):
            s_dtm = noise
        else:
            n_eff = max(p.ring_n * gsd_m**2 / length**2, 1.0)
            s_dtm = math.sqrt(p.dtm_bias_m**2 + (p.ring_std_m if np.isfinite(p.ring_std_m) else noise) ** 2 / n_eff)
        sys_sum += p.area_m2 * s_dtm
    bias = stereo_bias_pct / 100.0 * volume_m3
    return float(math.sqrt(rand**2 + sys_sum**2 + bias**2 + uncertain_m3**2))


# --- the series -------------------------------------------------------------------------------------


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
    last = np.zeros(label_maps[0].shape, np.int32)  # last seen footprint of every track
    next_id = 1
    out: list[dict[int, int]] = []
    for lab in label_maps:
        n = int(lab.max())
        mapping: dict[int, int] = {}
        both = (lab > 0) & (last > 0)
        if n and both.any():
            code = lab[both].astype(np.int64) * (int(last.max()) + 1) + last[both]
            pairs, counts = np.unique(code, return_counts=True)
            cur, trk = pairs // (int(last.max()) + 1), pairs % (int(last.max()) + 1)
            area_cur = np.bincount(lab.ravel(), minlength=n + 1)
            area_trk = np.bincount(last.ravel())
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
            cur_tracks = lut[lab]
            # tracks seen now replace their old footprint
            seen = np.unique(cur_tracks[cur_tracks > 0])
            last[np.isin(last, seen)] = 0
            last = np.where(cur_tracks > 0, cur_tracks, last)
        out.append(mapping)
    return out


def without_machinery(dsm: NDArrayf, dtm: NDArrayf, gsd_m: float = 1.0, max_height_m: float = 30.0,
                      thin_width_m: float = 4.0, thin_excess_m: float = 3.0, buffer_m: float = 3.0) -> NDArrayf:  # fmt: skip
    """The DSM with machinery set to NaN: cells higher than ``max_height_m`` above the DTM, or thin
    objects (narrower than ``thin_width_m``) standing ``thin_excess_m`` above their surroundings
    (booms, jibs), each grown by ``buffer_m``.  Used for the std over time, which machinery moving
    between dates would otherwise light up (and with it the static structures it runs along).

    :returns: ``(H, W)`` float32 copy of ``dsm``, metres, NaN = void or machinery.
    """
    hgt = np.nan_to_num(np.asarray(dsm, np.float32) - np.asarray(dtm, np.float32), nan=0.0)
    opened = cv2.morphologyEx(hgt, cv2.MORPH_OPEN, _disk(max(1, int(math.ceil(thin_width_m / (2 * gsd_m))))))
    tall = (hgt > max_height_m) | (hgt - opened > thin_excess_m)
    tall = cv2.dilate(tall.astype(np.uint8), _disk(max(1, round(buffer_m / gsd_m)))).astype(bool)
    return np.where(tall, np.nan, dsm).astype(np.float32)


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
    piles: PileParams = PileParams()


def _usable(qa: DateQA | None, coverage_pct: float) -> bool:
    """A date takes part in the series unless an earlier stage said ``unusable`` or it has no DSM."""
    return coverage_pct > 0.0 and not (qa is not None and "unusable" in qa.flags)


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
                  aoi: NDArrayb | None = None) -> SeriesResult:  # fmt: skip
    """Dynamic mask, DTMs, piles and volumes of a series of aligned DSMs.

    A date is unusable -- a flagged row with unknown (NaN) volumes that takes no part in the dynamic
    mask or in its neighbours' evidence -- when an earlier stage flagged it ``unusable`` or it has no
    DSM.  A usable date below ``min_coverage_pct`` valid cells is flagged ``mostly_void`` and left out
    of the std (its volume is still computed, from what it has); a series with fewer than two usable
    dates gets the whole-AOI mask and every date is flagged ``whole_aoi_mask``.  After a first pass,
    each date whose candidates were rejected or in doubt is measured again with its neighbours'
    evidence (:func:`measure_volume`'s ``neighbours``), then the series flags (:func:`series_flags`).

    :param dsms: ``(T, H, W)`` aligned DSMs on the site grid, metres, NaN = void.
    :param dates: ``(T,)`` ISO dates.
    :param gsd_m: cell size, metres. :param origin_xy_m: UTM top-left corner of the grid.
    :param qa: per-date :class:`DateQA` (``None`` = unknown).
    :param shifts: per-date :class:`~stockvol.align.AlignResult` (``None`` = unknown).
    :param params: the :class:`SeriesParams`.
    :param workers: dates processed concurrently (threads; the kernels release the GIL).
    :param aoi: ``(H, W)`` bool AOI cells (``None`` = the whole grid): coverage is measured and piles
        are counted inside it.
    :returns: the :class:`SeriesResult`.
    """
    from concurrent.futures import ThreadPoolExecutor

    p = params
    dsms = np.asarray(dsms)
    if dsms.ndim != 3 or dsms.shape[0] != len(dates):
        raise ValueError(f"dsms {dsms.shape} does not match {len(dates)} dates")
    n_t = len(dates)
    aoi = np.ones(dsms.shape[1:], bool) if aoi is None else np.asarray(aoi, bool)
    coverage = np.array([100.0 * float(np.isfinite(d[aoi]).mean()) if aoi.any() else 0.0 for d in dsms])
    usable = [_usable(qa[t] if qa is not None else None, float(coverage[t])) for t in range(n_t)]
    for t in range(n_t):
        if not usable[t]:
            log.warning("%s: unusable (%s): left out of the series", dates[t],
                        "no DSM" if coverage[t] == 0 else "flagged by an earlier stage")  # fmt: skip
    use = [t for t in range(n_t) if usable[t]]
    pool = ThreadPoolExecutor(max(1, workers))
    try:
        dtms: list[NDArrayf | None] = [None] * n_t
        for t, d in zip(use, pool.map(lambda t: estimate_dtm(dsms[t], gsd_m, p.dtm_method, p.dtm_percentile), use)):
            dtms[t] = d
        # moving machinery is change too, but not stock: it stays out of the std over time
        still = np.full(dsms.shape, np.nan, np.float32)
        for t, s in zip(use, pool.map(lambda t: without_machinery(dsms[t], dtms[t], gsd_m, p.piles.max_height_m), use)):
            still[t] = s
        cov_std = np.where(usable, coverage, 0.0)
        dm = dynamic_mask(still, cov_std, gsd_m, p.std_threshold_m, p.min_coverage_pct, dilate_m=p.mask_dilate_m)

        static_h = _median_heights(dsms, dtms, use) if len(use) > 1 else None

        def vol_of(t: int, neighbours: tuple[Neighbour, ...] = ()) -> DateVolume:
            return measure_volume(dsms[t], dtms[t], dm.mask, gsd_m, origin_xy_m, p.piles, aoi, neighbours, static_h)

        vols: list[DateVolume | None] = [None] * n_t
        for t, v in zip(use, pool.map(vol_of, use)):
            vols[t] = v

        def revisit(t: int) -> DateVolume:
            nb = tuple(Neighbour(dates[k], vols[k].confident, vols[k].heights_m, vols[k].labels > 0)
                       for k in _neighbours(t, usable))  # fmt: skip
            return vol_of(t, nb)

        def could_change(t: int) -> bool:
            """Some candidate in doubt or rejected lies mostly on a neighbour's counted cells."""
            v = vols[t]
            if v.candidate_labels is None or all(c.cls == PILE for c in v.candidates):
                return False
            size = np.bincount(v.candidate_labels.ravel(), minlength=len(v.candidates) + 1)
            for k in _neighbours(t, usable):
                on = np.bincount(v.candidate_labels[vols[k].labels > 0], minlength=len(v.candidates) + 1)
                if any(c.cls != PILE and on[c.label] >= 0.5 * size[c.label] for c in v.candidates):
                    return True
            return False

        redo = [t for t in use if len(use) > 1 and could_change(t)]
        for t, v in zip(redo, list(pool.map(revisit, redo))):
            changed = sum(a.counted != b.counted or a.cls != b.cls for a, b in zip(v.candidates, vols[t].candidates))
            if changed:
                log.info("%s: %d component(s) decided again with the neighbouring dates' evidence", dates[t], changed)
            vols[t] = v
    finally:
        pool.shutdown()
    # the band volume of every footprint counted on some date: the classification-free reference of the flags
    ever = np.zeros(dsms.shape[1:], bool)
    for v in vols:
        if v is not None:
            ever |= v.labels > 0
    ever &= aoi
    band_m3 = np.zeros(n_t)
    for t in use:
        h = dsms[t] - dtms[t]
        sel = ever & np.isfinite(h) & (h >= p.piles.min_height_m) & (h <= p.piles.max_height_m)
        band_m3[t] = float(np.sum(h[sel], dtype=np.float64)) * gsd_m * gsd_m
    flags_series = series_flags(dates, vols, band_m3, p)
    label_maps = [v.labels if v is not None else np.zeros(dsms.shape[1:], np.int32) for v in vols]
    tracks = track_piles(label_maps)
    empty = _empty_volume(dsms.shape[1:])
    final = [replace(v if v is not None else empty, piles=tuple(replace(pl, track_id=tr[pl.label])
                                                                for pl in (v.piles if v is not None else ())))
             for v, tr in zip(vols, tracks)]  # fmt: skip
    rows = []
    for t, date in enumerate(dates):
        q = qa[t] if qa is not None and qa[t] is not None else DateQA()
        sh = shifts[t] if shifts is not None else None
        flags = list(q.flags)
        if not usable[t]:
            flags += [] if "unusable" in flags else ["unusable"]
            if coverage[t] == 0.0:
                flags.append("no_dsm")
        elif coverage[t] < p.min_coverage_pct:
            flags.append("mostly_void")
            log.warning("%s: only %.0f%% of the DSM is valid: flagged, left out of the std", date, coverage[t])
        if "whole_aoi_fallback" in dm.flags:
            flags.append("whole_aoi_mask")
        if sh is not None:
            flags += [f if f.startswith("align_") else f"align_{f}" for f in sh.flags]
        flags += flags_series[t]
        v = final[t]
        nan = math.nan
        if usable[t]:
            vals = (v.volume_m3, v.uncertainty_m3, v.area_m2, v.volume_strict_m3, v.uncertain_m3,
                    sum(c.volume_m3 for c in v.candidates if not c.counted))  # fmt: skip
        else:
            vals = (nan, nan, nan, nan, nan, nan)
        rows.append(VolumeRow(date, vals[0], vals[1], vals[2], q.n_scenes, q.n_pairs, float(coverage[t]), q.ba_rms_px,
                              q.inter_pair_std_m, sh.dx_m if sh else nan, sh.dy_m if sh else nan,
                              sh.dz_m if sh else nan, tuple(dict.fromkeys(flags)), vals[3], len(v.piles), v.noise_m,
                              vals[4], vals[5]))  # fmt: skip
    return SeriesResult(tuple(dates), tuple(rows), dm, tuple(final))


def _median_heights(dsms: NDArrayf, dtms: list[NDArrayf | None], use: list[int]) -> NDArrayf:
    """``(H, W)`` per-cell median over the dates ``use`` of the heights above their DTMs (NaN: never valid).

    Where nothing changed it is the same surface measured ``len(use)`` times, with less noise than any
    one date; machinery present on a minority of the dates drops out."""
    stack = np.stack([dsms[t] - dtms[t] for t in use]).astype(np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells stay NaN
        return np.nanmedian(stack, axis=0).astype(np.float32)


def _empty_volume(shape: tuple[int, ...]) -> DateVolume:
    """The :class:`DateVolume` of an unusable date: nothing measured."""
    z = np.zeros(shape, np.float32)
    return DateVolume(math.nan, math.nan, math.nan, math.nan, math.nan, np.full(shape, np.nan, np.float32),
                      np.zeros(shape, np.int32), z, ())  # fmt: skip


# --- series outputs (in-memory; io.py writes them) --------------------------------------------------


def series_dataset(result: SeriesResult, dsms: NDArrayf, grid: Grid) -> Any:
    """The series as an ``xarray.Dataset`` on ``(time, y, x)`` with its CRS (rioxarray).

    Variables: ``dsm`` (aligned DSMs, m), ``ndsm`` (pile heights above the DTM, m, 0 off piles),
    ``pile_label`` (per-date labels), ``dynamic_mask`` and ``height_std`` on ``(y, x)``, and the table's
    ``volume_m3``, ``volume_strict_m3``, ``uncertainty_m3`` on ``time``.  ``x``/``y`` are UTM cell centres.
    """
    import rioxarray  # noqa: F401  (registers the .rio accessor)
    import xarray as xr

    x, y = grid.cell_centers()
    time = np.array(result.dates, dtype="datetime64[ns]")
    ds = xr.Dataset(
        {
            "dsm": (("time", "y", "x"), np.asarray(dsms, np.float32), {"units": "m", "long_name": "aligned DSM"}),
            "ndsm": (("time", "y", "x"), np.stack([v.ndsm for v in result.volumes]),
                     {"units": "m", "long_name": "pile height above the DTM"}),
            "pile_label": (("time", "y", "x"), np.stack([v.labels for v in result.volumes]).astype(
                np.int16 if max(int(v.labels.max()) for v in result.volumes) < 32767 else np.int32)),
            "dynamic_mask": (("y", "x"), result.mask.mask.astype(np.uint8)),
            "height_std": (("y", "x"), result.mask.std_m, {"units": "m"}),
            "volume_m3": (("time",), np.array([r.volume_m3 for r in result.rows]), {"units": "m3"}),
            "volume_strict_m3": (("time",), np.array([r.volume_strict_m3 for r in result.rows]), {"units": "m3"}),
            "uncertainty_m3": (("time",), np.array([r.uncertainty_m3 for r in result.rows]), {"units": "m3"}),
        },
        coords={"time": time, "y": y[:, 0], "x": x[0, :]},
        attrs={"dynamic_mask_threshold_m": result.mask.threshold_m, "flags": ";".join(result.mask.flags)},
    )  # fmt: skip
    return ds.rio.write_crs(f"EPSG:{grid.epsg}")


def _candidate_props(c: Candidate) -> dict[str, Any]:
    """JSON-able figures of a candidate (floats rounded, NaN/inf as null)."""
    def r(x: float, nd: int = 2) -> float | None:
        return round(float(x), nd) if math.isfinite(x) else None

    return {"class": c.cls, "counted": c.counted, "reason": c.reason, "volume_m3": r(c.volume_m3, 1),
            "area_m2": r(c.area_m2, 1), "top_m": r(c.top_m), "slope_deg": r(c.slope_deg, 1),
            "slope_sigma_deg": r(c.slope_sigma_deg, 1), "wall_slope_deg": r(c.wall_slope_deg, 1),
            "height_width_deg": r(c.ridge_deg, 1), "fullness": r(c.fullness, 3), "convexity": r(c.convexity, 3),
            "dynamic": c.dynamic, "centroid_x_m": r(c.centroid_x_m), "centroid_y_m": r(c.centroid_y_m)}  # fmt: skip


def piles_geojson(result: SeriesResult, grid: Grid) -> dict[str, Any]:
    """Every date's candidate outlines, kept or rejected, as a GeoJSON FeatureCollection (lon/lat, WGS84).

    Properties: ``date``, ``class`` (``pile``, ``uncertain``, ``wall``, ``narrow``, ``convex``),
    ``counted``, ``reason``, the measured shape (:class:`Candidate`), ``volume_m3``; counted ones also
    ``pile_id`` (stable track id), ``max_height_m``, ``centroid_lon``/``centroid_lat`` (volume-weighted)
    and ``dtm_bias_m``.  Outlines follow the cell edges.
    """
    from rasterio.features import shapes

    from stockvol.geo import utm_to_lonlat

    features: list[dict[str, Any]] = []
    for date, vol in zip(result.dates, result.volumes):
        if vol.candidate_labels is None or not vol.candidates:
            continue
        pile_of = {pl.candidate: pl for pl in vol.piles}
        by_label = {c.label: c for c in vol.candidates}
        geoms: dict[int, list[Any]] = {}
        labels = vol.candidate_labels.astype(np.int32)
        for geom, value in shapes(labels, mask=labels > 0, connectivity=8, transform=grid.transform):
            geoms.setdefault(int(value), []).append(geom["coordinates"])
        for label, polys in geoms.items():
            c = by_label[label]
            rings_ll = []
            for poly in polys:
                rings = []
                for ring in poly:
                    xy = np.asarray(ring, np.float64)
                    lon, lat = utm_to_lonlat(xy[:, 0], xy[:, 1], grid.epsg)
                    rings.append(np.c_[lon, lat].round(8).tolist())
                rings_ll.append(rings)
            geometry = ({"type": "Polygon", "coordinates": rings_ll[0]} if len(rings_ll) == 1
                        else {"type": "MultiPolygon", "coordinates": rings_ll})  # fmt: skip
            props: dict[str, Any] = {"date": date, **_candidate_props(c)}
            pl = pile_of.get(label)
            if pl is not None:
                clon, clat = utm_to_lonlat(np.array([pl.centroid_x_m]), np.array([pl.centroid_y_m]), grid.epsg)
                props.update({"pile_id": pl.track_id, "volume_m3": round(pl.volume_m3, 2),
                              "max_height_m": round(pl.max_height_m, 3), "centroid_lon": float(clon[0]),
                              "centroid_lat": float(clat[0]),
                              "dtm_bias_m": round(pl.dtm_bias_m, 3) if np.isfinite(pl.dtm_bias_m) else None})  # fmt: skip
            features.append({"type": "Feature", "geometry": geometry, "properties": props})
    return {"type": "FeatureCollection", "features": features}


def date_summary(result: SeriesResult, index: int) -> dict[str, Any]:
    """JSON-able summary of one date: its table row, its piles (UTM centroids) and every candidate with its class."""
    row = result.rows[index]
    out: dict[str, Any] = {k: v for k, v in zip(VOLUME_COLUMNS, row.values())}
    out["flags"] = list(row.flags)
    vol = result.volumes[index]
    out["piles"] = [{"pile_id": p.track_id, "volume_m3": p.volume_m3, "area_m2": p.area_m2,
                     "max_height_m": p.max_height_m, "centroid_x_m": p.centroid_x_m, "centroid_y_m": p.centroid_y_m,
                     "dtm_bias_m": p.dtm_bias_m if np.isfinite(p.dtm_bias_m) else None, "dynamic": p.dynamic,
                     "class": p.cls, "reason": p.reason}
                    for p in vol.piles]  # fmt: skip
    out["candidates"] = [_candidate_props(c) for c in vol.candidates]
    out["mask_threshold_m"] = result.mask.threshold_m
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


VOLUME_KEYS = frozenset({"dtm", "dtm_percentile", "min_height_m", "max_height_m", "toe_tolerance_m", "std_threshold_m",
                         "max_void_share", "toe_max_m", "low_seed_m", "min_pile_area_m2", "mask_dilate_m", "static_piles", "classify",
                         "max_repose_deg", "dsm_blur_m", "envelope_slope_deg", "stereo_bias_pct", "band_ratio_tol",
                         "jump_share", "uncertain_share", "toe_ring"})  # fmt: skip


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
                    dsm_blur_m=get("dsm_blur_m", d_sh.dsm_blur_m))  # fmt: skip
    piles = replace(d_p, min_height_m=get("min_height_m", d_p.min_height_m),
                    max_height_m=get("max_height_m", d_p.max_height_m), toe_tol_m=toe if toe > 0 else None,
                    toe_max_m=get("toe_max_m", d_p.toe_max_m), min_pile_area_m2=get("min_pile_area_m2", d_p.min_pile_area_m2),
                    low_seed_m=(low if (low := get("low_seed_m", d_p.low_seed_m or 0.0)) > 0 else None),
                    static_piles=get("static_piles", d_p.static_piles), classify=get("classify", d_p.classify),
                    envelope_slope_deg=get("envelope_slope_deg", d_p.envelope_slope_deg),
                    stereo_bias_pct=get("stereo_bias_pct", d_p.stereo_bias_pct),
                    toe_ring=get("toe_ring", d_p.toe_ring), shape=shape)  # fmt: skip
    return SeriesParams(dtm_method=get("dtm", d_s.dtm_method), dtm_percentile=get("dtm_percentile", d_s.dtm_percentile),
                        std_threshold_m=thr if thr > 0 else None,
                        min_coverage_pct=100.0 * (1.0 - get("max_void_share", 1.0 - d_s.min_coverage_pct / 100.0)),
                        mask_dilate_m=get("mask_dilate_m", d_s.mask_dilate_m),
                        band_ratio_tol=get("band_ratio_tol", d_s.band_ratio_tol),
                        jump_share=get("jump_share", d_s.jump_share),
                        uncertain_share=get("uncertain_share", d_s.uncertain_share), piles=piles)  # fmt: skip


def series_from_config(dsms: NDArrayf, dates: list[str], grid: Grid, qa: list[DateQA], shifts: list[Any],
                       cfg: dict[str, Any], workers: int = 1, aoi: NDArrayb | None = None) -> SeriesResult:  # fmt: skip
    """:func:`volume_series` with the workflow's ``volume:`` config section (:func:`params_from_config`)."""
    return volume_series(dsms, dates, grid.gsd_m, (grid.x0_m, grid.y0_m), qa, shifts, params_from_config(cfg),
                         workers=workers, aoi=aoi)  # fmt: skip
