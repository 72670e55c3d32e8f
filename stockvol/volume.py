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
* **Uncertainty** (documented in :func:`volume_uncertainty`): random height noise over the piles'
  area with a correlation length, plus each pile's local DTM error measured on a ground ring around it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.grid import Grid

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
    """One stockpile of one date (a connected component of the grown pile region).

    :ivar label: component label in :attr:`DateVolume.labels` (1..n).
    :ivar volume_m3: full-height volume above the DTM. :ivar area_m2: footprint.
    :ivar max_height_m: highest cell above the DTM. :ivar centroid_x_m, centroid_y_m: volume-weighted
        centroid, UTM metres (cell centres). :ivar dtm_bias_m: median height above the DTM of the ground
        ring around the pile (its local DTM error). :ivar track_id: id stable across dates (0 = untracked).
    :ivar dynamic: found through the dynamic mask (``False``: a static, pile-shaped component).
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


@dataclass(frozen=True)
class DateVolume:
    """Volume of one date.

    :ivar volume_m3: full-height volume of the piles grown to their toes.
    :ivar volume_strict_m3: the paper's strict volume (mask x nDSM cells within the band only).
    :ivar area_m2: total pile footprint. :ivar uncertainty_m3: 1-sigma volume uncertainty.
    :ivar noise_m: per-cell height noise used for the uncertainty, metres.
    :ivar ndsm: ``(H, W)`` float32 heights above the DTM inside the piles, 0 elsewhere, NaN on voids.
    :ivar labels: ``(H, W)`` int32 pile labels (0 = no pile). :ivar dtm: ``(H, W)`` float32 DTM.
    :ivar piles: per-pile figures.
    :ivar n_undecided: unchanged components rejected only by the static limit (their flank slope is
        between ``max_static_flank_slope_deg`` and ``max_flank_slope_deg``): another date may vouch for them.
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
    n_undecided: int = 0


def fill_holes(region: NDArrayb) -> NDArrayb:
    """``region`` plus the background components (4-connected) that do not touch the border."""
    lab, n = ndi.label(~region)
    if n == 0:
        return region.copy()
    border = np.unique(np.r_[lab[0, :], lab[-1, :], lab[:, 0], lab[:, -1]])
    hole = np.ones(n + 1, bool)
    hole[border] = False
    hole[0] = False
    return region | hole[lab]


def _robust_std(values: NDArrayf, empty: float, max_n: int = 200_000) -> float:
    """1.4826 x MAD of ``values`` (a regular subsample of at most ~``max_n``); ``empty`` when there are none."""
    sub = np.asarray(values).ravel()[:: max(1, np.size(values) // max_n)]
    return 1.4826 * float(np.median(np.abs(sub - np.median(sub)))) if sub.size else empty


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


def label_quantile(values: NDArrayf, labels: NDArrayi, n: int, q: float) -> NDArrayf:
    """Per-label ``q``-quantile (lower) of ``values`` for labels ``0..n``; NaN for empty labels."""
    order = np.lexsort((values, labels))
    lab_s, val_s = labels[order], values[order]
    counts = np.bincount(lab_s, minlength=n + 1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full(n + 1, np.nan)
    ok = counts > 0
    out[ok] = val_s[(starts + np.floor(q * (counts - 1)).astype(np.int64))[ok]]
    return out


def flank_slope(h_m: NDArrayf, labels: NDArrayi, n: int, surface: NDArrayb, gsd_m: float = 1.0,
                low_m: float = 1.0, min_high_m: float = 3.0, top_share: float = 0.5,
                cut: NDArrayb | None = None) -> tuple[NDArrayf, NDArrayf]:  # fmt: skip
    """Mean slope of each component's flank, from its toe to half its height, degrees.

    The flank of component ``k`` is the band of its ``surface`` cells between ``low_m`` and
    ``high_k = max(min_high_m, top_share * top_k)`` above the ground (``top_k``: 95th percentile of
    its heights); its mean horizontal width is the band's area over the mean length of its two
    boundaries, so the slope is ``atan((high_k - low_m) / width)``: about the angle of repose for a
    pile (a cut face on one side barely moves it), and the blur of the DSM for a vertical wall
    (60-80 deg for a 5-16 m building) -- whatever its height, where a fixed band of 1-3 m would not
    separate them.  Cells of a component outside ``surface`` (bridged machinery, voids) count as
    inside both boundaries, and the boundary cells next to ``cut`` cells standing higher than the
    component's top (machinery against the pile, which hides its flank) are not counted.

    :param h_m: ``(H, W)`` heights above the DTM, metres (no NaN). :param labels: ``(H, W)`` components 1..n.
    :param surface: ``(H, W)`` bool, the cells whose height is the pile's own.
    :param cut: ``(H, W)`` bool or ``None``, cells that hide the flank (machinery).
    :returns: ``(slope_deg, top_m)``, each ``(n + 1,)`` (index 0 unused); 90 deg where there is no flank.
    """
    inside = labels > 0
    top = label_quantile(h_m[inside & surface], labels[inside & surface], n, 0.95)
    high = np.maximum(min_high_m, top_share * np.nan_to_num(top))
    hc = high[labels]
    other = inside & ~surface
    upper = inside & ((surface & (h_m >= hc)) | other)
    lower = inside & ((surface & (h_m >= low_m)) | other)
    band = lower & ~upper
    k = np.ones((3, 3), np.uint8)
    hidden = np.zeros(labels.shape, bool)
    if cut is not None and cut.any():  # machinery standing higher than the pile next to it
        near = ndi.grey_dilation(labels, size=(5, 5))
        above = cut & (near > 0) & (h_m > np.nan_to_num(top)[near] + 1.0)
        hidden = cv2.dilate(above.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)

    def boundary_m(a: NDArrayb) -> NDArrayf:
        edge = a & ~cv2.erode(a.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        edge &= ~hidden
        return np.bincount(labels[edge], minlength=n + 1) * gsd_m

    length_m = 0.5 * (boundary_m(upper) + boundary_m(lower))
    width_m = np.bincount(labels[band], minlength=n + 1) * gsd_m * gsd_m / np.maximum(length_m, 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.degrees(np.arctan2(high - low_m, width_m))
    return np.where(width_m > 0, slope, 90.0), top


def measure_volume(
    dsm: NDArrayf,
    dtm: NDArrayf,
    mask: NDArrayb,
    gsd_m: float = 1.0,
    origin_xy_m: tuple[float, float] = (0.0, 0.0),
    min_height_m: float = 3.0,
    max_height_m: float = 30.0,
    toe_tol_m: float | None = None,
    toe_max_m: float = 10.0,
    seed_open_m: float = 1.0,
    min_pile_area_m2: float = 50.0,
    min_mask_share: float = 0.2,
    static_piles: bool = True,
    max_flank_slope_deg: float = 55.0,
    max_static_flank_slope_deg: float = 50.0,
    toe_band_min_m: float = 1.0,
    machinery_buffer_m: float = 1.0,
    steep_excess_m: float = 1.0,
    steep_radius_m: float = 8.0,
    bridge_m: float = 14.0,
    ring_m: float = 5.0,
    noise_m: float | None = None,
    corr_length_m: float = 3.0,
    aoi: NDArrayb | None = None,
    stock_elsewhere: NDArrayb | None = None,
) -> DateVolume:
    """Piles and volumes of one date (see the module docstring).

    :param dsm: ``(H, W)`` aligned DSM, metres, NaN = void.
    :param dtm: ``(H, W)`` DTM, metres.
    :param mask: ``(H, W)`` bool dynamic mask.
    :param gsd_m: cell size, metres.
    :param origin_xy_m: UTM ``(x, y)`` of the grid's top-left corner (for the pile centroids).
    :param min_height_m: lower bound of the band that finds the piles (the paper's 3 m).
    :param max_height_m: upper bound (the paper's 30 m): higher cells are machinery, never pile.
    :param toe_tol_m: the piles grow to their toes through cells higher than this above the DTM,
        metres; ``None`` = data-driven: twice the robust std of the heights of the ground (the cells
        within 1 m of the DTM away from the band and machinery), at least 0.1 m -- a fixed 0.3 m
        leaves out the foot of every pile where the DSM is a little low (0.2-0.4 % of the volume on
        the simulated sites).
    :param toe_max_m: maximum growth distance from the band, metres.
    :param seed_open_m: opening radius applied to the band (drops booms and thin structures), metres.
    :param min_pile_area_m2: smaller seed components are dropped.
    :param min_mask_share: a band component is a (dynamic) pile when at least this share of it is in the mask.
    :param static_piles: also keep the components outside the mask (untouched piles); ``False`` = the
        paper's mask-only selection.
    :param max_flank_slope_deg: granular material cannot stand steeper than its angle of repose
        (at most about 45 deg): a component whose mean flank slope (:func:`flank_slope`) is steeper than
        this is a wall (building, bunker, machine part), not a pile, changing or not; and the part of
        the surface above the :func:`granular_envelope` of this slope by more than ``steep_excess_m``
        is machinery (booms, counterweights), never pile.
    :param max_static_flank_slope_deg: the same test for a component outside the dynamic mask: with
        no change to show it is stock, an unchanged component must look granular beyond doubt
        (conveyor galleries, blurred by the DSM, measure 53-54 deg), degrees.
    :param toe_band_min_m: lower height of the flank (above the ground noise), metres.
    :param steep_excess_m: see ``max_flank_slope_deg``, metres.
    :param steep_radius_m: radius of the envelope's cone: steep objects up to twice this wide are cut, metres.
    :param machinery_buffer_m: cells this close to a > ``max_height_m`` cell count as machinery.
    :param bridge_m: machinery up to this wide crossing or standing on a pile is bridged (its cells
        interpolated), metres: a 2.5 m boom or a 4-6 m mast or counterweight comes out 8-12 m wide in a
        1 m stereo DSM.  Only concavities of the pile close, so a machine beside a straight flank
        is not taken in.
    :param ring_m: width of the ground ring around each pile that measures its DTM error, metres.
    :param noise_m: per-cell height noise (1 sigma) for the uncertainty; ``None`` = robust std of the
        heights above the DTM on the ground cells.
    :param corr_length_m: correlation length of the height noise, metres.
    :param aoi: ``(H, W)`` bool, the AOI's cells (``None`` = all): a pile is counted when most of its
        band lies inside; the grid's margin beyond the AOI only gives shifted dates room.
    :param stock_elsewhere: ``(H, W)`` bool or ``None``: cells counted as pile on other dates of the
        series.  An unchanged component between the two slope limits is a pile when at least half
        of it lies there -- the same heap, measured clearly granular on another date.
    :returns: the :class:`DateVolume`.
    """
    valid = np.isfinite(dsm)
    aoi = np.ones(dsm.shape, bool) if aoi is None else np.asarray(aoi, bool)
    hgt = np.where(valid, dsm - dtm, np.nan).astype(np.float32)
    cell = gsd_m * gsd_m
    in_band = valid & (hgt >= min_height_m) & (hgt <= max_height_m)
    band = in_band & mask & aoi
    volume_strict = float(np.sum(hgt[band], dtype=np.float64) * cell)

    high = valid & (hgt > max_height_m)
    h0 = np.nan_to_num(hgt, nan=0.0).astype(np.float32)
    if steep_excess_m > 0 and max_flank_slope_deg < 90:  # steeper than any bulk material: booms, jibs, counterweights, galleries, walls
        # voids count as high (a void's rim must not look like a peak standing above a pit)
        top = np.where(valid, np.clip(h0, 0.0, max_height_m), max_height_m)
        envelope = granular_envelope(top, gsd_m, max_flank_slope_deg, steep_radius_m)
        high |= valid & (np.minimum(h0, max_height_m) - envelope > steep_excess_m)
    buf = int(round(machinery_buffer_m / gsd_m))
    machinery = cv2.dilate(high.astype(np.uint8), _disk(buf)).astype(bool) if buf > 0 else high
    seeds = cv2.morphologyEx((in_band & ~machinery).astype(np.uint8), cv2.MORPH_OPEN,
                             _disk(round(seed_open_m / gsd_m))).astype(bool)  # fmt: skip
    lab, n = ndi.label(seeds, structure=np.ones((3, 3)))
    dynamic = np.zeros(n + 1, bool)
    if n:  # candidate piles: band components large enough; dynamic = enough of it inside the mask
        size = np.bincount(lab.ravel(), minlength=n + 1)
        inside = np.bincount(lab.ravel(), weights=mask.ravel().astype(np.float64), minlength=n + 1)
        in_aoi = np.bincount(lab.ravel(), weights=aoi.ravel().astype(np.float64), minlength=n + 1)
        big = (size * cell >= min_pile_area_m2) & (in_aoi >= 0.5 * size)
        dynamic = big & (inside >= min_mask_share * np.maximum(size, 1))
        big[0] = dynamic[0] = False
        seeds = (big if static_piles else dynamic)[lab]
    if toe_tol_m is None:
        near_band = cv2.dilate(in_band.astype(np.uint8), _disk(max(1, round(toe_max_m / gsd_m)))).astype(bool)
        sigma = _robust_std(h0[valid & ~near_band & ~machinery & (np.abs(h0) < 1.0)], 0.15)
        toe_tol_m = max(0.1, 2.0 * sigma)
        log.debug("toe tolerance %.2f m (ground noise %.3f m)", toe_tol_m, sigma)
    allowed = valid & (hgt > toe_tol_m) & ~machinery
    grown = _geodesic_grow(seeds, allowed, int(math.ceil(toe_max_m / gsd_m)))
    # machinery crossing a pile (a boom) cuts it: bridge the cut where the pile closes over it
    bridge_px = buf + int(math.ceil(bridge_m / (2 * gsd_m)))
    closed = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_CLOSE, _disk(bridge_px)).astype(bool)
    region = fill_holes(grown | (closed & machinery))
    n_undecided = 0
    if n and max_flank_slope_deg < 90:
        # a pile is granular: its flanks are no steeper than the angle of repose, where the walls of
        # buildings, bunkers and machine parts are vertical (blurred to 60-80 deg by the DSM)
        glab, gn = ndi.label(region, structure=np.ones((3, 3)))
        slope_deg, top_m = flank_slope(h0, glab, gn, grown, gsd_m, toe_band_min_m, min_height_m, cut=machinery)
        dyn_g = np.bincount(glab[seeds], weights=dynamic[lab[seeds]].astype(np.float64), minlength=gn + 1) > 0
        keep_g = np.where(dyn_g, slope_deg <= max_flank_slope_deg,
                          static_piles & (slope_deg <= max_static_flank_slope_deg))  # fmt: skip
        undecided = static_piles & ~dyn_g & (slope_deg > max_static_flank_slope_deg) & (slope_deg <= max_flank_slope_deg)
        undecided[0] = False
        n_undecided = int(undecided.sum())
        if stock_elsewhere is not None and n_undecided:
            size_g = np.bincount(glab.ravel(), minlength=gn + 1)
            there = np.bincount(glab[stock_elsewhere], minlength=gn + 1)
            vouched = undecided & (there >= 0.5 * np.maximum(size_g, 1))
            keep_g |= vouched
            n_undecided = int((undecided & ~vouched).sum())
        if log.isEnabledFor(logging.DEBUG):
            cyx = ndi.center_of_mass(np.ones_like(glab), glab, range(1, gn + 1)) if gn else []
            for g in range(1, gn + 1):
                log.debug("component at (row %.0f, col %.0f): top %.1f m, flank slope %.1f deg, dynamic %s, kept %s",
                          *cyx[g - 1], top_m[g], slope_deg[g], dyn_g[g], keep_g[g])  # fmt: skip
        keep_g[0] = False
        region &= keep_g[glab]
        seeds &= region
    bad = region & (~valid | machinery)  # enclosed voids and machinery: interpolate the pile's heights
    heights = np.where(region, np.nan_to_num(hgt, nan=0.0), 0.0).astype(np.float32)
    if bad.any():
        heights = _fill_by_interpolation(heights, region & ~bad, bad)
        heights[~region] = 0.0
    heights = np.clip(heights, 0.0, None)
    seed_dyn = seeds & dynamic[lab] if lab.size else seeds
    labels, n = ndi.label(region, structure=np.ones((3, 3)))
    labels = labels.astype(np.int32)
    is_dynamic = np.bincount(labels[seed_dyn], minlength=n + 1) > 0

    # ground cells and noise
    ground = valid & ~region & ~machinery & (np.abs(hgt) < 2.0)
    if noise_m is None:
        noise_m = _robust_std(hgt[ground], float("nan"))

    piles: list[Pile] = []
    if n:
        idx = np.arange(1, n + 1)
        r_idx, c_idx = np.nonzero(region)
        lab_r = labels[r_idx, c_idx]
        h_r = heights[r_idx, c_idx].astype(np.float64)
        w_sum = np.bincount(lab_r, h_r, n + 1)[1:]
        vol = w_sum * cell
        area = np.bincount(lab_r, minlength=n + 1)[1:] * cell
        hmax = np.zeros(n + 1, np.float64)
        np.maximum.at(hmax, lab_r, h_r)
        hmax = hmax[1:]
        w_sum = np.maximum(w_sum, 1e-9)
        cx = origin_xy_m[0] + (np.bincount(lab_r, h_r * (c_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
        cy = origin_xy_m[1] - (np.bincount(lab_r, h_r * (r_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
        # ground ring of each pile: the ground cells within ring_m of it (label spread by a dilation)
        near = cv2.dilate(labels.astype(np.float32), _disk(max(1, round(ring_m / gsd_m)))).astype(np.int64)
        ring = ground & (near > 0)
        ring_lab, ring_h = near[ring], hgt[ring].astype(np.float64)
        order = np.argsort(ring_lab, kind="stable")
        ring_lab, ring_h = ring_lab[order], ring_h[order]
        starts = np.searchsorted(ring_lab, idx, "left")
        ends = np.searchsorted(ring_lab, idx, "right")
        for k, lbl in enumerate(idx):
            vals = ring_h[starts[k] : ends[k]]
            if vals.size:
                med = float(np.median(vals))
                rstd = 1.4826 * float(np.median(np.abs(vals - med)))
            else:
                med, rstd = float("nan"), float("nan")
            piles.append(Pile(int(lbl), float(vol[k]), float(area[k]), float(hmax[k]), float(cx[k]), float(cy[k]),
                              med, rstd, int(vals.size), dynamic=bool(is_dynamic[lbl])))  # fmt: skip
    volume = float(np.sum(heights, dtype=np.float64) * cell)
    area_total = float(region.sum() * cell)
    unc = volume_uncertainty(piles, area_total, float(noise_m), gsd_m, corr_length_m)
    ndsm = np.where(region, heights, 0.0).astype(np.float32)
    ndsm[~valid & ~region] = np.nan
    log.info("volume %.0f m3 (strict %.0f m3) +- %.0f m3 in %d piles, %.0f m2", volume, volume_strict, unc, n,
             area_total)  # fmt: skip
    return DateVolume(volume, volume_strict, area_total, unc, float(noise_m), ndsm, labels,
                      np.asarray(dtm, np.float32), tuple(piles), n_undecided)  # fmt: skip


def volume_uncertainty(piles: list[Pile] | tuple[Pile, ...], area_m2: float, noise_m: float, gsd_m: float = 1.0,
                       corr_length_m: float = 3.0) -> float:  # fmt: skip
    """1-sigma volume uncertainty of a date, m^3.

    ``sigma_V**2 = sigma_rand**2 + (sum_i A_i * sigma_dtm_i)**2`` where

    * ``sigma_rand = noise_m * sqrt(area_m2 * L**2)`` (``L = max(corr_length_m, gsd_m)``): the cell
      heights' random noise, averaging over independent patches of ``L x L``;
    * ``sigma_dtm_i = sqrt(b_i**2 + (s_i / sqrt(n_i / L**2))**2)``: pile ``i``'s DTM error, with ``b_i``
      the median and ``s_i`` the robust std of the heights above the DTM on its ground ring (``n_i``
      cells); a systematic offset, summed linearly over the piles (conservative: the DTM is shared).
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
    return float(math.sqrt(rand**2 + sys_sum**2))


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

    def values(self) -> list[Any]:
        return [";".join(self.flags) if k == "flags" else getattr(self, k) for k in VOLUME_COLUMNS]


VOLUME_COLUMNS = ("date", "volume_m3", "uncertainty_m3", "area_m2", "n_scenes", "n_pairs", "coverage_pct", "ba_rms_px",
                  "inter_pair_std_m", "shift_x_m", "shift_y_m", "shift_z_m", "flags", "volume_strict_m3", "n_piles",
                  "noise_m")  # fmt: skip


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


def volume_series(
    dsms: NDArrayf,
    dates: list[str] | tuple[str, ...],
    gsd_m: float = 1.0,
    origin_xy_m: tuple[float, float] = (0.0, 0.0),
    qa: list[DateQA] | None = None,
    shifts: list[Any] | None = None,
    dtm_method: str = "plane",
    dtm_percentile: float = 25.0,
    std_threshold_m: float | None = None,
    min_coverage_pct: float = 50.0,
    min_height_m: float = 3.0,
    max_height_m: float = 30.0,
    toe_tol_m: float | None = None,
    toe_max_m: float = 10.0,
    min_pile_area_m2: float = 50.0,
    mask_dilate_m: float = 5.0,
    static_piles: bool = True,
    max_flank_slope_deg: float = 55.0,
    max_static_flank_slope_deg: float = 50.0,
    workers: int = 1,
    aoi: NDArrayb | None = None,
) -> SeriesResult:
    """Dynamic mask, DTMs, piles and volumes of a series of aligned DSMs.

    A date below ``min_coverage_pct`` valid cells is flagged ``mostly_void`` and left out of the std
    (its volume is still computed, from what it has); a series with fewer than two usable dates gets
    the whole-AOI mask and every date is flagged ``whole_aoi_mask``.

    :param dsms: ``(T, H, W)`` aligned DSMs on the site grid, metres, NaN = void.
    :param dates: ``(T,)`` ISO dates.
    :param gsd_m: cell size, metres. :param origin_xy_m: UTM top-left corner of the grid.
    :param qa: per-date :class:`DateQA` (``None`` = unknown).
    :param shifts: per-date :class:`~stockvol.align.AlignResult` (``None`` = unknown).
    :param dtm_method: :data:`DTM_METHODS`. :param dtm_percentile: the percentile plane's percentile.
    :param std_threshold_m: dynamic-mask threshold, metres (``None``: data-driven).
    :param min_height_m: band lower bound, metres. :param max_height_m: band upper bound, metres.
    :param toe_tol_m: toe growth tolerance, metres (``None``: data-driven, see :func:`measure_volume`).
    :param toe_max_m: max toe growth, metres.
    :param min_pile_area_m2: smallest pile. :param mask_dilate_m: dilation of the dynamic mask, metres.
    :param static_piles: keep the pile-shaped components outside the mask (see :func:`measure_volume`).
    :param max_flank_slope_deg: pile-shape test and machinery envelope, degrees (90 = off: the paper's selection).
    :param max_static_flank_slope_deg: pile-shape test of the unchanged components, degrees.
    :param workers: dates processed concurrently (threads; the kernels release the GIL).
    :param aoi: ``(H, W)`` bool AOI cells (``None`` = the whole grid): coverage is measured and piles
        are counted inside it.
    :returns: the :class:`SeriesResult`.
    """
    dsms = np.asarray(dsms)
    if dsms.ndim != 3 or dsms.shape[0] != len(dates):
        raise ValueError(f"dsms {dsms.shape} does not match {len(dates)} dates")
    aoi = np.ones(dsms.shape[1:], bool) if aoi is None else np.asarray(aoi, bool)
    coverage = np.array([100.0 * float(np.isfinite(d[aoi]).mean()) if aoi.any() else 0.0 for d in dsms])
    def dtm_of(t: int) -> NDArrayf:
        if not np.isfinite(dsms[t]).any():
            log.warning("%s: the DSM is entirely void", dates[t])
            return np.full(dsms[t].shape, np.nan, np.float32)
        return estimate_dtm(dsms[t], gsd_m, dtm_method, dtm_percentile)

    def vol_of(t: int, stock_elsewhere: NDArrayb | None = None) -> DateVolume:
        return measure_volume(dsms[t], dtms[t], dm.mask, gsd_m, origin_xy_m, min_height_m, max_height_m, toe_tol_m,
                              toe_max_m, min_pile_area_m2=min_pile_area_m2, static_piles=static_piles,
                              max_flank_slope_deg=max_flank_slope_deg,
                              max_static_flank_slope_deg=max_static_flank_slope_deg, aoi=aoi,
                              stock_elsewhere=stock_elsewhere)  # fmt: skip

    def vouched(vols: list[DateVolume]) -> list[DateVolume]:
        # unchanged components between the two slope limits: a pile when another date counted them
        redo = [t for t, v in enumerate(vols) if v.n_undecided]
        if not redo or len(vols) < 2:
            return vols
        count = np.sum([v.labels > 0 for v in vols], axis=0, dtype=np.int16)
        out = list(vols)
        for t in redo:
            out[t] = vol_of(t, (count - (vols[t].labels > 0)) > 0)
            log.info("%s: %d unchanged component(s) between the slope limits; %d left out after looking at the "
                     "other dates", dates[t], vols[t].n_undecided, out[t].n_undecided)  # fmt: skip
        return out

    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(workers) as pool:
            dtms = list(pool.map(dtm_of, range(len(dates))))
            # moving machinery is change too, but not stock: it stays out of the std over time
            still = np.stack(list(pool.map(lambda t: without_machinery(dsms[t], dtms[t], gsd_m, max_height_m),
                                           range(len(dates)))))  # fmt: skip
            dm = dynamic_mask(still, coverage, gsd_m, std_threshold_m, min_coverage_pct, dilate_m=mask_dilate_m)
            vols = list(pool.map(vol_of, range(len(dates))))
        vols = vouched(vols)
    else:
        dtms = [dtm_of(t) for t in range(len(dates))]
        still = np.stack([without_machinery(dsms[t], dtms[t], gsd_m, max_height_m) for t in range(len(dates))])
        dm = dynamic_mask(still, coverage, gsd_m, std_threshold_m, min_coverage_pct, dilate_m=mask_dilate_m)
        vols = vouched([vol_of(t) for t in range(len(dates))])
    tracks = track_piles([v.labels for v in vols])
    vols = [replace(v, piles=tuple(replace(p, track_id=tr[p.label]) for p in v.piles)) for v, tr in zip(vols, tracks)]
    rows = []
    for t, date in enumerate(dates):
        q = qa[t] if qa is not None and qa[t] is not None else DateQA()
        sh = shifts[t] if shifts is not None else None
        flags = list(q.flags)
        if coverage[t] < min_coverage_pct:
            flags.append("mostly_void")
            log.warning("%s: only %.0f%% of the DSM is valid: flagged, left out of the std", date, coverage[t])
        if "whole_aoi_fallback" in dm.flags:
            flags.append("whole_aoi_mask")
        if sh is not None:
            flags += [f"align_{f}" for f in sh.flags]
        v = vols[t]
        if coverage[t] == 0.0:  # no DSM at all: the volume is unknown, not zero
            flags.append("no_dsm")
            v = replace(v, volume_m3=math.nan, uncertainty_m3=math.nan, area_m2=math.nan, volume_strict_m3=math.nan)
        rows.append(VolumeRow(date, v.volume_m3, v.uncertainty_m3, v.area_m2, q.n_scenes, q.n_pairs, float(coverage[t]),
                              q.ba_rms_px, q.inter_pair_std_m, sh.dx_m if sh else math.nan,
                              sh.dy_m if sh else math.nan, sh.dz_m if sh else math.nan, tuple(flags),
                              v.volume_strict_m3, len(v.piles), v.noise_m))  # fmt: skip
    return SeriesResult(tuple(dates), tuple(rows), dm, tuple(vols))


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


def piles_geojson(result: SeriesResult, grid: Grid) -> dict[str, Any]:
    """Every date's pile outlines as a GeoJSON FeatureCollection (polygons in lon/lat, WGS84).

    Properties: ``date``, ``pile_id`` (stable track id), ``volume_m3``, ``area_m2``, ``max_height_m``,
    ``centroid_lon``/``centroid_lat`` (volume-weighted), ``dtm_bias_m``.  Outlines follow the cell edges.
    """
    from rasterio.features import shapes

    from stockvol.geo import utm_to_lonlat

    features: list[dict[str, Any]] = []
    for date, vol in zip(result.dates, result.volumes):
        by_label = {p.label: p for p in vol.piles}
        geoms: dict[int, list[Any]] = {}
        for geom, value in shapes(vol.labels, mask=vol.labels > 0, connectivity=8, transform=grid.transform):
            geoms.setdefault(int(value), []).append(geom["coordinates"])
        for label, polys in geoms.items():
            p = by_label[label]
            rings_ll = []
            for poly in polys:
                rings = []
                for ring in poly:
                    xy = np.asarray(ring, np.float64)
                    lon, lat = utm_to_lonlat(xy[:, 0], xy[:, 1], grid.epsg)
                    rings.append(np.c_[lon, lat].round(8).tolist())
                rings_ll.append(rings)
            clon, clat = utm_to_lonlat(np.array([p.centroid_x_m]), np.array([p.centroid_y_m]), grid.epsg)
            geometry = ({"type": "Polygon", "coordinates": rings_ll[0]} if len(rings_ll) == 1
                        else {"type": "MultiPolygon", "coordinates": rings_ll})  # fmt: skip
            features.append({"type": "Feature", "geometry": geometry, "properties": {
                "date": date, "pile_id": p.track_id, "volume_m3": round(p.volume_m3, 2), "area_m2": p.area_m2,
                "max_height_m": round(p.max_height_m, 3), "centroid_lon": float(clon[0]),
                "centroid_lat": float(clat[0]), "dynamic": p.dynamic,
                "dtm_bias_m": None if not np.isfinite(p.dtm_bias_m)
                else round(p.dtm_bias_m, 3)}})  # fmt: skip
    return {"type": "FeatureCollection", "features": features}


def date_summary(result: SeriesResult, index: int) -> dict[str, Any]:
    """JSON-able summary of one date: its table row and its piles (UTM centroids)."""
    row = result.rows[index]
    out: dict[str, Any] = {k: v for k, v in zip(VOLUME_COLUMNS, row.values())}
    out["flags"] = list(row.flags)
    out["piles"] = [{"pile_id": p.track_id, "volume_m3": p.volume_m3, "area_m2": p.area_m2,
                     "max_height_m": p.max_height_m, "centroid_x_m": p.centroid_x_m, "centroid_y_m": p.centroid_y_m,
                     "dtm_bias_m": p.dtm_bias_m, "dynamic": p.dynamic}
                    for p in result.volumes[index].piles]  # fmt: skip
    out["mask_threshold_m"] = result.mask.threshold_m
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def series_from_config(dsms: NDArrayf, dates: list[str], grid: Grid, qa: list[DateQA], shifts: list[Any],
                       cfg: dict[str, Any], workers: int = 1, aoi: NDArrayb | None = None) -> SeriesResult:  # fmt: skip
    """:func:`volume_series` with the workflow's ``volume:`` config section (keys of config.yaml).

    ``std_threshold_m: 0`` means the data-driven default; ``max_void_share`` (0-1) sets the
    mostly-void limit.  Unknown keys are rejected.
    """
    known = {"dtm", "dtm_percentile", "min_height_m", "max_height_m", "toe_tolerance_m", "std_threshold_m",
             "max_void_share", "toe_max_m", "min_pile_area_m2", "mask_dilate_m", "static_piles",
             "max_flank_slope_deg", "max_static_flank_slope_deg"}  # fmt: skip
    unknown = set(cfg) - known
    if unknown:
        raise ValueError(f"unknown volume config key(s): {', '.join(sorted(unknown))}")
    thr = float(cfg.get("std_threshold_m", 0.0) or 0.0)
    return volume_series(dsms, dates, grid.gsd_m, (grid.x0_m, grid.y0_m), qa, shifts,
                         dtm_method=cfg.get("dtm", "plane"), dtm_percentile=float(cfg.get("dtm_percentile", 25.0)),
                         std_threshold_m=thr if thr > 0 else None,
                         min_coverage_pct=100.0 * (1.0 - float(cfg.get("max_void_share", 0.5))),
                         min_height_m=float(cfg.get("min_height_m", 3.0)),
                         max_height_m=float(cfg.get("max_height_m", 30.0)),
                         toe_tol_m=float(cfg["toe_tolerance_m"]) if cfg.get("toe_tolerance_m") else None,
                         toe_max_m=float(cfg.get("toe_max_m", 10.0)),
                         min_pile_area_m2=float(cfg.get("min_pile_area_m2", 50.0)),
                         mask_dilate_m=float(cfg.get("mask_dilate_m", 5.0)),
                         static_piles=bool(cfg.get("static_piles", True)),
                         max_flank_slope_deg=float(cfg.get("max_flank_slope_deg", 55.0)),
                         max_static_flank_slope_deg=float(cfg.get("max_static_flank_slope_deg", 50.0)), workers=workers,
                         aoi=aoi)  # fmt: skip
