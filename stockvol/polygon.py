"""Small planar polygon helpers (numpy): shoelace area, convex hull, convex clipping, AOI regions.

Polygons are ``(k, 2)`` float arrays of vertices ``(x, y)`` without the closing repeat, in
any orientation.  Areas are computed in a metric frame (UTM metres, see :mod:`stockvol.geo`);
:class:`AOI` holds lon/lat rings and converts them.  Clipping uses Sutherland-Hodgman, which is
exact when the *clip* polygon is convex; the *subject* may be any simple polygon (a
non-convex AOI): the result may then contain zero-width bridges between pieces, which do not
change its shoelace area.  Shapely is deliberately not a dependency.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from stockvol import geo
from stockvol._typing import NDArrayf

log = logging.getLogger(__name__)

#: Polygons with an area below this (in the squared unit of the frame) count as empty.
EMPTY_AREA = 1e-9


def as_ring(xy: NDArrayf) -> NDArrayf:
    """A ``(k, 2)`` float64 ring without the closing repeat of the first vertex."""
    ring = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
        ring = ring[:-1]
    return ring


def signed_area(xy: NDArrayf) -> float:
    """Shoelace area, positive for counter-clockwise vertices (x right, y up).

    >>> signed_area([[0, 0], [2, 0], [2, 1], [0, 1]])
    2.0
    """
    ring = as_ring(xy)
    if len(ring) < 3:
        return 0.0
    x, y = ring[:, 0], ring[:, 1]
    return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_area(xy: NDArrayf) -> float:
    """Unsigned shoelace area of a simple polygon, in the squared unit of its frame."""
    return abs(signed_area(xy))


def orient_ccw(xy: NDArrayf) -> NDArrayf:
    """The ring with counter-clockwise orientation."""
    ring = as_ring(xy)
    return ring[::-1].copy() if signed_area(ring) < 0 else ring


def convex_hull(xy: NDArrayf) -> NDArrayf:
    """Convex hull (Andrew's monotone chain), counter-clockwise, collinear points dropped.

    >>> convex_hull([[0, 0], [1, 1], [2, 0], [2, 2], [0, 2]]).tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
    """
    pts = np.unique(as_ring(xy), axis=0)  # sorted by x then y
    if len(pts) < 3:
        return pts

    def half(points: NDArrayf) -> list[NDArrayf]:
        out: list[NDArrayf] = []
        for p in points:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def is_convex(xy: NDArrayf, tol: float = 1e-12) -> bool:
    """Whether the ring is convex (all turns the same way, collinear vertices allowed)."""
    ring = as_ring(xy)
    d1 = np.roll(ring, -1, axis=0) - ring
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    scale = tol * max(float(np.max(np.abs(d1))) ** 2, 1e-300)
    return bool(np.all(cross >= -scale) or np.all(cross <= scale))


def clip_polygon(subject: NDArrayf, clip: NDArrayf) -> NDArrayf:
    """Intersection of ``subject`` (any simple polygon) with the **convex** polygon ``clip``.

    Sutherland-Hodgman: the subject is cut successively by each edge's half-plane.

    :param subject: ``(k, 2)`` vertices.
    :param clip: ``(m, 2)`` vertices of a convex polygon (either orientation).
    :returns: ``(j, 2)`` vertices of the intersection, ``j = 0`` when it is empty.

    >>> sq = [[0, 0], [2, 0], [2, 2], [0, 2]]
    >>> polygon_area(clip_polygon(sq, [[1, 1], [3, 1], [3, 3], [1, 3]]))
    1.0
    """
    out = as_ring(subject)
    ring = orient_ccw(clip)
    if len(ring) < 3:
        return np.zeros((0, 2))
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        if len(out) == 0:
            break
        edge = b - a
        # > 0 inside (left of a->b for a counter-clockwise clip polygon)
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])
        nxt = np.roll(out, -1, axis=0)
        side_n = np.roll(side, -1)
        pieces: list[NDArrayf] = []
        for p, q, sp, sq in zip(out, nxt, side, side_n):
            if sp >= 0:
                pieces.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                pieces.append(p + t * (q - p))
        out = np.array(pieces).reshape(-1, 2)
    return out


def intersection_area(subject: NDArrayf, clip: NDArrayf) -> float:
    """Area of ``subject ∩ clip`` (``clip`` convex; a non-convex one is replaced by its hull)."""
    if not is_convex(clip):
        clip = convex_hull(clip)
    return polygon_area(clip_polygon(subject, clip))


def bounds(xy: NDArrayf) -> tuple[float, float, float, float]:
    """``(xmin, ymin, xmax, ymax)`` of a ring."""
    ring = as_ring(xy)
    return (float(ring[:, 0].min()), float(ring[:, 1].min()), float(ring[:, 0].max()), float(ring[:, 1].max()))


@dataclass(frozen=True)
class AOI:
    """An area of interest: a union of lon/lat polygons, each an exterior ring and its holes.

    :ivar polygons: tuple of polygons; each is a tuple of ``(k, 2)`` rings ``(lon, lat)``
        degrees (WGS84), exterior first, then holes; no closing repeat.
    :ivar ground_alt_m: the site's ground height above the WGS84 ellipsoid (metres), when the
        GeoJSON carries the property ``ground_alt_m``; else ``None``.
    :ivar source: where it was read from, for messages.
    """

    polygons: tuple[tuple[NDArrayf, ...], ...]
    ground_alt_m: float | None = None
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        polys = tuple(tuple(as_ring(r) for r in poly) for poly in self.polygons)
        if not polys or any(len(poly) == 0 or len(poly[0]) < 3 for poly in polys):
            raise ValueError(f"{self.source}: the AOI needs at least one polygon of >= 3 vertices")
        for poly in polys:
            for ring in poly:
                if not np.all(np.isfinite(ring)):
                    raise ValueError(f"{self.source}: the AOI has non-finite coordinates")
        object.__setattr__(self, "polygons", polys)

    @classmethod
    def from_ring(cls, ring_lonlat: NDArrayf, ground_alt_m: float | None = None) -> AOI:
        """A single-polygon AOI from one ``(k, 2)`` lon/lat ring."""
        return cls(((as_ring(ring_lonlat),),), ground_alt_m)

    @property
    def lonlat(self) -> NDArrayf:
        """One ``(k, 2)`` lon/lat ring for the AOI: the exterior of a single-polygon AOI, else the
        convex hull of all exterior rings (a superset: right for bounds, centres and grids)."""
        if len(self.polygons) == 1:
            return self.polygons[0][0]
        return convex_hull(np.vstack(self.exteriors))

    @property
    def exteriors(self) -> list[NDArrayf]:
        """The exterior rings, lon/lat."""
        return [poly[0] for poly in self.polygons]

    def bounds_lonlat(self) -> tuple[float, float, float, float]:
        """``(lon_min, lat_min, lon_max, lat_max)`` degrees."""
        allpts = np.vstack(self.exteriors)
        return bounds(allpts)

    def center_lonlat(self) -> tuple[float, float]:
        """Centre of the bounding box, degrees (chooses the UTM zone)."""
        x0, y0, x1, y1 = self.bounds_lonlat()
        return 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    def utm_epsg(self) -> int:
        """EPSG code of the UTM zone of the AOI centre: the metric frame for areas."""
        return geo.utm_epsg(*self.center_lonlat())

    def polygons_utm(self, epsg: int | None = None) -> list[list[NDArrayf]]:
        """The rings in UTM metres (``(k, 2)`` easting, northing)."""
        epsg = self.utm_epsg() if epsg is None else epsg
        return [[np.stack(geo.lonlat_to_utm(r[:, 0], r[:, 1], epsg), axis=-1) for r in poly] for poly in self.polygons]

    def area_m2(self, epsg: int | None = None) -> float:
        """Area in square metres (exteriors minus holes), UTM frame."""
        total = 0.0
        for poly in self.polygons_utm(epsg):
            total += polygon_area(poly[0]) - sum(polygon_area(h) for h in poly[1:])
        return total

    def intersection_area_m2(self, convex_lonlat: NDArrayf, epsg: int | None = None) -> float:
        """Area (m²) of the AOI inside a convex lon/lat polygon (e.g. a scene footprint).

        A non-convex ``convex_lonlat`` is replaced by its convex hull.
        """
        epsg = self.utm_epsg() if epsg is None else epsg
        ring = as_ring(convex_lonlat)
        clip = np.stack(geo.lonlat_to_utm(ring[:, 0], ring[:, 1], epsg), axis=-1)
        total = 0.0
        for poly in self.polygons_utm(epsg):
            total += intersection_area(poly[0], clip) - sum(intersection_area(h, clip) for h in poly[1:])
        return max(total, 0.0)

    def share_covered(self, convex_lonlat: NDArrayf) -> float:
        """Share (0-1) of the AOI's area inside a convex lon/lat polygon."""
        epsg = self.utm_epsg()
        area = self.area_m2(epsg)
        return min(self.intersection_area_m2(convex_lonlat, epsg) / area, 1.0) if area > 0 else 0.0
