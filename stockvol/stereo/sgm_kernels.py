"""Compiled loops of the census SGM (:mod:`stockvol.stereo.census`): the path aggregation and the winners.

Semi-global matching visits every pixel and disparity once per path direction, each step depending
on the previous pixel of the path: a loop that neither OpenCV (whose SGBM takes only its own cost)
nor scipy covers, written here for numba.  One path step, Hirschmüller (2008)::

    L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d +- 1) + P1, m + P2(p, r)) - m,
    m = min_k L_r(p - r, k)

With ``p2_sigma <= 0`` the penalty ``P2`` is the constant ``p2``; with ``p2_sigma > 0`` it follows the
intensity change along the path (Hirschmüller's adaptive ``P2 = P2' / |I(p) - I(p - r)|``, bounded
here): ``P2(p, r) = max(P1, round(p2 / (1 + |I(p) - I(p - r)| / p2_sigma)))``, so a disparity jump is
cheaper across an image edge than inside a uniform region.

Costs are integers throughout (the sums are exact, whatever the order of the paths); the path
costs stay below ``34 + p2`` and the sum of 8 paths below ``8 (34 + p2)``, which int16 holds.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stockvol._typing import NDArrayf, NDArrayi

_BIG = 1 << 30


@njit(cache=True, nogil=True)
def _p2_at(img: NDArrayf, i: int, j: int, ip: int, jp: int, p1: int, p2: int, p2_sigma: float) -> int:
    """The large-jump penalty of the step from pixel ``(ip, jp)`` to ``(i, j)``."""
    if p2_sigma <= 0.0:
        return p2
    grad = abs(float(img[i, j]) - float(img[ip, jp]))
    return max(p1, int(np.rint(p2 / (1.0 + grad / p2_sigma))))


@njit(cache=True, nogil=True, inline="always")
def _step(
    prev: NDArrayi, ps: int, pj: int, prev_min: int, c8: NDArrayi, i: int, j: int, p1: int, p2: int,
    cur: NDArrayi, cs: int, cj: int, acc: NDArrayi, tmp: NDArrayi,
) -> int:  # fmt: skip
    """One path step at pixel ``(i, j)`` from the path costs ``prev[ps, pj]`` of its predecessor, into
    ``cur[cs, cj]`` (int16), added to ``acc[j]``; returns ``min_d cur[cs, cj]``.

    Every operation is on int16 (explicit casts: numba would widen them to int64), the ends of the
    range are outside the loops, and the arrays are indexed, not sliced: the loops vectorise
    (``tmp``: an int16 buffer of ``num_disp``).
    """
    nd = c8.shape[2]
    m = np.int16(prev_min)
    cap, q1 = np.int16(prev_min + p2), np.int16(p1)
    if nd == 1:
        tmp[0] = prev[ps, pj, 0]
    else:
        tmp[0] = min(prev[ps, pj, 0], np.int16(prev[ps, pj, 1] + q1))
        tmp[nd - 1] = min(prev[ps, pj, nd - 1], np.int16(prev[ps, pj, nd - 2] + q1))
    for d in range(1, nd - 1):
        tmp[d] = min(prev[ps, pj, d], np.int16(min(prev[ps, pj, d - 1], prev[ps, pj, d + 1]) + q1))
    lowest = np.int16(32767)
    for d in range(nd):
        v = np.int16(np.int16(c8[i, j, d]) + min(tmp[d], cap) - m)
        cur[cs, cj, d] = v
        acc[j, d] = np.int16(acc[j, d] + v)
        lowest = min(lowest, v)
    return np.int32(lowest)


@njit(cache=True, nogil=True)
def _start(c8: NDArrayi, i: int, j: int, cur: NDArrayi, cs: int, cj: int, acc: NDArrayi) -> int:
    """A path's first pixel: ``L_r = C``; returns its minimum."""
    m = 33
    for d in range(c8.shape[2]):
        cur[cs, cj, d] = np.int16(c8[i, j, d])
        acc[j, d] = np.int16(acc[j, d] + cur[cs, cj, d])
        m = min(m, np.int32(c8[i, j, d]))
    return m


@njit(cache=True, nogil=True)
def _row_paths(
    c8: NDArrayi, img: NDArrayf, i: int, step: int, p1: int, p2: int, p2_sigma: float, acc: NDArrayi,
    prev: NDArrayi, prev_min: NDArrayi, cur: NDArrayi, cur_min: NDArrayi, tmp: NDArrayi,
) -> None:  # fmt: skip
    """The paths that move one row per step (``step`` +1 down, -1 up) at row ``i``, added to ``acc``.

    Path ``s`` of ``prev`` (``(n_shifts, cols, num_disp)``: the previous row's path costs) has the
    predecessor of column ``j`` at column ``j - shift`` of the previous row, ``shift = s - 1`` for 3
    paths (the diagonals and the vertical), 0 for one, clipped to the image (a diagonal path entering
    at a side border starts from the pixel straight above or below).  The path starts at the first row.
    """
    n_shifts, cols = prev.shape[0], prev.shape[1]
    first = i == (0 if step == 1 else c8.shape[0] - 1)
    for s in range(n_shifts):
        shift = s - 1 if n_shifts == 3 else 0
        for j in range(cols):
            if first:
                cur_min[s, j] = _start(c8, i, j, cur, s, j, acc)
            else:
                jp = min(max(j - shift, 0), cols - 1)
                p2e = _p2_at(img, i, j, i - step, jp, p1, p2, p2_sigma)
                cur_min[s, j] = _step(prev, s, jp, prev_min[s, jp], c8, i, j, p1, p2e, cur, s, j, acc, tmp)


@njit(cache=True, nogil=True)
def _horizontal_paths(
    c8: NDArrayi, img: NDArrayf, i: int, p1: int, p2: int, p2_sigma: float, acc: NDArrayi, prev: NDArrayi,
    cur: NDArrayi, tmp: NDArrayi,
) -> None:  # fmt: skip
    """The two paths along row ``i`` (left to right, right to left), added to ``acc``
    (``prev``, ``cur``: ``(1, 1, num_disp)`` int16 buffers of the previous and the current pixel)."""
    cols = c8.shape[1]
    for step in (1, -1):
        j0 = 0 if step == 1 else cols - 1
        m = _start(c8, i, j0, prev, 0, 0, acc)
        for k in range(1, cols):
            j = j0 + step * k
            p2e = _p2_at(img, i, j, i, j - step, p1, p2, p2_sigma)
            m = _step(prev, 0, 0, m, c8, i, j, p1, p2e, cur, 0, 0, acc, tmp)
            prev, cur = cur, prev


@njit(cache=True, nogil=True)
def aggregate_paths(c8: NDArrayi, img: NDArrayf, p1: int, p2: int, p2_sigma: float, n_paths: int) -> NDArrayi:
    """``S = sum_r L_r - (n_paths - 1) C`` over 4 (rows and columns both ways) or 8 paths (and the diagonals).

    Two passes over the rows: downwards the paths coming from above and the two along each row, upwards
    those coming from below; each row's sums are made in a row buffer, so the volume is written once
    and read and written once more.

    :param c8: ``(rows, cols, num_disp)`` uint8 costs, at most 33 (C-contiguous).
    :param img: ``(rows, cols)`` float32 image of the adaptive penalty (unused when ``p2_sigma <= 0``).
    :returns: ``(rows, cols, num_disp)`` int16 aggregated costs.
    """
    rows, cols, nd = c8.shape
    total = np.empty((rows, cols, nd), np.int16)
    n_shifts = 3 if n_paths == 8 else 1
    bufs = [np.empty((n_shifts, cols, nd), np.int16) for _ in range(2)]
    mins = [np.empty((n_shifts, cols), np.int32) for _ in range(2)]
    hbuf = [np.empty((1, 1, nd), np.int16) for _ in range(2)]
    tmp = np.empty(nd, np.int16)
    acc = np.empty((cols, nd), np.int16)
    for step in (1, -1):
        for k in range(rows):
            i = k if step == 1 else rows - 1 - k
            acc[...] = 0
            _row_paths(c8, img, i, step, p1, p2, p2_sigma, acc, bufs[(k + 1) % 2], mins[(k + 1) % 2], bufs[k % 2],
                       mins[k % 2], tmp)  # fmt: skip
            if step == 1:
                _horizontal_paths(c8, img, i, p1, p2, p2_sigma, acc, hbuf[0], hbuf[1], tmp)
                total[i] = acc
            else:
                for j in range(cols):
                    for d in range(nd):
                        total[i, j, d] += acc[j, d] - (n_paths - 1) * np.int16(c8[i, j, d])
    return total


@njit(cache=True, nogil=True)
def winners(agg: NDArrayi) -> tuple[NDArrayi, NDArrayi, NDArrayi, NDArrayi]:
    """Winner-take-all of both views from one aggregated volume.

    :param agg: ``(rows, cols, num_disp)`` int16 aggregated costs of the left view.
    :returns: ``(d_left, best, second, d_right)``, ``(rows, cols)`` each: the left view's disparity
        (the first minimum), its cost, the lowest cost more than 1 px from it, and the right view's
        disparity ``argmin_d S(row, x + d, d)`` (disparities whose left pixel is outside excluded).
    """
    rows, cols, nd = agg.shape
    d_left = np.zeros((rows, cols), np.int64)
    best = np.zeros((rows, cols), np.int32)
    second = np.zeros((rows, cols), np.int32)
    d_right = np.zeros((rows, cols), np.int64)
    for i in range(rows):
        for j in range(cols):
            b, kb = _BIG, 0
            for d in range(nd):
                if agg[i, j, d] < b:
                    b, kb = np.int32(agg[i, j, d]), d
            s = _BIG
            for d in range(nd):
                if abs(d - kb) > 1 and agg[i, j, d] < s:
                    s = np.int32(agg[i, j, d])
            d_left[i, j], best[i, j], second[i, j] = kb, b, s
            b, kb = _BIG, 0
            for d in range(min(nd, cols - j)):
                if agg[i, j + d, d] < b:
                    b, kb = np.int32(agg[i, j + d, d]), d
            d_right[i, j] = kb
    return d_left, best, second, d_right


@njit(cache=True, nogil=True)
def hamming_volume(codes_left: NDArrayi, ok_left: NDArrayi, codes_right: NDArrayi, ok_right: NDArrayi, num_disp: int,
                   invalid: int) -> NDArrayi:  # fmt: skip
    """``C[row, col, d]``: the bits differing between the left code at ``col`` and the right one at ``col - d``.

    :param codes_left: ``(rows, cols)`` uint32 census codes of the left view.
    :param ok_left: ``(rows, cols)`` bool, where the left code is valid.
    :param invalid: the cost where either code is invalid or ``col - d`` is outside the image.
    :returns: ``(rows, cols, num_disp)`` uint8.
    """
    rows, cols = codes_left.shape
    out = np.empty((rows, cols, num_disp), np.uint8)
    for i in range(rows):
        for j in range(cols):
            a = np.int64(codes_left[i, j])
            for d in range(num_disp):
                if j - d < 0 or not ok_left[i, j] or not ok_right[i, j - d]:
                    out[i, j, d] = invalid
                    continue
                x = a ^ np.int64(codes_right[i, j - d])  # popcount of 32 bits (SWAR)
                x = x - ((x >> 1) & 0x55555555)
                x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
                x = (x + (x >> 4)) & 0x0F0F0F0F
                out[i, j, d] = ((x * 0x01010101) >> 24) & 0xFF
    return out


@njit(cache=True, nogil=True)
def valid_median(disp: NDArrayf, radius_px: int) -> NDArrayf:
    """Median of the valid (finite) values in the ``(2 r + 1)^2`` window of every valid pixel; NaN stays NaN.

    An even count takes the mean of the two middle values (:func:`numpy.nanmedian`'s convention).

    :param disp: ``(rows, cols)`` float32 disparities, NaN = none.
    :param radius_px: window radius ``r``, pixels.
    :returns: float32 ``(rows, cols)``.
    """
    rows, cols = disp.shape
    out = np.full((rows, cols), np.nan, np.float32)
    buf = np.empty((2 * radius_px + 1) ** 2, np.float32)
    for i in range(rows):
        for j in range(cols):
            if not np.isfinite(disp[i, j]):
                continue
            n = 0
            for ii in range(max(i - radius_px, 0), min(i + radius_px + 1, rows)):
                for jj in range(max(j - radius_px, 0), min(j + radius_px + 1, cols)):
                    if np.isfinite(disp[ii, jj]):
                        buf[n] = disp[ii, jj]
                        n += 1
            s = np.sort(buf[:n])
            out[i, j] = s[n // 2] if n % 2 == 1 else np.float32(0.5) * (s[n // 2 - 1] + s[n // 2])
    return out
