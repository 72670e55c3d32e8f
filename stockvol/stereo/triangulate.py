"""RPC triangulation of matched pixels and rasterisation of the points on the site grid.

Both pixels of every match are mapped back to the original images and their two RPC rays are
intersected (:func:`stockvol.camera.intersect_rays`), exactly on a coarse lattice of the
rectified frame and disparity and trilinearly in between (:class:`RectifiedLattice`; sub-millimetre
error, tested), because RPC localisation is the bottleneck.  Heights are metres above the WGS84
ellipsoid.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pyproj
import scipy.ndimage

from stockvol import geo
from stockvol._typing import NDArrayf, NDArrayi
from stockvol.camera import intersect_rays, rpc_rays_ecef
from stockvol.grid import Grid
from stockvol.rpc import RPCModel

@dataclass(frozen=True)
class RectifiedLattice:
    """Exact RPC triangulation of a rectified tile on a coarse ``(v, u, d)`` lattice, trilinear in between.

    A match is a pixel ``(u, v)`` of the rectified frame of A and its disparity ``d = u_a - u_b``:
    its pixels are ``inv_a (u, v)`` in A and ``inv_b (u - d, v)`` in B.  Over a tile the ground
    point is a smooth, nearly affine function of ``(u, v, d)`` (the RPCs are), so it is computed
    exactly (RPC rays at two heights, :func:`stockvol.camera.intersect_rays`, ECEF -> UTM) on the
    lattice nodes only and interpolated trilinearly for the million matches of a tile (error
    below a millimetre on the Pléiades pair, tested): RPC localisation is the bottleneck.

    :ivar start: ``(v0, u0, d0)`` of the first node, rectified pixels.
    :ivar step: ``(dv, du, dd)`` node spacing, rectified pixels.
    :ivar fields: ``(4, nv, nu, nd)`` UTM easting and northing, height above the ellipsoid and
        the rays' RMS miss distance, metres.
    """

    start: tuple[float, float, float]
    step: tuple[float, float, float]
    fields: NDArrayf

    @classmethod
    def build(
        cls, rpc_a: RPCModel, rpc_b: RPCModel, inv_a: NDArrayf, inv_b: NDArrayf,
        bounds: tuple[tuple[float, float], tuple[float, float], tuple[float, float]], step_px: float,
        alt_range_m: tuple[float, float], epsg: int,
    ) -> RectifiedLattice:  # fmt: skip
        """The lattice over ``bounds = ((v_min, v_max), (u_min, u_max), (d_min, d_max))``.

        :param inv_a: ``(3, 3)`` affine, rectified ``(u, v)`` -> image A ``(col, row)``.
        :param inv_b: ``(3, 3)`` affine, rectified ``(u_b, v)`` -> image B ``(col, row)``.
        :param step_px: largest node spacing, rectified pixels.
        :param alt_range_m: the two heights of the rays, metres (any two that bracket the scene).
        :param epsg: UTM zone of the output coordinates.
        """
        axes = [np.linspace(lo, hi, max(int(math.ceil((hi - lo) / step_px)), 1) + 1) for lo, hi in bounds]
        vv, uu, dd = np.meshgrid(*axes, indexing="ij")
        ca, ra = (inv_a[k, 0] * uu + inv_a[k, 1] * vv + inv_a[k, 2] for k in range(2))
        cb, rb = (inv_b[k, 0] * (uu - dd) + inv_b[k, 1] * vv + inv_b[k, 2] for k in range(2))
        a0, a1 = rpc_rays_ecef(rpc_a, ca.ravel(), ra.ravel(), alt_range_m)
        b0, b1 = rpc_rays_ecef(rpc_b, cb.ravel(), rb.ravel(), alt_range_m)
        xyz, miss = intersect_rays(np.stack([a0, b0], 1), np.stack([a1 - a0, b1 - b0], 1))
        x, y, h = ecef_to_utm(xyz, epsg)
        fields = np.stack([x, y, h, miss]).reshape(4, *vv.shape)
        step = tuple(float(ax[1] - ax[0]) if len(ax) > 1 else 1.0 for ax in axes)
        return cls((float(axes[0][0]), float(axes[1][0]), float(axes[2][0])), step, fields)  # type: ignore[arg-type]

    def points(self, u: NDArrayf, v: NDArrayf, d: NDArrayf) -> tuple[NDArrayf, NDArrayf, NDArrayf, NDArrayf]:
        """``(x_m, y_m, h_m, miss_m)`` of the matches ``(u, v, d)`` (trilinear; clamped at the lattice's border)."""
        c0, c1, c2 = (np.ascontiguousarray((np.asarray(c, np.float64).ravel() - o) / s)
                      for c, o, s in zip((v, u, d), self.start, self.step))  # fmt: skip
        fields = np.ascontiguousarray(self.fields, np.float64)
        if min(fields.shape[1:]) < 2:  # a lattice one node thick (never built by :meth:`build`)
            coords = np.stack([c0, c1, c2])
            out = np.stack([scipy.ndimage.map_coordinates(f, coords, order=1, mode="nearest") for f in fields])
        else:
            from stockvol.stereo.lattice_kernels import trilinear  # numba: loaded by the stereo jobs only

            out = trilinear(fields, c0, c1, c2)
        shape = np.shape(u)
        return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape), out[3].reshape(shape)


@functools.lru_cache(maxsize=8)
def _ecef_to_utm_transformer(epsg: int) -> pyproj.Transformer | None:
    """One pipeline ECEF -> (UTM easting, northing, ellipsoidal height) for WGS84 UTM codes."""
    if not (32601 <= epsg <= 32660 or 32701 <= epsg <= 32760):
        return None
    zone, south = epsg % 100, " +south" if epsg >= 32701 else ""
    return pyproj.Transformer.from_pipeline(
        f"+proj=pipeline +step +inv +proj=cart +ellps=WGS84 +step +proj=utm +zone={zone}{south} +ellps=WGS84"
    )


def ecef_to_utm(xyz_ecef: NDArrayf, epsg: int) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """ECEF metres ``(n, 3)`` to UTM ``(easting, northing)`` in ``EPSG:epsg`` and height above the
    ellipsoid, metres (one pyproj pipeline for WGS84 UTM zones, else via lon/lat)."""
    tr = _ecef_to_utm_transformer(int(epsg))
    x, y, z = (np.ascontiguousarray(xyz_ecef[:, k], dtype=np.float64) for k in range(3))
    if tr is None:
        lon, lat, alt = geo.ecef_to_lonlatalt(x, y, z)
        e, n = geo.lonlat_to_utm(lon, lat, epsg)
        return np.asarray(e), np.asarray(n), np.asarray(alt)
    e, n, alt = tr.transform(x, y, z)
    return np.asarray(e), np.asarray(n), np.asarray(alt)


# --------------------------------------------------------------------------- rasterisation
def rasterize_points(
    x_m: NDArrayf, y_m: NDArrayf, z_m: NDArrayf, grid: Grid, fill_min_neighbours: int = 0
) -> tuple[NDArrayf, NDArrayi]:
    """Mean of the points falling in each cell of ``grid``; empty cells NaN.

    Where the grid is as fine as the points' spacing (a 0.5 m grid under 0.5-0.7 m pixels seen
    obliquely), some cells between points get none: a gap of the sampling, not of the matching.
    With ``fill_min_neighbours > 0``, such a cell takes the mean of the points of its 3 x 3
    neighbourhood when at least that many of its 8 neighbours hold points (a real void, a hole
    in the matches, has empty neighbours and stays NaN).

    :param x_m: ``(n,)`` UTM easting, metres (the grid's EPSG).
    :param y_m: ``(n,)`` UTM northing, metres.
    :param z_m: ``(n,)`` heights, metres.
    :param fill_min_neighbours: 0 (no filling) to 8, see above.

    The points are binned in one compiled pass (:func:`~stockvol.stereo.raster_kernels.bin_points`, float64
    coordinates, the sums in the points' order as ``np.bincount``'s).

    :returns: ``(dsm (height, width) float64, count (height, width) int64)``; ``count`` is the
        number of points in the cell itself (0 for a filled cell).

    >>> g = Grid(32631, 0.0, 3.0, 1.0, 3, 3)
    >>> x, y = np.array([0.5, 2.5, 0.5, 2.5]), np.array([2.5, 2.5, 0.5, 0.5])
    >>> np.isnan(rasterize_points(x, y, np.ones(4), g)[0][1, 1]), rasterize_points(x, y, np.ones(4), g, 4)[0][1, 1]
    (np.True_, np.float64(1.0))
    """
    from stockvol.stereo.raster_kernels import bin_points  # numba: loaded by the stereo jobs only

    cnt = np.zeros(grid.shape, np.int64)
    tot = np.zeros(grid.shape)
    xyz = (np.ascontiguousarray(np.ravel(v), np.float64) for v in (x_m, y_m, z_m))
    origin = (float(grid.x0_m), float(grid.y0_m), float(grid.gsd_m))
    row_min, row_max, col_min, col_max = bin_points(*xyz, *origin, cnt, tot)
    dsm = np.full(grid.shape, np.nan)
    if row_max < 0:
        return dsm, cnt
    # on the points' bounding box (a pair covers part of the site grid), one empty cell around it for the filling
    r0, c0 = max(row_min - 1, 0), max(col_min - 1, 0)
    r1, c1 = min(row_max + 2, grid.height), min(col_max + 2, grid.width)
    cnt_b, tot = cnt[r0:r1, c0:c1], tot[r0:r1, c0:c1]
    with np.errstate(invalid="ignore", divide="ignore"):
        dsm_b = np.where(cnt_b > 0, tot / np.maximum(cnt_b, 1), np.nan)
    if fill_min_neighbours > 0:

        def box3(v: NDArrayf) -> NDArrayf:
            return cv2.boxFilter(v.astype(np.float64), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)

        gap = (cnt_b == 0) & (box3(cnt_b > 0) >= fill_min_neighbours)
        dsm_b[gap] = (box3(tot) / np.maximum(box3(cnt_b), 1))[gap]
    dsm[r0:r1, c0:c1] = dsm_b
    return dsm, cnt
