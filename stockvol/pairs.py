"""Pair geometry: scene footprints, convergence angles, the overlap of a pair and the pair selection.

The one definition of a pair's **overlap** is ``footprint A ∩ footprint B ∩ AOI`` (a polygon,
:func:`pair_polygon`); the feature matching (:func:`stockvol.tracks.tracks_for_date`: every pair
with an overlap) and the stereo (paper section 3.2) choose their pairs with :func:`select_pairs`.
For the stereo a pair of scenes ``(A, B)`` is kept when

* its **convergence angle** -- the angle between the two viewing rays at the AOI centre,
  computed from the RPCs -- lies in ``[min_convergence_deg, max_convergence_deg]`` (default 5-35 deg), and
* the **bounding box** (UTM frame) of ``footprint A ∩ footprint B ∩ AOI`` is larger than
  ``min_overlap_m`` (default 200 m) in both dimensions.

With ``max_pairs`` > 0 only that many of the kept pairs are chosen, the ones that carry information
(:func:`informative_order`): first the pairs that add most to the AOI's coverage, then, once it is
covered, the pairs whose scenes are used least by the pairs chosen so far (other viewpoints, other
image noise), the most convergent first (the height precision grows with the base-to-height ratio).
The others are rejected with that reason; ``max_pairs`` 0 keeps every pair (the paper).

Footprints are the image borders localised by the RPC at a ground height (``alt_m``) in
lon/lat.  The intersection is computed in UTM with the AOI as drawn (:meth:`stockvol.aoi.AOI.clip_utm`:
holes and the gap between two yards are outside it), so two footprints that meet only in a hole
or between the yards give no pair.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, replace

import numpy as np
import shapely

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.aoi import AOI, outline
from stockvol.params import PairsParams
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)

#: coverage gains of the pair choice are compared in whole steps of this share of the AOI
COVERAGE_STEP = 0.01


@dataclass(frozen=True)
class Scene:
    """The geometry of one scene needed for pair selection.

    :ivar name: scene identifier.
    :ivar rpc: its RPC (refined when available).
    :ivar width: image width, pixels.
    :ivar height: image height, pixels.
    """

    name: str
    rpc: RPCModel
    width: int
    height: int


@dataclass(frozen=True)
class PairCandidate:
    """One examined pair.

    :ivar a: name of the first scene (reference image of the stereo).
    :ivar b: name of the second scene.
    :ivar convergence_deg: angle between the viewing rays at the AOI centre, degrees.
    :ivar bbox_width_m: easting extent of ``A ∩ B ∩ AOI``, metres (0 if empty).
    :ivar bbox_height_m: northing extent, metres.
    :ivar kept: whether the pair passes the selection.
    :ivar reason: why it was rejected (empty when kept).
    :ivar polygon_lonlat: ``(n, 2)`` lon/lat vertices of the outline of ``A ∩ B ∩ AOI`` (degrees; the
        convex hull when it has several parts), possibly empty; its bounding box is the intersection's.
    """

    a: str
    b: str
    convergence_deg: float
    bbox_width_m: float
    bbox_height_m: float
    kept: bool
    reason: str
    polygon_lonlat: tuple[tuple[float, float], ...]

    @property
    def name(self) -> str:
        """``"<a>__<b>"``, the pair's wildcard value."""
        return f"{self.a}__{self.b}"

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "a": self.a, "b": self.b, "convergence_deg": self.convergence_deg,
                "bbox_width_m": self.bbox_width_m, "bbox_height_m": self.bbox_height_m, "kept": self.kept,
                "reason": self.reason, "polygon_lonlat": [list(p) for p in self.polygon_lonlat]}  # fmt: skip


@dataclass(frozen=True)
class PairSelection:
    """Result of :func:`select_pairs` for one date.

    :ivar pairs: every examined pair, kept or not.
    :ivar flag: empty when at least one pair is kept, otherwise why the date has no DSM.
    """

    pairs: tuple[PairCandidate, ...]
    flag: str

    @property
    def kept(self) -> tuple[PairCandidate, ...]:
        return tuple(p for p in self.pairs if p.kept)

    def to_dict(self) -> dict[str, object]:
        return {"pairs": [p.to_dict() for p in self.kept], "rejected": [p.to_dict() for p in self.pairs if not p.kept],
                "n_kept": len(self.kept), "flag": self.flag}  # fmt: skip


def border_points(width: int, height: int, n_per_edge: int = 1) -> tuple[NDArrayf, NDArrayf]:
    """``(col, row)`` points along the image border, corner convention, ``4 * n_per_edge`` of them.

    Order: top edge left to right, right edge top to bottom, bottom edge right to left, left
    edge bottom to top; each edge starts at its corner (``n_per_edge = 1``: the four corners).

    >>> c, r = border_points(4, 2, 2)
    >>> c.tolist(), r.tolist()
    ([0.0, 2.0, 4.0, 4.0, 4.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 1.0])
    """
    t = np.arange(n_per_edge) / n_per_edge
    w, h = float(width), float(height)
    col = np.concatenate([t * w, np.full(n_per_edge, w), w - t * w, np.zeros(n_per_edge)])
    row = np.concatenate([np.zeros(n_per_edge), t * h, np.full(n_per_edge, h), h - t * h])
    return col, row


def footprint(rpc: RPCModel, width: int, height: int, alt_m: float, n_per_edge: int = 1) -> NDArrayf:
    """Ground footprint of an image: its border localised on the ellipsoid-height surface ``alt_m``.

    :param n_per_edge: points per edge (:func:`border_points`); 1 = the four corners, the convex
        quadrilateral the pair overlap is clipped with.
    :returns: ``(4 * n_per_edge, 2)`` lon/lat degrees, from the top-left corner clockwise.
    """
    col, row = border_points(width, height, n_per_edge)
    lon, lat = rpc.localization(col, row, np.full(col.shape, float(alt_m)))
    return np.stack([lon, lat], -1)


def viewing_direction_ecef(rpc: RPCModel, lon: float, lat: float, alt_m: float, dz_m: float = 100.0) -> NDArrayf:
    """Unit ``(3,)`` ECEF direction of an RPC's viewing ray at the ground point ``(lon, lat, alt_m)``.

    The ray is the line through the point's image pixel localised at ``alt_m - dz_m`` and ``alt_m + dz_m``
    (pointing up).
    """
    col, row = rpc.projection(lon, lat, alt_m)
    ends = []
    for alt in (alt_m - dz_m, alt_m + dz_m):
        lo, la = rpc.localization(col, row, alt)
        ends.append(np.array(geo.lonlatalt_to_ecef(lo, la, alt), float).ravel())
    d = ends[1] - ends[0]
    return np.asarray(d / np.linalg.norm(d))


def angle_between_deg(u: NDArrayf, v: NDArrayf) -> float:
    """Angle between two unit vectors, degrees."""
    return float(np.degrees(np.arccos(np.clip(np.dot(u, v), -1.0, 1.0))))


def convergence_angle_deg(rpc_a: RPCModel, rpc_b: RPCModel, lon: float, lat: float, alt_m: float,
                          dz_m: float = 100.0) -> float:  # fmt: skip
    """Angle between the viewing rays of two RPCs at the ground point ``(lon, lat, alt_m)``, degrees.

    Each ray is the line through the point's image pixel localised at ``alt_m ± dz_m``
    (:func:`viewing_direction_ecef`).
    """
    return angle_between_deg(*(viewing_direction_ecef(rpc, lon, lat, alt_m, dz_m) for rpc in (rpc_a, rpc_b)))


def select_pairs(
    scenes: list[Scene],
    aoi_lonlat: AOI | NDArrayf,
    alt_m: float,
    min_convergence_deg: float = PairsParams.min_convergence_deg,
    max_convergence_deg: float = PairsParams.max_convergence_deg,
    min_overlap_m: float = PairsParams.min_overlap_m,
    max_pairs: int = PairsParams.max_pairs,
) -> PairSelection:
    """Examine every unordered pair of ``scenes`` (in the given order, ``A`` before ``B``).

    :param scenes: the scenes of one date.
    :param aoi_lonlat: the AOI, or one ``(n, 2)`` lon/lat ring.
    :param alt_m: ground height for the footprints and the convergence angle, metres (ellipsoid).
    :param min_convergence_deg: minimum convergence angle at the AOI centre, degrees.
    :param max_convergence_deg: maximum convergence angle, degrees.
    :param min_overlap_m: minimum width and height of the bbox of ``A ∩ B ∩ AOI`` (UTM), metres.
    :param max_pairs: at most this many of the pairs passing the thresholds are kept, chosen by
        :func:`informative_order`; 0 keeps them all (the paper; the tracks stage matches every pair).
    :returns: every pair with its numbers and the reason of each rejection; ``flag`` says why
        the date has no pair when none passes.
    """
    aoi = aoi_lonlat if isinstance(aoi_lonlat, AOI) else AOI.from_ring(aoi_lonlat)
    # AOI centre: the centroid of its (outline's) vertices (the paper's "at the AOI centre")
    lon_c, lat_c = (float(v) for v in aoi.lonlat.mean(axis=0))
    epsg = geo.utm_epsg(lon_c, lat_c)
    feet = {}
    for s in scenes:
        fp = footprint(s.rpc, s.width, s.height, alt_m)
        feet[s.name] = np.stack(geo.lonlat_to_utm(fp[:, 0], fp[:, 1], epsg), -1)
    view = {s.name: viewing_direction_ecef(s.rpc, lon_c, lat_c, alt_m) for s in scenes}  # once a scene, not a pair
    out, overlaps = [], {}
    for sa, sb in itertools.combinations(scenes, 2):
        angle = angle_between_deg(view[sa.name], view[sb.name])  # convergence_angle_deg's
        overlaps[(sa.name, sb.name)] = geom = aoi.clip_utm(epsg, feet[sa.name], feet[sb.name])
        poly = outline(geom)
        if len(poly) >= 3:
            bw, bh = (float(v) for v in poly.max(axis=0) - poly.min(axis=0))
            lon, lat = geo.utm_to_lonlat(poly[:, 0], poly[:, 1], epsg)
            poly_ll = tuple((float(x), float(y)) for x, y in zip(lon, lat))
        else:
            bw = bh = 0.0
            poly_ll = ()
        reasons = []
        if not min_convergence_deg <= angle <= max_convergence_deg:
            reasons.append(f"convergence angle {angle:.2f} deg outside "
                           f"[{min_convergence_deg:g}, {max_convergence_deg:g}]")
        if min(bw, bh) <= min_overlap_m:
            reasons.append(f"overlap bbox {bw:.0f} x {bh:.0f} m not larger than {min_overlap_m:g} m")
        out.append(PairCandidate(sa.name, sb.name, angle, bw, bh, not reasons, "; ".join(reasons), poly_ll))
        log.debug("pair %s-%s: %.2f deg, %.0f x %.0f m, %s", sa.name, sb.name, angle, bw, bh, reasons or "kept")
    if 0 < max_pairs < sum(p.kept for p in out):
        out = _keep_informative(out, overlaps, float(aoi.geometry_utm(epsg).area), max_pairs)
    n_kept = sum(p.kept for p in out)
    flag = ""
    if len(scenes) < 2:
        flag = f"only {len(scenes)} scene(s): no stereo pair"
    elif n_kept == 0:
        flag = f"none of the {len(out)} pairs passes the selection"
    if flag:
        log.warning("pair selection: %s", flag)
    else:
        log.info("pair selection: %d of %d pairs kept", n_kept, len(out))
    return PairSelection(tuple(out), flag)


def informative_order(
    candidates: list[PairCandidate], overlaps_utm: list[shapely.Geometry], aoi_area_m2: float, n: int,
    gain_step: float = COVERAGE_STEP,
) -> list[int]:
    """The ``n`` pairs, greedily, that carry most information: indices into ``candidates``, in choice order.

    Each step takes the pair with the largest new coverage of the AOI (its ``A ∩ B ∩ AOI`` less the
    union of those chosen, in whole ``gain_step`` shares of ``aoi_area_m2``); among equal gains the
    one whose two scenes take part in the fewest chosen pairs; then the most convergent; then the first.

    :param overlaps_utm: each candidate's ``A ∩ B ∩ AOI``, UTM metres (shapely geometries).
    :param aoi_area_m2: the AOI's area, square metres.
    :param gain_step: coverage gains are compared in steps of this share of the AOI (0.01 = 1 %).

    >>> from shapely.geometry import box
    >>> c = [PairCandidate(a, b, g, 0.0, 0.0, True, "", ()) for a, b, g in
    ...      [("0", "1", 30.0), ("0", "2", 10.0), ("1", "2", 20.0), ("2", "3", 9.0)]]
    >>> informative_order(c, [box(0, 0, 60, 100), box(0, 0, 100, 100), box(50, 0, 100, 100), box(0, 0, 90, 100)],
    ...                   1e4, 3)
    [1, 0, 3]
    """
    covered = shapely.Polygon()
    uses: dict[str, int] = {}
    left, chosen = list(range(len(candidates))), []
    step_m2 = max(gain_step * aoi_area_m2, 1e-9)
    while left and len(chosen) < n:
        def score(i: int) -> tuple[int, int, float, int]:
            c = candidates[i]
            gain = int(overlaps_utm[i].difference(covered).area // step_m2)
            return gain, -(uses.get(c.a, 0) + uses.get(c.b, 0)), c.convergence_deg, -i

        best = max(left, key=score)
        left.remove(best)
        chosen.append(best)
        covered = covered.union(overlaps_utm[best])
        for s in (candidates[best].a, candidates[best].b):
            uses[s] = uses.get(s, 0) + 1
    return chosen


def _keep_informative(
    pairs: list[PairCandidate], overlaps: dict[tuple[str, str], shapely.Geometry], aoi_area_m2: float, max_pairs: int
) -> list[PairCandidate]:
    """``pairs`` with only the ``max_pairs`` most informative of the kept ones still kept (the others
    rejected, saying so)."""
    kept = [p for p in pairs if p.kept]
    order = informative_order(kept, [overlaps[(p.a, p.b)] for p in kept], aoi_area_m2, max_pairs)
    chosen = {kept[i].name for i in order}
    log.info("pairs chosen (max_pairs %d), in order: %s", max_pairs,
             ", ".join(f"{kept[i].name} ({kept[i].convergence_deg:.1f} deg)" for i in order))  # fmt: skip
    reason = (f"not among the max_pairs {max_pairs} pairs carrying most information (AOI coverage, scenes used, "
              "convergence)")  # fmt: skip
    return [p if not p.kept or p.name in chosen else replace(p, kept=False, reason=reason) for p in pairs]


def pair_polygon(scene_a: Scene, scene_b: Scene, aoi_lonlat: AOI | NDArrayf, alt_m: float) -> NDArrayf:
    """The outline (:func:`stockvol.aoi.outline`) of ``footprint A ∩ footprint B ∩ AOI`` as computed
    by :func:`select_pairs`.

    :returns: ``(k, 2)`` lon/lat degrees (``k = 0`` when empty).
    """
    aoi = aoi_lonlat if isinstance(aoi_lonlat, AOI) else AOI.from_ring(aoi_lonlat)
    epsg = geo.utm_epsg(*(float(v) for v in aoi.lonlat.mean(axis=0)))
    utm = [np.stack(geo.lonlat_to_utm(p[:, 0], p[:, 1], epsg), -1) for p in
           (footprint(scene_a.rpc, scene_a.width, scene_a.height, alt_m),
            footprint(scene_b.rpc, scene_b.width, scene_b.height, alt_m))]  # fmt: skip
    poly = outline(aoi.clip_utm(epsg, *utm))
    if len(poly) == 0:
        return np.zeros((0, 2))
    return np.stack(geo.utm_to_lonlat(poly[:, 0], poly[:, 1], epsg), -1)


def roi_in_image(
    rpc: RPCModel, polygon_lonlat: NDArrayf, alt_range_m: tuple[float, float], width: int, height: int
) -> tuple[float, float, float, float]:
    """Bounding box in an image of a ground polygon over a height range, clipped to the image.

    :param polygon_lonlat: ``(n, 2)`` lon/lat degrees (e.g. ``PairCandidate.polygon_lonlat``).
    :returns: ``(col0, row0, width, height)`` pixels (corner convention); width or height 0 when
        the polygon is outside the image.
    """
    poly = np.asarray(polygon_lonlat, float)
    cols, rows = [], []
    for alt in alt_range_m:
        c, r = rpc.projection(poly[:, 0], poly[:, 1], np.full(len(poly), float(alt)))
        cols.append(c)
        rows.append(r)
    c, r = np.concatenate(cols), np.concatenate(rows)
    c0, c1 = float(np.clip(c.min(), 0, width)), float(np.clip(c.max(), 0, width))
    r0, r1 = float(np.clip(r.min(), 0, height)), float(np.clip(r.max(), 0, height))
    return (c0, r0, c1 - c0, r1 - r0)
