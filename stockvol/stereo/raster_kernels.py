"""Compiled binning of a pair's points on the site grid (:func:`stockvol.stereo.triangulate.rasterize_points`).

The numpy version took eight passes over the two million points of a pair (cell indices as floats, then as
integers, the in-grid mask, the bounding box, the flat index, two ``np.bincount``) and 12 % of a pair's CPU.
One pass here computes each point's cell the same way (``floor((x - x0) / gsd)``, float64) and adds it to the
count and the height sum of its cell in the points' order, as ``np.bincount`` does: the sums are the same bits.
"""

from __future__ import annotations

import math

from numba import njit

from stockvol._typing import NDArrayf, NDArrayi


@njit(cache=True, nogil=True)
def bin_points(
    x_m: NDArrayf, y_m: NDArrayf, z_m: NDArrayf, x0_m: float, y0_m: float, gsd_m: float, count: NDArrayi,
    height_sum_m: NDArrayf,
) -> tuple[int, int, int, int]:  # fmt: skip
    """Add every point ``(x_m, y_m, z_m)`` inside the grid (``z_m`` finite) to its cell of ``count`` and
    ``height_sum_m``, in the points' order.

    :param x_m: ``(n,)`` easting, metres; :param y_m: ``(n,)`` northing; :param z_m: ``(n,)`` heights.
    :param x0_m: easting of the grid's left edge; :param y0_m: northing of its top edge; :param gsd_m: cell size.
    :param count: ``(rows, cols)`` int64 point counts, added to in place.
    :param height_sum_m: ``(rows, cols)`` float64 sums of the heights, added to in place.
    :returns: ``(row_min, row_max, col_min, col_max)`` of the cells that got points (inclusive), or
        ``(rows, -1, cols, -1)`` when none did.
    """
    rows, cols = count.shape
    r_min, r_max, c_min, c_max = rows, -1, cols, -1
    for i in range(x_m.size):
        z = z_m[i]
        if not math.isfinite(z):
            continue
        fc = math.floor((x_m[i] - x0_m) / gsd_m)
        fr = math.floor((y0_m - y_m[i]) / gsd_m)
        if not (0.0 <= fc < cols and 0.0 <= fr < rows):  # NaN coordinates fail too
            continue
        c, r = int(fc), int(fr)
        count[r, c] += 1
        height_sum_m[r, c] += z
        r_min, r_max = min(r_min, r), max(r_max, r)
        c_min, c_max = min(c_min, c), max(c_max, c)
    return r_min, r_max, c_min, c_max
