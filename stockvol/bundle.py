"""Date-wise bundle adjustment of the RPCs by rotations about the camera centres (paper §3.1).

The problem (paper eq. 1) is

    min over R_m, X_k of  sum_k sum_m || P_m(R_m (X_k - C_m) + C_m) - x_mk ||^2

with ``P_m`` the input RPC projection (lon/lat/alt -> (col, row) pixels, top-left-corner
convention), ``C_m`` the perspective centre of its projective approximation
(:func:`stockvol.camera.approximate_rpc`), ``R_m`` a rotation given by three Euler angles
(paper eq. 2, :func:`stockvol.camera.euler_to_matrix`) and ``X_k`` the tie points, ECEF.  One
reference camera is held fixed.  That leaves one near-gauge freedom: the tie-point cloud can slide
along the reference camera's rays while the other cameras rotate to follow (on a small site the
reprojection errors barely change, and noise drives the cloud hundreds of metres off); a prior
(:func:`gauge_prior`, ``gauge_sigma_m``) pins the cloud's mean depth along those rays at its
initial triangulation with the input RPCs.  The reference camera's own pointing error is the date's
geolocation error, so it is chosen from the delivered geometry (:func:`choose_reference`), never from
the keypoints: the date's datum then moves by millimetres, not metres, when a few tracks change.  Tie points are
parametrised as offsets (metres, ECEF axes) from their initial triangulation, which keeps the
problem well conditioned.  The Jacobian is sparse
(each residual depends on the 3 angles of its camera and the 3 coordinates of its point) and is
computed analytically from the RPC's local derivative.  The problem and its solvers are in
:mod:`stockvol.bundle_solver`.  The default solver (:func:`~stockvol.bundle_solver.solve_schur`)
is Levenberg-Marquardt on the reduced camera system (points eliminated by the Schur complement),
with the robust loss by re-weighting; ``solve`` is the same problem
through ``scipy.optimize.least_squares`` (TRF, LSMR, sparse Jacobian), kept as an option: on a
SkySat date (57 k observations) it needs hundreds of evaluations where the Schur solver needs ~15.

Each refined RPC is a new RPC00B fitted to the corrected projection ``X -> P_m(R_m (X - C_m) + C_m)``
over the scene's lon/lat/height volume, so any RPC tool can use it.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Literal

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from stockvol import camera, geo
from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.bundle_solver import _obs_errors_px, _Problem, gauge_prior, project_ecef, solve, solve_schur
from stockvol.params import BundleParams
from stockvol.rpc import RPCModel, fit_rpc
from stockvol.tracks import Tracks, initialise_points

log = logging.getLogger(__name__)

# Flags that can appear in a :class:`BundleReport` / :class:`CameraReport`.
FLAG_SINGLE_SCENE = "single_scene"
FLAG_NO_SCENE = "no_scene"
FLAG_TOO_FEW_TRACKS = "too_few_tracks"
FLAG_TOO_MANY_OUTLIERS = "too_few_tracks_after_outlier_rejection"
FLAG_WORSE = "solve_worse_than_start"
FLAG_UNLINKED = "scene_not_linked"
FLAG_REFERENCE = "reference"
FLAG_FIT_ERROR = "rpc_fit_error_above_tolerance"
FLAG_NOT_CONVERGED = "solver_not_converged"
#: sanity flags (:func:`sanity_flags`): the input RPCs cannot be the scenes' (e.g. a neighbour's RPC)
FLAG_RMS_IMPLAUSIBLE = "rms_before_implausible"
FLAG_HEIGHT_SHIFT_IMPLAUSIBLE = "height_shift_implausible"


# ------------------------------------------------------------------------------ refined RPCs
def corrected_projection(
    rpc: RPCModel, rotation: NDArrayf, center_ecef: NDArrayf
) -> Callable[[NDArrayf, NDArrayf, NDArrayf], tuple[NDArrayf, NDArrayf]]:
    """The corrected projection ``(lon, lat, alt) -> P(R (X - C) + C)`` as a function.

    :param rpc: the input RPC ``P``.
    :param rotation: ``(3, 3)`` correction rotation ``R`` (ECEF axes).
    :param center_ecef: ``(3,)`` rotation centre ``C``, ECEF metres.
    """
    rot = np.asarray(rotation, dtype=np.float64)
    c = np.asarray(center_ecef, dtype=np.float64)

    def project(lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        shape = np.broadcast(lon, lat, alt).shape
        x = np.stack([v.ravel() for v in geo.lonlatalt_to_ecef(*np.broadcast_arrays(lon, lat, alt))], axis=1)
        col, row = project_ecef(rpc, (x - c) @ rot.T + c)
        return col.reshape(shape), row.reshape(shape)

    return project


def scene_volume(
    rpc: RPCModel, shape: tuple[int, int], alt_range: tuple[float, float], margin: float = 0.05
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Lon/lat bounding box (degrees) of an image's footprint over a height range, with a margin.

    :param shape: ``(height, width)`` of the image, pixels.
    :param margin: relative enlargement of the box on each side.
    :returns: ``(lon_range, lat_range)``.
    """
    h, w = shape
    t = np.linspace(0.0, 1.0, 5)
    col = np.concatenate([t * w, np.full(5, w), t * w, np.zeros(5)])
    row = np.concatenate([np.zeros(5), t * h, np.full(5, h), t * h])
    lons, lats = [], []
    for alt in alt_range:
        lon, lat = rpc.localization(col, row, np.full(col.shape, float(alt)))
        lons.append(lon)
        lats.append(lat)
    lon, lat = np.concatenate(lons), np.concatenate(lats)
    dl, dp = (lon.max() - lon.min()) * margin, (lat.max() - lat.min()) * margin
    return (float(lon.min() - dl), float(lon.max() + dl)), (float(lat.min() - dp), float(lat.max() + dp))


def refine_rpc(
    rpc: RPCModel,
    rotation: NDArrayf,
    center_ecef: NDArrayf,
    shape: tuple[int, int],
    alt_range: tuple[float, float],
    margin: float = 0.05,
) -> tuple[RPCModel, float]:
    """Fit a new RPC to ``X -> P(R (X - C) + C)`` over the scene's lon/lat/height volume.

    :param shape: ``(height, width)`` of the image, pixels.
    :param alt_range: ``(min, max)`` heights of the fitting volume, metres.
    :returns: the refined RPC and its maximum fit error, pixels.
    """
    lon_range, lat_range = scene_volume(rpc, shape, alt_range, margin)
    refined, err_px = fit_rpc(corrected_projection(rpc, rotation, center_ecef), lon_range, lat_range, alt_range)
    return refined, err_px


# ------------------------------------------------------------------------------ reports
@dataclass(frozen=True)
class CameraReport:
    """Per-scene outcome of the adjustment.

    :ivar scene: scene identifier.
    :ivar n_obs: observations of the scene used in the final solve.
    :ivar rms_before_px: RMS reprojection error with the input RPCs and the initial tie points, pixels.
    :ivar median_before_px: median of the same errors, pixels.
    :ivar rms_after_px: RMS reprojection error after adjustment, pixels (NaN if not adjusted).
    :ivar median_after_px: median after adjustment, pixels.
    :ivar angles_urad: ``(phi, theta, alpha)`` correction angles (paper eq. 2), microradians.
    :ivar rpc_fit_err_px: maximum error of the refined RPC fit, pixels (0 when the input is kept).
    :ivar adjusted: whether the written RPC is a refined one.
    :ivar flags: reasons why the scene keeps its input RPC, ``reference``, ...
    """

    scene: str
    n_obs: int
    rms_before_px: float
    median_before_px: float
    rms_after_px: float
    median_after_px: float
    angles_urad: tuple[float, float, float]
    rpc_fit_err_px: float
    adjusted: bool
    flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class BundleReport:
    """Per-date report of the bundle adjustment (:meth:`to_dict`; ``io.write_json`` writes NaN as null).

    :ivar date: acquisition date (``YYYY-MM-DD``) or any label.
    :ivar n_scenes: scenes of the date.
    :ivar n_tracks: tracks used in the final solve.
    :ivar n_obs: observations used in the final solve.
    :ivar n_outliers: observations rejected (residual above the threshold) before the final solve.
    :ivar reference: identifier of the fixed reference scene (``""`` if none).
    :ivar rms_before_px: global RMS reprojection error before, pixels (final observation set).
    :ivar rms_after_px: global RMS after, pixels.
    :ivar time_s: wall time of the adjustment, seconds.
    :ivar cameras: one :class:`CameraReport` per scene, in input order.
    :ivar flags: date-level flags (``no_scene``, ``single_scene``, ``too_few_tracks``,
        ``solve_worse_than_start``, ...).
    :ivar slide_m: mean shift of the adjusted tie points along the reference camera's rays from
        their initial triangulation, metres (positive away from the camera; NaN if not adjusted).
    :ivar height_shift_m: median height change of the tie points by the adjustment, metres.
    """

    date: str
    n_scenes: int
    n_tracks: int
    n_obs: int
    n_outliers: int
    reference: str
    rms_before_px: float
    rms_after_px: float
    time_s: float
    cameras: tuple[CameraReport, ...]
    flags: tuple[str, ...] = ()
    slide_m: float = float("nan")
    height_shift_m: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = [asdict(c) for c in self.cameras]
        return d


@dataclass(frozen=True)
class BundleResult:
    """Everything the adjustment of one date produced.

    :ivar rpcs: output RPC per scene (refined, or the input one when flagged).
    :ivar angles_rad: ``(M, 3)`` correction Euler angles per scene, radians (zeros when not adjusted).
    :ivar centers_ecef: ``(M, 3)`` rotation centres ``C_m``, ECEF metres.
    :ivar tracks: the tracks of the final solve, with adjusted tie points (ECEF).
    :ivar report: the per-date report.
    """

    rpcs: list[RPCModel]
    angles_rad: NDArrayf
    centers_ecef: NDArrayf
    tracks: Tracks
    report: BundleReport
    rotations: NDArrayf = field(repr=False, default_factory=lambda: np.zeros((0, 3, 3)))


def _stats(err: NDArrayf) -> tuple[float, float]:
    if err.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(err**2))), float(np.median(err))


def _kept(
    date: str, scene_ids: list[str], rpcs: list[RPCModel], centers: NDArrayf, tracks: Tracks, flags: list[str],
    t0: float, per_scene_flags: dict[int, list[str]] | None = None, err_before: NDArrayf | None = None,
) -> BundleResult:  # fmt: skip
    """Result keeping every input RPC (a failure mode)."""
    per_scene_flags = per_scene_flags or {}
    cams = []
    for m, sid in enumerate(scene_ids):
        sel = tracks.image_index == m
        rb, mb = _stats(err_before[sel]) if err_before is not None else (float("nan"), float("nan"))
        cams.append(CameraReport(sid, int(sel.sum()), rb, mb, float("nan"), float("nan"), (0.0, 0.0, 0.0), 0.0,
                                 False, tuple(per_scene_flags.get(m, []))))  # fmt: skip
    rb_all = _stats(err_before)[0] if err_before is not None else float("nan")
    report = BundleReport(date, len(scene_ids), tracks.n_tracks, tracks.n_obs, 0, "", rb_all, float("nan"),
                          time.perf_counter() - t0, tuple(cams), tuple(flags))  # fmt: skip
    for f in flags:
        log.log(logging.INFO if f == FLAG_SINGLE_SCENE else logging.WARNING, "date %s: %s, input RPCs kept", date, f)
    n = len(scene_ids)
    return BundleResult(list(rpcs), np.zeros((n, 3)), centers, tracks, report, np.tile(np.eye(3), (n, 1, 1)))


@dataclass(frozen=True)
class _Solution:
    """The outcome of :func:`_solve_twice` (first solve, outlier rejection, second solve)."""

    tracks: Tracks  # tracks of the second solve (observations of the inliers)
    angles: NDArrayf  # (M, 3) radians
    xyz: NDArrayf  # (n_tracks, 3) adjusted tie points, ECEF
    anchor: NDArrayf  # (n_tracks, 3) their triangulation with the input RPCs, ECEF
    err_before_px: NDArrayf  # errors with the input RPCs on the second solve's observations
    err_after_px: NDArrayf
    n_outliers: int
    converged: bool


def _linked_scenes(tracks: Tracks, scene_ids: list[str], reference: int | str | None, acquired: list[str] | None,
                   incidence_deg: NDArrayf, date: str) -> tuple[int, NDArrayf, dict[int, list[str]]]:  # fmt: skip
    """The reference camera, the scenes linked to it by tracks (bool ``(M,)``) and the others' flags.

    Chosen (``reference`` empty) in the largest group of scenes linked by tracks (most scenes, then most
    tracks) by :func:`choose_reference`.
    """
    per_track = tracks.tracks_per_image()
    comp = _scene_components(tracks)
    if reference is None or reference == "":
        seen = per_track > 0
        n_comp = comp.max() + 1 if comp.size else 0
        size = np.bincount(comp[seen], minlength=n_comp)
        weight = np.bincount(comp[seen], weights=per_track[seen], minlength=n_comp)
        best = min(range(n_comp), key=lambda c: (-int(size[c]), -float(weight[c]), c)) if seen.any() else -1
        ref = choose_reference(incidence_deg, scene_ids, acquired, candidates=(comp == best) & seen)
    else:
        if isinstance(reference, str) and reference not in scene_ids:
            raise ValueError(f"date {date}: reference scene {reference!r} is not one of the date's scenes")
        ref = scene_ids.index(reference) if isinstance(reference, str) else int(reference)
    linked = (comp == comp[ref]) & (per_track > 0)
    scene_flags: dict[int, list[str]] = {m: [FLAG_UNLINKED] for m in range(len(scene_ids)) if not linked[m]}
    for m in scene_flags:
        log.warning("date %s: scene %s is not linked to the reference by any track, RPC kept", date, scene_ids[m])
    return ref, linked, scene_flags


def _solve_twice(tracks: Tracks, rpcs: list[RPCModel], centers: NDArrayf, ref: int, linked: NDArrayf,
                 min_tracks: int, loss: str, loss_scale_px: float, outlier_px: float, max_nfev: int,
                 solver: str, rtol: float, gauge_sigma_m: float | None) -> _Solution | NDArrayf:  # fmt: skip
    """Solve, reject the observations beyond ``outlier_px``, solve again from the first solution.

    :returns: the :class:`_Solution`, or (too few tracks or a camera without observations left
        after the rejection) the errors before adjustment of every observation, pixels.
    """
    n_scenes = len(rpcs)
    free_ids = [m for m in range(n_scenes) if linked[m] and m != ref]
    free_cam = np.full(n_scenes, -1, dtype=np.int64)
    free_cam[free_ids] = np.arange(len(free_ids))

    def make_problem(tr: Tracks, xyz0: NDArrayf, anchor: NDArrayf) -> _Problem:
        gu, r0 = (None, 0.0) if gauge_sigma_m is None else gauge_prior(xyz0, anchor, centers[ref], gauge_sigma_m)
        return _Problem(rpcs, centers, free_cam, tr.image_index, tr.track_id,
                        np.stack([tr.col, tr.row], axis=1), xyz0, len(free_ids), gu, r0)  # fmt: skip

    def run_solver(pr: _Problem, x0: NDArrayf) -> tuple[NDArrayf, bool]:
        if solver == "schur":
            return solve_schur(pr, x0, loss, loss_scale_px, max_nfev, rtol)
        return solve(pr, x0, loss, loss_scale_px, max_nfev)

    prob = make_problem(tracks, tracks.xyz_ecef, tracks.xyz_ecef)
    p0 = np.zeros(3 * len(free_ids) + 3 * tracks.n_tracks)
    err0_all = _obs_errors_px(prob, p0)
    p1, _ = run_solver(prob, p0)
    inlier = _obs_errors_px(prob, p1) <= outlier_px
    _, xyz1 = prob.unpack(p1)
    # Second solve on the inliers, from the first solution.
    tr2 = tracks.with_points(xyz1).subset_observations(inlier)
    lost = [m for m in free_ids + [ref] if not np.any(tr2.image_index == m)]
    if tr2.n_tracks < min_tracks or lost:
        return err0_all
    anchor2 = tracks.subset_observations(inlier).xyz_ecef
    prob2 = make_problem(tr2, tr2.xyz_ecef, anchor2)
    p2, converged = run_solver(prob2, np.concatenate([p1[: 3 * len(free_ids)], np.zeros(3 * tr2.n_tracks)]))
    angles, xyz = prob2.unpack(p2)
    # "Before" on the same observations: input RPCs (identity rotations), initial tie points.
    keep_obs = inlier & (np.bincount(tracks.track_id[inlier], minlength=tracks.n_tracks)[tracks.track_id] >= 2)
    return _Solution(tr2, angles, xyz, anchor2, err0_all[keep_obs], _obs_errors_px(prob2, p2),
                     int((~inlier).sum()), converged)  # fmt: skip


def _refined_cameras(sol: _Solution, rpcs: list[RPCModel], shapes: list[tuple[int, int]], scene_ids: list[str],
                     centers: NDArrayf, ref: int, linked: NDArrayf, scene_flags: dict[int, list[str]],
                     alt_margin_m: float, fit_tol_px: float,
                     date: str) -> tuple[list[RPCModel], list[CameraReport], NDArrayf]:  # fmt: skip
    """A refined RPC for every adjusted scene (fitted over the tie points' heights ± ``alt_margin_m``).

    :returns: the output RPCs, the per-scene reports and the ``(M, 3, 3)`` rotations.
    """
    tie_alt = geo.ecef_to_lonlatalt(sol.xyz[:, 0], sol.xyz[:, 1], sol.xyz[:, 2])[2]
    alt_range = (float(np.min(tie_alt) - alt_margin_m), float(np.max(tie_alt) + alt_margin_m))
    out_rpcs, cams = list(rpcs), []
    rotations = np.tile(np.eye(3), (len(rpcs), 1, 1))
    for m, sid in enumerate(scene_ids):
        sel_b = sol.tracks.image_index == m
        rb, mb = _stats(sol.err_before_px[sel_b])
        ra, ma = _stats(sol.err_after_px[sel_b])
        fl = list(scene_flags.get(m, []))
        fit_err, adjusted = 0.0, False
        if m == ref:
            fl.append(FLAG_REFERENCE)
        elif linked[m]:
            rotation = camera.euler_to_matrix(*sol.angles[m])
            try:
                with np.errstate(invalid="ignore", over="ignore"):
                    refined, fit_err = refine_rpc(rpcs[m], rotation, centers[m], shapes[m], alt_range)
                if not np.isfinite(fit_err):
                    raise ValueError(f"fit error {fit_err}")
            except (np.linalg.LinAlgError, ValueError) as exc:
                # a wild solution (e.g. a wrong RPC held fixed) moves the scene's volume out of its RPC's domain
                fl.append(FLAG_FIT_ERROR)
                fit_err = math.inf
                log.warning("date %s: scene %s: no RPC fits its adjusted camera (rotation %s urad: %s), "
                            "delivered RPC kept", date, sid, np.round(sol.angles[m] * 1e6).tolist(), exc)  # fmt: skip
                cams.append(CameraReport(sid, int(sel_b.sum()), rb, mb, ra, ma, tuple(float(a * 1e6) for a in
                                         sol.angles[m]), fit_err, False, tuple(fl)))  # fmt: skip
                continue
            rotations[m], out_rpcs[m], adjusted = rotation, refined, True
            if fit_err > fit_tol_px:
                fl.append(FLAG_FIT_ERROR)
                log.warning("date %s: scene %s refined RPC fit error %.3g px", date, sid, fit_err)
        cams.append(CameraReport(sid, int(sel_b.sum()), rb, mb, ra, ma, tuple(float(a * 1e6) for a in sol.angles[m]),
                                 float(fit_err), adjusted, tuple(fl)))  # fmt: skip
    return out_rpcs, cams, rotations


def _report(sol: _Solution, date: str, scene_ids: list[str], reference_center_ecef: NDArrayf, reference: str,
            cams: list[CameraReport], flags: list[str], max_rms_before_px: float, max_height_shift_m: float,
            t0: float) -> BundleReport:  # fmt: skip
    """The report of an adjusted date: RMS before and after, the tie points' slide and height shift, sanity flags."""
    rms_b, rms_a = _stats(sol.err_before_px)[0], _stats(sol.err_after_px)[0]
    ray = sol.anchor - reference_center_ecef
    slide_m = float(np.mean(np.einsum("ni,ni->n", sol.xyz - sol.anchor, ray / np.linalg.norm(ray, axis=1,
                                                                                            keepdims=True))))
    tie_alt = geo.ecef_to_lonlatalt(*sol.xyz.T)[2]
    height_shift_m = float(np.median(tie_alt - geo.ecef_to_lonlatalt(*sol.anchor.T)[2]))
    flags = flags + sanity_flags(rms_b, height_shift_m, max_rms_before_px, max_height_shift_m)
    for f in flags:
        log.warning("date %s: %s (RMS before %.1f px, height shift %.1f m)", date, f, rms_b, height_shift_m)
    tr2, n_scenes = sol.tracks, len(scene_ids)
    report = BundleReport(date, n_scenes, tr2.n_tracks, tr2.n_obs, sol.n_outliers, reference, rms_b, rms_a,
                          time.perf_counter() - t0, tuple(cams), tuple(flags), slide_m, height_shift_m)  # fmt: skip
    log.info("date %s: %d scenes, %d tracks, %d obs, %d outliers, RMS %.3f -> %.3f px, tie points slid %.2f m "
             "along the reference rays, height shift %.2f m (%.1f s)", date, n_scenes, tr2.n_tracks, tr2.n_obs,
             sol.n_outliers, rms_b, rms_a, slide_m, height_shift_m, report.time_s)  # fmt: skip
    return report


def adjust_date(
    tracks: Tracks,
    rpcs: list[RPCModel],
    shapes: list[tuple[int, int]],
    scene_ids: list[str] | None = None,
    date: str = "",
    reference: int | str | None = BundleParams.reference,
    min_tracks: int = BundleParams.min_tracks,
    loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "soft_l1",
    loss_scale_px: float = BundleParams.loss_scale_px,
    outlier_px: float = BundleParams.outlier_px,
    max_nfev: int = 50,
    alt_margin_m: float = 50.0,
    fit_tol_px: float = 0.01,
    solver: Literal["schur", "scipy"] = "schur",
    rtol: float = 1e-6,
    gauge_sigma_m: float | None = BundleParams.gauge_sigma_m,
    acquired: list[str] | None = None,
    max_rms_before_px: float = BundleParams.max_rms_before_px,
    max_height_shift_m: float = math.inf,
) -> BundleResult:
    """Bundle-adjust the RPCs of one date and fit refined RPCs; never raises on bad geometry.

    :param tracks: tracks with initial tie points (:func:`stockvol.tracks.initialise_points`).
    :param rpcs: input RPCs, one per scene (``tracks.image_index`` indexes this list).
    :param shapes: ``(height, width)`` of each scene, pixels.
    :param scene_ids: scene identifiers for the report (default ``"0", "1", ...``). :param date: its label.
    :param reference: index or identifier of the fixed camera (``None`` or ``""``: :func:`choose_reference`,
        the most vertical view).
    :param min_tracks: fewer tracks than this: input RPCs kept, flagged ``too_few_tracks``.
    :param loss: robust loss (one of :func:`scipy.optimize.least_squares`'s), scale ``loss_scale_px`` pixels.
    :param outlier_px: after the first solve, observations with a larger error are rejected, pixels.
    :param max_nfev: maximum iterations (``schur``) or function evaluations (``scipy``) per solve.
    :param alt_margin_m: margin added to the tie points' height range for the refined RPCs' volume, m.
    :param fit_tol_px: refined RPC fit error above which the scene is flagged, pixels.
    :param solver: ``"schur"`` (:func:`~stockvol.bundle_solver.solve_schur`, default: a few exact
        reduced-camera-system iterations) or ``"scipy"`` (:func:`~stockvol.bundle_solver.solve`:
        ``scipy.optimize.least_squares``, TRF + LSMR with the sparse Jacobian; same minimum, but
        hundreds of evaluations on SkySat-size dates).  :param rtol: ``schur`` stops below this relative decrease.
    :param gauge_sigma_m: standard deviation, metres, of the prior pinning the tie points'
        mean depth along the reference camera's rays at their initial triangulation with the
        input RPCs (:func:`~stockvol.bundle_solver.gauge_prior`; the reprojections do not observe
        that depth).  ``None``: no prior (the cloud may then slide along those rays).
    :param acquired: ISO acquisition time per scene (breaks ties of the reference choice).
    :param max_rms_before_px, max_height_shift_m: :func:`sanity_flags` thresholds, pixels and metres.
    :returns: the refined RPCs, angles and report.
    """
    t0 = time.perf_counter()
    n_scenes = len(rpcs)
    scene_ids = [str(i) for i in range(n_scenes)] if scene_ids is None else list(scene_ids)
    if len(scene_ids) != n_scenes or len(shapes) != n_scenes:
        raise ValueError(f"date {date}: {n_scenes} RPCs, {len(scene_ids)} scene ids, {len(shapes)} shapes")
    if n_scenes == 0:
        return _kept(date, [], [], np.zeros((0, 3)), tracks, [FLAG_NO_SCENE], t0)
    centers = np.stack([camera.approximate_rpc(r, s[1], s[0]).center_ecef for r, s in zip(rpcs, shapes)])
    if n_scenes < 2:
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_SINGLE_SCENE], t0)
    valid = np.all(np.isfinite(tracks.xyz_ecef), axis=1)
    tracks = tracks.subset_observations(valid[tracks.track_id])
    if tracks.n_tracks < min_tracks:
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_TOO_FEW_TRACKS], t0,
                     {m: [FLAG_UNLINKED] for m in range(n_scenes) if not np.any(tracks.image_index == m)})  # fmt: skip
    incidence_deg = view_incidence_deg(centers, rpcs)
    ref, linked, scene_flags = _linked_scenes(tracks, scene_ids, reference, acquired, incidence_deg, date)
    tracks = tracks.subset_observations(linked[tracks.image_index])
    if tracks.n_tracks < min_tracks:
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_TOO_FEW_TRACKS], t0, scene_flags)
    sol = _solve_twice(tracks, rpcs, centers, ref, linked, min_tracks, loss, loss_scale_px, outlier_px, max_nfev,
                       solver, rtol, gauge_sigma_m)  # fmt: skip
    if not isinstance(sol, _Solution):
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_TOO_MANY_OUTLIERS], t0, scene_flags, sol)
    rms_b, rms_a = _stats(sol.err_before_px)[0], _stats(sol.err_after_px)[0]
    flags: list[str] = [] if sol.converged else [FLAG_NOT_CONVERGED]
    if not rms_a < rms_b:
        return _kept(date, scene_ids, rpcs, centers, sol.tracks, flags + [FLAG_WORSE], t0, scene_flags,
                     sol.err_before_px)  # fmt: skip
    out_rpcs, cams, rotations = _refined_cameras(sol, rpcs, shapes, scene_ids, centers, ref, linked, scene_flags,
                                                 alt_margin_m, fit_tol_px, date)  # fmt: skip
    report = _report(sol, date, scene_ids, centers[ref], scene_ids[ref], cams, flags, max_rms_before_px,
                     max_height_shift_m, t0)  # fmt: skip
    return BundleResult(out_rpcs, sol.angles, centers, sol.tracks.with_points(sol.xyz), report, rotations)


def view_incidence_deg(centers_ecef: NDArrayf, rpcs: list[RPCModel]) -> NDArrayf:
    """``(M,)`` angle, degrees, between each camera's line of sight and the vertical at the date's ground point.

    The ground point is the mean of the delivered RPCs' ground offsets (``lon_off, lat_off, alt_off``, ECEF
    mean): it depends on the delivered metadata only, never on the keypoints.

    :param centers_ecef: ``(M, 3)`` camera centres (:func:`stockvol.camera.approximate_rpc`), ECEF metres.
    :param rpcs: the ``M`` delivered RPCs.
    """
    offsets = np.array([geo.lonlatalt_to_ecef(r.lon_off, r.lat_off, r.alt_off) for r in rpcs], dtype=np.float64)
    ground = offsets.mean(axis=0)
    lon, lat, _ = geo.ecef_to_lonlatalt(*ground)
    lon_r, lat_r = np.radians(lon), np.radians(lat)
    up = np.array([np.cos(lat_r) * np.cos(lon_r), np.cos(lat_r) * np.sin(lon_r), np.sin(lat_r)])
    sight = np.asarray(centers_ecef, dtype=np.float64) - ground
    cos_i = sight @ up / np.linalg.norm(sight, axis=1)
    return np.degrees(np.arccos(np.clip(cos_i, -1.0, 1.0)))


def choose_reference(incidence_deg: NDArrayf, scene_ids: list[str], acquired: list[str] | None = None,
                     candidates: NDArrayb | None = None) -> int:  # fmt: skip
    """The fixed camera: the candidate that looks most vertically at the site; ties by acquisition time, then id.

    The reference camera's pointing error becomes the whole date's geolocation error (the others are
    rotated onto it), so the choice must not depend on the keypoints: chosen by the number of tracks, a
    near tie (4888 against 4863 observations on the simulated ``small`` site) flipped with 0.4 % of the
    tracks and moved the date by 3.6 m east, 1.7 m north and 1 m up.  The view angle is the delivered
    geometry's; the most vertical view is also the shortest, so a pointing error moves its ground the least.
    File names or their sort order never decide it (unless everything else ties).

    :param incidence_deg: ``(M,)`` :func:`view_incidence_deg`. :param scene_ids: the scenes' ids.
    :param acquired: ISO acquisition time per scene. :param candidates: ``(M,)`` bool, default every scene.

    >>> choose_reference(np.array([20.0, 12.0, 12.0]), ["c", "b", "a"], ["t2", "t1", "t1"])
    2
    """
    times = list(acquired) if acquired is not None else [""] * len(scene_ids)
    pool = [m for m in range(len(scene_ids)) if candidates is None or candidates[m]] or list(range(len(scene_ids)))
    return min(pool, key=lambda m: (float(incidence_deg[m]), times[m], scene_ids[m]))


def sanity_flags(rms_before_px: float, height_shift_m: float, max_rms_before_px: float = BundleParams.max_rms_before_px,
                 max_height_shift_m: float = math.inf) -> list[str]:  # fmt: skip
    """Physical sanity of an adjustment: pointing or height corrections no SkySat RPC needs.

    :param rms_before_px: reprojection RMS with the delivered RPCs, pixels.
    :param height_shift_m: median height change of the tie points by the adjustment, metres.
    :param max_rms_before_px: beyond this the delivered RPCs are not the scenes' (``rms_before_implausible``).
    :param max_height_shift_m: beyond this (in absolute value; the workflow uses the span of
        ``height_range_m``) the adjusted terrain left the plausible heights (``height_shift_implausible``).

    >>> sanity_flags(2.6, 0.7, 100.0, 80.0), sanity_flags(74020.0, -66597.0, 100.0, 80.0)
    ([], ['rms_before_implausible', 'height_shift_implausible'])
    """
    flags = []
    if rms_before_px > max_rms_before_px:
        flags.append(FLAG_RMS_IMPLAUSIBLE)
    if abs(height_shift_m) > max_height_shift_m:
        flags.append(FLAG_HEIGHT_SHIFT_IMPLAUSIBLE)
    return flags


def reprojection_rms_px(tracks: Tracks, rpcs: list[RPCModel]) -> float:
    """RMS distance, pixels, between the observations and the RPC projections of their tie points."""
    err = []
    for m, rpc in enumerate(rpcs):
        sel = tracks.image_index == m
        if np.any(sel):
            col, row = project_ecef(rpc, tracks.xyz_ecef[tracks.track_id[sel]])
            err.append(np.hypot(col - tracks.col[sel], row - tracks.row[sel]))
    return _stats(np.concatenate(err) if err else np.zeros(0))[0]


def inconsistent_scene(tracks: Tracks, rpcs: list[RPCModel], alt_range: tuple[float, float],
                       max_rms_before_px: float = BundleParams.max_rms_before_px,
                       ) -> tuple[int | None, list[float]]:  # fmt: skip
    """The one scene whose RPC does not belong to its image (e.g. a neighbour's RPC), if any.

    Leave-one-out: the tie points are triangulated again without each scene in turn, and the
    reprojection RMS of the other scenes is measured with their delivered RPCs.  When exactly one
    scene's removal brings the RMS under ``max_rms_before_px``, its RPC is the faulty one.  Needs
    three scenes or more (with two, nothing tells which RPC is wrong).

    :param tracks: the date's tracks (observations in pixels). :param rpcs: delivered RPCs, in scene order.
    :param alt_range: heights (m) at which the RPC rays are sampled for the triangulation.
    :returns: ``(index or None, RMS without each scene in pixels)``.
    """
    rms = []
    for m in range(len(rpcs)):
        rest = tracks.subset_observations(tracks.image_index != m)
        rms.append(reprojection_rms_px(initialise_points(rest, rpcs, alt_range), rpcs) if rest.n_tracks else math.inf)
    plausible = [m for m, r in enumerate(rms) if r <= max_rms_before_px]
    return (plausible[0] if len(rpcs) >= 3 and len(plausible) == 1 else None), rms


def adjust_date_isolating(
    tracks: Tracks, rpcs: list[RPCModel], shapes: list[tuple[int, int]], scene_ids: list[str],
    alt_range: tuple[float, float], **kw: Any,
) -> tuple[BundleResult, int | None, float]:  # fmt: skip
    """:func:`adjust_date`; when its pointing is implausible because of one scene's RPC
    (:func:`inconsistent_scene`), the adjustment again without that scene's observations (the
    tie points triangulated again from the others).

    :param alt_range: heights (m) of the leave-one-out triangulation. :param kw: of :func:`adjust_date`.
    :returns: ``(result, index of the scene left out or None, RMS before without it in pixels or NaN)``.
    """
    result = adjust_date(tracks, rpcs, shapes, scene_ids, **kw)
    if not {FLAG_RMS_IMPLAUSIBLE, FLAG_HEIGHT_SHIFT_IMPLAUSIBLE} & set(result.report.flags):
        return result, None, math.nan
    max_rms_px = kw.get("max_rms_before_px", BundleParams.max_rms_before_px)
    bad, rms = inconsistent_scene(tracks, rpcs, alt_range, max_rms_px)
    if bad is None:
        return result, None, math.nan
    log.warning("date %s: scene %s has an RPC inconsistent with the others (RMS %.0f px with it, %.2f px without): "
                "adjusting without it", kw.get("date", ""), scene_ids[bad], result.report.rms_before_px, rms[bad])
    rest = initialise_points(tracks.subset_observations(tracks.image_index != bad), rpcs, alt_range)
    again = adjust_date(rest, rpcs, shapes, scene_ids, **kw)
    return again, bad, rms[bad]


def _scene_components(tracks: Tracks) -> NDArrayi:
    """``(M,)`` connected-component label of each scene in the scene graph linked by tracks."""
    n = tracks.n_images
    first = np.r_[0, np.flatnonzero(np.diff(tracks.track_id)) + 1]
    a = tracks.image_index
    b = tracks.image_index[first][tracks.track_id]  # each obs linked to its track's first image
    g = scipy.sparse.coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)[1]
