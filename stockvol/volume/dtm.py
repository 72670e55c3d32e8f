"""DTMs of one date's DSM (see :mod:`stockvol.volume`): the paper's percentile plane, a robust plane, and
ground filters (morphological, cloth simulation) with a harmonic fill under the objects."""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stockvol._typing import NDArrayb, NDArrayf
from stockvol.piles import (
    disk as _disk,
)
from stockvol.stats import robust_std

log = logging.getLogger(__name__)


DTM_METHODS = ("percentile", "plane", "morph", "csf")


def dtm_percentile(dsm: NDArrayf, percentile: float = 25.0) -> NDArrayf:
    """The paper's flat-site DTM: a horizontal plane at the ``percentile`` of the valid heights.

    >>> float(dtm_percentile(np.array([[1.0, 2.0], [3.0, np.nan]]), 50)[0, 0])
    2.0
    """
    return np.full(dsm.shape, np.nanpercentile(dsm, percentile), np.float32)


def _trimmed_plane(z: NDArrayf, cc: NDArrayf, rr: NDArrayf, percentile: float, n_iter: int, tol_min_m: float,
                   tol_k: float) -> NDArrayf:  # fmt: skip
    """``(a, b_col, b_row)`` of the plane through ``z`` at ``(cc, rr)``: from the ``percentile``, each
    round keeps the cells within ``max(tol_k * robust std, tol_min_m)`` (the first: 1 m) and refits."""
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
        new_tol = max(tol_k * robust_std(res), tol_min_m)
        converged = np.allclose(new, k, atol=1e-4) and abs(new_tol - tol) < 1e-3
        k, tol = new, new_tol
        if converged:
            break
    return k


def lower_side_std(values: NDArrayf) -> float:
    """Noise of a sample whose outliers lie above it (objects on the ground): ``median - q(15.87 %)``,
    1 sigma of a Gaussian, taken on the side that objects do not reach.

    >>> v = np.r_[np.random.default_rng(0).normal(0.0, 0.5, 100_000), np.full(10_000, 3.0)]
    >>> round(lower_side_std(v), 2), round(robust_std(v), 2), round(float(np.std(v)), 2)
    (0.53, 0.56, 0.99)
    """
    q16, q50 = np.percentile(values, (15.865, 50.0)) if np.size(values) else (np.nan, np.nan)
    return float(q50 - q16)


def _smoothed(a: NDArrayf, sigma_px: float, min_weight: float = 0.2) -> NDArrayf:
    """``a`` smoothed by a Gaussian of ``sigma_px`` over its finite cells only (normalised convolution);
    NaN where less than ``min_weight`` of the kernel held values."""
    valid = np.isfinite(a)
    num = cv2.GaussianBlur(np.where(valid, a, 0.0).astype(np.float32), (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
    den = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
    return np.where(den > min_weight, num / np.maximum(den, 1e-6), np.nan)


def ground_away_from_objects(res_m: NDArrayf, gsd_m: float, blur_m: float, smooth_m: float = 2.0,
                             k_sigma: float = 4.0, min_object_m2: float = 20.0) -> NDArrayb:  # fmt: skip
    """The cells of ``res_m`` (heights above a ground estimate, NaN = void) that are bare ground, away
    from every object and from the blurred toe around it.

    Objects are the cells whose residual, smoothed by a Gaussian of ``smooth_m`` (so that the noise
    drops well below the smallest pile), stands ``k_sigma`` smoothed noises above the ground, in
    components of ``min_object_m2`` at least (a noise blob is smaller).  Below that level an object's
    flank still reaches out by ``level / tan 30 deg`` (the gentlest repose) and its blurred toe by 2.5
    ``blur_m`` more: those cells are left out too.  What remains is ground whose noise is symmetric,
    so a least-squares plane through it is unbiased -- unlike a window about the plane, which keeps
    the blurred toes of every pile on its upper side (``tests/test_volume.py``).
    """
    valid = np.isfinite(res_m)
    rs = _smoothed(res_m, smooth_m / gsd_m)
    ok = np.isfinite(rs)
    if ok.sum() < 3:
        return valid
    # the ground is the cells near the reference (within 1 m): its centre and noise, whatever the cover
    near0 = rs[ok & (np.abs(np.nan_to_num(rs)) < 1.0)]
    if near0.size < 3:
        near0 = rs[ok]
    level_m = float(np.median(near0) + k_sigma * max(lower_side_std(near0), 1e-3))
    objects = np.where(ok, rs, -np.inf) > level_m
    _, lab, stats, _ = cv2.connectedComponentsWithStats(objects.astype(np.uint8), connectivity=8)
    big = stats[:, cv2.CC_STAT_AREA] * gsd_m * gsd_m >= min_object_m2
    big[0] = False
    objects = big[lab]
    reach_m = max(level_m, 0.0) / math.tan(math.radians(30.0)) + 2.5 * blur_m
    near = cv2.dilate(objects.astype(np.uint8), _disk(max(1, round(reach_m / gsd_m)))).astype(bool)
    return valid & ~near


def _block_mean(a: NDArrayf, f: int) -> NDArrayf:
    """Means of the ``f x f`` blocks of ``a`` over its finite cells (NaN where none; edge blocks partial)."""
    if f == 1:
        return a
    h, w = a.shape
    hp, wp = -(-h // f) * f, -(-w // f) * f
    ok = np.zeros((hp, wp), np.float32)
    val = np.zeros((hp, wp), np.float32)
    fin = np.isfinite(a)
    ok[:h, :w], val[:h, :w] = fin, np.where(fin, a, 0.0)
    if f == 2:  # the same float32 sums as the reshape's, (top pair) + (bottom pair), without its slow strides
        cnt = (ok[0::2, 0::2] + ok[0::2, 1::2]) + (ok[1::2, 0::2] + ok[1::2, 1::2])
        tot = (val[0::2, 0::2] + val[0::2, 1::2]) + (val[1::2, 0::2] + val[1::2, 1::2])
    else:
        cnt = ok.reshape(hp // f, f, wp // f, f).sum(axis=(1, 3))
        tot = val.reshape(hp // f, f, wp // f, f).sum(axis=(1, 3))
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan).astype(np.float32)


def _block_mean_above(dsm: NDArrayf, k: NDArrayf, f: int) -> NDArrayf:
    """:func:`_block_mean` of ``dsm - plane`` (``plane``: ``(k[0] + k[1] col) + k[2] row`` in float32, as
    :func:`dtm_plane`'s), for a float32 ``dsm`` and 2 x 2 blocks in one compiled pass
    (:func:`stockvol.piles_kernels.block_mean_above_plane`: the same float32 operations, the same values)."""
    if f == 2 and dsm.dtype == np.float32:
        from stockvol.piles_kernels import block_mean_above_plane

        return block_mean_above_plane(np.ascontiguousarray(dsm), float(k[0]), float(k[1]), float(k[2]))
    cols = np.arange(dsm.shape[1], dtype=np.float32)[None, :]
    rows = np.arange(dsm.shape[0], dtype=np.float32)[:, None]
    return _block_mean(dsm - (np.float32(k[0]) + np.float32(k[1]) * cols + np.float32(k[2]) * rows).astype(np.float32),
                       f)  # fmt: skip


def floor_plane(dsm: NDArrayf, gsd_m: float = 1.0, block_m: float = 80.0, q: float = 5.0,
                smooth_m: float = 2.0) -> NDArrayf | None:  # fmt: skip
    """``(a, b_col, b_row)`` of a robust plane through the floors of ``block_m`` blocks (wider than the
    widest pile, so that each holds some ground): the ``q``-th percentile of each block's heights smoothed
    over ``smooth_m`` (so that the noise barely lowers it).  ``None`` with fewer than 3 blocks.

    A packed yard (windrows 30 m wide, 4-6 m apart, 80 % of the cells) puts the DSM's 25th percentile on
    the piles' flanks, and a plane started there stays 4.3 m up; its floors are on the ground.
    """
    f = 2 if min(dsm.shape) >= 64 else 1  # on 2 x 2 block means: the smoothing is coarser anyway
    z = _block_mean_above(np.asarray(dsm, np.float32), np.zeros(3), f)
    h, w = z.shape
    sm = np.where(np.isfinite(z), _smoothed(z, max(0.5, smooth_m / (gsd_m * f))), np.nan).astype(np.float32)
    b = max(4, int(round(block_m / (gsd_m * f))))
    hb, wb = -(-h // b), -(-w // b)
    # full-resolution (col, row) of the reduced cells and of the blocks' centres
    cols_i = (f * np.arange(w) + 0.5 * (f - 1))[None, :]
    rows_i = (f * np.arange(h) + 0.5 * (f - 1))[:, None]
    cb = np.repeat((f * (np.arange(wb) * b + 0.5 * (np.minimum(b, w - np.arange(wb) * b) - 1)) + 0.5 * (f - 1))[None, :],
                   hb, axis=0).ravel()
    rb = np.repeat((f * (np.arange(hb) * b + 0.5 * (np.minimum(b, h - np.arange(hb) * b) - 1)) + 0.5 * (f - 1))[:, None],
                   wb, axis=1).ravel()
    k = np.zeros(3)
    for _ in range(3):  # the floors of the heights above the current plane: a tilt does not move them
        rel = np.full((hb * b, wb * b), np.nan, np.float32)
        rel[:h, :w] = sm - (k[0] + k[1] * cols_i + k[2] * rows_i)
        blocks = np.sort(rel.reshape(hb, b, wb, b).transpose(0, 2, 1, 3).reshape(hb * wb, b * b), axis=1)
        n_fin = np.isfinite(blocks).sum(axis=1)
        use = n_fin >= 0.25 * b * b
        if use.sum() < 3:
            return None
        idx = np.floor(q / 100.0 * (n_fin[use] - 1)).astype(np.int64)
        zb = blocks[use][np.arange(int(use.sum())), idx].astype(np.float64)
        cu, ru = cb[use], rb[use]
        keep = np.ones(zb.size, bool)
        dk = np.zeros(3)
        for _ in range(3):  # blocks on a large roof, in a pit: out after a round
            design = np.c_[np.ones(int(keep.sum())), cu[keep], ru[keep]]
            dk = np.linalg.lstsq(design, zb[keep], rcond=None)[0]
            res = zb - (dk[0] + dk[1] * cu + dk[2] * ru)
            keep = np.abs(res) <= max(3.0 * robust_std(res[keep]), 0.3)
            if keep.sum() < 3:
                break
        k = k + dk
    return k


def dtm_plane(dsm: NDArrayf, percentile: float = 25.0, n_iter: int = 8, tol_min_m: float = 0.3,
              tol_k: float = 3.0, max_samples: int = 100_000, gsd_m: float = 1.0,
              blur_m: float | None = 1.6, min_ground_share: float = 0.05) -> NDArrayf:  # fmt: skip
    """Robust plane through the ground cells.

    With ``blur_m`` (the DSM's blur, metres): from the plane through the floors of 80 m blocks
    (:func:`floor_plane`), refitted twice through the ground away from every object and its blurred toe
    (:func:`ground_away_from_objects`), within ``tol_k`` lower-side noises, where the noise is
    symmetric; when less than ``min_ground_share`` of the valid cells is left, the plane is kept (logged).
    Without ``blur_m``, or on a grid too small for 3 blocks: a trimmed fit, from the ``percentile``
    plane, each round keeping the cells within ``max(tol_k * robust std, tol_min_m)`` of the current
    plane (the first round: within 1 m).  That window keeps the blurred toes of the piles and every low
    object on its upper side only: it lifts the plane by a share of the noise (0.01-0.07 m for 0.1-1 m of
    noise, 0.4-2.6 % of the stock on the yard zoo), and on a packed yard it climbs the flanks (4.3 m up
    with 30 m windrows 4 m apart, ``tests/test_volume.py``).
    The fits run on a regular subsample of at most ``max_samples`` cells.

    :param dsm: ``(H, W)`` heights, metres. :returns: ``(H, W)`` float32 plane heights.
    """
    h, w = dsm.shape
    step = max(1, int(math.sqrt(h * w / max_samples)))
    rr, cc = np.mgrid[0:h:step, 0:w:step]
    z = dsm[::step, ::step].astype(np.float64).ravel()
    rr, cc = rr.ravel().astype(np.float64), cc.ravel().astype(np.float64)
    ok = np.isfinite(z)
    if ok.sum() < 3:
        return dtm_percentile(dsm, percentile)
    start = floor_plane(dsm, gsd_m) if blur_m is not None else None
    k = start if start is not None else _trimmed_plane(z[ok], cc[ok], rr[ok], percentile, n_iter, tol_min_m, tol_k)
    cols = np.arange(w, dtype=np.float32)[None, :]
    rows = np.arange(h, dtype=np.float32)[:, None]

    def plane(coef: NDArrayf, cols: NDArrayf = cols, rows: NDArrayf = rows) -> NDArrayf:
        return (np.float32(coef[0]) + np.float32(coef[1]) * cols + np.float32(coef[2]) * rows).astype(np.float32)

    # the objects are found on 2 x 2 block means (a quarter of the cells; the smoothing is coarser anyway)
    f = 2 if min(h, w) >= 64 else 1
    r_sub, c_sub = rr.astype(np.int64) // f, cc.astype(np.int64) // f
    for _ in range(2 if blur_m is not None else 0):
        ground = ground_away_from_objects(_block_mean_above(dsm, k, f), gsd_m * f, blur_m)
        ground = ground[np.minimum(r_sub, ground.shape[0] - 1), np.minimum(c_sub, ground.shape[1] - 1)]
        sel = ground & ok
        if sel.sum() < max(3, min_ground_share * ok.sum()):
            log.warning("DTM plane: only %d ground cells away from the objects (%.1f %% of the valid ones): a packed "
                        "yard; keeping the plane through the %s", int(sel.sum()), 100 * sel.sum() / ok.sum(),
                        "block floors" if start is not None else "trimmed fit")  # fmt: skip
            break
        # the heights above the plane on the subsample (each cell's plane height depends on its own col, row only)
        r_sel = (dsm[::step, ::step] - plane(k, cols[:, ::step], rows[::step])).ravel()[sel]
        keep = np.abs(r_sel - np.median(r_sel)) <= tol_k * max(lower_side_std(r_sel), tol_min_m / tol_k)
        design = np.c_[np.ones(int(keep.sum())), cc[sel][keep], rr[sel][keep]]
        k = np.linalg.lstsq(design, z[sel][keep], rcond=None)[0]
    return plane(k)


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


def height_noise_m(dsm: NDArrayf, gsd_m: float = 1.0, scale_m: float = 5.0, max_samples: int = 200_000) -> float:
    """The DSM's height noise, metres: the robust std of the heights about their Gaussian smoothing over
    ``scale_m`` (relief, flanks and tilts are smooth at that scale; crests and toes are few cells).

    >>> z = np.random.default_rng(0).normal(0.0, 0.4, (200, 200)) + np.linspace(0, 30, 200)[None, :]
    >>> round(height_noise_m(z), 1)
    0.4
    """
    valid = np.isfinite(dsm)
    if valid.sum() < 100:
        return 0.0
    res = (np.asarray(dsm, np.float32) - _smoothed(np.asarray(dsm, np.float32), scale_m / gsd_m))[valid]
    res = res[np.isfinite(res)]
    return robust_std(res[:: max(1, res.size // max_samples)], 0.0)


def _buffered(ground: NDArrayb, dsm: NDArrayf, gsd_m: float, buffer_m: float) -> NDArrayb:
    """Ground cells farther than ``buffer_m`` from any object (opened non-ground component)."""
    objects = cv2.morphologyEx((~ground & np.isfinite(dsm)).astype(np.uint8), cv2.MORPH_OPEN, _disk(1))
    near = cv2.dilate(objects, _disk(round(buffer_m / gsd_m))).astype(bool)
    return ground & ~near


def estimate_dtm(dsm: NDArrayf, gsd_m: float = 1.0, method: str = "plane", percentile: float = 25.0,
                 max_window_m: float = 80.0, cell_m: float = 4.0, refine_tol_m: float = 0.5,
                 refine_iter: int = 2, ground_buffer_m: float = 5.0, blur_m: float | None = 1.6) -> NDArrayf:  # fmt: skip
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
    :param blur_m: the DSM's blur (1 sigma, metres), for ``"plane"``: how far the toes of the objects
        reach (:func:`dtm_plane`); ``None`` = the trimmed plane only.
    :returns: ``(H, W)`` float32 DTM heights, metres.
    """
    if method == "percentile":
        return dtm_percentile(dsm, percentile)
    if method == "plane":
        return dtm_plane(dsm, percentile, gsd_m=gsd_m, blur_m=blur_m)
    if method in ("morph", "csf"):
        # a ground filter's tolerances are heights above the ground: noise beyond them is an "object"
        # (0.9 m of noise put a third of the bare ground above 0.5 m, and every cell within reach of one)
        tol_m = max(0.5, 3.0 * height_noise_m(dsm, gsd_m))
        if method == "morph":
            ground = ground_morph(dsm, gsd_m, max_window_m, dh0_m=tol_m, dh_max_m=max(3.0, tol_m))
        else:
            ground = ground_csf(dsm, gsd_m, class_threshold_m=tol_m)
        dtm = surface_from_ground(dsm, _buffered(ground, dsm, gsd_m, ground_buffer_m), gsd_m, cell_m)
        for _ in range(refine_iter):
            ground = np.abs(dsm - dtm) <= max(refine_tol_m, tol_m)
            dtm = surface_from_ground(dsm, _buffered(ground, dsm, gsd_m, ground_buffer_m), gsd_m, cell_m)
        return dtm
    raise ValueError(f"unknown DTM method {method!r} (choose from {', '.join(DTM_METHODS)})")
