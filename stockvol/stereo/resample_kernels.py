"""Compiled resampling of the refinement: an image and its gradient at ``x - d`` along each row, Lanczos-4.

The sub-pixel refinement (:func:`stockvol.stereo.matching.refine_disparity`) samples the right image
at ``(col - d, row)``: the row is always a whole pixel.  OpenCV's ``remap`` with ``INTER_LANCZOS4``
still applies its full 8 x 8 kernel (the vertical taps are ``[0, 0, 0, 1, 0, 0, 0, 0]`` there) and
rounds every position to 1/32 px (its fixed-point tables), which leaves a sawtooth of up to 1/64 px in
the refined disparity (BENCHMARKS, issue #12 session 12).  Here the 8 horizontal taps are tabulated at
1/1024 px and the position rounded to 1/2048 px (32 x finer): 8 instead of 64 products per channel.

The taps are OpenCV's Lanczos-4 (``a = 4``, normalised to a unit sum; a whole-pixel position takes
that pixel), at columns ``floor(x) - 3 .. floor(x) + 4``, clamped to the row (``BORDER_REPLICATE``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stockvol._typing import NDArrayb, NDArrayf

_S45 = 0.70710678118654752440084436210485
#: ``(sin, cos)`` factors of ``sin(pi (f + 3 - i) / 4)`` from ``sin(y0)``, ``cos(y0)``, ``y0 = -pi (f + 3) / 4``
_CS = np.array([[1.0, 0.0], [-_S45, -_S45], [0.0, 1.0], [_S45, -_S45], [-1.0, 0.0], [_S45, _S45], [0.0, -1.0],
                [-_S45, _S45]])  # fmt: skip


@njit(cache=True, nogil=True)
def lanczos4_taps(frac: float, out: NDArrayf) -> None:
    """The 8 Lanczos-4 weights of a position ``frac`` in ``[0, 1)`` past a pixel, for its pixels -3 .. +4."""
    if frac < 1e-7:  # the pixel itself (0 / 0 below)
        for i in range(8):
            out[i] = 0.0
        out[3] = 1.0
        return
    y0 = -(frac + 3.0) * math.pi * 0.25
    s0, c0 = math.sin(y0), math.cos(y0)
    total = 0.0
    for i in range(8):
        y = -(frac + 3.0 - i) * math.pi * 0.25
        out[i] = (_CS[i, 0] * s0 + _CS[i, 1] * c0) / (y * y)
        total += out[i]
    for i in range(8):
        out[i] /= total


@njit(cache=True, nogil=True)
def lanczos4_table(n_steps: int) -> NDArrayf:
    """``(n_steps + 1, 8)`` taps of the positions ``k / n_steps``, ``k = 0 .. n_steps`` (the last: the next pixel)."""
    out = np.zeros((n_steps + 1, 8))
    for k in range(n_steps):
        lanczos4_taps(k / n_steps, out[k])
    out[n_steps, 4] = 1.0  # position 1 is the next pixel
    return out


@njit(cache=True, nogil=True)
def sample_rows_lanczos4(
    image: NDArrayf, grad: NDArrayf, valid: NDArrayb, disp: NDArrayf, n_steps: int = 1024
) -> tuple[NDArrayf, NDArrayf, NDArrayb]:  # fmt: skip
    """``image`` and ``grad`` at ``(col - disp, row)`` (Lanczos-4), and ``valid`` at the nearest pixel.

    The taps are tabulated at ``1 / n_steps`` px and the position rounded to the nearest (1/2048 px by
    default, against OpenCV's 1/64).

    :param image: ``(rows, cols)`` float32. :param grad: its gradient, same shape.
    :param valid: ``(rows, cols)`` bool valid pixels of ``image``.
    :param disp: ``(rows, cols)`` float32 disparities, finite.
    :returns: ``(image_w, grad_w, inside)``: float32 samples (the row's end pixels beyond it), and whether
        the nearest pixel lies on the row and is valid.
    """
    rows, cols = image.shape
    table = lanczos4_table(n_steps).astype(np.float32)
    img_w = np.empty((rows, cols), np.float32)
    grad_w = np.empty((rows, cols), np.float32)
    inside = np.empty((rows, cols), np.bool_)
    for r in range(rows):
        for c in range(cols):
            x = c - np.float64(disp[r, c])
            x0 = math.floor(x)
            w = table[int((x - x0) * n_steps + 0.5)]
            j0 = int(x0) - 3
            a = np.float32(0.0)
            g = np.float32(0.0)
            if j0 >= 0 and j0 + 7 < cols:
                for k in range(8):
                    a += w[k] * image[r, j0 + k]
                    g += w[k] * grad[r, j0 + k]
            else:
                for k in range(8):
                    j = min(max(j0 + k, 0), cols - 1)
                    a += w[k] * image[r, j]
                    g += w[k] * grad[r, j]
            img_w[r, c] = a
            grad_w[r, c] = g
            jn = int(np.rint(x))
            inside[r, c] = 0 <= jn < cols and valid[r, jn]
    return img_w, grad_w, inside
