"""Compiled trilinear look-up of the triangulation lattice (:class:`stockvol.stereo.triangulate.RectifiedLattice`).

``scipy.ndimage.map_coordinates(order=1)`` interpolates one field per call, computing every point's
corner weights again for each: the lattice has four fields (easting, northing, height, miss distance)
and a tile a million matches.  One pass here computes the weights once and the four fields together,
with the clamping of ``mode="nearest"`` (a coordinate outside the lattice takes its border value).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stockvol._typing import NDArrayf


@njit(cache=True, nogil=True)
def trilinear(fields: NDArrayf, c0: NDArrayf, c1: NDArrayf, c2: NDArrayf) -> NDArrayf:
    """``(n_fields, m)``: each of ``fields`` ``(n_fields, n0, n1, n2)`` (every ``n >= 2``) trilinearly at the
    ``m`` lattice coordinates ``(c0, c1, c2)`` (node units), each clamped to the lattice."""
    nf, n0, n1, n2 = fields.shape
    m = c0.size
    out = np.empty((nf, m))
    for i in range(m):
        x0 = min(max(c0[i], 0.0), n0 - 1.0)
        x1 = min(max(c1[i], 0.0), n1 - 1.0)
        x2 = min(max(c2[i], 0.0), n2 - 1.0)
        i0, i1, i2 = min(int(x0), n0 - 2), min(int(x1), n1 - 2), min(int(x2), n2 - 2)
        w0, w1, w2 = x0 - i0, x1 - i1, x2 - i2
        for f in range(nf):
            a = fields[f, i0, i1, i2] * (1.0 - w2) + fields[f, i0, i1, i2 + 1] * w2
            b = fields[f, i0, i1 + 1, i2] * (1.0 - w2) + fields[f, i0, i1 + 1, i2 + 1] * w2
            c = fields[f, i0 + 1, i1, i2] * (1.0 - w2) + fields[f, i0 + 1, i1, i2 + 1] * w2
            d = fields[f, i0 + 1, i1 + 1, i2] * (1.0 - w2) + fields[f, i0 + 1, i1 + 1, i2 + 1] * w2
            out[f, i] = (a * (1.0 - w1) + b * w1) * (1.0 - w0) + (c * (1.0 - w1) + d * w1) * w0
    return out
