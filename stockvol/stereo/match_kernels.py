"""Compiled per-pixel passes around the matcher: the left-right check and the tile's core.

Both were a dozen numpy passes over the million pixels of a tile's frame, each writing a full-size
temporary (float64 column maps, int64 gathers, boolean masks): 5 % of a pair's CPU.  Here each pixel is
visited once, with the same arithmetic in the same order and types (float64 for the positions, float32
for the disparities), so the results are the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stockvol._typing import NDArrayb, NDArrayf


@njit(cache=True, nogil=True)
def left_right_check(
    d_lr: NDArrayf, d_rl: NDArrayf, valid_left: NDArrayb, valid_right: NDArrayb, max_diff_px: np.float32
) -> NDArrayf:  # fmt: skip
    """``d_lr`` where the right image's disparity at ``col - d_lr`` agrees with it, NaN elsewhere.

    :param d_lr: ``(rows, cols)`` float32 disparities, ``left(col) ~ right(col - d)``, NaN = none.
    :param d_rl: ``(rows, cols)`` float32 disparities of the right image on its own columns (the same sign
        convention), NaN = none.
    :param valid_left: ``(rows, cols)`` valid pixels of the left image; :param valid_right: of the right one.
    :param max_diff_px: largest ``|d_lr - d_rl|`` kept, pixels (float32, as numpy compared it).
    :returns: float32 ``(rows, cols)``: ``d_lr`` where it is finite, its right pixel ``rint(col - d_lr)`` lies
        on the row (clamped to it for the look-up), both pixels are valid and the two disparities agree.
    """
    rows, cols = d_lr.shape
    out = np.empty((rows, cols), np.float32)
    for r in range(rows):
        for c in range(cols):
            d = d_lr[r, c]
            out[r, c] = np.nan
            if not np.isfinite(d):
                continue
            col_right = c - np.float64(d)
            jr = min(max(int(np.rint(col_right)), 0), cols - 1)
            back = d_rl[r, jr]
            if np.isfinite(back) and abs(d - back) <= max_diff_px and valid_left[r, c] and valid_right[r, jr]:
                if col_right >= 0.0:
                    out[r, c] = d
    return out


@njit(cache=True, nogil=True)
def core_matches(
    disp: NDArrayf, origin_uv_px: tuple[int, int], inv_a: NDArrayf, roi_a: tuple[int, int, int, int],
    shift_px: float,
) -> tuple[NDArrayf, NDArrayf, NDArrayf]:  # fmt: skip
    """The matches of a frame whose pixel centre maps into the tile ``roi_a`` of image A, in row-major order.

    :param disp: ``(rows, cols)`` float32 disparities of the frame, NaN = none.
    :param origin_uv_px: rectified ``(u, v)`` of the frame's top-left corner (integers).
    :param inv_a: ``(3, 3)`` affine, rectified ``(u, v)`` -> image A ``(col, row)``.
    :param roi_a: ``(col0, row0, width, height)`` of the tile in A, pixels.
    :param shift_px: added to every disparity (of ``disp``'s dtype, as numpy added it).
    :returns: ``(u, v, d)``: float64 rectified pixel centres and the disparities plus ``shift_px``.
    """
    rows, cols = disp.shape
    c0, r0, w, h = roi_a
    n = 0
    core = np.zeros((rows, cols), np.bool_)
    for i in range(rows):
        vc = (origin_uv_px[1] + i) + 0.5
        for j in range(cols):
            if not np.isfinite(disp[i, j]):
                continue
            uc = (origin_uv_px[0] + j) + 0.5
            ca = inv_a[0, 0] * uc + inv_a[0, 1] * vc + inv_a[0, 2]
            ra = inv_a[1, 0] * uc + inv_a[1, 1] * vc + inv_a[1, 2]
            if ca >= c0 and ca < c0 + w and ra >= r0 and ra < r0 + h:
                core[i, j] = True
                n += 1
    u = np.empty(n)
    v = np.empty(n)
    d = np.empty(n, disp.dtype)
    k = 0
    for i in range(rows):
        for j in range(cols):
            if core[i, j]:
                u[k] = (origin_uv_px[0] + j) + 0.5
                v[k] = (origin_uv_px[1] + i) + 0.5
                d[k] = disp[i, j] + shift_px
                k += 1
    return u, v, d
