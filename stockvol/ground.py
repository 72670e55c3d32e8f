"""The site's ground height: the AOI's property, else the config's, else estimated from tie points.

Every stage that places ground points in the images needs the height of the ground above the WGS84
ellipsoid (the scene footprints, the AOI mask of the features, the epipolar and stereo search
ranges ``ground_alt_m + height_range_m``).  When neither the AOI GeoJSON (property
``ground_alt_m``) nor the config (key ``ground_alt_m``) gives it, the data say it:

1. **First pass, no ground needed.**  The search range is the heights every delivered RPC of the
   date is valid for (``HEIGHT_OFF ± HEIGHT_SCALE``, intersected, and clipped to the heights of
   the Earth's surface, :data:`EARTH_SURFACE_ALT_M`).  The RPC height offset itself is *not*
   the ground: it is the middle of the fitting range (SkySat L1B: 3500 m for every scene, the
   simulator: the ground plus 20 m).  SIFT keypoints are detected in the AOI swept over that range
   (:func:`swept_aoi_mask`), matched exhaustively (ratio test, RANSAC fundamental matrix, no
   height needed) between the most convergent pairs, and triangulated with the delivered RPCs.
2. **Estimate.**  The tie points inside the AOI with a small ray distance are kept; the ground is
   the median of the densest height slab of ``slab_m`` (:func:`estimate_ground_alt_m`): piles,
   buildings and mismatches lie above or below it and do not pull it, as they would pull a mean
   or a plain median.  It is one height for the date (a tilted site's slab is its most populated
   level).
3. **Refine.**  The stages of the date then run with it: the inventory's footprints, the features'
   AOI mask, the tracks' epipolar range, the bundle's checks, the pair selection and the stereo.

:class:`GroundHeight` records which value was used and where it came from (``results/ground/{date}.json``).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from stockvol import features, geo, tracks
from stockvol._typing import NDArrayb, NDArrayf
from stockvol.aoi import AOI, site_ground_alt_m
from stockvol.bundle import BundleReport, adjust_date
from stockvol.errors import InputError
from stockvol.features import Keypoints
from stockvol.pairs import convergence_angle_deg
from stockvol.params import BundleParams, GroundParams, MatchingParams
from stockvol.rpc import RPCModel
from stockvol.stats import robust_std

log = logging.getLogger(__name__)

#: heights of the Earth's solid surface above the WGS84 ellipsoid, metres (Dead Sea shore -430 m
#: above sea level with a geoid of about +20 m; Everest 8849 m with about -29 m), with a margin
EARTH_SURFACE_ALT_M = (-500.0, 9000.0)
#: where the ground height of a run comes from
SOURCES = ("aoi", "config", "tie_points")


@dataclass(frozen=True)
class GroundHeight:
    """The ground height a date's stages use, and where it came from.

    :ivar ground_alt_m: metres above the WGS84 ellipsoid.
    :ivar source: ``"aoi"`` (the AOI's property), ``"config"`` (config key ``ground_alt_m``) or
        ``"tie_points"`` (estimated, :func:`estimate_ground_alt_m`).
    :ivar n_tie_points: tie points inside the AOI the estimate used (0 when given).
    :ivar n_ground_points: of them, in the ground slab (0 when given).
    :ivar spread_m: robust std (1.4826 x MAD) of the heights in the ground slab, metres (NaN when given).
    :ivar search_alt_range_m: ``(min, max)`` heights of the first pass, metres (``None`` when given).
    :ivar pairs: the scene pairs matched by the first pass, ``"A__B"``.
    """

    ground_alt_m: float
    source: str
    n_tie_points: int = 0
    n_ground_points: int = 0
    spread_m: float = float("nan")
    search_alt_range_m: tuple[float, float] | None = None
    pairs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"ground height source {self.source!r} is not one of {SOURCES}")

    def to_dict(self) -> dict[str, Any]:
        rng = None if self.search_alt_range_m is None else [float(v) for v in self.search_alt_range_m]
        return {
            "ground_alt_m": self.ground_alt_m, "source": self.source, "n_tie_points": self.n_tie_points,
            "n_ground_points": self.n_ground_points, "spread_m": self.spread_m, "search_alt_range_m": rng,
            "pairs": list(self.pairs), "datum": "WGS84 ellipsoid",
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GroundHeight:
        rng = d.get("search_alt_range_m")
        spread = d.get("spread_m")
        return cls(
            float(d["ground_alt_m"]), str(d["source"]), int(d.get("n_tie_points", 0)), int(d.get("n_ground_points", 0)),
            float("nan") if spread is None else float(spread), None if rng is None else (float(rng[0]), float(rng[1])),
            tuple(d.get("pairs", ())),
        )  # fmt: skip


def given_ground(aoi: AOI, configured: float | None) -> GroundHeight | None:
    """The ground height the user gave: the AOI's property (it wins), else the config's
    (:func:`stockvol.aoi.site_ground_alt_m`); else ``None`` (to be estimated).

    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]], ground_alt_m=31.5), 12.0).source
    'aoi'
    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]]), 0.0).ground_alt_m  # a configured 0 is a value
    0.0
    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]]), None) is None
    True
    """
    if aoi.ground_alt_m is None and configured is None:
        return None
    return GroundHeight(site_ground_alt_m(aoi, configured), "aoi" if aoi.ground_alt_m is not None else "config")


def rpc_valid_alt_range_m(rpcs: list[RPCModel]) -> tuple[float, float]:
    """The heights every RPC is valid for, ``HEIGHT_OFF ± HEIGHT_SCALE`` intersected, within the
    Earth's surface heights (:data:`EARTH_SURFACE_ALT_M`), metres above the ellipsoid.

    :raises ValueError: when the RPCs' ranges do not overlap there.
    """
    lo = max([EARTH_SURFACE_ALT_M[0]] + [r.alt_off - abs(r.alt_scale) for r in rpcs])
    hi = min([EARTH_SURFACE_ALT_M[1]] + [r.alt_off + abs(r.alt_scale) for r in rpcs])
    if not lo < hi:
        raise ValueError(f"the RPCs' valid height ranges have no common part on the Earth's surface ({lo:g} .. {hi:g} m)")
    return float(lo), float(hi)


def swept_aoi_mask(
    rpc: RPCModel, shape: tuple[int, int], aoi: AOI, alt_range_m: tuple[float, float], margin_px: float
) -> NDArrayb:
    """Where the AOI can appear in a scene at any height of ``alt_range_m``: the convex hull of its
    projections at both ends (a height moves a point along a near-straight image line), dilated.

    :param shape: ``(height, width)`` of the scene, pixels.
    :returns: ``(h, w)`` bool mask.
    """
    cols, rows = [], []
    for ring in aoi.exteriors:
        for alt in alt_range_m:
            col, row = rpc.projection(ring[:, 0], ring[:, 1], np.full(len(ring), float(alt)))
            cols.append(np.asarray(col, dtype=np.float64))
            rows.append(np.asarray(row, dtype=np.float64))
    pts = np.stack([np.concatenate(cols), np.concatenate(rows)], axis=1).astype(np.float32)
    hull = cv2.convexHull(pts)[:, 0, :].astype(np.float64)
    return features.polygon_mask(shape, hull, margin_px)


def convergent_pairs(
    rpcs: list[RPCModel], aoi: AOI, alt_m: float, min_convergence_deg: float, max_pairs: int
) -> list[tuple[int, int, float]]:
    """The ``max_pairs`` most convergent pairs ``(i, j, degrees)`` converging at least ``min_convergence_deg``
    at the AOI centre (the angle barely depends on ``alt_m``: no footprint, hence no ground, is needed)."""
    lon, lat = aoi.center_lonlat()
    angles = [(i, j, convergence_angle_deg(rpcs[i], rpcs[j], lon, lat, alt_m))
              for i, j in itertools.combinations(range(len(rpcs)), 2)]  # fmt: skip
    kept = [p for p in angles if p[2] >= min_convergence_deg]
    return sorted(kept, key=lambda p: -p[2])[:max_pairs]


def adjusted_tie_points(
    keypoints: list[Keypoints], rpcs: list[RPCModel], names: list[str], pairs: list[tuple[int, int]],
    alt_range_m: tuple[float, float], ratio: float = MatchingParams.ratio,
    ransac_px: float = MatchingParams.ransac_px, bundle: BundleParams = BundleParams(), seed: int = 0,
) -> tuple[NDArrayf, BundleReport]:  # fmt: skip
    """The date's tie points after the bundle adjustment of its delivered RPCs, ECEF metres.

    Exhaustive matching of ``pairs`` (ratio test, RANSAC fundamental matrix: no height range is
    needed), union-find tracks triangulated with the delivered RPCs (rays sampled at both ends of
    ``alt_range_m``), then :func:`stockvol.bundle.adjust_date` with the ``bundle:`` parameters.  The
    adjustment matters: the delivered RPCs' relative pointing errors put each pair's tie points at
    its own height (the simulator: 16 to 42 m on one date over a 30 m ground), the adjusted ones
    agree, as the bundle stage's refined RPCs will.

    :param pairs: ``(i, j)`` scene indices to match.
    :returns: ``(xyz_ecef (n, 3), report)``: the tie points of the adjustment's final solve (the
        initial triangulation when the adjustment was not run, see ``report.flags``).
    """
    matches = [features.match_pair(keypoints[i], keypoints[j], mode="exhaustive", ratio=ratio, ransac_px=ransac_px,
                                   seed=seed, i=i, j=j) for i, j in pairs]  # fmt: skip
    tr = tracks.initialise_points(tracks.build_tracks(matches, keypoints, scene_ids=names), rpcs, alt_range_m, matches)
    shapes = [k.image_shape for k in keypoints]
    res = adjust_date(tr, rpcs, shapes, names, reference=bundle.reference or None, min_tracks=bundle.min_tracks,
                      loss_scale_px=bundle.loss_scale_px, outlier_px=bundle.outlier_px,
                      gauge_sigma_m=bundle.gauge_sigma_m)  # fmt: skip
    xyz = res.tracks.xyz_ecef
    return xyz[np.all(np.isfinite(xyz), axis=1)], res.report


def heights_in_aoi(xyz_ecef: NDArrayf, aoi: AOI, alt_range_m: tuple[float, float]) -> NDArrayf:
    """Heights (metres above the ellipsoid) of the points ``(n, 3)`` ECEF inside the AOI and ``alt_range_m``."""
    lon, lat, alt = (np.asarray(v, dtype=np.float64) for v in geo.ecef_to_lonlatalt(*xyz_ecef.T))
    ok = (alt >= alt_range_m[0]) & (alt <= alt_range_m[1]) & aoi.contains_lonlat(lon, lat)
    return alt[ok]


def estimate_ground_alt_m(heights_m: NDArrayf, slab_m: float = GroundParams.slab_m) -> tuple[float, float, int]:
    """The ground height of a set of tie-point heights: the median of the densest slab ``slab_m`` thick.

    The slab holding the most points is the ground of a yard (the piles, buildings and mismatches
    spread above and below it); of equally full slabs, the lowest.  Its median, not the whole
    set's, is returned: a plain median or a low percentile moves with the share of the points on
    the piles.

    :param heights_m: ``(n,)`` heights, metres (non-finite ones are left out).
    :param slab_m: thickness of the slab, metres; a few times the tie points' height noise.
    :returns: ``(ground_alt_m, spread_m, n_slab)``: the median of the slab, the robust std of its
        heights (metres) and how many points it holds.
    :raises ValueError: when there is no finite height.

    >>> h = np.concatenate([30.0 + 0.1 * np.arange(-5, 6), [38.0, 41.5, 45.0, 52.0, -60.0, 2.0]])
    >>> ground, spread, n = estimate_ground_alt_m(h, slab_m=4.0)
    >>> round(ground, 2), n
    (30.0, 11)
    """
    h = np.sort(np.asarray(heights_m, dtype=np.float64).ravel())
    h = h[np.isfinite(h)]
    if h.size == 0:
        raise ValueError("no finite tie-point height to estimate the ground from")
    counts = np.searchsorted(h, h + slab_m, side="right") - np.arange(h.size)
    start = int(np.argmax(counts))  # the first of the fullest: the lowest
    slab = h[start : start + int(counts[start])]
    return float(np.median(slab)), robust_std(slab, empty=0.0), int(slab.size)


def ground_from_scenes(
    images: list[NDArrayf],
    rpcs: list[RPCModel],
    names: list[str],
    aoi: AOI,
    source: str,
    max_pairs: int = GroundParams.max_pairs,
    max_keypoints: int = GroundParams.max_keypoints,
    aoi_margin_px: float = GroundParams.aoi_margin_px,
    slab_m: float = GroundParams.slab_m,
    min_tie_points: int = GroundParams.min_tie_points,
    ratio: float = MatchingParams.ratio,
    ransac_px: float = MatchingParams.ransac_px,
    min_convergence_deg: float = MatchingParams.min_convergence_deg,
    bundle: BundleParams = BundleParams(),
    seed: int = 0,
) -> GroundHeight:
    """The first pass of one date and its estimate (``ground:``; see the module's docstring).

    :param images: the date's readable scenes, ``(h, w)`` each.
    :param rpcs: their delivered RPCs.
    :param names: their identifiers.
    :param aoi: the site's AOI (lon/lat).
    :param source: what the scenes are, for the error message (the date's folder).
    :param max_pairs: the most convergent pairs matched, count.
    :param max_keypoints: SIFT keypoints per scene, count.
    :param aoi_margin_px: dilation of the swept AOI (:func:`swept_aoi_mask`), pixels.
    :param slab_m: slab thickness of :func:`estimate_ground_alt_m`, metres.
    :param min_tie_points: fewer tie points in the AOI and no estimate is made, count.
    :param ratio: Lowe ratio (``matching.ratio``). :param ransac_px: RANSAC threshold, pixels (``matching``).
    :param min_convergence_deg: pairs converging less are not matched, degrees (``matching``).
    :param bundle: the ``bundle:`` section (:func:`adjusted_tie_points`).
    :param seed: RANSAC seed.
    :raises InputError: naming ``source`` and the AOI file, when too few tie points fall inside the AOI.
    """
    hint = f"; give the ground height as the AOI property \"ground_alt_m\" of {aoi.source} or the config key ground_alt_m"
    if len(rpcs) < 2:
        raise InputError(f"{source}: no ground height: {len(rpcs)} readable scene(s), no tie point to estimate "
                         f"it from{hint}")  # fmt: skip
    alt_range = rpc_valid_alt_range_m(rpcs)
    pairs = convergent_pairs(rpcs, aoi, 0.5 * (alt_range[0] + alt_range[1]), min_convergence_deg, max_pairs)
    masks = [swept_aoi_mask(r, np.shape(im), aoi, alt_range, aoi_margin_px) for r, im in zip(rpcs, images)]
    kps = [features.detect_sift(im, mask=m, max_keypoints=max_keypoints) for im, m in zip(images, masks)]
    xyz, report = adjusted_tie_points(kps, rpcs, names, [(i, j) for i, j, _ in pairs], alt_range, ratio, ransac_px,
                                      bundle, seed)  # fmt: skip
    heights = heights_in_aoi(xyz, aoi, alt_range)
    used = tuple(f"{names[i]}__{names[j]}" for i, j, _ in pairs)
    log.info("ground pass over %.0f .. %.0f m: %d pairs matched (%s), bundle %s, %d tie points, %d in the AOI",
             alt_range[0], alt_range[1], len(pairs), ", ".join(f"{a:.1f}" for _, _, a in pairs) + " deg",
             ", ".join(report.flags) or "adjusted", len(xyz), len(heights))  # fmt: skip
    if heights.size < max(min_tie_points, 1):
        raise InputError(
            f"{source}: no ground height: {heights.size} tie points inside the AOI of {aoi.source} (fewer than "
            f"ground.min_tie_points {min_tie_points}) from {len(pairs)} pair(s) converging "
            f">= {min_convergence_deg:g} deg, searched over {alt_range[0]:g} .. {alt_range[1]:g} m{hint}"
        )  # fmt: skip
    ground, spread, n_slab = estimate_ground_alt_m(heights, slab_m)
    log.info("ground height estimated from %d tie points: %.2f m above the ellipsoid (slab of %d points, robust "
             "std %.2f m; tie points %.1f .. %.1f m)", heights.size, ground, n_slab, spread, float(heights.min()),
             float(heights.max()))  # fmt: skip
    return GroundHeight(ground, "tie_points", int(heights.size), n_slab, spread, alt_range, used)
