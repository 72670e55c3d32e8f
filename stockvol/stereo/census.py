"""Semi-global matching on a census cost, in numpy: the matcher of s2p (MGM) and CARS (pandora + libsgm).

OpenCV's SGBM can only match on its Birchfield-Tomasi intensity cost; on the real Pléiades pair the
census cost (Zabih & Woodfill 1994: the Hamming distance between the bit strings "neighbour darker
than the centre" of two windows) is invariant to the views' different radiometry and its SGM
result is 0.23 m from s2p's DSM instead of SGBM's 0.31 m (BENCHMARKS "Stereo", session 5).

The semi-global aggregation is Hirschmüller's (2008): along each path direction ``r``,
``L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d +- 1) + P1, min_k L_r(p - r, k) + P2) -
min_k L_r(p - r, k)``, summed over the paths; every path step is a few numpy operations on a whole
row (or column) of the cost volume at once, in bytes (``L_r <= 33 + P2``), so the Python loop runs
``rows`` or ``cols`` times per direction.

Disparity convention (the same as :func:`stockvol.stereo.matching.match_rectified`): ``d >= 0`` with
``left(x) ~ right(x - d)``.
"""

from __future__ import annotations

import logging

import numpy as np

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi

log = logging.getLogger(__name__)

#: cost of a disparity whose right pixel is outside the image or invalid (above any census cost)
_INVALID_COST = 255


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
    rows, cols = codes_left.shape
    by_d = np.full((num_disp, rows, cols), _INVALID_COST, np.uint8)  # contiguous per disparity, then transposed
    for d in range(min(num_disp, cols)):
        ham = np.bitwise_count(codes_left[:, d:] ^ codes_right[:, : cols - d]).astype(np.uint8)
        by_d[d, :, d:] = np.where(ok_left[:, d:] & ok_right[:, : cols - d], ham, np.uint8(_INVALID_COST))
    cost = np.ascontiguousarray(by_d.transpose(1, 2, 0))
    return cost


def _penalised(prev: NDArrayi, p1: int, p2: int, out: NDArrayi, tmp: NDArrayi) -> NDArrayi:
    """``min(prev, prev(d +- 1) + P1, min prev + P2) - min prev`` of ``(n, num_disp)`` uint8 path costs,
    into ``out`` (``tmp``: a buffer of the same shape)."""
    m = prev.min(axis=1, keepdims=True)
    np.minimum(prev, m + np.uint8(p2), out=out)
    np.add(prev, np.uint8(p1), out=tmp)
    np.minimum(out[:, 1:], tmp[:, :-1], out=out[:, 1:])
    np.minimum(out[:, :-1], tmp[:, 1:], out=out[:, :-1])
    np.subtract(out, m, out=out)
    return out


def _sweep(c8: NDArrayi, total: NDArrayi, axis: int, step: int, shift: int, p1: int, p2: int) -> None:
    """Add one path direction's costs ``L_r`` to ``total`` (in place).

    :param c8: ``(rows, cols, num_disp)`` uint8 costs.
    :param axis: 0: the path moves along the rows (one row of pixels per step), 1: along the columns.
    :param step: +1 or -1, the direction along ``axis``.
    :param shift: -1, 0 or +1: the predecessor of pixel ``j`` of a line is pixel ``j - shift`` of the
        previous line (the diagonals); a path entering at the border starts from its neighbour.
    """
    n = c8.shape[axis]
    order = range(n) if step == 1 else range(n - 1, -1, -1)
    line = (lambda k: c8[k]) if axis == 0 else (lambda k: c8[:, k])  # noqa: E731
    acc = (lambda k: total[k]) if axis == 0 else (lambda k: total[:, k])  # noqa: E731
    shape = line(0).shape
    bufs = [np.empty(shape, np.uint8) for _ in range(2)]  # L_r <= 33 + p2 fits a byte
    u, tmp = np.empty(shape, np.uint8), np.empty(shape, np.uint8)
    prev: NDArrayi | None = None
    for k_idx, k in enumerate(order):
        cur = bufs[k_idx % 2]
        c = line(k)
        if prev is None:
            cur[...] = c
        else:
            _penalised(prev, p1, p2, u, tmp)
            if shift == 0:
                np.add(u, c, out=cur)
            elif shift == 1:
                np.add(u[:-1], c[1:], out=cur[1:])
                np.add(u[0], c[0], out=cur[0])
            else:
                np.add(u[1:], c[:-1], out=cur[:-1])
                np.add(u[-1], c[-1], out=cur[-1])
        a_k = acc(k)
        a_k += cur
        prev = cur


def sgm_aggregate(cost: NDArrayi, p1: int, p2: int, n_paths: int = 8) -> NDArrayi:
    """Sum over ``n_paths`` (4: the rows and columns both ways; 8: and the diagonals) of the path costs,
    each data cost counted once: ``S = sum_r L_r - (n_paths - 1) C``.

    :param cost: ``(rows, cols, num_disp)`` uint8 matching costs (:data:`_INVALID_COST` = no match).
    :param p1: penalty of a 1 px disparity change between neighbours, cost units.
    :param p2: penalty of a larger change, cost units.
    :returns: ``(rows, cols, num_disp)`` int16 aggregated costs (at most ``n_paths (34 + p2)``).
    """
    if n_paths not in (4, 8):
        raise ValueError(f"n_paths {n_paths}: 4 or 8")
    if not 0 <= p1 <= p2 or 33 + p2 + p1 > 255:
        raise ValueError(f"penalties p1 {p1}, p2 {p2}: 0 <= p1 <= p2 and p1 + p2 <= 222 (byte path costs)")
    # an invalid cost counts as the largest census cost + 1: it loses, without dominating the sums
    c8 = np.minimum(cost, np.uint8(33))
    total = np.zeros(cost.shape, np.int16)
    shifts = (0,) if n_paths == 4 else (-1, 0, 1)
    for step in (1, -1):
        for shift in shifts:
            _sweep(c8, total, 0, step, shift, p1, p2)
        _sweep(c8, total, 1, step, 0, p1, p2)
    for i in range(cost.shape[0]):  # row by row: no int16 copy of the whole volume
        total[i] -= (n_paths - 1) * c8[i].astype(np.int16)
    return total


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


def _unique(agg: NDArrayi, d: NDArrayi, uniqueness_pct: float) -> NDArrayb:
    """Where the best cost ``agg[..., d]`` beats every cost more than 1 px from ``d`` by ``uniqueness_pct`` percent."""
    best = np.take_along_axis(agg, d[..., None], 2)[..., 0].astype(np.float32)
    num = agg.shape[2]
    second = np.full(d.shape, np.inf, np.float32)
    for r0 in range(0, agg.shape[0], 32):  # row blocks: one float copy of a block at a time
        blk = agg[r0 : r0 + 32].astype(np.float32)
        near = np.abs(np.arange(num)[None, None, :] - d[r0 : r0 + 32, :, None]) <= 1
        blk[near] = np.inf
        second[r0 : r0 + 32] = blk.min(axis=2)
    return best * (1.0 + uniqueness_pct / 100.0) < second


def census_sgm(
    left: NDArrayf, right: NDArrayf, valid_left: NDArrayb, valid_right: NDArrayb, num_disp: int,
    p1: int = 8, p2: int = 32, n_paths: int = 8, census_radius_px: int = 2, lr_max_diff_px: float = 1.0,
    uniqueness_pct: float = 5.0,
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
    :returns: float32 ``(rows, cols)`` disparities (V-fit sub-pixel), NaN where rejected.
    """
    codes_l, ok_l = census_transform(left, valid_left, census_radius_px)
    codes_r, ok_r = census_transform(right, valid_right, census_radius_px)
    cost = census_cost_volume(codes_l, ok_l, codes_r, ok_r, num_disp)
    agg = sgm_aggregate(cost, p1, p2, n_paths)
    d_int = np.argmin(agg, axis=2)
    d_l, inner_l = _wta_vfit(agg, d_int)
    rows, cols, num = agg.shape
    # the right view: argmin over d of S_right(row, x, d) = S(row, x + d, d) (outside the image: no match)
    jj = np.arange(cols)[:, None] + np.arange(num)[None, :]
    outside = jj >= cols
    jc, dd = np.minimum(jj, cols - 1), np.broadcast_to(np.arange(num)[None, :], jj.shape)
    d_r = np.empty((rows, cols), np.int64)
    for r0 in range(0, rows, 32):
        blk = agg[r0 : r0 + 32][:, jc, dd]
        blk[:, outside] = np.iinfo(np.int16).max
        d_r[r0 : r0 + 32] = np.argmin(blk, axis=2)
    jr = np.clip(np.rint(np.arange(cols)[None, :] - d_l).astype(np.int64), 0, cols - 1)
    back = d_r[np.arange(rows)[:, None], jr]
    matched = np.take_along_axis(cost, d_int[..., None], 2)[..., 0] != _INVALID_COST
    ok = _unique(agg, d_int, uniqueness_pct) & inner_l & ok_l & matched & (np.abs(d_l - back) <= lr_max_diff_px)
    log.debug("census SGM %d x %d x %d: %.1f %% matched", rows, cols, num, 100.0 * ok.mean())
    return np.where(ok, d_l, np.nan).astype(np.float32)
