"""RPC triangulation of matched pixels and rasterisation of the points on the site grid.

Both pixels of every match are mapped back to the original images and their two RPC rays are
intersected (:func:`stockvol.camera.intersect_rays`).  The rays are evaluated exactly on a coarse
grid of each image and interpolated bilinearly (:class:`RayGrid`; millimetre error, tested),
because RPC localisation is the bottleneck.  Heights are metres above the WGS84 ellipsoid.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pyproj

from stockvol import geo
from stockvol._typing import NDArrayf, NDArrayi
from stockvol.camera import intersect_rays, rpc_rays_ecef
from stockvol.grid import Grid
from stockvol.rpc import RPCModel

@dataclass(frozen=True)
class RayGrid:
    """RPC rays on a coarse grid of an image, interpolated bilinearly elsewhere.

    :ivar cols: ``(nc,)`` grid columns, pixels (corner convention).
    :ivar rows: ``(nr,)`` grid rows, pixels.
    :ivar p0: ``(nr, nc, 3)`` ray points at ``alt_range_m[0]``, ECEF metres minus ``origin_ecef``.
    :ivar p1: ``(nr, nc, 3)`` ray points at ``alt_range_m[1]``, same frame.
    :ivar origin_ecef: ``(3,)`` local origin, ECEF metres.
    """

    cols: NDArrayf
    rows: NDArrayf
    p0: NDArrayf
    p1: NDArrayf
    origin_ecef: NDArrayf

    @classmethod
    def build(
        cls, rpc: RPCModel, bbox: tuple[float, float, float, float], alt_range_m: tuple[float, float],
        step_px: float = 32.0, origin_ecef: NDArrayf | None = None,
    ) -> RayGrid:  # fmt: skip
        """Exact rays on a grid of step ``<= step_px`` covering ``bbox = (col0, row0, col1, row1)``."""
        c0, r0, c1, r1 = bbox
        nc = max(int(math.ceil((c1 - c0) / step_px)), 1) + 1
        nr = max(int(math.ceil((r1 - r0) / step_px)), 1) + 1
        cols, rows = np.linspace(c0, c1, nc), np.linspace(r0, r1, nr)
        cg, rg = np.meshgrid(cols, rows)
        pts = rpc_rays_ecef(rpc, cg, rg, alt_range_m)
        origin = pts[0].reshape(-1, 3).mean(0) if origin_ecef is None else np.asarray(origin_ecef, np.float64)
        return cls(cols, rows, pts[0] - origin, pts[1] - origin, origin)

    def rays(self, col: NDArrayf, row: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """``(p0, p1)`` ``(n, 3)`` points (local frame) of the rays through ``(col, row)``, bilinear.

        Points slightly outside the grid are extrapolated linearly from its border cells (the grid
        is built over the points' bounding box, so this only concerns rounding).
        """
        fc = (np.asarray(col, np.float64) - self.cols[0]) / (self.cols[1] - self.cols[0]) if len(self.cols) > 1 \
            else np.zeros(np.shape(col))
        fr = (np.asarray(row, np.float64) - self.rows[0]) / (self.rows[1] - self.rows[0]) if len(self.rows) > 1 \
            else np.zeros(np.shape(row))
        nr, nc = len(self.rows), len(self.cols)
        ic = np.clip(np.floor(fc).astype(np.int64), 0, max(nc - 2, 0))
        ir = np.clip(np.floor(fr).astype(np.int64), 0, max(nr - 2, 0))
        wc = fc - ic
        wr = fr - ir
        dc, dr = (1 if nc > 1 else 0), (nc if nr > 1 else 0)
        k = ir * nc + ic
        out = []
        for p in (self.p0, self.p1):
            xyz = np.empty((len(k), 3))
            for j in range(3):  # explicit gathers: much faster than (n, 3) fancy indexing
                f = np.ascontiguousarray(p[..., j]).ravel()
                f00, f01, f10, f11 = f[k], f[k + dc], f[k + dr], f[k + dr + dc]
                top = f00 + wc * (f01 - f00)
                bot = f10 + wc * (f11 - f10)
                xyz[:, j] = top + wr * (bot - top)
            out.append(xyz)
        return out[0], out[1]


def triangulate_pixels(
    rays_a: RayGrid, rays_b: RayGrid, pts_a: NDArrayf, pts_b: NDArrayf, chunk: int = 500_000
) -> tuple[NDArrayf, NDArrayf]:
    """Intersect the rays of matched pixels (:func:`stockvol.camera.intersect_rays`, closed form).

    :param pts_a: ``(n, 2)`` ``(col, row)`` in image A.
    :param pts_b: ``(n, 2)`` ``(col, row)`` in image B.
    :returns: ``(xyz_ecef (n, 3), dist_m (n,))`` points (ECEF metres) and RMS ray miss distance.
    """
    if not np.allclose(rays_a.origin_ecef, rays_b.origin_ecef):
        raise ValueError("the two ray grids must share their local origin")
    n = len(pts_a)
    xyz = np.empty((n, 3))
    dist = np.empty(n)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        a0, a1 = rays_a.rays(pts_a[s:e, 0], pts_a[s:e, 1])
        b0, b1 = rays_b.rays(pts_b[s:e, 0], pts_b[s:e, 1])
        x, d = intersect_rays(np.stack([a0, b0], 1), np.stack([a1 - a0, b1 - b0], 1))
        xyz[s:e], dist[s:e] = x + rays_a.origin_ecef, d
    return xyz, dist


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
    """Mean of the points falling in each cell of ``grid`` (``np.bincount``); empty cells NaN.

    Where the grid is as fine as the points' spacing (a 0.5 m grid under 0.5-0.7 m pixels seen
    obliquely), some cells between points get none: a gap of the sampling, not of the matching.
    With ``fill_min_neighbours > 0``, such a cell takes the mean of the points of its 3 x 3
    neighbourhood when at least that many of its 8 neighbours hold points (a real void, a hole
    in the matches, has empty neighbours and stays NaN).

    :param x_m: ``(n,)`` UTM easting, metres (the grid's EPSG).
    :param y_m: ``(n,)`` UTM northing, metres.
    :param z_m: ``(n,)`` heights, metres.
    :param fill_min_neighbours: 0 (no filling) to 8, see above.
    :returns: ``(dsm (height, width) float64, count (height, width) int64)``; ``count`` is the
        number of points in the cell itself (0 for a filled cell).

    >>> g = Grid(32631, 0.0, 3.0, 1.0, 3, 3)
    >>> x, y = np.array([0.5, 2.5, 0.5, 2.5]), np.array([2.5, 2.5, 0.5, 0.5])
    >>> np.isnan(rasterize_points(x, y, np.ones(4), g)[0][1, 1]), rasterize_points(x, y, np.ones(4), g, 4)[0][1, 1]
    (np.True_, np.float64(1.0))
    """
    row, col = grid.index(x_m, y_m)
    ok = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width) & np.isfinite(z_m)
    flat = row[ok] * grid.width + col[ok]
    size = grid.width * grid.height
    cnt = np.bincount(flat, minlength=size).reshape(grid.shape)
    tot = np.bincount(flat, weights=z_m[ok], minlength=size).reshape(grid.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        dsm = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
    if fill_min_neighbours > 0:

        def box3(v: NDArrayf) -> NDArrayf:
            return cv2.boxFilter(v.astype(np.float64), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)

        gap = (cnt == 0) & (box3(cnt > 0) >= fill_min_neighbours)
        dsm[gap] = (box3(tot) / np.maximum(box3(cnt), 1))[gap]
    return dsm, cnt


def approx_height(xyz_ecef: NDArrayf, origin_ecef: NDArrayf) -> NDArrayf:
    """Ellipsoidal heights of ECEF points near ``origin_ecef`` from the local vertical and the
    sphere curvature correction (error ~1 cm over 2 km), metres."""
    lon, lat, alt0 = (float(v) for v in geo.ecef_to_lonlatalt(*np.asarray(origin_ecef, float)))
    d = [xyz_ecef[:, k] - origin_ecef[k] for k in range(3)]
    east, north, up = (b[0] * d[0] + b[1] * d[1] + b[2] * d[2] for b in geo.enu_basis(lon, lat))
    return alt0 + up + (east**2 + north**2) / (2.0 * 6371000.0)
