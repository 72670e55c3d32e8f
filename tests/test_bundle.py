"""Bundle adjustment: recovery of injected rotations, consistency, refined RPCs, failure modes."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ba_fixtures import make_date, make_tracks
from stockvol import bundle, bundle_solver, camera, geo, io
from stockvol.params import BundleParams
from stockvol.rpc import RPCModel
from stockvol.tracks import initialise_points

WIDE = dict(width=3199, height=1349, offsets_e_m=[-500.0, -150.0, 150.0, 500.0],
            tilts=[(-0.28, 0.24), (-0.1, 0.24), (0.1, 0.24), (0.28, 0.24)])  # fmt: skip


@pytest.fixture(scope="module")
def date_exact_ref():
    """4 SkySat-sized cameras, camera 0 unperturbed (so the truth needs no gauge), noiseless obs."""
    d = make_date(4, sigma_urad=25.0, unperturbed=0, **WIDE)
    tracks, xyz = make_tracks(d, 400, noise_px=0.0, extent_m=900.0)
    return d, initialise_points(tracks, d.rpcs, d.alt_range), xyz


def test_jacobian_matches_finite_differences(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    tr = tracks.subset_observations(tracks.track_id < 5)
    free = np.array([-1, 0, 1, 2])
    centers = np.stack([camera.approximate_rpc(r, 3199, 1349).center_ecef for r in d.rpcs])
    prob = bundle_solver._Problem(d.rpcs, centers, free, tr.image_index, tr.track_id, np.stack([tr.col, tr.row], 1),
                           tr.xyz_ecef, 3)  # fmt: skip
    x = np.concatenate([np.full(9, 20e-6), np.full(3 * tr.n_tracks, 0.3)])
    j = prob.jacobian(x).toarray()
    num = np.zeros_like(j)
    for k in range(x.size):
        h = 1e-7 if k < 9 else 1e-2
        e = np.zeros_like(x)
        e[k] = h
        num[:, k] = (prob.residuals(x + e) - prob.residuals(x - e)) / (2 * h)
    np.testing.assert_allclose(j, num, rtol=1e-4, atol=1e-4 * np.abs(num).max())
    # each residual depends on 3 angles (non-reference) and 3 point coordinates only
    assert np.all((j != 0).sum(axis=1) <= 6)


def test_problem_indexes_each_cameras_observations(date_exact_ref) -> None:
    """The per-camera observation indices and centres precomputed by the problem, a camera without observations."""
    d, tracks, _ = date_exact_ref
    tr = tracks.subset_observations((tracks.track_id < 40) & (tracks.image_index != 2))
    rng = np.random.default_rng(1)
    order = rng.permutation(tr.n_obs)  # observations in no camera order
    centers = rng.normal(0.0, 1e6, (4, 3))
    prob = bundle_solver._Problem(d.rpcs, centers, np.array([-1, 0, 1, 2]), tr.image_index[order], tr.track_id[order],
                                  np.stack([tr.col, tr.row], 1)[order], tr.xyz_ecef, 3)  # fmt: skip
    assert len(prob.obs_of_camera) == 4 and prob.obs_of_camera[2].size == 0
    for m, om in enumerate(prob.obs_of_camera):
        np.testing.assert_array_equal(om, np.flatnonzero(tr.image_index[order] == m))
    np.testing.assert_array_equal(np.sort(np.concatenate(prob.obs_of_camera)), np.arange(tr.n_obs))
    np.testing.assert_array_equal(prob.centers_obs, centers[tr.image_index[order]])


def test_problem_keeps_its_last_evaluation_only_for_the_same_parameters(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    tr = tracks.subset_observations(tracks.track_id < 20)
    prob = bundle_solver._Problem(d.rpcs, np.zeros((4, 3)), np.array([-1, 0, 1, 2]), tr.image_index, tr.track_id,
                                  np.stack([tr.col, tr.row], 1), tr.xyz_ecef, 3)  # fmt: skip
    x = np.concatenate([np.full(9, 20e-6), np.full(3 * tr.n_tracks, 0.3)])
    ev = prob.evaluate(x)
    assert prob.evaluate(x.copy()) is ev  # the same values: kept
    r = prob.residuals(x)
    r[:] = 0.0  # the caller's copy
    x[0] = 30e-6  # the caller changes its array: the kept evaluation is of the old values
    assert prob.evaluate(x) is not ev and np.any(prob.evaluate(x).res != ev.res)
    x[0] = 20e-6
    np.testing.assert_array_equal(prob.evaluate(x).res, ev.res)
    assert np.any(ev.res != 0.0)
    x[5] = -0.0  # equal to 0.0 but not the same bits: evaluated again
    assert prob.evaluate(x) is not prob.evaluate(np.where(np.arange(x.size) == 5, 0.0, x))


def test_normal_equations_are_those_of_the_sparse_jacobian(date_exact_ref) -> None:
    """The per-observation blocks gathered by camera and track give J^T W J and J^T W r of :meth:`jacobian`."""
    d, tracks, _ = date_exact_ref
    tr = tracks.subset_observations(tracks.track_id < 30)
    order = np.random.default_rng(2).permutation(tr.n_obs)
    centers = np.stack([camera.approximate_rpc(r, 3199, 1349).center_ecef for r in d.rpcs])
    prob = bundle_solver._Problem(d.rpcs, centers, np.array([1, -1, 0, 2]), tr.image_index[order], tr.track_id[order],
                                  np.stack([tr.col, tr.row], 1)[order], tr.xyz_ecef, 3)  # fmt: skip
    x = np.concatenate([np.full(9, 20e-6), np.random.default_rng(3).normal(0.0, 0.5, 3 * tr.n_tracks)])
    ev = prob.evaluate(x)
    np.testing.assert_array_equal(ev.res.ravel(), prob.residuals(x))
    ne = bundle_solver._normal_equations(prob, ev, "soft_l1", 1.0)
    w = bundle_solver._robust_weights(np.hypot(*ev.res.T), "soft_l1", 1.0)
    j = prob.jacobian(x).toarray()
    jtw = j.T * np.repeat(w, 2)
    h, g = jtw @ j, jtw @ ev.res.ravel()
    nt, scale = tr.n_tracks, np.abs(h).max()
    blocks = h[9:, 9:].reshape(nt, 3, nt, 3)
    np.testing.assert_allclose(ne.v, blocks[np.arange(nt), :, np.arange(nt), :], rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(ne.u, [h[3 * c : 3 * c + 3, 3 * c : 3 * c + 3] for c in range(3)], rtol=1e-12,
                               atol=1e-12 * scale)  # fmt: skip
    w_track = h[:9, 9:].reshape(3, 3, nt, 3).transpose(2, 0, 1, 3)  # (track, camera, angle, point)
    np.testing.assert_allclose(ne.w_track, w_track, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(ne.g_a.ravel(), g[:9], rtol=1e-12, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(ne.g_p.ravel(), g[9:], rtol=1e-12, atol=1e-12 * np.abs(g).max())


def test_gram_sums_are_the_einsums_summed_in_the_rows_order() -> None:
    rng = np.random.default_rng(4)
    a, b = rng.normal(0, 1, (500, 2, 3)) * 1e3, rng.normal(0, 1, (500, 2, 3))
    r, index = rng.normal(0, 1, (500, 2)), rng.integers(0, 40, 500)
    expect = np.zeros((41, 3, 3))
    np.add.at(expect, index, np.einsum("nki,nkj->nij", a, b))
    np.testing.assert_array_equal(bundle_solver._gram_sums(index, a, b, 41), expect)  # the same bits
    expect = np.zeros((41, 3))
    np.add.at(expect, index, np.einsum("nki,nk->ni", a, r))
    np.testing.assert_array_equal(bundle_solver._dot_sums(index, a, r, 41), expect)


def test_recovers_injected_rotations(date_exact_ref) -> None:
    d, tracks, xyz_true = date_exact_ref
    # exact reference and noiseless observations: the unconstrained minimum is the truth (the gauge
    # prior would pull the tie points' depth towards their triangulation with the perturbed RPCs)
    res = bundle.adjust_date(tracks, d.rpcs, d.shapes, date="2020-04-13", reference=0, gauge_sigma_m=None)
    rep = res.report
    assert rep.flags == ()
    assert rep.rms_before_px > 2.0
    assert rep.rms_after_px < 0.01
    for m in range(1, 4):
        np.testing.assert_allclose(res.angles_rad[m], d.perturb[m], atol=1e-6)  # 1 microradian
        assert res.report.cameras[m].adjusted and res.report.cameras[m].rpc_fit_err_px <= 0.01
    assert rep.cameras[0].flags == ("reference",) and not rep.cameras[0].adjusted
    np.testing.assert_allclose(res.tracks.xyz_ecef, xyz_true, atol=0.05)
    json.dumps(rep.to_dict())  # JSON-able


def test_pairs_agree_in_height_after(tmp_path: Path) -> None:
    """Noisy SIFT-like observations: RMS at the noise level; pairwise triangulations agree in height."""
    d = make_date(4, sigma_urad=25.0, seed=3, **WIDE)
    tracks, xyz_true = make_tracks(d, 600, noise_px=0.15, extent_m=900.0, seed=5)
    tracks = initialise_points(tracks, d.rpcs, d.alt_range)
    res = bundle.adjust_date(tracks, d.rpcs, d.shapes, reference=None)
    assert res.report.rms_before_px > 2.0
    assert res.report.rms_after_px < 0.3
    # refined RPCs round-trip through the .rpc text format
    for m, rpc in enumerate(res.rpcs):
        io.write_rpc(tmp_path / f"{m}.rpc", rpc)
        assert io.read_rpc(tmp_path / f"{m}.rpc") == rpc

    def pair_heights(rpcs: list[RPCModel]) -> np.ndarray:
        # project truth points with the true cameras, triangulate with each pair of RPCs
        out = []
        for a, b in [(0, 1), (1, 2), (2, 3), (0, 3)]:
            ca, ra = d.cams_true[a].project_ecef(xyz_true)
            cb, rb = d.cams_true[b].project_ecef(xyz_true)
            pts, _ = camera.triangulate_rpc([rpcs[a], rpcs[b]], np.stack([ca, cb], 1), np.stack([ra, rb], 1),
                                            d.alt_range)  # fmt: skip
            out.append(geo.ecef_to_lonlatalt(*pts.T)[2])
        return np.array(out)

    spread_before = np.ptp(pair_heights(d.rpcs), axis=0)
    spread_after = np.ptp(pair_heights(res.rpcs), axis=0)
    assert np.median(spread_before) > 1.0
    assert np.percentile(spread_after, 95) < 0.2 and np.max(spread_after) < 0.3


def test_scipy_solver_reaches_the_same_minimum(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    tr = tracks.subset_observations(tracks.track_id < 60)
    a = bundle.adjust_date(tr, d.rpcs, d.shapes, reference=0, solver="schur", gauge_sigma_m=None)
    b = bundle.adjust_date(tr, d.rpcs, d.shapes, reference=0, solver="scipy", max_nfev=200, gauge_sigma_m=None)
    assert a.report.rms_after_px < 0.01 and b.report.rms_after_px < 0.01
    np.testing.assert_allclose(a.angles_rad, b.angles_rad, atol=2e-6)


@pytest.fixture(scope="module")
def small_site_noisy():
    """3 cameras on a 200 m site, 0.3 px noise: the tie points can slide along the reference rays."""
    d = make_date(3, sigma_urad=30.0, seed=0)
    tracks, xyz = make_tracks(d, 300, noise_px=0.3, extent_m=100.0, seed=0)
    return d, initialise_points(tracks, d.rpcs, d.alt_range), xyz


def test_gauge_prior_stops_the_slide_along_the_reference_rays(small_site_noisy) -> None:
    d, tracks, xyz_true = small_site_noisy
    h_true = geo.ecef_to_lonlatalt(*xyz_true.T)[2]
    h_init = geo.ecef_to_lonlatalt(*tracks.xyz_ecef.T)[2]
    assert abs(np.median(h_init - h_true)) < 15.0  # the perturbed RPCs' geolocation error

    def height_error_m(res: bundle.BundleResult) -> float:
        assert res.tracks.n_tracks == tracks.n_tracks  # no track lost: same order as the truth
        return float(np.median(geo.ecef_to_lonlatalt(*res.tracks.xyz_ecef.T)[2] - h_true))

    free = bundle.adjust_date(tracks, d.rpcs, d.shapes, reference=0, gauge_sigma_m=None)
    assert abs(free.report.slide_m) > 300.0 and abs(height_error_m(free)) > 300.0  # the near-gauge drift
    pinned = [bundle.adjust_date(tracks, d.rpcs, d.shapes, reference=0, gauge_sigma_m=30.0, solver=solver,
                                 max_nfev=200) for solver in ("schur", "scipy")]  # fmt: skip
    for res in pinned:
        assert res.report.flags == ()
        assert abs(res.report.slide_m) < 1.0
        assert abs(height_error_m(res)) < 15.0
        # same reprojection quality: the prior only picks a point along an almost flat valley
        assert res.report.rms_after_px < free.report.rms_after_px + 0.005
    # both solvers reach the same tie points (the angles about the boresights of these 600 x 400 px
    # images are only weakly determined by 0.3 px noise: tens of microradians)
    np.testing.assert_allclose(pinned[0].tracks.xyz_ecef, pinned[1].tracks.xyz_ecef, atol=0.5)
    np.testing.assert_allclose(pinned[0].angles_rad, pinned[1].angles_rad, atol=3e-5)
    json.dumps(pinned[0].report.to_dict())


def test_gauge_prior_residual_and_jacobian() -> None:
    rng = np.random.default_rng(0)
    anchor = rng.normal(0, 100.0, (5, 3)) + np.array([5e6, 3e6, -3e6])
    xyz0 = anchor + rng.normal(0, 2.0, (5, 3))
    c_ref = np.array([5.3e6, 3.2e6, -3.2e6])
    u, r0 = bundle_solver.gauge_prior(xyz0, anchor, c_ref, sigma_m=30.0)
    ray = (anchor - c_ref) / np.linalg.norm(anchor - c_ref, axis=1, keepdims=True)
    dx = rng.normal(0, 5.0, (5, 3))
    slide = np.mean(np.sum((xyz0 + dx - anchor) * ray, axis=1))
    assert r0 + np.sum(u * dx) == pytest.approx(slide / 30.0, rel=1e-6)
    with pytest.raises(ValueError, match="sigma"):
        bundle_solver.gauge_prior(xyz0, anchor, c_ref, sigma_m=0.0)


def test_single_scene_copies_rpc(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    res = bundle.adjust_date(tracks.subset_observations(tracks.image_index == 0), d.rpcs[:1], d.shapes[:1])
    assert res.report.flags == (bundle.FLAG_SINGLE_SCENE,)
    assert res.rpcs[0] is d.rpcs[0]


@pytest.mark.allow_warnings
def test_unlinked_scene_keeps_rpc(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    # a fifth scene (a copy of camera 3's RPC) with no observation at all
    rpcs = d.rpcs + [d.rpcs[3]]
    tr = replace(tracks, n_images=5)
    res = bundle.adjust_date(tr, rpcs, d.shapes + [d.shapes[3]], reference=0)
    assert bundle.FLAG_UNLINKED in res.report.cameras[4].flags
    assert res.rpcs[4] is rpcs[4]
    assert res.report.cameras[1].adjusted and res.report.rms_after_px < 0.01


@pytest.mark.allow_warnings
def test_too_few_tracks_keeps_rpcs(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    res = bundle.adjust_date(tracks.subset_observations(tracks.track_id < 10), d.rpcs, d.shapes, min_tracks=20)
    assert res.report.flags == (bundle.FLAG_TOO_FEW_TRACKS,)
    assert all(a is b for a, b in zip(res.rpcs, d.rpcs))


@pytest.mark.allow_warnings
def test_solve_no_better_keeps_rpcs(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    res = bundle.adjust_date(tracks, d.rpcs, d.shapes, max_nfev=0, outlier_px=1e9)  # no step allowed
    assert bundle.FLAG_WORSE in res.report.flags
    assert all(a is b for a, b in zip(res.rpcs, d.rpcs))
    json.dumps(res.report.to_dict())


@pytest.mark.allow_warnings
def test_everything_rejected_keeps_rpcs(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    res = bundle.adjust_date(tracks, d.rpcs, d.shapes, max_nfev=0, outlier_px=0.5)  # all residuals > 0.5 px
    assert res.report.flags == (bundle.FLAG_TOO_MANY_OUTLIERS,)
    assert all(a is b for a, b in zip(res.rpcs, d.rpcs))


SKYSAT = ["20200413_151408_ssc4d2_0011_basic_panchromatic_dn", "20200413_151442_ssc4d2_0011_basic_panchromatic_dn"]


@pytest.mark.parametrize("name", SKYSAT)
def test_refit_rotated_skysat_rpc(shared_data: Path, name: str) -> None:
    """A real SkySat RPC composed with a rotation about its centre is refitted to <= 0.01 px."""
    rpc = io.read_rpc(shared_data / "skysat_rpc" / f"{name}.rpc")
    center = camera.approximate_rpc(rpc, 3199, 1349).center_ecef
    rot = camera.euler_to_matrix(40e-6, -25e-6, 60e-6)
    alt = (rpc.alt_off - 100.0, rpc.alt_off + 200.0)
    refined, err_px = bundle.refine_rpc(rpc, rot, center, (1349, 3199), alt)
    assert err_px <= 0.01
    lon_r, lat_r = bundle.scene_volume(rpc, (1349, 3199), alt, margin=0.0)
    rng = np.random.default_rng(1)
    lon, lat, h = rng.uniform(*lon_r, 3000), rng.uniform(*lat_r, 3000), rng.uniform(*alt, 3000)
    c_true, r_true = bundle.corrected_projection(rpc, rot, center)(lon, lat, h)
    c_fit, r_fit = refined.projection(lon, lat, h)
    assert np.max(np.hypot(c_fit - c_true, r_fit - r_true)) <= 0.01
    # the correction itself is large: ~ 500 km x 75 urad / 0.7 m
    c0, r0 = rpc.projection(lon, lat, h)
    assert np.median(np.hypot(c_true - c0, r_true - r0)) > 20.0


@pytest.mark.parametrize("name", SKYSAT)
def test_sat_bundleadjust_correction_is_a_rotation_about_the_centre(shared_data: Path, name: str) -> None:
    """The reference implementation's .rpc_adj equals .rpc composed with a rotation about C (eq. 1)."""
    from scipy.optimize import least_squares

    rpc = io.read_rpc(shared_data / "skysat_rpc" / f"{name}.rpc")
    adj = io.read_rpc(shared_data / "skysat_rpc" / f"{name}.rpc_adj")
    center = camera.approximate_rpc(rpc, 3199, 1349).center_ecef
    c, r, h = (v.ravel() for v in np.meshgrid(np.linspace(0, 3199, 15), np.linspace(0, 1349, 8),
                                              rpc.alt_off + np.array([-100.0, 0.0, 100.0])))  # fmt: skip
    lon, lat = rpc.localization(c, r, h)
    c_adj, r_adj = adj.projection(lon, lat, h)
    shift_px = np.hypot(c_adj - c, r_adj - r)
    assert 0.05 < np.median(shift_px) < 0.5  # sat-bundleadjust moved these two scenes by ~0.2 px

    def resid(a: np.ndarray) -> np.ndarray:
        cc, rr = bundle.corrected_projection(rpc, camera.euler_to_matrix(*a), center)(lon, lat, h)
        return np.concatenate([cc - c_adj, rr - r_adj])

    fit = least_squares(resid, np.zeros(3), x_scale=1e-6)
    assert np.max(np.hypot(*fit.fun.reshape(2, -1))) < 0.05


@pytest.mark.slow
def test_simulated_tiny_date_end_to_end(tiny_site) -> None:
    """Keypoints -> tracks -> adjustment on the simulator's tiny site; truth used only to measure."""
    from stockvol import features
    from stockvol.camera import PinholeCamera
    from stockvol.tracks import tracks_for_date

    site, _ = tiny_site
    date = sorted(p.name for p in site.iterdir() if p.name[:2] == "20")[0]
    aoi = io.read_aoi(site / "aoi.geojson")
    ground = aoi.ground_alt_m or 0.0
    tifs = sorted((site / date).glob("*.tif"))
    rpcs = [io.read_rpc(t.with_name(t.stem + "_RPC.TXT")) for t in tifs]
    ids = [t.name.replace("_basic_panchromatic_dn.tif", "") for t in tifs]
    kps = [features.detect_in_aoi(io.read_image(t), r, aoi.lonlat, ground, max_keypoints=3000) for t, r in zip(tifs, rpcs)]
    alt_range = (ground - 20.0, ground + 60.0)
    tracks, stats = tracks_for_date(kps, rpcs, ids, alt_range, aoi.lonlat, ground)
    assert stats.n_tracks > 300 and len(stats.pairs) == 3
    res = bundle.adjust_date(tracks, rpcs, [k.image_shape for k in kps], ids, date=date)
    assert res.report.flags == ()
    assert res.report.rms_before_px > 2.0 and res.report.rms_after_px < 0.3
    # truth: project true DSM points with the true cameras, triangulate with each pair of refined RPCs
    truth = {s["id"]: s for s in io.read_json(site / "truth" / "cameras" / f"{date}.json")["scenes"]}
    cams = [PinholeCamera(np.array(truth[i]["K"]), np.array(truth[i]["R"]), np.array(truth[i]["center_ecef"]))
            for i in ids]  # fmt: skip
    dsm, grid = io.read_raster(site / "truth" / "dsm" / f"{date}.tif")
    rr, cc = np.meshgrid(np.arange(5, grid.height - 5, 20), np.arange(5, grid.width - 5, 20), indexing="ij")
    z = dsm[rr.ravel(), cc.ravel()]
    lon, lat = geo.utm_to_lonlat(grid.x0_m + (cc.ravel() + 0.5) * grid.gsd_m,
                                 grid.y0_m - (rr.ravel() + 0.5) * grid.gsd_m, grid.epsg)  # fmt: skip
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, z), axis=1)[np.isfinite(z)]
    pix = [c.project_ecef(xyz) for c in cams]

    def pair_heights(rpcs_: list[RPCModel]) -> np.ndarray:
        out = []
        for a, b in [(0, 1), (0, 2), (1, 2)]:
            pts, _ = camera.triangulate_rpc([rpcs_[a], rpcs_[b]], np.stack([pix[a][0], pix[b][0]], 1),
                                            np.stack([pix[a][1], pix[b][1]], 1), alt_range)  # fmt: skip
            out.append(geo.ecef_to_lonlatalt(*pts.T)[2])
        return np.array(out)

    assert np.median(np.ptp(pair_heights(rpcs), axis=0)) > 1.0
    assert np.max(np.ptp(pair_heights(res.rpcs), axis=0)) < 0.2


@pytest.mark.allow_warnings
def test_date_without_scene_is_flagged() -> None:
    from stockvol.tracks import _empty_tracks

    res = bundle.adjust_date(_empty_tracks(0), [], [], [], date="2020-01-01")
    assert res.report.flags == (bundle.FLAG_NO_SCENE,) and res.report.n_scenes == 0 and res.rpcs == []
    json.dumps(res.report.to_dict())


def test_reference_camera_is_chosen_from_the_geometry() -> None:
    """Most vertical view; ties by acquisition time, then scene id -- never by the input order."""
    incidence = np.array([14.0, 9.5, 9.5, 20.0])
    ids, times = ["d", "c", "b", "a"], ["t3", "t2", "t2", "t1"]
    assert bundle.choose_reference(incidence, ids, times) == 2
    order = [3, 1, 0, 2]  # the same scenes listed in another order
    assert order[bundle.choose_reference(incidence[order], [ids[k] for k in order], [times[k] for k in order])] == 2
    assert bundle.choose_reference(incidence, ids, ["t3", "t1", "t2", "t1"]) == 1
    assert bundle.choose_reference(incidence, ids, times, candidates=np.array([True, False, False, True])) == 0


def test_view_incidence_is_the_angle_from_the_vertical() -> None:
    d = make_date(4, sigma_urad=0.0)
    centers = np.stack([c.center_ecef for c in d.cams_true])
    got = bundle.view_incidence_deg(centers, d.rpcs)
    # make_date puts the centres 500 km up the site's local vertical, offset by these fractions north and east
    tilts = np.array([(-0.15 + 0.3 * i / 3, 0.02 * (-1) ** i) for i in range(4)])
    np.testing.assert_allclose(got, np.degrees(np.arctan(np.hypot(*tilts.T))), atol=0.02)


def test_datum_does_not_move_with_a_few_tracks() -> None:
    """The reference camera's pointing error is the date's: chosen by track counts, a near tie flips with a
    few tracks and the whole date moves by metres (here 11.9 m, against 3 mm) while the reprojections stay as good."""
    d = make_date(4, sigma_urad=30.0, seed=3)
    tracks, _ = make_tracks(d, 400, noise_px=0.2, extent_m=100.0, seed=2)
    tracks = initialise_points(tracks, d.rpcs, d.alt_range)
    per_track = tracks.tracks_per_image()
    assert np.all(per_track > 0.9 * per_track.max())  # every camera sees almost every track: near ties
    rng = np.random.default_rng(0)
    subsets = []
    for m in (1, 2):  # lose 3 % of the observations of every camera but one middle camera, then the other
        drop = (tracks.image_index != m) & (rng.random(tracks.n_obs) < 0.03)
        subsets.append(tracks.subset_observations(~drop))

    def datum_shift_m(a: bundle.BundleResult, b: bundle.BundleResult) -> float:
        assert a.tracks.n_tracks == b.tracks.n_tracks == tracks.n_tracks  # same tracks, same order
        return float(np.linalg.norm(np.mean(a.tracks.xyz_ecef - b.tracks.xyz_ecef, axis=0)))

    runs = [bundle.adjust_date(t, d.rpcs, d.shapes) for t in subsets]
    assert runs[0].report.reference == runs[1].report.reference
    assert datum_shift_m(*runs) < 0.05
    # the old rule (the camera in most tracks) fixes a different camera in each, and the date moves
    most = [int(t.tracks_per_image().argmax()) for t in subsets]
    assert most[0] != most[1]
    old = [bundle.adjust_date(t, d.rpcs, d.shapes, reference=m) for t, m in zip(subsets, most)]
    assert datum_shift_m(*old) > 1.0
    assert max(r.report.rms_after_px for r in old) < min(r.report.rms_after_px for r in runs) + 0.01


@pytest.mark.allow_warnings
def test_implausible_pointing_and_height_shift_are_flagged(date_exact_ref) -> None:
    d, tracks, _ = date_exact_ref
    ok = bundle.adjust_date(tracks, d.rpcs, d.shapes, max_rms_before_px=100.0, max_height_shift_m=80.0)
    assert not {bundle.FLAG_RMS_IMPLAUSIBLE, bundle.FLAG_HEIGHT_SHIFT_IMPLAUSIBLE} & set(ok.report.flags)
    bad = bundle.adjust_date(tracks, d.rpcs, d.shapes, max_rms_before_px=0.01 * ok.report.rms_before_px,
                             max_height_shift_m=0.5 * abs(ok.report.height_shift_m))  # fmt: skip
    assert {bundle.FLAG_RMS_IMPLAUSIBLE, bundle.FLAG_HEIGHT_SHIFT_IMPLAUSIBLE} <= set(bad.report.flags)
    assert bundle.sanity_flags(74020.0, -66597.0, 100.0, 80.0) == [bundle.FLAG_RMS_IMPLAUSIBLE,
                                                                 bundle.FLAG_HEIGHT_SHIFT_IMPLAUSIBLE]  # fmt: skip


@pytest.mark.allow_warnings
def test_a_neighbours_rpc_is_found_and_left_out(date_exact_ref) -> None:
    """Scene 2 carries scene 1's RPC: leave-one-out names scene 2, and the others adjust without it."""
    d, tracks, _ = date_exact_ref
    rpcs = list(d.rpcs)
    rpcs[2] = d.rpcs[1]
    swapped = initialise_points(tracks, rpcs, d.alt_range)
    assert bundle.reprojection_rms_px(swapped, rpcs) > BundleParams.max_rms_before_px
    bad, rms = bundle.inconsistent_scene(swapped, rpcs, d.alt_range)
    assert bad == 2 and rms[2] < 20.0 and min(r for m, r in enumerate(rms) if m != 2) > BundleParams.max_rms_before_px
    res, left_out, rms_px = bundle.adjust_date_isolating(swapped, rpcs, d.shapes, ["a", "b", "c", "d"], d.alt_range)
    assert left_out == 2 and rms_px == rms[2]
    assert not {bundle.FLAG_RMS_IMPLAUSIBLE, bundle.FLAG_HEIGHT_SHIFT_IMPLAUSIBLE} & set(res.report.flags)
    assert bundle.FLAG_UNLINKED in res.report.cameras[2].flags and res.rpcs[2] is rpcs[2]
    assert res.report.rms_after_px < 0.05
    # with the right RPCs nothing is left out
    assert bundle.adjust_date_isolating(tracks, d.rpcs, d.shapes, ["a", "b", "c", "d"], d.alt_range)[1] is None


@pytest.mark.allow_warnings
def test_a_camera_no_rpc_fits_keeps_its_delivered_rpc(monkeypatch: pytest.MonkeyPatch) -> None:
    """A wild solution (a neighbour's RPC held fixed, tiny site with a swapped RPC: rotations of 20-50 mrad)
    takes a scene's volume out of its RPC's domain and the refined fit fails: that scene keeps its delivered
    RPC, flagged, and the date's report (with its sanity flags) is still written -- the job does not fail."""
    d = make_date(3, sigma_urad=20.0, seed=1)
    tracks, _ = make_tracks(d, 300, noise_px=0.2, extent_m=100.0, seed=3)
    tracks = initialise_points(tracks, d.rpcs, d.alt_range)
    real = bundle.refine_rpc

    def refine(rpc: RPCModel, *args: object) -> object:
        if rpc is d.rpcs[2]:
            raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")
        return real(rpc, *args)

    monkeypatch.setattr(bundle, "refine_rpc", refine)
    res = bundle.adjust_date(tracks, d.rpcs, d.shapes, reference=0)
    cam = res.report.cameras[2]
    assert res.rpcs[2] is d.rpcs[2] and not cam.adjusted and bundle.FLAG_FIT_ERROR in cam.flags
    assert res.report.cameras[1].adjusted and res.rpcs[1] is not d.rpcs[1]
    np.testing.assert_array_equal(res.rotations[2], np.eye(3))
    json.dumps(res.report.to_dict())
