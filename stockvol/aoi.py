"""The area of interest as users draw it: polygons with holes, several parts (two yards in one file).

The geometry is shapely's (areas, intersections, point tests) and the masks are rasterio's
(:func:`rasterio.features.rasterize`, cell-centre rule).  Every use of the AOI goes through
:class:`AOI`, so a hole or the gap between two yards is outside it everywhere: scene coverage
(:meth:`AOI.share_covered`), the grid cells the volumes are counted on (:meth:`AOI.cells`), the
stereo pairs' overlap (:meth:`AOI.clip_utm`) and the feature masks (the rings, see
:func:`stockvol.features.aoi_mask`).  Only bounding boxes (the output grid, a stereo ROI) use
:attr:`AOI.lonlat`, one ring around the whole AOI.

Rings are ``(k, 2)`` float arrays ``(lon, lat)`` degrees (WGS84) without the closing repeat, in
any orientation.  Areas are computed in the AOI's UTM zone (:mod:`stockvol.geo`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import shapely
from rasterio.features import rasterize
from shapely.geometry import MultiPolygon, Polygon
from shapely.validation import explain_validity

from stockvol import geo
from stockvol._typing import NDArrayb, NDArrayf
from stockvol.errors import InputError

if TYPE_CHECKING:
    from stockvol.grid import Grid

log = logging.getLogger(__name__)


def as_ring(xy: NDArrayf) -> NDArrayf:
    """A ``(k, 2)`` float64 ring without the closing repeat of the first vertex.

    >>> as_ring([[0, 0], [1, 0], [1, 1], [0, 0]]).tolist()
    [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
    """
    ring = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
        ring = ring[:-1]
    return ring


def _to_utm(geom: shapely.Geometry, epsg: int) -> shapely.Geometry:
    return shapely.transform(geom, lambda xy: np.stack(geo.lonlat_to_utm(xy[:, 0], xy[:, 1], epsg), axis=-1))


@dataclass(frozen=True)
class AOI:
    """An area of interest: a union of lon/lat polygons, each an exterior ring and its holes.

    :ivar polygons: tuple of polygons; each is a tuple of ``(k, 2)`` rings ``(lon, lat)``
        degrees (WGS84), exterior first, then holes; no closing repeat.
    :ivar ground_alt_m: the site's ground height above the WGS84 ellipsoid (metres), when the
        GeoJSON carries the property ``ground_alt_m``; else ``None``.
    :ivar source: where it was read from, for messages.
    :raises ValueError: naming ``source``: a ring of fewer than 3 vertices, a non-finite
        coordinate, or an invalid polygon (self-intersecting ring, hole outside its exterior...).

    >>> yard = [[32.0, -28.8], [32.01, -28.8], [32.01, -28.79], [32.0, -28.79]]
    >>> hole = [[32.004, -28.796], [32.006, -28.796], [32.006, -28.794], [32.004, -28.794]]
    >>> aoi = AOI(((as_ring(yard), as_ring(hole)),))
    >>> round(aoi.area_m2() / AOI.from_ring(yard).area_m2(), 3)  # the hole is 4 % of the yard
    0.96
    """

    polygons: tuple[tuple[NDArrayf, ...], ...]
    ground_alt_m: float | None = None
    source: str = field(default="<memory>", compare=False)
    geometry: shapely.Geometry = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        polys = tuple(tuple(as_ring(r) for r in poly) for poly in self.polygons)
        if not polys or any(len(poly) == 0 or any(len(r) < 3 for r in poly) for poly in polys):
            raise ValueError(f"{self.source}: the AOI needs at least one polygon, every ring of >= 3 vertices")
        if not all(np.all(np.isfinite(r)) for poly in polys for r in poly):
            raise ValueError(f"{self.source}: the AOI has non-finite coordinates")
        parts = []
        for i, poly in enumerate(polys):
            part = Polygon(poly[0], poly[1:])
            if not part.is_valid:
                raise ValueError(f"{self.source}: AOI polygon {i + 1} is invalid ({explain_validity(part)})")
            parts.append(part)
        object.__setattr__(self, "polygons", polys)
        object.__setattr__(self, "geometry", parts[0] if len(parts) == 1 else shapely.union_all(parts))

    @classmethod
    def from_ring(cls, ring_lonlat: NDArrayf, ground_alt_m: float | None = None) -> AOI:
        """A single-polygon AOI from one ``(k, 2)`` lon/lat ring."""
        return cls(((as_ring(ring_lonlat),),), ground_alt_m)

    @property
    def lonlat(self) -> NDArrayf:
        """One ``(k, 2)`` lon/lat ring around the whole AOI, for bounding boxes and centres only: the
        exterior of a single polygon, else the convex hull of all parts (holes and gaps included)."""
        if len(self.polygons) == 1:
            return self.polygons[0][0]
        return as_ring(np.asarray(self.geometry.convex_hull.exterior.coords))

    @property
    def exteriors(self) -> list[NDArrayf]:
        """The exterior rings, lon/lat."""
        return [poly[0] for poly in self.polygons]

    def bounds_lonlat(self) -> tuple[float, float, float, float]:
        """``(lon_min, lat_min, lon_max, lat_max)`` degrees."""
        x0, y0, x1, y1 = self.geometry.bounds
        return float(x0), float(y0), float(x1), float(y1)

    def center_lonlat(self) -> tuple[float, float]:
        """Centre of the bounding box, degrees (chooses the UTM zone)."""
        x0, y0, x1, y1 = self.bounds_lonlat()
        return 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    def utm_epsg(self) -> int:
        """EPSG code of the UTM zone of the AOI centre: the metric frame for areas."""
        return geo.utm_epsg(*self.center_lonlat())

    def geometry_utm(self, epsg: int | None = None) -> shapely.Geometry:
        """The AOI in UTM metres (easting, northing): a Polygon or MultiPolygon with its holes."""
        return _to_utm(self.geometry, self.utm_epsg() if epsg is None else epsg)

    def area_m2(self, epsg: int | None = None) -> float:
        """Area in square metres (holes left out), UTM frame."""
        return float(self.geometry_utm(epsg).area)

    def intersection_area_m2(self, polygon_lonlat: NDArrayf, epsg: int | None = None) -> float:
        """Area (m²) of the AOI inside a lon/lat polygon ``(k, 2)`` (e.g. a scene footprint)."""
        epsg = self.utm_epsg() if epsg is None else epsg
        other = _to_utm(Polygon(as_ring(polygon_lonlat)).buffer(0), epsg)
        return float(self.geometry_utm(epsg).intersection(other).area)

    def share_covered(self, polygon_lonlat: NDArrayf) -> float:
        """Share (0-1) of the AOI's area inside a lon/lat polygon."""
        epsg = self.utm_epsg()
        area = self.area_m2(epsg)
        return min(self.intersection_area_m2(polygon_lonlat, epsg) / area, 1.0) if area > 0 else 0.0

    def clip_utm(self, epsg: int, *polygons_utm: NDArrayf) -> shapely.Geometry:
        """``AOI ∩ polygon_1 ∩ ...`` in UTM metres (each polygon a ``(k, 2)`` easting/northing ring).

        :returns: a (possibly empty, possibly several-part) shapely geometry.
        """
        out = self.geometry_utm(epsg)
        for ring in polygons_utm:
            out = out.intersection(Polygon(as_ring(ring)).buffer(0))
        return out

    def contains_lonlat(self, lon: NDArrayf, lat: NDArrayf) -> NDArrayb:
        """Whether each point ``(lon, lat)`` (degrees, same shape) lies inside the AOI (not in a hole)."""
        return np.asarray(shapely.contains_xy(self.geometry, np.asarray(lon, float), np.asarray(lat, float)))

    def rings_mask(self, fill: Callable[[NDArrayf], NDArrayb]) -> NDArrayb:
        """The AOI on a raster, from a function ``fill`` that rasterises one lon/lat ring (e.g. projected
        into an image): the union over the polygons of ``fill(exterior)`` without ``fill(hole)``."""
        out: NDArrayb | None = None
        for exterior, *holes in self.polygons:
            part = fill(exterior).copy()
            for hole in holes:
                part &= ~fill(hole)
            out = part if out is None else out | part
        assert out is not None  # an AOI has at least one polygon
        return out

    def cells(self, grid: Grid) -> NDArrayb:
        """Cells of ``grid`` whose centre lies inside the AOI (holes and gaps between parts out), ``(H, W)``."""
        geom = self.geometry_utm(grid.epsg)
        parts = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
        return rasterize([(p, 1) for p in parts], out_shape=grid.shape, transform=grid.transform, fill=0,
                         dtype="uint8").astype(bool)  # fmt: skip


def outline(geom: shapely.Geometry) -> NDArrayf:
    """One ``(k, 2)`` ring around a geometry: a polygon's exterior, else the convex hull of its parts;
    ``(0, 2)`` when it has no area.  Its bounding box is the geometry's.

    >>> outline(Polygon([(0, 0), (2, 0), (2, 1)])).tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]]
    >>> outline(MultiPolygon([Polygon([(0, 0), (1, 0), (1, 1)]), Polygon([(3, 0), (4, 0), (4, 1)])])).shape
    (4, 2)
    """
    if geom.is_empty or geom.area <= 0:
        return np.zeros((0, 2))
    ring = geom if isinstance(geom, Polygon) else geom.convex_hull
    return as_ring(np.asarray(ring.exterior.coords))


def site_ground_alt_m(aoi: AOI, configured: float | None, rpc_height_offsets_m: tuple[float, ...] = ()) -> float:
    """The site's ground height above the WGS84 ellipsoid, metres: the AOI's ``ground_alt_m``
    property, else ``configured`` (config key ``ground_alt_m``); there is no silent default.

    The RPCs do not say it: an RPC's height offset is the middle of the heights it was fitted over,
    not the site's ground (SkySat L1B: 3500 m for every scene; the Pléiades pair of ``tests/data``:
    1295 m over terrain at 2340 m; the simulator: the ground plus 20 m).  They are named in the
    message, to show how far off they are.

    :param rpc_height_offsets_m: the scenes' RPC height offsets, for the message only.
    :raises InputError: naming the AOI file, when neither gives a height.

    >>> site_ground_alt_m(AOI.from_ring([[0, 0], [1, 0], [1, 1]], ground_alt_m=31.5), 0.0)
    31.5
    >>> site_ground_alt_m(AOI.from_ring([[0, 0], [1, 0], [1, 1]]), 12.0)
    12.0
    """
    if aoi.ground_alt_m is not None:
        return float(aoi.ground_alt_m)
    if configured is not None:
        return float(configured)
    offsets = sorted(set(rpc_height_offsets_m))
    said = f"; the scenes' RPC height offsets ({', '.join(f'{h:g}' for h in offsets[:5])} m) are the middle of " \
           "their fitting range, not the ground" if offsets else ""  # fmt: skip
    raise InputError(f"{aoi.source}: no ground height: add the property \"ground_alt_m\" (metres above the WGS84 "
                     f"ellipsoid) to the AOI, or set ground_alt_m in the config{said}")  # fmt: skip
