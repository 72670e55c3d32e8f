"""Multi-date DSM co-registration by a 3-D translation maximising normalised cross-correlation (paper §3.2).

Every date's merged DSM is registered to a reference date's by the translation ``(dx_m, dy_m, dz_m)``
that maximises the normalised cross-correlation (NCC) of their geometry, as in Facciolo et al. 2017.

**Sign convention** -- the shift is the one *applied to the DSM to be aligned (tba) to match the
reference*: the aligned surface is ``aligned(x, y) = tba(x - dx_m, y - dy_m) + dz_m`` with ``x``
easting and ``y`` northing (UTM metres).  If the tba surface is the reference moved by ``+2 m`` east,
the result is ``dx_m = -2``.

Method (slope-free, so flat yards do not defeat it the way they defeat Nuth-Kääb):

1. both DSMs are high-pass filtered (height minus a void-aware Gaussian blur of ``highpass_sigma_m``):
   this removes the vertical offset and any regional tilt and keeps the structures that carry the
   horizontal position (buildings, piles, berms, rails);
2. integer shift: for every shift within ``max_shift_m``, the share of the structured reference cells
   (strongest 10 % gradients) whose high-passed height the shifted tba matches within
   ``consensus_tol_m`` (a consensus: the cells that changed disagree at every shift, so they cannot
   pull the peak as they pull a plain correlation); ties are broken by the NCC; a DSM with too few
   structured cells falls back to the peak of the exact *masked* NCC (Padfield 2012, FFTs, voids
   weigh nothing);
3. sub-pixel: Gauss-Newton (Lucas-Kanade) refinement from that peak on the lightly smoothed high-passed
   DSMs, minimising their squared difference over the stable cells, i.e. climbing to the local NCC
   maximum (equal amplitudes); the reported ``ncc`` is the masked NCC at the final shift;
4. robustness to change: cells whose height difference after alignment departs from the median by more
   than ``max(change_k * 1.4826 * MAD, min_change_m)`` (:func:`stockvol.stats.robust_std`) are *changed*
   when they form blobs (a 5 x 5 opening keeps the thin lines along static edges, which carry the
   sub-pixel signal); changed cells and tall thin objects (high-pass above ``max_highpass_m``: cranes, booms) are excluded; steps 3-4
   are repeated ``n_robust_iter`` times;
5. ``dz_m`` is the median height difference ``ref - shifted tba`` over the stable, agreeing cells.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np
import scipy.fft
from numpy.lib.stride_tricks import sliding_window_view

from stockvol._typing import NDArrayb, NDArrayf
from stockvol.errors import InputError
from stockvol.params import AlignParams
from stockvol.stats import robust_std

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AlignResult:
    """A 3-D translation registering a DSM to the reference DSM.

    :ivar dx_m: easting shift applied to the tba DSM, metres.
    :ivar dy_m: northing shift applied to the tba DSM, metres.
    :ivar dz_m: height offset added to the tba DSM, metres.
    :ivar ncc: NCC of the high-passed DSMs over the stable cells after alignment, in [-1, 1].
    :ivar ncc_before: same NCC with no shift.
    :ivar stable_fraction: share of the commonly valid cells kept as stable (not changed).
    :ivar dz_mad_m: robust std (1.4826 MAD) of ``ref - aligned`` over the stable cells, metres.
    :ivar n_stable: number of stable cells used for ``dz_m``.
    :ivar flags: ``"low_ncc"`` (ncc < 0.3, the shift is unreliable), ``"at_search_edge"``
        (peak on the border of the search window), ``"few_stable"`` (< 5 % stable cells).
    """

    dx_m: float
    dy_m: float
    dz_m: float
    ncc: float
    ncc_before: float
    stable_fraction: float
    dz_mad_m: float
    n_stable: int
    flags: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["flags"] = list(self.flags)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AlignResult:
        """Inverse of :meth:`to_dict`; a JSON ``null`` reads as NaN."""

        def num(key: str) -> float:
            return math.nan if d.get(key) is None else float(d[key])

        return cls(num("dx_m"), num("dy_m"), num("dz_m"), num("ncc"), num("ncc_before"), num("stable_fraction"),
                   num("dz_mad_m"), int(d.get("n_stable") or 0), tuple(d.get("flags", ())))  # fmt: skip

    @classmethod
    def identity(cls) -> AlignResult:
        """The reference date's own result: no shift."""
        return cls(0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0)


def highpass(dsm: NDArrayf, sigma_px: float) -> tuple[NDArrayf, NDArrayb]:
    """Height minus its void-aware Gaussian blur; voids set to 0.

    :param dsm: ``(H, W)`` heights, metres, NaN = void.
    :param sigma_px: Gaussian sigma, pixels.
    :returns: ``(hp, valid)``: float32 ``(H, W)`` high-passed heights (metres, 0 on voids) and the
        boolean valid mask.
    """
    valid = np.isfinite(dsm)
    z = np.where(valid, dsm, 0.0).astype(np.float32)
    w = valid.astype(np.float32)
    ksize = (0, 0)
    num = cv2.GaussianBlur(z, ksize, sigma_px, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(w, ksize, sigma_px, borderType=cv2.BORDER_REFLECT)
    low = num / np.maximum(den, 1e-6)
    hp = np.where(valid, z - low, 0.0).astype(np.float32)
    return hp, valid


def masked_ncc_surface(
    ref: NDArrayf, ref_w: NDArrayf, tba: NDArrayf, tba_w: NDArrayf, max_shift_px: int, min_overlap: float = 0.2
) -> NDArrayf:
    """Exact masked NCC for every integer shift within ``max_shift_px`` (FFT, Padfield 2012).

    ``ncc[dr + M, dc + M]`` correlates ``ref[r, c]`` with ``tba[r - dr, c - dc]``, i.e. the tba moved by
    ``(+dr rows, +dc cols)``.

    :param ref: ``(H, W)`` reference image, 0 where ``ref_w`` is 0.
    :param ref_w: ``(H, W)`` 0/1 weights of the reference.
    :param tba: ``(H, W)`` image to align, 0 where ``tba_w`` is 0.
    :param tba_w: ``(H, W)`` 0/1 weights.
    :param max_shift_px: ``M``, search half-width, pixels.
    :param min_overlap: shifts whose overlap is below this share of the valid cells get NaN.
    :returns: ``(2M+1, 2M+1)`` NCC values (NaN where undefined).
    """
    h, w = ref.shape
    m = int(max_shift_px)
    shape = (scipy.fft.next_fast_len(h + m, real=True), scipy.fft.next_fast_len(w + m, real=True))

    def f(a: NDArrayf) -> NDArrayf:
        return scipy.fft.rfft2(a, s=shape, workers=-1)

    a, ma, b, mb = (np.asarray(v, np.float64) for v in (ref, ref_w, tba, tba_w))
    fa, fa2, fma = f(a * ma), f(a * a * ma), f(ma)
    fb, fb2, fmb = np.conj(f(b * mb)), np.conj(f(b * b * mb)), np.conj(f(mb))

    def corr(x: NDArrayf, y: NDArrayf) -> NDArrayf:
        full = scipy.fft.irfft2(x * y, s=shape, workers=-1)
        idx_r = np.r_[-m : m + 1] % shape[0]
        idx_c = np.r_[-m : m + 1] % shape[1]
        return full[np.ix_(idx_r, idx_c)]

    n = corr(fma, fmb)
    s_ab = corr(fa, fb)
    s_a, s_b = corr(fa, fmb), corr(fma, fb)
    s_a2, s_b2 = corr(fa2, fmb), corr(fma, fb2)
    with np.errstate(invalid="ignore", divide="ignore"):
        nn = np.maximum(n, 1.0)
        num = s_ab - s_a * s_b / nn
        var_a = s_a2 - s_a**2 / nn
        var_b = s_b2 - s_b**2 / nn
        ncc = num / np.sqrt(np.maximum(var_a * var_b, 1e-12))
    need = min_overlap * min(ma.sum(), mb.sum())
    ncc[(n < need) | (var_a <= 0) | (var_b <= 0)] = np.nan
    return ncc


def shift_image(img: NDArrayf, drow_px: float, dcol_px: float, interpolation: int = cv2.INTER_LINEAR) -> NDArrayf:
    """Move ``img`` content by ``(+drow_px, +dcol_px)``: ``out[r, c] = img[r - drow_px, c - dcol_px]``.

    Cells sampled outside the image become NaN; with linear interpolation a void spreads to its
    neighbours at a fractional shift (never invented heights).

    :param img: ``(H, W)`` float array (NaN allowed).
    :returns: ``(H, W)`` float32 shifted array.
    """
    h, w = img.shape
    map_x = np.broadcast_to((np.arange(w, dtype=np.float32) - np.float32(dcol_px))[None, :], (h, w))
    map_y = np.broadcast_to((np.arange(h, dtype=np.float32) - np.float32(drow_px))[:, None], (h, w))
    return cv2.remap(np.asarray(img, np.float32), np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                     interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))  # fmt: skip


def _ncc_at(ref: NDArrayf, ref_ok: NDArrayb, tba: NDArrayf, tba_ok: NDArrayf, dr: float, dc: float) -> float:
    """Masked NCC of ``ref`` and ``tba`` moved by the sub-pixel ``(dr, dc)`` (bicubic)."""
    moved = shift_image(tba, dr, dc, cv2.INTER_CUBIC)
    ok = ref_ok & (shift_image(tba_ok, dr, dc, cv2.INTER_LINEAR) > 0.999) & np.isfinite(moved)
    if ok.sum() < 16:
        return float("nan")
    x = ref[ok].astype(np.float64)
    y = moved[ok].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    den = np.sqrt((x @ x) * (y @ y))
    return float((x @ y) / den) if den > 0 else float("nan")


class _BilinearAt:
    """Bilinear sampling at fixed float ``(rows, cols)`` (pixel-centre indices) of several same-shape images.

    The corner indices and weights are computed once; :meth:`sample` gathers from the flat image.  The
    arithmetic is that of a plain bilinear interpolation, ``((a (1-fc) + b fc) (1-fr) + (c (1-fc) + d fc) fr)``
    with float32 weights; NaN outside the grid.
    """

    def __init__(self, shape: tuple[int, int], rows: NDArrayf, cols: NDArrayf) -> None:
        h, w = shape
        r0 = np.floor(rows).astype(np.int64)
        c0 = np.floor(cols).astype(np.int64)
        self.fr, self.fc = (rows - r0).astype(np.float32), (cols - c0).astype(np.float32)
        self.inside = (r0 >= 0) & (c0 >= 0) & (r0 < h - 1) & (c0 < w - 1)
        self.idx = np.where(self.inside, r0 * w + c0, 0)
        self.w = w

    def sample(self, img: NDArrayf, sel: NDArrayb | None = None) -> NDArrayf:
        """Samples of ``img`` (``(H, W)``), at the positions ``sel`` only when given."""
        flat = img.reshape(-1)
        idx, fr, fc, inside = (self.idx, self.fr, self.fc, self.inside) if sel is None else (
            self.idx[sel], self.fr[sel], self.fc[sel], self.inside[sel])  # fmt: skip
        a, b = flat.take(idx), flat.take(idx + 1)
        c, d = flat.take(idx + self.w), flat.take(idx + self.w + 1)
        v = (a * (1 - fc) + b * fc) * (1 - fr) + (c * (1 - fc) + d * fc) * fr
        return np.where(inside, v, np.nan)


def _lucas_kanade(ref: NDArrayf, ref_ok: NDArrayb, tba: NDArrayf, tba_ok: NDArrayf, dr: float, dc: float,
                  grads: tuple[NDArrayf, NDArrayf, NDArrayf, NDArrayf], n_iter: int = 8, tol_px: float = 5e-3,
                  max_samples: int = 40_000) -> tuple[float, float]:  # fmt: skip
    """Sub-pixel refinement of the shift ``(dr, dc)`` of ``tba`` onto ``ref`` by Gauss-Newton.

    Minimises ``sum (ref(p) - tba(p - d))**2`` over the ``ref_ok`` cells (a local NCC maximum for images
    of equal amplitude), linearised with the symmetric gradient ``(grad ref + grad moved tba) / 2``
    (less biased by noise than either alone).  Works on the cells of the strongest gradients (top
    half, at most ``max_samples`` by a regular stride), bilinear sampling of the (smoothed) images.
    Steps are clipped to 1 px.

    :param grads: ``(d ref/d row, d ref/d col, d tba/d row, d tba/d col)``, each ``(H, W)``.
    """
    g_r, g_c, t_r, t_c = grads
    mag = np.abs(g_r) + np.abs(g_c)
    ok = ref_ok & np.isfinite(mag)
    if ok.sum() < 16:
        return dr, dc
    thr = np.median(mag[ok][:: max(1, int(ok.sum()) // 100_000)])
    flat = np.flatnonzero(ok & (mag >= thr))
    rows, cols = np.divmod(flat[:: max(1, flat.size // max_samples)], ref.shape[1])
    gr, gc = g_r[rows, cols].astype(np.float64), g_c[rows, cols].astype(np.float64)
    rv = ref[rows, cols].astype(np.float64)
    rows_f, cols_f = rows.astype(np.float64), cols.astype(np.float64)
    for _ in range(n_iter):
        at = _BilinearAt(tba.shape, rows_f - dr, cols_f - dc)
        moved = at.sample(tba)
        w = at.sample(tba_ok)
        use = np.isfinite(moved) & (w > 0.999)
        if use.sum() < 16:
            break
        a_r = 0.5 * (gr[use] + at.sample(t_r, use))
        a_c = 0.5 * (gc[use] + at.sample(t_c, use))
        res = rv[use] - moved[use]
        good = np.isfinite(a_r) & np.isfinite(a_c)
        a_r, a_c, res = a_r[good], a_c[good], res[good]
        # plain sums, not BLAS dots: on these short vectors BLAS threading costs more than the maths
        s_rr, s_rc, s_cc = float((a_r * a_r).sum()), float((a_r * a_c).sum()), float((a_c * a_c).sum())
        det = s_rr * s_cc - s_rc * s_rc
        if det <= 1e-12 * max(s_rr * s_cc, 1e-30):
            break
        b_r, b_c = float((a_r * res).sum()), float((a_c * res).sum())
        stp = np.clip(np.array([s_cc * b_r - s_rc * b_c, s_rr * b_c - s_rc * b_r]) / det, -1.0, 1.0)
        # ref(p) ~ tba(p - d - s) ~ tba(p - d) - grad . s  =>  s = -(G^T G)^-1 G^T (ref - moved)
        dr, dc = dr - float(stp[0]), dc - float(stp[1])
        if np.hypot(*stp) < tol_px:
            break
    return dr, dc


def consensus_surface(ref: NDArrayf, ref_ok: NDArrayb, tba: NDArrayf, tba_ok: NDArrayb, max_shift_px: int,
                      tol_m: float = 1.0, max_samples: int = 10_000) -> NDArrayf:  # fmt: skip
    """Share of the structured reference cells that agree with the tba at every integer shift.

    ``score[dr + M, dc + M]`` = share of the sampled cells ``p`` (the 10 % strongest gradients of
    ``ref``) where ``|ref(p) - tba(p - (dr, dc))| < tol_m``.  Cells that changed between the dates
    disagree at every shift, so unlike a correlation they cannot pull the peak.

    :param ref: ``(H, W)`` high-passed reference heights, metres. :param tba: same for the tba.
    :returns: ``(2M+1, 2M+1)`` scores in [0, 1] (NaN where fewer than 16 cells overlap).
    """
    h, w = ref.shape
    g_r, g_c = np.gradient(ref)
    mag = np.abs(g_r) + np.abs(g_c)
    okm = ref_ok & np.isfinite(mag)
    m = int(max_shift_px)
    inner = np.zeros_like(okm)
    inner[m : h - m, m : w - m] = True
    okm &= inner
    score = np.full((2 * m + 1, 2 * m + 1), np.nan)
    if okm.sum() < 16:
        return score
    thr = np.percentile(mag[okm][:: max(1, int(okm.sum()) // 100_000)], 90)
    flat = np.flatnonzero(okm & (mag >= thr))
    flat = flat[:: max(1, flat.size // max_samples)]
    rows, cols = np.divmod(flat, w)
    rv = ref[rows, cols]
    # every shift at once: the (2m+1, 2m+1) neighbourhood of each sampled cell, [a, b] = tba(r - m + a, c - m + b),
    # is the tba moved by (m - a, m - b): the shift (dr, dc) = (i - m, j - m) reads [2m - i, 2m - j]
    k = 2 * m + 1
    near = sliding_window_view(tba, (k, k))[rows - m, cols - m]
    valid = sliding_window_view(tba_ok, (k, k))[rows - m, cols - m]
    n = np.count_nonzero(valid, axis=0)[::-1, ::-1]
    agree = np.count_nonzero(valid & (np.abs(rv[:, None, None] - near) < tol_m), axis=0)[::-1, ::-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= 16, agree / np.maximum(n, 1), np.nan)


def _integer_peak(ref_hp: NDArrayf, ref_ok: NDArrayb, tba_hp: NDArrayf, tba_ok: NDArrayb, m: int,
                  consensus_tol_m: float) -> tuple[int, int]:  # fmt: skip
    """Index ``(row, col)`` in the ``(2m+1, 2m+1)`` shift window of the best integer shift.

    The consensus peak, ties broken by the NCC; with too few structured cells, the masked NCC's peak.
    """
    tba_okf = tba_ok.astype(np.float32)
    cons = consensus_surface(ref_hp, ref_ok, tba_hp, tba_ok, m, consensus_tol_m)
    if np.isfinite(cons).any():
        best = np.nanmax(cons)
        tied = np.argwhere(cons >= best - 1e-9)
        if len(tied) > 1:  # ties broken by the NCC
            nccs = [_ncc_at(ref_hp, ref_ok, tba_hp, tba_okf, float(i - m), float(j - m)) for i, j in tied[:25]]
            ir, ic = tied[int(np.nanargmax(nccs))] if np.isfinite(nccs).any() else tied[0]
        else:
            ir, ic = tied[0]
        return int(ir), int(ic)
    # too few structured cells: the plain masked NCC (FFT)
    surf = masked_ncc_surface(ref_hp, ref_ok.astype(np.float32), tba_hp, tba_okf, m)
    if not np.isfinite(surf).any():
        raise ValueError("no overlap between the DSMs within the search window")
    ir, ic = np.unravel_index(np.nanargmax(surf), surf.shape)
    return int(ir), int(ic)


def _first_stable(ref_hp: NDArrayf, ref_ok: NDArrayb, tba_hp: NDArrayf, dr: float, dc: float, consensus_tol_m: float,
                  max_highpass_m: float) -> tuple[NDArrayb, NDArrayb]:  # fmt: skip
    """``(tall, stable)`` cells at the integer shift: tall thin objects, and the cells that agree."""
    # tall thin objects (cranes, booms: high-pass above max_highpass_m in either DSM) are ignored
    moved_hp = shift_image(tba_hp, dr, dc, cv2.INTER_NEAREST)
    tall = (np.abs(ref_hp) > max_highpass_m) | (np.abs(moved_hp) > max_highpass_m)
    tall = cv2.dilate(tall.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))).astype(bool)
    # changed areas = disagreement blobs; the thin disagreement lines along static edges (the sub-pixel
    # residual of the integer shift, the very signal of the refinement) are opened away
    disagree = (np.abs(ref_hp - moved_hp) >= consensus_tol_m).astype(np.uint8)
    changed = cv2.morphologyEx(disagree, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    stable = ref_ok & np.isfinite(moved_hp) & ~changed.astype(bool) & ~tall
    if stable.sum() < 16:
        stable = ref_ok.copy()
    return tall, stable


def _robust_refinement(ref: NDArrayf, tba: NDArrayf, ref_hp: NDArrayf, tba_hp: NDArrayf, tba_okf: NDArrayf,
                       stable: NDArrayb, tall: NDArrayb, dr: float, dc: float, change_k: float, min_change_m: float,
                       n_robust_iter: int) -> tuple[float, float, float, float, NDArrayb, NDArrayb]:  # fmt: skip
    """Sub-pixel shift and height offset, the changed cells excluded again after each round.

    :returns: ``(drow_px, dcol_px, dz_m, robust std of the difference m, stable cells, commonly valid cells)``.
    """
    ref_s = cv2.GaussianBlur(ref_hp, (0, 0), 1.0)
    tba_s = cv2.GaussianBlur(tba_hp, (0, 0), 1.0)
    grads = (*np.gradient(ref_s), *np.gradient(tba_s))
    dz, mad = 0.0, float("nan")
    for _ in range(max(1, n_robust_iter)):
        dr, dc = _lucas_kanade(ref_s, stable, tba_s, tba_okf, dr, dc, grads)
        diff = ref - shift_image(tba, dr, dc)
        both = np.isfinite(diff)
        sel = both & stable if (both & stable).sum() > 100 else both
        d_sub = diff[sel][:: max(1, int(sel.sum()) // 200_000)]  # robust statistics on a regular subsample
        if d_sub.size == 0:
            raise ValueError("no commonly valid cells after the shift")
        med = float(np.median(d_sub))
        mad = robust_std(d_sub)
        disagree = (np.abs(diff - med) > max(change_k * mad, min_change_m)).astype(np.uint8)
        changed = cv2.morphologyEx(disagree, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
        stable = both & ~changed.astype(bool) & ~tall
        if stable.sum() < 16:
            stable = both
        d_sub = diff[stable & (disagree == 0)][:: max(1, int(stable.sum()) // 200_000)]
        dz = float(np.median(d_sub)) if d_sub.size else med
        mad = robust_std(d_sub, empty=mad)
    return dr, dc, dz, mad, stable, both


def align_dsm(
    ref: NDArrayf,
    tba: NDArrayf,
    gsd_m: float = 1.0,
    max_shift_m: float = AlignParams.max_shift_m,
    highpass_sigma_m: float = 5.0,
    change_k: float = 3.0,
    min_change_m: float = 1.0,
    n_robust_iter: int = 2,
    consensus_tol_m: float = 1.0,
    max_highpass_m: float = 20.0,
) -> AlignResult:
    """Find the 3-D translation registering ``tba`` to ``ref`` (see the module docstring).

    :param ref: ``(H, W)`` reference DSM on the site grid, metres, NaN = void.
    :param tba: ``(H, W)`` DSM to align, same grid.
    :param gsd_m: grid cell size, metres.
    :param max_shift_m: horizontal search half-width, metres.
    :param highpass_sigma_m: Gaussian sigma of the low-pass removed before correlating, metres.
    :param change_k: changed cells depart from the median difference by > ``change_k`` robust stds.
    :param min_change_m: ... and by more than this, metres (floor of the change threshold).
    :param n_robust_iter: number of change-exclusion / sub-pixel refinement rounds.
    :param consensus_tol_m: high-passed heights closer than this agree (integer search), metres.
    :param max_highpass_m: cells whose high-passed height exceeds this in either DSM (cranes, booms) are
        ignored, metres.
    :returns: the :class:`AlignResult` (shift applied to ``tba`` to match ``ref``).

    >>> yy, xx = np.mgrid[0:80, 0:80].astype(float)
    >>> ref = 10 * np.exp(-((xx - 40) ** 2 + (yy - 35) ** 2) / 50) + 5 * (np.hypot(xx - 20, yy - 60) < 6)
    >>> tba = shift_image(ref, 2, -3) + 1.0   # content moved 2 rows down (south), 3 cols left (west), +1 m
    >>> r = align_dsm(ref, tba, max_shift_m=6)
    >>> round(r.dx_m, 1), round(r.dy_m, 1), round(r.dz_m, 1)
    (3.0, 2.0, -1.0)
    """
    if ref.shape != tba.shape:
        raise ValueError(f"ref {ref.shape} and tba {tba.shape} are not on the same grid")
    m = max(1, int(np.ceil(max_shift_m / gsd_m)))
    sigma_px = highpass_sigma_m / gsd_m
    ref_hp, ref_ok = highpass(ref, sigma_px)
    tba_hp, tba_ok = highpass(tba, sigma_px)
    flags: list[str] = []
    tba_okf = tba_ok.astype(np.float32)
    ncc_before = _ncc_at(ref_hp, ref_ok, tba_hp, tba_okf, 0.0, 0.0)
    ir, ic = _integer_peak(ref_hp, ref_ok, tba_hp, tba_ok, m, consensus_tol_m)
    if ir in (0, 2 * m) or ic in (0, 2 * m):
        flags.append("at_search_edge")
    dr, dc = float(ir - m), float(ic - m)
    tall, stable = _first_stable(ref_hp, ref_ok, tba_hp, dr, dc, consensus_tol_m, max_highpass_m)
    dr, dc, dz, mad, stable, both = _robust_refinement(ref, tba, ref_hp, tba_hp, tba_okf, stable, tall, dr, dc,
                                                       change_k, min_change_m, n_robust_iter)  # fmt: skip
    ncc = _ncc_at(ref_hp, stable, tba_hp, tba_okf, dr, dc)
    stable_fraction = float(stable.sum() / max(int(both.sum()), 1))
    if not np.isfinite(ncc) or ncc < 0.3:
        flags.append("low_ncc")
    if stable_fraction < 0.05:
        flags.append("few_stable")
    res = AlignResult(dx_m=dc * gsd_m, dy_m=-dr * gsd_m, dz_m=dz, ncc=float(ncc), ncc_before=ncc_before,
                      stable_fraction=stable_fraction, dz_mad_m=mad, n_stable=int(stable.sum()),
                      flags=tuple(flags))  # fmt: skip
    log.info("aligned: dx=%.2f m dy=%.2f m dz=%.2f m ncc %.3f (before %.3f), %.0f%% stable %s", res.dx_m, res.dy_m,
             res.dz_m, res.ncc, res.ncc_before, 100 * stable_fraction, ",".join(flags))  # fmt: skip
    return res


def apply_shift(dsm: NDArrayf, result: AlignResult, gsd_m: float = 1.0) -> NDArrayf:
    """Apply an :class:`AlignResult` to a DSM: ``out(x, y) = dsm(x - dx_m, y - dy_m) + dz_m``.

    Bilinear resampling; cells that fall outside the grid or next to a void become NaN.

    :param dsm: ``(H, W)`` DSM on the site grid, metres.
    :param result: the translation.
    :param gsd_m: grid cell size, metres.
    :returns: ``(H, W)`` float32 aligned DSM.
    """
    dr, dc = -result.dy_m / gsd_m, result.dx_m / gsd_m
    if abs(dr - round(dr)) < 1e-6 and abs(dc - round(dc)) < 1e-6:
        out = shift_image(dsm, round(dr), round(dc), cv2.INTER_NEAREST)
    else:
        out = shift_image(dsm, dr, dc)
    return out + np.float32(result.dz_m)


class Align3D:
    """xdem-like co-registration: ``Align3D(...).fit(ref, tba).apply(dsm)``.

    The parameters are those of :func:`align_dsm`; after :meth:`fit`, :attr:`result` holds the
    :class:`AlignResult` (the shift applied to tba to match ref).
    """

    def __init__(self, gsd_m: float = 1.0, max_shift_m: float = AlignParams.max_shift_m, highpass_sigma_m: float = 5.0,
                 change_k: float = 3.0, min_change_m: float = 1.0, n_robust_iter: int = 2,
                 consensus_tol_m: float = 1.0, max_highpass_m: float = 20.0) -> None:  # fmt: skip
        self.gsd_m = gsd_m
        self.params = dict(max_shift_m=max_shift_m, highpass_sigma_m=highpass_sigma_m, change_k=change_k,
                           min_change_m=min_change_m, n_robust_iter=n_robust_iter,
                           consensus_tol_m=consensus_tol_m, max_highpass_m=max_highpass_m)  # fmt: skip
        self._result: AlignResult | None = None

    def fit(self, ref: NDArrayf, tba: NDArrayf) -> Align3D:
        """Estimate the translation of ``tba`` onto ``ref`` (both ``(H, W)`` metres on the same grid)."""
        self._result = align_dsm(ref, tba, gsd_m=self.gsd_m, **self.params)  # type: ignore[arg-type]
        return self

    @property
    def result(self) -> AlignResult:
        if self._result is None:
            raise RuntimeError("Align3D.fit() has not been called")
        return self._result

    def apply(self, dsm: NDArrayf) -> NDArrayf:
        """The DSM shifted by the fitted translation (see :func:`apply_shift`)."""
        return apply_shift(dsm, self.result, self.gsd_m)


#: a QA record (``results/qa/{date}.json``) whose flags hold this takes no part in the series
UNUSABLE = "unusable"
#: :class:`AlignResult` flags set by :func:`align_to_reference` (the volume table prefixes ``align_``)
FLAG_FAILED = "failed"
FLAG_SKIPPED = "skipped_unusable_date"
FLAG_NO_REFERENCE = "no_reference"


def apply_shift_xy(array: NDArrayf, result: AlignResult, gsd_m: float = 1.0) -> NDArrayf:
    """A per-cell quantity that is no height (a spread, a count) moved like its date's DSM: :func:`apply_shift`
    without ``dz_m``; unshifted when the date could not be aligned (NaN shift, as its DSM)."""
    if not (np.isfinite(result.dx_m) and np.isfinite(result.dy_m)):
        return np.asarray(array, np.float32)
    return apply_shift(array, replace(result, dz_m=0.0), gsd_m)


def is_usable(qa: dict[str, Any]) -> bool:
    """Whether a per-date QA record (``results/qa/{date}.json``) lets its date into the series."""
    return UNUSABLE not in (qa.get("flags") or ())


def choose_reference(dates: list[str], qa: list[dict[str, Any]],
                     reference_date: str = AlignParams.reference_date) -> str | None:  # fmt: skip
    """The alignment reference: the configured date, else the first usable date (one that has a DSM).

    :param dates: ISO dates, in the order of ``qa``. :param qa: their per-date QA records.
    :param reference_date: ``align.reference_date`` (``""``: choose).
    :returns: the reference date, or ``None`` when no date is usable.
    :raises InputError: when the configured date is not a date of the site or is unusable.

    >>> choose_reference(["2020-01-01", "2020-01-02"], [{"flags": ["unusable", "no_scene"]}, {"flags": []}])
    '2020-01-02'
    """
    usable = {d: is_usable(q) for d, q in zip(dates, qa)}
    if reference_date:
        if reference_date not in usable:
            raise InputError(f"align.reference_date {reference_date}: not a date of the site ({', '.join(dates)})")
        if not usable[reference_date]:
            flags = ", ".join(qa[dates.index(reference_date)].get("flags") or ())
            raise InputError(f"align.reference_date {reference_date}: the date is unusable ({flags}); "
                             "choose another one or leave it empty (the first usable date)")  # fmt: skip
        return reference_date
    return next((d for d in sorted(dates) if usable[d]), None)


def _unaligned(tba: NDArrayf, flag: str) -> tuple[NDArrayf, AlignResult]:
    nan = float("nan")
    return np.asarray(tba, np.float32), AlignResult(nan, nan, nan, nan, nan, 0.0, nan, 0, (flag,))


def align_to_reference(ref: NDArrayf | None, tba: NDArrayf, gsd_m: float = 1.0, is_reference: bool = False,
                       usable: bool = True, **params: Any) -> tuple[NDArrayf, AlignResult]:  # fmt: skip
    """Align one date onto the reference date, never failing the series on a bad date.

    The reference date itself gets the identity.  Any other outcome without a shift keeps the DSM
    unshifted, with NaN shifts (unknown, not zero) and one flag: ``"failed"`` (no valid cell, no
    overlap; logged as a warning), ``"skipped_unusable_date"`` (the date's QA says ``unusable``),
    ``"no_reference"`` (no date of the series is usable).

    :param ref: ``(H, W)`` reference DSM, metres (``None``: there is no reference).
    :param tba: ``(H, W)`` DSM of the date.
    :param gsd_m: cell size, metres. :param is_reference: this date is the reference.
    :param usable: the date's QA lets it into the series.
    :param params: keyword arguments of :func:`align_dsm`.
    :returns: ``(aligned DSM (H, W) float32, AlignResult)``.
    """
    if not usable:
        return _unaligned(tba, FLAG_SKIPPED)
    if ref is None:
        return _unaligned(tba, FLAG_NO_REFERENCE)
    if is_reference:
        return np.asarray(tba, np.float32), AlignResult.identity()
    try:
        if not np.isfinite(tba).any() or not np.isfinite(ref).any():
            raise ValueError("a DSM is entirely void")
        res = align_dsm(ref, tba, gsd_m, **params)
    except ValueError as exc:
        log.warning("alignment failed (%s): the DSM is kept unshifted", exc)
        return _unaligned(tba, FLAG_FAILED)
    return apply_shift(tba, res, gsd_m), res
