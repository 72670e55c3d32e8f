"""The first pass of the ground estimate of one date (see :mod:`stockvol.ground`): no ground height needed.

SIFT keypoints in the AOI swept over the RPCs' valid height range, exhaustive matching of the most
convergent pairs, union-find tracks, the bundle adjustment of the delivered RPCs, and the slab
estimate (:func:`stockvol.ground.estimate_ground_alt_m`) of the adjusted tie points inside the AOI.
"""

from __future__ import annotations

import itertools
import logging

import cv2
import numpy as np

from stockvol import features, geo, tracks
from stockvol._typing import NDArrayb, NDArrayf
from stockvol.aoi import AOI
from stockvol.bundle import BundleReport, adjust_date
from stockvol.errors import InputError
from stockvol.features import Keypoints
from stockvol.ground import GroundHeight, estimate_ground_alt_m, rpc_valid_alt_range_m
from stockvol.pairs import convergence_angle_deg
from stockvol.params import BundleParams, GroundParams, MatchingParams
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)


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
