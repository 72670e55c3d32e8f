"""Compiled loops of the volume stage: the granular envelope's cone erosion, the geodesic territories.

**Cone erosion** (:func:`stockvol.piles.granular_envelope`).
Each step takes, at every cell, the least of its height, its 4 side neighbours' plus ``t`` and its 4
diagonal neighbours' plus ``t_diag`` (borders replicated): the 3 x 3 chamfer step of a cone of slope
``t`` per cell.  OpenCV's ``erode`` does each neighbourhood in its own pass over the grid, with the
additions and the minima in more; here a step is one pass, and all the steps run on a band of rows
(with a halo as deep as the steps) before the next band.  Additions and minima are float32 and exact
operations, so the result is the same as the OpenCV version's to the bit (``tests/test_piles.py``).

**Geodesic territories** (:func:`stockvol.volume.measure._territories`).  The cells to label take,
step by step, the largest label of their 3 x 3 neighbourhood once one is labelled: the repeated 3 x 3
dilation of the label raster, but visiting only each step's frontier instead of the whole grid.

**2 x 2 block means above a plane** (:func:`stockvol.volume.dtm.dtm_plane`).  The means of the finite
heights above a plane ``a + b col + c row`` over the 2 x 2 blocks of a float32 grid, in one pass instead
of the plane, the difference and the block sums as whole-grid arrays: the same float32 operations in the
same order (``(a + b col) + c row``, then ``(top pair) + (bottom pair)``), so the same values to the bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi


@njit(cache=True, nogil=True, inline="always")
def _lo(a: float, b: float) -> float:
    return a if a < b else b


@njit(cache=True, nogil=True, inline="always")
def _cell(up: NDArrayf, mid: NDArrayf, down: NDArrayf, c: int, cl: int, cr: int, t: np.float32,
          td: np.float32) -> float:  # fmt: skip
    """The erosion step at column ``c`` of row ``mid`` (its left and right columns ``cl``, ``cr``)."""
    s = _lo(_lo(mid[cl], mid[cr]), _lo(up[c], down[c])) + t
    d = _lo(_lo(up[cl], up[cr]), _lo(down[cl], down[cr])) + td
    return _lo(_lo(mid[c], s), d)


@njit(cache=True, nogil=True)
def _row_step(up: NDArrayf, mid: NDArrayf, down: NDArrayf, out: NDArrayf, t: np.float32, td: np.float32) -> None:
    """One erosion step of a row ``mid`` between its rows ``up`` and ``down`` into ``out`` (borders replicated)."""
    w = mid.shape[0]
    out[0] = _cell(up, mid, down, 0, 0, min(1, w - 1), t, td)
    for c in range(1, w - 1):  # no border test inside: the loop vectorises
        out[c] = _cell(up, mid, down, c, c - 1, c + 1, t, td)
    if w > 1:
        out[w - 1] = _cell(up, mid, down, w - 1, w - 2, w - 1, t, td)


#: rows of the grid eroded at once, all the steps through (with ``n_steps`` rows of halo each side): a
#: band and its halo stay in the cache for the steps, instead of every step streaming the whole grid
CONE_BAND_ROWS = 64


@njit(cache=True, nogil=True)
def cone_erosion(h_m: NDArrayf, n_steps: int, t: float, t_diag: float, negate: bool = False) -> NDArrayf:
    """``n_steps`` chamfer erosion steps of the float32 ``(H, W)`` heights ``h_m`` (a new array); with
    ``negate``, of ``-h_m`` and the result negated (the dilation by the same cone, exactly).

    By bands of :data:`CONE_BAND_ROWS` rows, each with ``n_steps`` rows of the grid above and below: a
    step changes a cell from its 3 x 3 neighbourhood only, so after ``n_steps`` steps the band's rows are
    those of the whole grid's steps (the halo's, whose outer rows lack their neighbours, are dropped);
    at the grid's top and bottom the band's border is the grid's, replicated as there."""
    rows, w = h_m.shape
    out = np.empty_like(h_m)
    t32, td32 = np.float32(t), np.float32(t_diag)
    halo = max(n_steps, 0)
    a_buf = np.empty((min(CONE_BAND_ROWS + 2 * halo, rows), w), np.float32)
    b_buf = np.empty_like(a_buf)
    for r0 in range(0, rows, CONE_BAND_ROWS):
        r1 = min(r0 + CONE_BAND_ROWS, rows)
        lo, hi = max(r0 - halo, 0), min(r1 + halo, rows)
        m = hi - lo
        a, b = a_buf[:m], b_buf[:m]
        for r in range(m):
            for c in range(w):
                a[r, c] = -h_m[lo + r, c] if negate else h_m[lo + r, c]
        for _ in range(n_steps):
            for r in range(m):
                _row_step(a[max(r - 1, 0)], a[r], a[min(r + 1, m - 1)], b[r], t32, td32)
            a, b = b, a
        for r in range(r0, r1):
            for c in range(w):
                out[r, c] = -a[r - lo, c] if negate else a[r - lo, c]
    return out


@njit(cache=True, nogil=True)
def _largest_around(lab: NDArrayi, r: int, c: int) -> int:
    """The largest label of the 3 x 3 neighbourhood of ``(r, c)`` (0: none)."""
    h, w = lab.shape
    m = 0
    for rr in range(max(r - 1, 0), min(r + 2, h)):
        for cc in range(max(c - 1, 0), min(c + 2, w)):
            m = max(m, lab[rr, cc])
    return m


@njit(cache=True, nogil=True)
def geodesic_territories(lab: NDArrayi, todo: NDArrayb) -> int:
    """Grow the labels of ``lab`` (int32 ``(H, W)``, 0 unlabelled) over the ``todo`` cells, in place.

    At each step every ``todo`` cell with a labelled 8-neighbour takes the largest label of its 3 x 3
    neighbourhood as it was before the step, and leaves ``todo``: the cells of ``todo`` that no label
    reaches stay in it.  :returns: the number of steps.
    """
    h, w = lab.shape
    front = np.empty(h * w, np.int64)
    nxt = np.empty(h * w, np.int64)
    value = np.empty(h * w, np.int32)
    stamp = np.zeros((h, w), np.int32)  # the step whose frontier holds the cell
    n = 0
    for r in range(h):
        for c in range(w):
            if todo[r, c] and _largest_around(lab, r, c) > 0:
                front[n] = r * w + c
                n += 1
    steps = 0
    while n > 0:
        steps += 1
        for i in range(n):  # the values from the labels before this step
            value[i] = _largest_around(lab, front[i] // w, front[i] % w)
        for i in range(n):
            lab[front[i] // w, front[i] % w] = value[i]
            todo[front[i] // w, front[i] % w] = False
        m = 0
        for i in range(n):  # the next frontier: the cells still to label next to this step's
            r0, c0 = front[i] // w, front[i] % w
            for r in range(max(r0 - 1, 0), min(r0 + 2, h)):
                for c in range(max(c0 - 1, 0), min(c0 + 2, w)):
                    if todo[r, c] and stamp[r, c] != steps:
                        stamp[r, c] = steps
                        nxt[m] = r * w + c
                        m += 1
        front, nxt, n = nxt, front, m
    return steps


@njit(cache=True, nogil=True, inline="always")
def _above(h_m: NDArrayf, r: int, c: int, a: np.float32, b: np.float32, cr: np.float32) -> tuple[float, float]:
    """``(1, h - plane)`` at ``(r, c)`` where it is finite (``v - v == 0``), else ``(0, 0)``; float32."""
    v = h_m[r, c] - ((a + b * np.float32(c)) + cr * np.float32(r))
    if v - v == np.float32(0.0):
        return np.float32(1.0), v
    return np.float32(0.0), np.float32(0.0)


@njit(cache=True, nogil=True)
def block_mean_above_plane(h_m: NDArrayf, a: float, b_col: float, c_row: float) -> NDArrayf:
    """``(ceil(H / 2), ceil(W / 2))`` float32 means of the finite ``h_m - plane`` over each 2 x 2 block (NaN
    where none; edge blocks partial), ``plane = (a + b_col col) + c_row row`` in float32; ``h_m`` float32."""
    h, w = h_m.shape
    out = np.empty(((h + 1) // 2, (w + 1) // 2), np.float32)
    a32, b32, c32 = np.float32(a), np.float32(b_col), np.float32(c_row)
    zero = np.float32(0.0)
    for i in range(out.shape[0]):
        r = 2 * i
        for j in range(out.shape[1]):
            c = 2 * j
            ok0, v0 = _above(h_m, r, c, a32, b32, c32)
            ok1, v1, ok2, v2, ok3, v3 = zero, zero, zero, zero, zero, zero  # outside the grid: as padded with 0
            if c + 1 < w:
                ok1, v1 = _above(h_m, r, c + 1, a32, b32, c32)
            if r + 1 < h:
                ok2, v2 = _above(h_m, r + 1, c, a32, b32, c32)
                if c + 1 < w:
                    ok3, v3 = _above(h_m, r + 1, c + 1, a32, b32, c32)
            cnt = (ok0 + ok1) + (ok2 + ok3)
            tot = (v0 + v1) + (v2 + v3)
            out[i, j] = tot / cnt if cnt > zero else np.float32(np.nan)
    return out
