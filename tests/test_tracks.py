"""Union-find tracks from pairwise matches, inconsistent tracks, tie-point initialisation, I/O."""

from __future__ import annotations

import numpy as np
import pytest

from ba_fixtures import LON0, LAT0, make_date, make_tracks, render, terrain_u, texture
from stockvol import features, geo, io
from stockvol.features import Keypoints, PairMatches
from stockvol.tracks import Tracks, build_tracks, initialise_points, stereo_pairs_of_tracks


def _kps(n: int) -> Keypoints:
    xy = np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)
    z = np.zeros(n)
    return Keypoints(xy, np.zeros((n, 128), np.float32), z, z, z, (10, 10))


def test_union_find_chains_and_drops_inconsistent() -> None:
    kps = [_kps(5), _kps(5), _kps(5)]
    m01 = PairMatches(0, 1, np.array([[0, 0], [1, 1], [2, 2]]), 3)
    m12 = PairMatches(1, 2, np.array([[0, 3], [1, 4]]), 2)
    # (0:2)-(1:2) and (0:2)-(2:0) plus (1:3)-(2:0): track {0:2, 1:2, 1:3, 2:0} has two keypoints of image 1
    m02 = PairMatches(0, 2, np.array([[2, 0]]), 1)
    m12b = PairMatches(1, 2, np.array([[3, 0]]), 1)
    tr = build_tracks([m01, m12, m02, m12b], kps, scene_ids=["a", "b", "c"])
    assert tr.n_tracks == 2
    groups = sorted(
        tuple(zip(tr.image_index[tr.track_id == t].tolist(), tr.keypoint_index[tr.track_id == t].tolist()))
        for t in range(tr.n_tracks)
    )
    assert groups == [((0, 0), (1, 0), (2, 3)), ((0, 1), (1, 1), (2, 4))]
    np.testing.assert_array_equal(tr.col, tr.keypoint_index.astype(float))  # observations are the keypoints
    assert tr.scene_ids == ("a", "b", "c") and tr.image_shapes == ((10, 10),) * 3
    a, b = stereo_pairs_of_tracks(tr)
    assert len(a) == 6 and np.all(tr.track_id[a] == tr.track_id[b])


def test_no_matches_gives_empty_tracks() -> None:
    tr = build_tracks([PairMatches(0, 1, np.zeros((0, 2), dtype=np.int64), 0)], [_kps(3), _kps(3)])
    assert tr.n_tracks == 0 and tr.n_obs == 0 and tr.n_images == 2


def test_initialise_points_with_exact_rpcs() -> None:
    d = make_date(3, sigma_urad=0.0)  # RPCs = true cameras
    tracks, xyz = make_tracks(d, 200, noise_px=0.0)
    tr = initialise_points(tracks, d.rpcs, d.alt_range)
    np.testing.assert_allclose(tr.xyz_ecef, xyz, atol=0.02)
    # perturbed RPCs: points land metres away, heights are off
    d2 = make_date(3, sigma_urad=30.0, seed=4)
    tr2 = initialise_points(tracks, d2.rpcs, d2.alt_range)
    assert np.median(np.linalg.norm(tr2.xyz_ecef - xyz, axis=1)) > 1.0


def test_initialise_points_only_matched_pairs() -> None:
    d = make_date(3, sigma_urad=0.0)
    tracks, xyz = make_tracks(d, 50, noise_px=0.0)
    tr = initialise_points(tracks, d.rpcs, d.alt_range, matches=[])
    assert np.all(np.isnan(tr.xyz_ecef))  # no stereo match: no point


def test_tracks_from_rendered_images_and_round_trip(tmp_path) -> None:
    d = make_date(3, width=400, height=300, offsets_e_m=[-10.0, 0.0, 10.0], sigma_urad=0.0, seed=2,
                  tilts=[(-0.2, 0.2), (0.0, 0.2), (0.2, 0.2)])  # fmt: skip
    tex = texture()
    kps = [features.detect_sift(render(c, 400, 300, tex), max_keypoints=1000) for c in d.cams_true]
    matches = features.match_date(kps, d.rpcs, [(0, 1), (0, 2), (1, 2)], (-10.0, 40.0))
    # on two threads: the same matches, pair by pair (each pair's RANSAC seeded on its own thread)
    threaded = features.match_date(kps, d.rpcs, [(0, 1), (0, 2), (1, 2)], (-10.0, 40.0), workers=2)
    for one, two in zip(matches, threaded, strict=True):
        assert (one.i, one.j) == (two.i, two.j)
        np.testing.assert_array_equal(one.idx, two.idx)
    # pairs not in the order of their first scene, more threads than the date's work: each scene's localisation
    # queued before its first pair, the same matches in the order asked
    shuffled = features.match_date(kps, d.rpcs, [(1, 2), (0, 2), (0, 1)], (-10.0, 40.0), workers=3)
    assert [(m.i, m.j) for m in shuffled] == [(1, 2), (0, 2), (0, 1)]
    for one, two in zip(matches, shuffled[::-1], strict=True):
        np.testing.assert_array_equal(one.idx, two.idx)
    tr = initialise_points(build_tracks(matches, kps), d.rpcs, d.alt_range, matches)
    tr2 = initialise_points(build_tracks(matches, kps), d.rpcs, d.alt_range, matches, workers=2)
    assert tr.xyz_ecef.tobytes() == tr2.xyz_ecef.tobytes()  # each scene's rays on a thread: the same bits
    assert tr.n_tracks > 200
    assert np.sum(tr.track_lengths() == 3) > 100
    # exact RPCs: the tie points lie on the rendered relief
    enu = (tr.xyz_ecef - np.array(geo.lonlatalt_to_ecef(LON0, LAT0, 0.0))) @ geo.enu_basis(LON0, LAT0).T
    dz = enu[:, 2] - terrain_u(enu[:, 0], enu[:, 1])
    assert np.median(np.abs(dz)) < 0.3 and np.mean(np.abs(dz) > 2.0) < 0.02
    io.write_tracks(tmp_path / "tracks.npz", tr)
    back = io.read_tracks(tmp_path / "tracks.npz")
    assert isinstance(back, Tracks)
    for name in ("track_id", "image_index", "keypoint_index", "col", "row", "xyz_ecef"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))
    assert back.n_images == 3 and back.image_shapes == ((300, 400),) * 3


def test_read_tracks_missing_array(tmp_path) -> None:
    np.savez(tmp_path / "t.npz", track_id=np.zeros(3, dtype=np.int64))
    with pytest.raises(io.InputError, match="t.npz: missing arrays"):
        io.read_tracks(tmp_path / "t.npz")


@pytest.mark.parametrize("n_scenes", [0, 1])
def test_date_with_fewer_than_two_scenes_gives_empty_tracks(n_scenes: int, tmp_path) -> None:
    from stockvol.tracks import tracks_for_date

    d = make_date(1)
    kps = [_kps(5)][:n_scenes]
    aoi = np.array([[LON0 - 0.01, LAT0 - 0.01], [LON0 + 0.01, LAT0 - 0.01], [LON0 + 0.01, LAT0 + 0.01],
                    [LON0 - 0.01, LAT0 + 0.01]])  # fmt: skip
    tracks, stats = tracks_for_date(kps, d.rpcs[:n_scenes], ["a"][:n_scenes], d.alt_range, aoi, 0.0)
    assert tracks.n_tracks == 0 and tracks.n_obs == 0 and tracks.n_images == n_scenes
    assert stats.pairs == () and stats.n_tracks == 0
    io.write_tracks(tmp_path / "t.npz", tracks)
    back = io.read_tracks(tmp_path / "t.npz")
    assert back.n_tracks == 0 and back.scene_ids == tracks.scene_ids


def test_failed_keypoints_file_records_the_reason(tmp_path) -> None:
    io.write_failed_keypoints(tmp_path / "bad.npz", "x.tif: truncated file")
    assert io.keypoints_failure(tmp_path / "bad.npz") == "x.tif: truncated file"
    assert len(io.read_keypoints(tmp_path / "bad.npz")) == 0
    io.write_keypoints(tmp_path / "good.npz", _kps(4))
    assert io.keypoints_failure(tmp_path / "good.npz") == ""
