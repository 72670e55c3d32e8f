"""Date-wise bundle adjustment of the RPCs by rotations about the camera centres (paper §3.1).

The problem (paper eq. 1) is

    min over R_m, X_k of  sum_k sum_m || P_m(R_m (X_k - C_m) + C_m) - x_mk ||^2

with ``P_m`` the input RPC projection (lon/lat/alt -> (col, row) pixels, top-left-corner
convention), ``C_m`` the perspective centre of its projective approximation
(:func:`stockvol.camera.approximate_rpc`), ``R_m`` a rotation given by three Euler angles
(paper eq. 2, :func:`stockvol.camera.euler_to_matrix`) and ``X_k`` the tie points, ECEF.  One
reference camera is held fixed.  That leaves one near-gauge freedom: the tie-point cloud can slide
along the reference camera's rays while the other cameras rotate to follow (on a small site the
reprojection errors barely change, and noise drives the cloud hundreds of metres off); a weak prior
(:func:`gauge_prior`, ``gauge_sigma_m``) keeps the cloud's mean depth along those rays at its
initial triangulation with the input RPCs, within their geolocation error.  Tie points are
parametrised as offsets (metres, ECEF axes) from their initial triangulation, which keeps the
problem well conditioned.  The Jacobian is sparse
(each residual depends on the 3 angles of its camera and the 3 coordinates of its point) and is
computed analytically from the RPC's local derivative.  The default solver
(:func:`solve_schur`) is Levenberg-Marquardt on the reduced camera system (points eliminated by
the Schur complement), with the robust loss by re-weighting; :func:`solve` is the same problem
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
from scipy.optimize import least_squares
from scipy.sparse.csgraph import connected_components

from stockvol import camera, geo
from stockvol._typing import NDArrayf, NDArrayi
from stockvol.rpc import RPCModel, fit_rpc
from stockvol.tracks import Tracks, initialise_points

log = logging.getLogger(__name__)

#: Step of the central differences of the RPC projection w.r.t. ECEF, metres.
_JAC_STEP_M = 1.0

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
#: reprojection RMS before adjustment beyond which the delivered pointing is implausible, pixels
#: (SkySat L1B geolocation is good to ~30 m, ~40 px, between the scenes of a date)
MAX_RMS_BEFORE_PX = 100.0


# ------------------------------------------------------------------------------ geometry
def _euler_derivatives(phi: float, theta: float, alpha: float) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """Partial derivatives of :func:`camera.euler_to_matrix` w.r.t. ``phi, theta, alpha``."""
    cp, sp = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    rx, ry, rz = camera.axis_rotations(phi, theta, alpha)
    drx = np.array([[0, 0, 0], [0, -sp, -cp], [0, cp, -sp]])
    dry = np.array([[-st, 0, ct], [0, 0, 0], [-ct, 0, -st]])
    drz = np.array([[-sa, -ca, 0], [ca, -sa, 0], [0, 0, 0]])
    return drx @ ry @ rz, rx @ dry @ rz, rx @ ry @ drz


def project_ecef(rpc: RPCModel, xyz_ecef: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
    """RPC projection of ECEF points ``(n, 3)`` (metres) to ``(col, row)`` pixels."""
    lon, lat, alt = geo.ecef_to_lonlatalt(xyz_ecef[:, 0], xyz_ecef[:, 1], xyz_ecef[:, 2])
    return rpc.projection(lon, lat, alt)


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


# ------------------------------------------------------------------------------ problem
@dataclass(frozen=True)
class _Problem:
    rpcs: list[RPCModel]
    centers: NDArrayf  # (M, 3) ECEF
    free_cam: NDArrayi  # (M,) index of the camera's angle block, -1 for fixed cameras
    image_index: NDArrayi  # (n_obs,)
    track_id: NDArrayi  # (n_obs,)
    obs: NDArrayf  # (n_obs, 2) col, row
    xyz0: NDArrayf  # (n_tracks, 3) ECEF initial points
    n_free: int
    # gauge prior (see :func:`gauge_prior`): r = gauge_r0 + sum_k gauge_u_k . dX_k, cost 0.5 r^2
    gauge_u: NDArrayf | None = None  # (n_tracks, 3) whitened weights, 1/m; None: no prior
    gauge_r0: float = 0.0  # value of r at params = 0 (xyz0 may differ from the prior's anchor)

    @property
    def n_tracks(self) -> int:
        return int(self.xyz0.shape[0])

    def prior_residual(self, params: NDArrayf) -> float:
        """The whitened gauge-prior residual (0 without a prior)."""
        if self.gauge_u is None:
            return 0.0
        return float(self.gauge_r0 + np.sum(self.gauge_u * params[3 * self.n_free :].reshape(-1, 3)))

    def residuals_with_prior(self, params: NDArrayf) -> NDArrayf:
        """:meth:`residuals` (pixels) followed by the gauge-prior residual when there is one."""
        r = self.residuals(params)
        return r if self.gauge_u is None else np.append(r, self.prior_residual(params))

    def jacobian_with_prior(self, params: NDArrayf) -> scipy.sparse.csr_matrix:
        """Jacobian of :meth:`residuals_with_prior`: the prior adds one dense row over the points."""
        j = self.jacobian(params)
        if self.gauge_u is None:
            return j
        row = np.concatenate([np.zeros(3 * self.n_free), self.gauge_u.ravel()])
        return scipy.sparse.vstack([j, scipy.sparse.csr_matrix(row[None, :])], format="csr")

    def unpack(self, params: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """``params -> (angles (M, 3) rad, points (n_tracks, 3) ECEF)``."""
        angles = np.zeros((len(self.rpcs), 3))
        free = self.free_cam >= 0
        angles[free] = params[: 3 * self.n_free].reshape(-1, 3)[self.free_cam[free]]
        return angles, self.xyz0 + params[3 * self.n_free :].reshape(-1, 3)

    def rotated_points(self, angles: NDArrayf, xyz: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Per observation: ``Y = R_m (X_k - C_m) + C_m`` and ``X_k - C_m`` (both ``(n_obs, 3)``)."""
        rots = np.stack([camera.euler_to_matrix(*a) for a in angles])
        d = xyz[self.track_id] - self.centers[self.image_index]
        y = np.einsum("nij,nj->ni", rots[self.image_index], d) + self.centers[self.image_index]
        return y, d

    def project(self, y: NDArrayf) -> NDArrayf:
        """``(n_obs, 2)`` RPC projections of the (rotated) ECEF points of the observations."""
        out = np.empty((y.shape[0], 2))
        lon, lat, alt = geo.ecef_to_lonlatalt(y[:, 0], y[:, 1], y[:, 2])
        for m, rpc in enumerate(self.rpcs):
            sel = self.image_index == m
            if np.any(sel):
                out[sel, 0], out[sel, 1] = rpc.projection(lon[sel], lat[sel], alt[sel])
        return out

    def residuals(self, params: NDArrayf) -> NDArrayf:
        angles, xyz = self.unpack(params)
        y, _ = self.rotated_points(angles, xyz)
        return (self.project(y) - self.obs).ravel()

    def blocks(self, params: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Per-observation Jacobian blocks: ``(j_angle, j_point)``, each ``(n_obs, 2, 3)``.

        ``j_angle`` is zero for observations of fixed cameras.  ``d(col,row)/dY`` comes from
        central differences of the RPC projection along the ECEF axes (1 m steps).
        """
        angles, xyz = self.unpack(params)
        y, d = self.rotated_points(angles, xyz)
        n = y.shape[0]
        jy = np.empty((n, 2, 3))
        for c in range(3):
            step = np.zeros(3)
            step[c] = _JAC_STEP_M
            jy[:, :, c] = (self.project(y + step) - self.project(y - step)) / (2 * _JAC_STEP_M)
        rots = np.stack([camera.euler_to_matrix(*a) for a in angles])
        j_point = np.einsum("nkj,nji->nki", jy, rots[self.image_index])
        j_ang = np.zeros((n, 2, 3))
        for m in np.flatnonzero(self.free_cam >= 0):
            om = self.image_index == m
            derivs = _euler_derivatives(*angles[m])
            for c in range(3):
                j_ang[om, :, c] = np.einsum("nkj,nj->nk", jy[om], d[om] @ derivs[c].T)
        return j_ang, j_point

    def jacobian(self, params: NDArrayf) -> scipy.sparse.csr_matrix:
        """Sparse ``(2 n_obs, 3 n_free + 3 n_tracks)`` Jacobian of :meth:`residuals`."""
        j_ang, j_point = self.blocks(params)
        n = j_ang.shape[0]
        obs_rows = np.broadcast_to(np.arange(n)[:, None, None] * 2 + np.arange(2)[None, :, None], (n, 2, 3))
        base = 3 * self.n_free
        pcols = np.broadcast_to(base + 3 * self.track_id[:, None, None] + np.arange(3)[None, None, :], (n, 2, 3))
        fc = self.free_cam[self.image_index]
        sel = fc >= 0
        acols = np.broadcast_to(3 * fc[:, None, None] + np.arange(3)[None, None, :], (n, 2, 3))
        return scipy.sparse.csr_matrix(
            (np.concatenate([j_point.ravel(), j_ang[sel].ravel()]),
             (np.concatenate([obs_rows.ravel(), obs_rows[sel].ravel()]),
              np.concatenate([pcols.ravel(), acols[sel].ravel()]))),
            shape=(2 * n, base + 3 * self.n_tracks),
        )  # fmt: skip

    def sparsity(self) -> scipy.sparse.csr_matrix:
        """The Jacobian's sparsity pattern (for reference and tests)."""
        j = self.jacobian(np.zeros(3 * self.n_free + 3 * self.n_tracks))
        return (j != 0).astype(np.int8)


def gauge_prior(
    xyz0_ecef: NDArrayf, anchor_ecef: NDArrayf, reference_center_ecef: NDArrayf, sigma_m: float
) -> tuple[NDArrayf, float]:
    """Weak prior pinning the tie points' mean depth along the reference camera's rays.

    With the reference camera fixed and the others free to rotate, the tie-point cloud can
    slide along the reference camera's rays (every point ``X_k`` by ``s d_k``, ``d_k`` the unit
    ray from ``C_ref`` to ``X_k``) while the other cameras rotate to follow: for a small site seen
    from ~500 km the reprojection errors hardly change, so keypoint noise can drive the cloud
    hundreds of metres off (the paper fixes a reference camera "to avoid large drifts in object
    space"; this closes the drift it leaves).  The prior is on that one mode only: the mean slide
    ``s = mean_k d_k . (X_k - A_k)`` away from the tie points' initial triangulation ``A`` with the
    delivered RPCs, whose geolocation error it is, ``s ~ N(0, sigma_m^2)``.  Its whitened residual
    ``r = s / sigma_m`` enters the cost as ``r^2 / 2``, beside the reprojection errors in pixels
    (unit weight: one sigma of slide costs as much as a 1 px residual).  The prior is linear in the
    points: ``r = r0 + sum_k u_k . (X_k - X0_k)``.

    :param xyz0_ecef: ``(n, 3)`` tie points from which the problem's offsets are counted, ECEF m.
    :param anchor_ecef: ``(n, 3)`` initial triangulation of the same tracks, ECEF metres.
    :param reference_center_ecef: ``(3,)`` centre ``C_ref`` of the reference camera, ECEF metres.
    :param sigma_m: standard deviation of the mean slide, metres (the RPCs' geolocation error).
    :returns: ``(u, r0)``: ``(n, 3)`` weights, 1/m, and the residual at the offsets' origin.
    """
    if not sigma_m > 0 or not np.isfinite(sigma_m):
        raise ValueError(f"gauge prior sigma must be a positive number of metres, got {sigma_m}")
    d = anchor_ecef - np.asarray(reference_center_ecef, dtype=np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = d / (len(d) * sigma_m)
    return u, float(np.sum(u * (xyz0_ecef - anchor_ecef)))


def _obs_errors_px(problem: _Problem, params: NDArrayf) -> NDArrayf:
    """``(n_obs,)`` reprojection error norms, pixels."""
    return np.hypot(*problem.residuals(params).reshape(-1, 2).T)


def solve(
    problem: _Problem,
    params0: NDArrayf,
    loss: str = "soft_l1",
    f_scale_px: float = 1.0,
    max_nfev: int = 100,
    xtol: float = 1e-10,
) -> tuple[NDArrayf, bool]:
    """One robust sparse least-squares solve (scipy TRF + LSMR); returns ``(params, converged)``.

    The gauge prior, when the problem has one, is one more residual (its robust loss is the
    same, but it stays in the quadratic part: its value is a fraction of a sigma).
    """
    res = least_squares(
        problem.residuals_with_prior, params0, jac=problem.jacobian_with_prior, method="trf", tr_solver="lsmr",
        loss=loss, f_scale=f_scale_px, x_scale="jac", max_nfev=max_nfev, xtol=xtol, ftol=1e-12, gtol=1e-12,
        tr_options={"atol": 1e-12, "btol": 1e-12},  # precise steps: the rotation about the boresight is weak
    )  # fmt: skip
    log.debug("least_squares: %s (%d evaluations, cost %.4g)", res.message, res.nfev, res.cost)
    return res.x, bool(res.status > 0)


def _robust_weights(err_px: NDArrayf, loss: str, f_scale_px: float) -> NDArrayf:
    """IRLS weights ``rho'(z)`` of scipy's losses on ``z = (err / f_scale)^2`` (per observation)."""
    z = (err_px / f_scale_px) ** 2
    if loss == "linear":
        return np.ones_like(z)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    if loss == "arctan":
        return 1.0 / (1.0 + z**2)
    raise ValueError(f"unknown loss {loss!r}")


def _robust_cost(err_px: NDArrayf, loss: str, f_scale_px: float) -> float:
    z = (err_px / f_scale_px) ** 2
    rho = {
        "linear": lambda: z, "soft_l1": lambda: 2.0 * (np.sqrt(1.0 + z) - 1.0),
        "huber": lambda: np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0),
        "cauchy": lambda: np.log1p(z), "arctan": lambda: np.arctan(z),
    }[loss]()  # fmt: skip
    return float(0.5 * f_scale_px**2 * np.sum(rho))


def solve_schur(
    problem: _Problem,
    params0: NDArrayf,
    loss: str = "soft_l1",
    f_scale_px: float = 1.0,
    max_iter: int = 50,
    rtol: float = 1e-6,
) -> tuple[NDArrayf, bool]:
    """Levenberg-Marquardt with the Schur complement on the points (Triggs et al. 2000, §6.1).

    Each iteration eliminates the ``3 x 3`` point blocks and solves the small reduced camera
    system exactly, so it converges in a few iterations even along the weakly observed
    rotation about each boresight (where an iterative sparse solver crawls).  The robust loss
    (one of scipy's, on each observation's error norm) enters by iteratively re-weighted least
    squares.  The gauge prior (:func:`gauge_prior`), which couples all the points, is a rank-one
    term of the point block, inverted by the Sherman-Morrison formula (the reduced system gets a
    rank-one update).  Returns ``(params, converged)``.
    """
    nf, nt = problem.n_free, problem.n_tracks
    cam = problem.free_cam[problem.image_index]  # (n,) camera block or -1
    tid = problem.track_id
    # pairs of observations of one track (including i == j) for the reduced camera system
    order = np.argsort(tid, kind="stable")
    lengths = np.bincount(tid, minlength=nt)
    start = np.concatenate([[0], np.cumsum(lengths)])[:-1]
    pi, pj = [], []
    for length in np.unique(lengths):
        ks = np.flatnonzero(lengths == length)
        ii, jj = np.meshgrid(np.arange(length), np.arange(length), indexing="ij")
        pi.append(order[(start[ks][:, None] + ii.ravel()[None, :]).ravel()])
        pj.append(order[(start[ks][:, None] + jj.ravel()[None, :]).ravel()])
    pair_i, pair_j = np.concatenate(pi), np.concatenate(pj)
    keep = (cam[pair_i] >= 0) & (cam[pair_j] >= 0)
    pair_i, pair_j = pair_i[keep], pair_j[keep]

    params = params0.copy()
    res = problem.residuals(params).reshape(-1, 2)
    gu = problem.gauge_u  # (nt, 3) or None: rank-one prior term u u^T, handled by Sherman-Morrison
    cost = _robust_cost(np.hypot(res[:, 0], res[:, 1]), loss, f_scale_px) + 0.5 * problem.prior_residual(params) ** 2
    lam, converged = 1e-3, False
    for it in range(max_iter):
        w = _robust_weights(np.hypot(res[:, 0], res[:, 1]), loss, f_scale_px)
        ja, jp = problem.blocks(params)
        jaw, jpw = ja * w[:, None, None], jp * w[:, None, None]
        u_obs = np.einsum("nki,nkj->nij", jaw, ja)
        v_obs = np.einsum("nki,nkj->nij", jpw, jp)
        w_obs = np.einsum("nki,nkj->nij", jaw, jp)  # (n, 3 angle, 3 point)
        ga = np.einsum("nki,nk->ni", jaw, res)
        gp = np.einsum("nki,nk->ni", jpw, res)
        v = np.zeros((nt, 3, 3))
        np.add.at(v, tid, v_obs)
        g_p = np.zeros((nt, 3))
        np.add.at(g_p, tid, gp)
        if gu is not None:
            g_p += gu * problem.prior_residual(params)
        u = np.zeros((nf, 3, 3))
        g_a = np.zeros((nf, 3))
        fsel = cam >= 0
        np.add.at(u, cam[fsel], u_obs[fsel])
        np.add.at(g_a, cam[fsel], ga[fsel])
        while True:
            vd = v + lam * np.einsum("nii->ni", v)[:, :, None] * np.eye(3) + 1e-12 * np.eye(3)
            v_inv = np.linalg.inv(vd)
            ud = u + lam * np.einsum("nii->ni", u)[:, :, None] * np.eye(3)
            s_mat = np.zeros((3 * nf, 3 * nf))
            for m in range(nf):
                s_mat[3 * m : 3 * m + 3, 3 * m : 3 * m + 3] = ud[m]
            y_obs = np.einsum("nij,njk->nik", w_obs, v_inv[tid])  # W V^-1 (n, 3, 3)
            blocks = np.einsum("nij,nkj->nik", y_obs[pair_i], w_obs[pair_j])
            idx_r = 3 * cam[pair_i][:, None, None] + np.arange(3)[None, :, None]
            idx_c = 3 * cam[pair_j][:, None, None] + np.arange(3)[None, None, :]
            flat = np.broadcast_to(idx_r * 3 * nf + idx_c, blocks.shape).ravel()
            s_mat -= np.bincount(flat, weights=blocks.ravel(), minlength=9 * nf * nf).reshape(3 * nf, 3 * nf)
            b = g_a.ravel().copy()
            vg = np.einsum("nij,nj->ni", v_inv, g_p)  # V^-1 g_p per track
            yb = np.einsum("nij,nj->ni", w_obs, vg[tid])
            b_sub = np.zeros((nf, 3))
            np.add.at(b_sub, cam[fsel], yb[fsel])
            b -= b_sub.ravel()
            if gu is not None:
                # (V + u u^T)^-1 = V^-1 - z z^T / beta with z = V^-1 u, beta = 1 + u^T z
                z = np.einsum("nij,nj->ni", v_inv, gu)
                beta = 1.0 + float(np.sum(gu * z))
                wz = np.zeros((nf, 3))
                np.add.at(wz, cam[fsel], np.einsum("nij,nj->ni", w_obs[fsel], z[tid[fsel]]))
                wz = wz.ravel()
                s_mat += np.outer(wz, wz) / beta
                b += wz * (float(np.sum(z * g_p)) / beta)
            try:
                da = -np.linalg.solve(s_mat, b) if nf else np.zeros(0)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # back-substitution: dp_k = -V_k^-1 (g_p_k + sum_i W_i^T da_cam(i))
            wt_da = np.zeros((res.shape[0], 3))
            wt_da[fsel] = np.einsum("nij,ni->nj", w_obs[fsel], da.reshape(-1, 3)[cam[fsel]])
            acc = g_p.copy()
            np.add.at(acc, tid, wt_da)
            dp = -np.einsum("nij,nj->ni", v_inv, acc)
            if gu is not None:
                dp += z * (float(np.sum(z * acc)) / beta)
            step = np.concatenate([da, dp.ravel()])
            new_params = params + step
            new_res = problem.residuals(new_params).reshape(-1, 2)
            new_cost = (_robust_cost(np.hypot(new_res[:, 0], new_res[:, 1]), loss, f_scale_px)
                        + 0.5 * problem.prior_residual(new_params) ** 2)
            if new_cost <= cost:
                break
            lam *= 4.0
            if lam > 1e12:
                log.debug("solve_schur: damping exhausted at iteration %d", it)
                return params, converged
        rel = (cost - new_cost) / max(cost, 1e-300)
        params, res, cost = new_params, new_res, new_cost
        lam = max(lam / 3.0, 1e-9)
        log.info("solve_schur: iteration %d cost %.6g (rel. decrease %.2e, damping %.1e)", it, cost, rel, lam)
        tiny_step = (da.size == 0 or np.max(np.abs(da)) < 1e-11) and np.max(np.abs(dp)) < 1e-5
        if rel < rtol or tiny_step:  # relative cost decrease, or steps below 1e-11 rad and 10 um
            converged = True
            break
    return params, converged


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
    """Per-date report of the bundle adjustment (JSON-able with :meth:`to_dict`).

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
        return _nan_to_none(d)


def _nan_to_none(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_nan_to_none(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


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


def adjust_date(
    tracks: Tracks,
    rpcs: list[RPCModel],
    shapes: list[tuple[int, int]],
    scene_ids: list[str] | None = None,
    date: str = "",
    reference: int | str | None = None,
    min_tracks: int = 20,
    loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "soft_l1",
    f_scale_px: float = 1.0,
    outlier_px: float = 2.0,
    max_nfev: int = 50,
    alt_margin_m: float = 50.0,
    fit_tol_px: float = 0.01,
    solver: Literal["schur", "scipy"] = "schur",
    rtol: float = 1e-6,
    gauge_sigma_m: float | None = 30.0,
    acquired: list[str] | None = None,
    max_rms_before_px: float = MAX_RMS_BEFORE_PX,
    max_height_shift_m: float = math.inf,
) -> BundleResult:
    """Bundle-adjust the RPCs of one date and fit refined RPCs; never raises on bad geometry.

    :param tracks: tracks with initial tie points (:func:`stockvol.tracks.initialise_points`).
    :param rpcs: input RPCs, one per scene (``tracks.image_index`` indexes this list).
    :param shapes: ``(height, width)`` of each scene, pixels.
    :param scene_ids: scene identifiers for the report (default ``"0", "1", ...``).
    :param date: date label for the report.
    :param reference: index or identifier of the fixed camera (default: :func:`choose_reference`,
        the one in most tracks).
    :param min_tracks: fewer tracks than this: input RPCs kept, flagged ``too_few_tracks``.
    :param loss: robust loss of :func:`scipy.optimize.least_squares`.
    :param f_scale_px: scale of the robust loss, pixels.
    :param outlier_px: after the first solve, observations with a larger error are rejected, pixels.
    :param max_nfev: maximum iterations (``schur``) or function evaluations (``scipy``) per solve.
    :param alt_margin_m: margin added to the tie points' height range for the refined RPCs' volume, m.
    :param fit_tol_px: refined RPC fit error above which the scene is flagged, pixels.
    :param solver: ``"schur"`` (:func:`solve_schur`, default: a few exact reduced-camera-system
        iterations) or ``"scipy"`` (:func:`solve`: ``scipy.optimize.least_squares``, TRF + LSMR with
        the sparse Jacobian; same minimum, but hundreds of evaluations on SkySat-size dates).
    :param rtol: ``schur`` stops when the relative cost decrease falls below this.
    :param gauge_sigma_m: standard deviation, metres, of the weak prior keeping the tie points'
        mean depth along the reference camera's rays at their initial triangulation with the
        input RPCs (:func:`gauge_prior`; the input RPCs' geolocation accuracy).  ``None``: no
        prior (the cloud may then slide along those rays).
    :param acquired: ISO acquisition time per scene (breaks ties of the reference choice).
    :param max_rms_before_px: :func:`sanity_flags` threshold, pixels.
    :param max_height_shift_m: :func:`sanity_flags` threshold, metres.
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

    # Reference and the connected component of scenes that can be adjusted with it.
    per_track = tracks.tracks_per_image()
    if reference is None:
        ref = choose_reference(per_track, scene_ids, acquired)
    else:
        if isinstance(reference, str) and reference not in scene_ids:
            raise ValueError(f"date {date}: reference scene {reference!r} is not one of the date's scenes")
        ref = scene_ids.index(reference) if isinstance(reference, str) else int(reference)
    comp = _scene_components(tracks)
    linked = (comp == comp[ref]) & (per_track > 0)
    scene_flags: dict[int, list[str]] = {m: [FLAG_UNLINKED] for m in range(n_scenes) if not linked[m]}
    for m in scene_flags:
        log.warning("date %s: scene %s is not linked to the reference by any track, RPC kept", date, scene_ids[m])
    tracks = tracks.subset_observations(linked[tracks.image_index])
    if tracks.n_tracks < min_tracks:
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_TOO_FEW_TRACKS], t0, scene_flags)

    free_cam = np.full(n_scenes, -1, dtype=np.int64)
    free_ids = [m for m in range(n_scenes) if linked[m] and m != ref]
    free_cam[free_ids] = np.arange(len(free_ids))

    def make_problem(tr: Tracks, xyz0: NDArrayf, anchor: NDArrayf) -> _Problem:
        gu, r0 = (None, 0.0) if gauge_sigma_m is None else gauge_prior(xyz0, anchor, centers[ref], gauge_sigma_m)
        return _Problem(rpcs, centers, free_cam, tr.image_index, tr.track_id,
                        np.stack([tr.col, tr.row], axis=1), xyz0, len(free_ids), gu, r0)  # fmt: skip

    prob = make_problem(tracks, tracks.xyz_ecef, tracks.xyz_ecef)
    p0 = np.zeros(3 * len(free_ids) + 3 * tracks.n_tracks)
    err0_all = _obs_errors_px(prob, p0)
    def run_solver(pr: _Problem, x0: NDArrayf) -> tuple[NDArrayf, bool]:
        if solver == "schur":
            return solve_schur(pr, x0, loss, f_scale_px, max_nfev, rtol)
        return solve(pr, x0, loss, f_scale_px, max_nfev)

    p1, _ = run_solver(prob, p0)
    err1 = _obs_errors_px(prob, p1)
    inlier = err1 <= outlier_px
    n_out = int((~inlier).sum())
    angles1, xyz1 = prob.unpack(p1)
    # Second solve on the inliers, from the first solution.
    tr2 = tracks.with_points(xyz1).subset_observations(inlier)
    lost = [m for m in free_ids + [ref] if not np.any(tr2.image_index == m)]
    if tr2.n_tracks < min_tracks or lost:
        return _kept(date, scene_ids, rpcs, centers, tracks, [FLAG_TOO_MANY_OUTLIERS], t0, scene_flags, err0_all)
    anchor2 = tracks.subset_observations(inlier).xyz_ecef
    prob2 = make_problem(tr2, tr2.xyz_ecef, anchor2)
    p2_0 = np.concatenate([p1[: 3 * len(free_ids)], np.zeros(3 * tr2.n_tracks)])
    p2, converged = run_solver(prob2, p2_0)
    angles, xyz = prob2.unpack(p2)
    err_after = _obs_errors_px(prob2, p2)
    # "Before" on the same observations: input RPCs (identity rotations), initial tie points.
    keep_obs = inlier & (np.bincount(tracks.track_id[inlier], minlength=tracks.n_tracks)[tracks.track_id] >= 2)
    err_before = err0_all[keep_obs]
    rms_b, rms_a = _stats(err_before)[0], _stats(err_after)[0]
    flags: list[str] = []
    if not converged:
        flags.append(FLAG_NOT_CONVERGED)
    if not rms_a < rms_b:
        return _kept(date, scene_ids, rpcs, centers, tr2, flags + [FLAG_WORSE], t0, scene_flags, err0_all[keep_obs])

    tie_alt = geo.ecef_to_lonlatalt(xyz[:, 0], xyz[:, 1], xyz[:, 2])[2]
    alt_range = (float(np.min(tie_alt) - alt_margin_m), float(np.max(tie_alt) + alt_margin_m))
    out_rpcs, cams = list(rpcs), []
    rotations = np.tile(np.eye(3), (n_scenes, 1, 1))
    for m, sid in enumerate(scene_ids):
        sel_b = tr2.image_index == m
        rb, mb = _stats(err_before[sel_b])
        ra, ma = _stats(err_after[sel_b])
        fl = list(scene_flags.get(m, []))
        fit_err, adjusted = 0.0, False
        if m == ref:
            fl.append(FLAG_REFERENCE)
        elif linked[m]:
            rotations[m] = camera.euler_to_matrix(*angles[m])
            refined, fit_err = refine_rpc(rpcs[m], rotations[m], centers[m], shapes[m], alt_range)
            out_rpcs[m], adjusted = refined, True
            if fit_err > fit_tol_px:
                fl.append(FLAG_FIT_ERROR)
                log.warning("date %s: scene %s refined RPC fit error %.3g px", date, sid, fit_err)
        cams.append(CameraReport(sid, int(sel_b.sum()), rb, mb, ra, ma, tuple(float(a * 1e6) for a in angles[m]),
                                 float(fit_err), adjusted, tuple(fl)))  # fmt: skip
    ray = anchor2 - centers[ref]
    slide_m = float(np.mean(np.einsum("ni,ni->n", xyz - anchor2, ray / np.linalg.norm(ray, axis=1, keepdims=True))))
    height_shift_m = float(np.median(tie_alt - geo.ecef_to_lonlatalt(*anchor2.T)[2]))
    flags += sanity_flags(rms_b, height_shift_m, max_rms_before_px, max_height_shift_m)
    for f in flags:
        log.warning("date %s: %s (RMS before %.1f px, height shift %.1f m)", date, f, rms_b, height_shift_m)
    report = BundleReport(date, n_scenes, tr2.n_tracks, tr2.n_obs, n_out, scene_ids[ref], rms_b, rms_a,
                          time.perf_counter() - t0, tuple(cams), tuple(flags), slide_m, height_shift_m)  # fmt: skip
    log.info("date %s: %d scenes, %d tracks, %d obs, %d outliers, RMS %.3f -> %.3f px, tie points slid %.2f m "
             "along the reference rays, height shift %.2f m (%.1f s)", date, n_scenes, tr2.n_tracks, tr2.n_obs,
             n_out, rms_b, rms_a, slide_m, height_shift_m, report.time_s)  # fmt: skip
    return BundleResult(out_rpcs, angles, centers, tr2.with_points(xyz), report, rotations)


def choose_reference(per_track: NDArrayi, scene_ids: list[str], acquired: list[str] | None = None) -> int:
    """The fixed camera, chosen from the data: most tracks; ties by acquisition time, then scene id.

    File names or their sort order never decide it (unless everything else ties).

    >>> choose_reference(np.array([5, 7, 7]), ["c", "b", "a"], ["t2", "t1", "t1"])
    2
    """
    times = list(acquired) if acquired is not None else [""] * len(scene_ids)
    return min(range(len(scene_ids)), key=lambda m: (-int(per_track[m]), times[m], scene_ids[m]))


def sanity_flags(rms_before_px: float, height_shift_m: float, max_rms_before_px: float = MAX_RMS_BEFORE_PX,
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
                       max_rms_before_px: float = MAX_RMS_BEFORE_PX) -> tuple[int | None, list[float]]:  # fmt: skip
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
    bad, rms = inconsistent_scene(tracks, rpcs, alt_range, kw.get("max_rms_before_px", MAX_RMS_BEFORE_PX))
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
