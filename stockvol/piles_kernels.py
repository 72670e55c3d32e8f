"""Compiled loop of the granular envelope (:func:`stockvol.piles.granular_envelope`): the cone erosion.

Each step takes, at every cell, the least of its height, its 4 side neighbours' plus ``t`` and its 4
diagonal neighbours' plus ``t_diag`` (borders replicated): the 3 x 3 chamfer step of a cone of slope
``t`` per cell.  OpenCV's ``erode`` does each neighbourhood in its own pass over the grid, with the
additions and the minima in more; here a step is one pass.  Additions and minima are float32 and exact
operations, so the result is the same as the OpenCV version's to the bit (``tests/test_piles.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stockvol._typing import NDArrayf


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


@njit(cache=True, nogil=True)
def cone_erosion(h_m: NDArrayf, n_steps: int, t: float, t_diag: float) -> NDArrayf:
    """``n_steps`` chamfer erosion steps of the float32 ``(H, W)`` heights ``h_m`` (a new array)."""
    a = h_m.copy()
    b = np.empty_like(a)
    rows = a.shape[0]
    t32, td32 = np.float32(t), np.float32(t_diag)
    for _ in range(n_steps):
        for r in range(rows):
            _row_step(a[max(r - 1, 0)], a[r], a[min(r + 1, rows - 1)], b[r], t32, td32)
        a, b = b, a
    return a
