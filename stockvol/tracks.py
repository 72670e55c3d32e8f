"""Feature tracks from pairwise matches and their tie-point initialisation (paper §3.1).

A track is a connected component of the graph whose nodes are the keypoints of all scenes of
a date and whose edges are the pairwise matches; this is the partition the union-find of
Moulon & Monasse (2012) builds, computed here in one vectorised pass
(:func:`scipy.sparse.csgraph.connected_components`).  As in that paper, a track holding two
different keypoints of one image is inconsistent and dropped.

Each track's 3-D tie point is the mean of the triangulations (least-squares intersection of
the RPC rays, ECEF) of the stereo matches it contains.
"""

from __future__ import annotations

import concurrent.futures
import logging
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from stockvol import camera, features
from stockvol._typing import NDArrayf, NDArrayi
from stockvol.aoi import AOI
from stockvol.features import Keypoints, PairMatches
from stockvol.pairs import PairCandidate, Scene, select_pairs
from stockvol.params import MatchingParams
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)

_KP_CODE = 1 << 24  # keypoint codes: image * 2**24 + keypoint (< 2**31 for <= 128 images)
_PAIR_CODE = 1 << 31
#: pairs converging more than this are not matched, degrees (none do: satellites see the site from above)
MAX_CONVERGENCE_DEG = 90.0


@dataclass(frozen=True)
class Tracks:
    """Feature tracks of one date: flat observations and one tie point per track.

    Observations are sorted by ``(track_id, image_index)``.

    :ivar track_id: ``(n_obs,)`` int, track of each observation, in ``0 .. n_tracks-1``.
    :ivar image_index: ``(n_obs,)`` int, scene of each observation (index in the date's list).
    :ivar keypoint_index: ``(n_obs,)`` int, keypoint index in that scene's :class:`Keypoints`.
    :ivar col: ``(n_obs,)`` float, observed column, pixels (top-left-corner convention).
    :ivar row: ``(n_obs,)`` float, observed row, pixels.
    :ivar xyz_ecef: ``(n_tracks, 3)`` tie points, ECEF metres (NaN before initialisation).
    :ivar n_images: number of scenes of the date.
    :ivar scene_ids: identifiers of the scenes (``n_images`` entries, or empty).
    :ivar image_shapes: ``(height, width)`` of each scene, pixels (or empty).
    """

    track_id: NDArrayi
    image_index: NDArrayi
    keypoint_index: NDArrayi
    col: NDArrayf
    row: NDArrayf
    xyz_ecef: NDArrayf
    n_images: int
    scene_ids: tuple[str, ...] = ()
    image_shapes: tuple[tuple[int, int], ...] = ()

    @property
    def n_tracks(self) -> int:
        return int(self.xyz_ecef.shape[0])

    @property
    def n_obs(self) -> int:
        return int(self.track_id.size)

    def track_lengths(self) -> NDArrayi:
        """``(n_tracks,)`` number of observations of each track."""
        return np.bincount(self.track_id, minlength=self.n_tracks)

    def tracks_per_image(self) -> NDArrayi:
        """``(n_images,)`` number of tracks each scene takes part in."""
        return np.bincount(self.image_index, minlength=self.n_images)

    def with_points(self, xyz_ecef: NDArrayf) -> Tracks:
        return replace(self, xyz_ecef=np.asarray(xyz_ecef, dtype=np.float64))

    def subset_observations(self, keep: NDArrayf) -> Tracks:
        """Keep the observations where ``keep`` is true, then drop tracks left with < 2 and renumber."""
        keep = np.asarray(keep, dtype=bool)
        n_left = np.bincount(self.track_id[keep], minlength=self.n_tracks)
        keep &= n_left[self.track_id] >= 2
        alive = np.flatnonzero(n_left >= 2)
        new_id = np.full(self.n_tracks, -1, dtype=np.int64)
        new_id[alive] = np.arange(alive.size)
        return replace(self, track_id=new_id[self.track_id[keep]], image_index=self.image_index[keep],
                       keypoint_index=self.keypoint_index[keep], col=self.col[keep], row=self.row[keep],
                       xyz_ecef=self.xyz_ecef[alive])  # fmt: skip


def build_tracks(
    matches: list[PairMatches], keypoints: list[Keypoints], min_length: int = 2, scene_ids: list[str] | None = None
) -> Tracks:
    """Connect pairwise matches into tracks (union-find partition), dropping inconsistent ones.

    :param matches: pairwise matches (keypoint indices into ``keypoints[i]`` and ``keypoints[j]``).
    :param keypoints: the date's keypoints, one entry per scene.
    :param min_length: minimum number of observations of a kept track.
    :param scene_ids: identifiers of the scenes, stored in the tracks.
    :returns: the tracks, with ``xyz_ecef`` NaN (see :func:`initialise_points`).
    """
    n_kp = np.array([len(k) for k in keypoints], dtype=np.int64)
    offset = np.concatenate([[0], np.cumsum(n_kp)])
    n_nodes = int(offset[-1])
    edges = [np.stack([offset[m.i] + m.idx[:, 0], offset[m.j] + m.idx[:, 1]], axis=1) for m in matches if len(m.idx)]
    ids = tuple(scene_ids) if scene_ids is not None else tuple(str(i) for i in range(len(keypoints)))
    shapes = tuple(tuple(int(v) for v in k.image_shape) for k in keypoints)
    if not edges or n_nodes == 0:
        return replace(_empty_tracks(len(keypoints)), scene_ids=ids, image_shapes=shapes)  # type: ignore[arg-type]
    e = np.concatenate(edges)
    graph = scipy.sparse.coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n_nodes, n_nodes))
    _, label = connected_components(graph, directed=False)
    nodes = np.unique(e.ravel())  # keypoints in at least one match
    comp = label[nodes]
    image = np.searchsorted(offset, nodes, side="right") - 1
    # Inconsistent: a component with two keypoints of one image.
    key = comp.astype(np.int64) * len(keypoints) + image
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    bad_comp = np.unique(comp[cnt[inv] > 1])
    size = np.bincount(comp, minlength=int(label.max()) + 1)
    ok = ~np.isin(comp, bad_comp) & (size[comp] >= min_length)
    n_bad = int(bad_comp.size)
    nodes, comp, image = nodes[ok], comp[ok], image[ok]
    uniq, tid = np.unique(comp, return_inverse=True)
    order = np.lexsort((image, tid))
    nodes, tid, image = nodes[order], tid[order], image[order]
    kp_idx = nodes - offset[image]
    xy = np.concatenate([k.xy_colrow for k in keypoints])[nodes] if n_nodes else np.zeros((0, 2))
    log.info("%d tracks (%d observations) from %d matches; %d inconsistent tracks dropped",
             uniq.size, nodes.size, len(e), n_bad)  # fmt: skip
    return Tracks(tid.astype(np.int64), image.astype(np.int64), kp_idx.astype(np.int64), xy[:, 0].copy(),
                  xy[:, 1].copy(), np.full((uniq.size, 3), np.nan), len(keypoints), ids, shapes)  # type: ignore[arg-type]


def _empty_tracks(n_images: int) -> Tracks:
    z = np.zeros(0, dtype=np.int64)
    return Tracks(z, z.copy(), z.copy(), np.zeros(0), np.zeros(0), np.zeros((0, 3)), n_images)


def stereo_pairs_of_tracks(tracks: Tracks) -> tuple[NDArrayi, NDArrayi]:
    """All pairs of observations ``(a, b)``, ``a < b``, belonging to one track (indices into obs)."""
    lengths = tracks.track_lengths()
    start = np.concatenate([[0], np.cumsum(lengths)])[:-1]
    a_list, b_list = [], []
    for length in np.unique(lengths):
        if length < 2:
            continue
        ids = np.flatnonzero(lengths == length)
        ia, ib = np.triu_indices(int(length), k=1)
        a_list.append((start[ids][:, None] + ia[None, :]).ravel())
        b_list.append((start[ids][:, None] + ib[None, :]).ravel())
    if not a_list:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(a_list), np.concatenate(b_list)


def initialise_points(
    tracks: Tracks,
    rpcs: list[RPCModel],
    alt_range: tuple[float, float],
    matches: list[PairMatches] | None = None,
    workers: int = 1,
) -> Tracks:
    """Tie points: mean of the RPC triangulations of every stereo match of each track.

    :param tracks: the tracks (observations in pixels).
    :param rpcs: the date's input RPCs, in scene order.
    :param alt_range: heights (m) at which the RPC rays are sampled (should bracket the scene).
    :param matches: the pairwise matches the tracks came from; when given only those pairs of
        observations are triangulated, otherwise every pair of observations of a track.
    :param workers: threads localising the scenes' observations (numpy releases the GIL; the same
        points on any number: each scene's observations are localised together, as on one).
    :returns: the tracks with ``xyz_ecef`` filled in (ECEF metres).
    """
    if tracks.n_obs == 0:
        return tracks
    p0 = np.zeros((tracks.n_obs, 3))
    p1 = np.zeros((tracks.n_obs, 3))
    scenes = [m for m in range(len(rpcs)) if np.any(tracks.image_index == m)]

    def rays(m: int) -> tuple[NDArrayf, NDArrayf]:
        sel = tracks.image_index == m
        return camera.rpc_rays_ecef(rpcs[m], tracks.col[sel], tracks.row[sel], alt_range)

    if workers > 1 and len(scenes) > 1:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            scene_rays = list(pool.map(rays, scenes))
    else:
        scene_rays = [rays(m) for m in scenes]
    for m, (r0, r1) in zip(scenes, scene_rays):
        sel = tracks.image_index == m
        p0[sel], p1[sel] = r0, r1
    a, b = stereo_pairs_of_tracks(tracks)
    if matches is not None:
        def code(image: NDArrayi, kp: NDArrayi) -> NDArrayi:
            return np.asarray(image, dtype=np.int64) * _KP_CODE + np.asarray(kp, dtype=np.int64)

        def pair_code(c1: NDArrayi, c2: NDArrayi) -> NDArrayi:
            return np.minimum(c1, c2) * _PAIR_CODE + np.maximum(c1, c2)

        matched = np.unique(np.concatenate([
            pair_code(code(np.full(len(mt.idx), mt.i), mt.idx[:, 0]), code(np.full(len(mt.idx), mt.j), mt.idx[:, 1]))
            for mt in matches
        ] + [np.zeros(0, dtype=np.int64)]))  # fmt: skip
        obs_code = code(tracks.image_index, tracks.keypoint_index)
        pc = pair_code(obs_code[a], obs_code[b])
        pos = np.clip(np.searchsorted(matched, pc), 0, max(matched.size - 1, 0))
        keep = matched[pos] == pc if matched.size else np.zeros(a.size, dtype=bool)
        a, b = a[keep], b[keep]
    pts = np.stack([p0[a], p0[b]], axis=1)
    dirs = np.stack([p1[a] - p0[a], p1[b] - p0[b]], axis=1)
    xyz, _ = camera.intersect_rays(pts, dirs)
    tid = tracks.track_id[a]
    n = np.bincount(tid, minlength=tracks.n_tracks).astype(np.float64)
    mean = np.stack([np.bincount(tid, weights=xyz[:, c], minlength=tracks.n_tracks) for c in range(3)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = mean / n[:, None]
    return tracks.with_points(mean)


@dataclass(frozen=True)
class DateMatchStats:
    """What matching and tracking found for one date (JSON-able with :meth:`to_dict`).

    :ivar scene_ids: the scenes, in index order.
    :ivar n_keypoints: keypoints per scene.
    :ivar pairs: per matched pair: indices, overlap bbox (m, m), convergence (deg), matches.
    :ivar n_tracks: tracks kept.
    :ivar n_obs: observations in the kept tracks.
    :ivar track_length_counts: ``{length: number of tracks}``.
    :ivar tracks_per_scene: tracks each scene takes part in.
    :ivar time_s: wall time, seconds.
    """

    scene_ids: tuple[str, ...]
    n_keypoints: tuple[int, ...]
    pairs: tuple[dict[str, float | int], ...]
    n_tracks: int
    n_obs: int
    track_length_counts: dict[int, int]
    tracks_per_scene: tuple[int, ...]
    time_s: float

    def to_dict(self) -> dict[str, object]:
        return {
            "scene_ids": list(self.scene_ids), "n_keypoints": list(self.n_keypoints), "pairs": list(self.pairs),
            "n_tracks": self.n_tracks, "n_obs": self.n_obs, "tracks_per_scene": list(self.tracks_per_scene),
            "track_length_counts": {str(k): v for k, v in self.track_length_counts.items()}, "time_s": self.time_s,
        }  # fmt: skip


def tracks_for_date(
    keypoints: list[Keypoints],
    rpcs: list[RPCModel],
    scene_ids: list[str],
    alt_range: tuple[float, float],
    aoi: AOI | NDArrayf,
    ground_alt_m: float,
    ratio: float = MatchingParams.ratio,
    ransac_px: float = MatchingParams.ransac_px,
    epipolar: bool = MatchingParams.epipolar,
    epipolar_band_px: float = MatchingParams.epipolar_band_px,
    coarse_band_px: float = MatchingParams.coarse_band_px,
    min_convergence_deg: float = MatchingParams.min_convergence_deg,
    min_matches: int = 10,
    seed: int = 0,
    workers: int = 1,
) -> tuple[Tracks, DateMatchStats]:
    """Pair choice, matching, union-find tracks and tie-point initialisation of one date (``matching:``).

    The pairs matched are those whose footprints overlap on the AOI (:func:`stockvol.pairs.select_pairs`
    with no overlap threshold: the keypoints lie in the AOI) and converge by ``min_convergence_deg``
    or more.

    :param keypoints: per-scene keypoints (already restricted to the AOI).
    :param rpcs: per-scene input RPCs.
    :param scene_ids: per-scene identifiers.
    :param alt_range: ``(min, max)`` scene heights above the ellipsoid, metres: bounds of the
        epipolar segments and the heights at which RPC rays are sampled.
    :param aoi: the AOI (holes and the gaps between its parts are outside), or one ``(n, 2)`` lon/lat ring.
    :param ground_alt_m: ground height of the footprints, metres above the ellipsoid.
    :param ratio: Lowe ratio.
    :param ransac_px: RANSAC fundamental-matrix threshold, pixels.
    :param epipolar: search along the RPC-predicted epipolar band (else exhaustive matching).
    :param epipolar_band_px: epipolar band half-width, pixels.
    :param coarse_band_px: band of the coarse offset pass, pixels (see :func:`features.match_pair`).
    :param min_convergence_deg: minimum convergence angle of a matched pair, degrees.
    :param min_matches: minimum ratio-test matches for a pair to be kept.
    :param seed: RANSAC seed.
    :param workers: threads matching the pairs and localising the observations (the same tracks on any number).
    :returns: the initialised tracks and the statistics.
    """
    import time

    t0 = time.perf_counter()
    shapes = [k.image_shape for k in keypoints]
    if not len(keypoints) == len(rpcs) == len(scene_ids):
        raise ValueError(f"{len(keypoints)} keypoint sets, {len(rpcs)} RPCs, {len(scene_ids)} scene ids")
    chosen: list[PairCandidate] = []
    matches: list[PairMatches] = []
    if len(keypoints) >= 2:  # fewer: no pair, empty tracks
        geometry = [Scene(str(k), r, int(shp[1]), int(shp[0])) for k, (r, shp) in enumerate(zip(rpcs, shapes))]
        chosen = list(select_pairs(geometry, aoi, ground_alt_m, min_convergence_deg, MAX_CONVERGENCE_DEG,
                                   0.0, max_pairs=0).kept)  # fmt: skip
        matches = features.match_date(
            keypoints, rpcs, [(int(p.a), int(p.b)) for p in chosen], alt_range,
            mode="epipolar" if epipolar else "exhaustive", ratio=ratio, band_px=epipolar_band_px,
            ransac_px=ransac_px, min_matches=min_matches, seed=seed, coarse_band_px=coarse_band_px, workers=workers,
        )  # fmt: skip
    tracks = build_tracks(matches, keypoints, scene_ids=scene_ids)
    tracks = initialise_points(tracks, rpcs, alt_range, matches, workers=workers)
    lengths, counts = np.unique(tracks.track_lengths(), return_counts=True)
    pair_stats = tuple(
        {"i": m.i, "j": m.j, "scenes": f"{scene_ids[m.i]}__{scene_ids[m.j]}", "overlap_bbox_m": [p.bbox_width_m,
         p.bbox_height_m], "convergence_deg": p.convergence_deg, "n_candidates": m.n_candidates,
         "n_matches": int(len(m.idx))}
        for p, m in zip(chosen, matches)
    )  # fmt: skip
    stats = DateMatchStats(
        tuple(scene_ids), tuple(len(k) for k in keypoints), pair_stats, tracks.n_tracks, tracks.n_obs,
        {int(a): int(b) for a, b in zip(lengths, counts)}, tuple(int(v) for v in tracks.tracks_per_image()),
        time.perf_counter() - t0,
    )  # fmt: skip
    log.info("%d pairs matched, %d tracks, %d observations (%.1f s)", len(chosen), tracks.n_tracks, tracks.n_obs,
             stats.time_s)  # fmt: skip
    return tracks, stats
