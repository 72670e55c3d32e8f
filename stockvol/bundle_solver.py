"""The least-squares problem of the date-wise bundle adjustment and its two solvers (paper eq. 1).

:class:`_Problem` holds the observations, the cameras' rotation centres and the gauge prior;
its parameters are the free cameras' Euler angles (radians) followed by the tie points' offsets
(metres, ECEF axes) from their initial triangulation.  :func:`solve_schur` (Levenberg-Marquardt
on the reduced camera system) is the default, :func:`solve` the same problem through
``scipy.optimize.least_squares``.  :mod:`stockvol.bundle` builds the problem and reports.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

from stockvol import camera, geo
from stockvol._typing import NDArrayf, NDArrayi
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)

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


@dataclass(frozen=True)
class _Evaluation:
    """The model at one parameter vector (:meth:`_Problem.evaluate`), kept for its Jacobian blocks there.

    Levenberg-Marquardt takes its normal equations at the last accepted step, whose residuals it has just
    computed: the rotated points, their geodetic coordinates and the RPC monomials serve both.
    """

    params: NDArrayf  # (3 n_free + 3 n_tracks,)
    angles: NDArrayf  # (M, 3) radians
    rots: NDArrayf  # (M, 3, 3) the cameras' rotations
    d: NDArrayf  # (n_obs, 3) X_k - C_m, ECEF metres
    lonlatalt: tuple[NDArrayf, NDArrayf, NDArrayf]  # (n_obs,) each: geodetic Y (degrees, metres)
    monomials: tuple[NDArrayf | None, ...]  # per camera: RPC monomials (20, its n_obs) of its observations, or None
    res: NDArrayf  # (n_obs, 2) projection - observation, pixels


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
    #: per camera, the indices of its observations (increasing): ``flatnonzero(image_index == m)``
    obs_of_camera: tuple[NDArrayi, ...] = field(init=False, repr=False, compare=False)
    centers_obs: NDArrayf = field(init=False, repr=False, compare=False)  # (n_obs, 3) centre of each obs' camera
    #: the last :meth:`evaluate` (at most one): the solver starts where its caller measured the errors before,
    #: and the caller measures the errors after where the solver ended
    _last: list[_Evaluation] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index = np.asarray(self.image_index)
        object.__setattr__(self, "obs_of_camera", tuple(np.flatnonzero(index == m) for m in range(len(self.rpcs))))
        object.__setattr__(self, "centers_obs", self.centers[index])
        object.__setattr__(self, "_last", [])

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

    def rotated_points(self, rots: NDArrayf, xyz: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Per observation: ``Y = R_m (X_k - C_m) + C_m`` and ``X_k - C_m`` (both ``(n_obs, 3)``).

        :param rots: ``(M, 3, 3)`` the cameras' rotations. :param xyz: ``(n_tracks, 3)`` tie points, ECEF metres.
        """
        d = xyz[self.track_id] - self.centers_obs
        y = np.einsum("nij,nj->ni", rots[self.image_index], d) + self.centers_obs
        return y, d

    def evaluate(self, params: NDArrayf) -> _Evaluation:
        """The residuals at ``params`` with what :meth:`blocks` needs of the same point.

        Evaluated again only when ``params`` differ (in any bit) from the last call's.
        """
        if self._last and self._last[0].params.tobytes() == np.asarray(params).tobytes():
            return self._last[0]
        ev = self._evaluate(np.array(params, dtype=np.float64))  # a copy: the caller may change its array
        self._last[:] = [ev]
        return ev

    def _evaluate(self, params: NDArrayf) -> _Evaluation:
        angles, xyz = self.unpack(params)
        rots = np.stack([camera.euler_to_matrix(*a) for a in angles])
        y, d = self.rotated_points(rots, xyz)
        lon, lat, alt = geo.ecef_to_lonlatalt(y[:, 0], y[:, 1], y[:, 2])
        proj = np.empty((y.shape[0], 2))
        monos: list[NDArrayf | None] = []
        for rpc, sel in zip(self.rpcs, self.obs_of_camera):
            mono = None
            if sel.size:
                lon_m, lat_m, alt_m = lon[sel], lat[sel], alt[sel]
                mono = rpc.monomials(lon_m, lat_m, alt_m)
                proj[sel, 0], proj[sel, 1] = rpc.projection(lon_m, lat_m, alt_m, mono)
            monos.append(mono)
        return _Evaluation(params, angles, rots, d, (lon, lat, alt), tuple(monos), proj - self.obs)

    def residuals(self, params: NDArrayf) -> NDArrayf:
        """``(2 n_obs,)`` reprojection errors ``(col, row)`` per observation, pixels."""
        return self.evaluate(params).res.ravel().copy()  # the kept evaluation stays as it was

    def project_partials(self, ev: _Evaluation) -> NDArrayf:
        """``(n_obs, 2, 3)`` analytic ``d(col, row) / dY`` (pixels per metre) at the rotated ECEF points of ``ev``.

        The chain rule through the geodetic coordinates: each RPC's polynomial partials
        (:meth:`~stockvol.rpc.RPCModel.projection_partials`, per degree and metre) times the closed-form
        partials of the ECEF -> geodetic conversion (:func:`~stockvol.geo.lonlatalt_partials`).
        """
        lon, lat, alt = ev.lonlatalt
        j_geo = geo.lonlatalt_partials(lon, lat, alt)
        j_rpc = np.empty((lon.shape[0], 2, 3))
        for rpc, sel, mono in zip(self.rpcs, self.obs_of_camera, ev.monomials):
            if mono is not None:
                j_rpc[sel] = rpc.projection_partials(lon[sel], lat[sel], alt[sel], mono)[2]
        return np.matmul(j_rpc, j_geo)

    def blocks(self, ev: _Evaluation) -> tuple[NDArrayf, NDArrayf]:
        """Per-observation Jacobian blocks at the point of ``ev``: ``(j_angle, j_point)``, each ``(n_obs, 2, 3)``.

        ``j_angle`` is zero for observations of fixed cameras.  ``d(col,row)/dY`` is analytic
        (:meth:`project_partials`).
        """
        jy = self.project_partials(ev)
        j_point, j_ang = np.empty(jy.shape), np.zeros(jy.shape)
        for m, om in enumerate(self.obs_of_camera):
            if not om.size:
                continue
            jy_m, rot = jy[om], ev.rots[m]
            # dY/dX = R_m, dY/dangle_c = dR_m/dangle_c (X - C_m), column by column on the camera's observations
            # (long 1-D products instead of einsums with 3-long inner loops; the sums in einsum's order, so
            # the same bits: left to right for "nkj,nji->nki", (term 0 + term 2) + term 1 for its contiguous
            # "nkj,nj->nk")
            block = np.empty(jy_m.shape)
            for k in range(2):
                for i in range(3):
                    block[:, k, i] = jy_m[:, k, 0] * rot[0, i] + jy_m[:, k, 1] * rot[1, i] + jy_m[:, k, 2] * rot[2, i]
            j_point[om] = block
            if self.free_cam[m] < 0:
                continue
            d_m = ev.d[om]
            for c, deriv in enumerate(_euler_derivatives(*ev.angles[m])):
                t = d_m @ deriv.T
                for k in range(2):
                    block[:, k, c] = (jy_m[:, k, 0] * t[:, 0] + jy_m[:, k, 2] * t[:, 2]) + jy_m[:, k, 1] * t[:, 1]
            j_ang[om] = block
        return j_ang, j_point

    def jacobian(self, params: NDArrayf) -> scipy.sparse.csr_matrix:
        """Sparse ``(2 n_obs, 3 n_free + 3 n_tracks)`` Jacobian of :meth:`residuals`."""
        j_ang, j_point = self.blocks(self.evaluate(params))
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
    delivered RPCs, ``s ~ N(0, sigma_m^2)``.  The data do not observe ``s``: on a SkySat date (8 scenes,
    13 k tracks) the reprojection RMS is 0.1839 px whether the prior lets the cloud slide by 6.3 m
    (``sigma_m`` = 30 m, the RPCs' geolocation error) or by 8 mm (1 m), so a loose prior leaves the
    datum to the keypoint noise; ``sigma_m`` of a metre or less pins it.  Its whitened residual
    ``r = s / sigma_m`` enters the cost as ``r^2 / 2``, beside the reprojection errors in pixels
    (unit weight: one sigma of slide costs as much as a 1 px residual).  The prior is linear in the
    points: ``r = r0 + sum_k u_k . (X_k - X0_k)``.

    :param xyz0_ecef: ``(n, 3)`` tie points from which the problem's offsets are counted, ECEF m.
    :param anchor_ecef: ``(n, 3)`` initial triangulation of the same tracks, ECEF metres.
    :param reference_center_ecef: ``(3,)`` centre ``C_ref`` of the reference camera, ECEF metres.
    :param sigma_m: standard deviation of the mean slide, metres.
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
    from scipy.optimize import least_squares  # here: 0.5-0.8 s of imports the default solver does without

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


def _gram_sums(index: NDArrayi, a: NDArrayf, b: NDArrayf, n: int) -> NDArrayf:
    """``(n, 3, 3)`` sums of ``a_r^T b_r`` over the rows ``r`` with the same ``index`` ``(k,)`` in ``0..n-1``.

    ``a, b``: ``(k, 2, 3)`` Jacobian blocks.  Entry by entry: two products of 1-D columns added, then one
    ``np.bincount`` (the rows' order), so the same sums, to the bit, as ``np.einsum("nki,nkj->nij", a, b)``
    accumulated by ``np.add.at``, without the ``(k, 3, 3)`` intermediate (whose 3-long inner loops were slow).

    >>> a = np.arange(12.0).reshape(2, 2, 3)
    >>> _gram_sums(np.array([1, 1]), a, a, 2)[1].tolist()
    [[126.0, 144.0, 162.0], [144.0, 166.0, 188.0], [162.0, 188.0, 214.0]]
    """
    out = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(3):
            out[:, i, j] = np.bincount(index, weights=a[:, 0, i] * b[:, 0, j] + a[:, 1, i] * b[:, 1, j], minlength=n)
    return out


def _dot_sums(index: NDArrayi, a: NDArrayf, r: NDArrayf, n: int) -> NDArrayf:
    """``(n, 3)`` sums of ``a_r^T r_r`` (``a``: ``(k, 2, 3)``, ``r``: ``(k, 2)``) by ``index``, as :func:`_gram_sums`.

    >>> _dot_sums(np.array([0, 0]), np.ones((2, 2, 3)), np.array([[1.0, 2.0], [3.0, 4.0]]), 1).tolist()
    [[10.0, 10.0, 10.0]]
    """
    out = np.empty((n, 3))
    for i in range(3):
        out[:, i] = np.bincount(index, weights=a[:, 0, i] * r[:, 0] + a[:, 1, i] * r[:, 1], minlength=n)
    return out


@dataclass(frozen=True)
class _Normal:
    """The re-weighted normal equations at one iterate, by blocks (:func:`_normal_equations`).

    :ivar u: ``(n_free, 3, 3)`` camera blocks. :ivar v: ``(n_tracks, 3, 3)`` point blocks.
    :ivar w_track: ``(n_tracks, n_free, 3, 3)`` camera-point coupling per track and free camera (zero
        where the camera does not see the track; the sum when it has several of its observations).
    :ivar g_a: ``(n_free, 3)`` camera gradient. :ivar g_p: ``(n_tracks, 3)`` point gradient (with the prior's).
    """

    u: NDArrayf
    v: NDArrayf
    w_track: NDArrayf
    g_a: NDArrayf
    g_p: NDArrayf


def _normal_equations(problem: _Problem, ev: _Evaluation, loss: str, f_scale_px: float) -> _Normal:
    """IRLS normal equations at the point of ``ev`` (:meth:`_Problem.evaluate`)."""
    nf, nt = problem.n_free, problem.n_tracks
    cam = problem.free_cam[problem.image_index]
    tid = problem.track_id
    res = ev.res
    w = _robust_weights(np.hypot(res[:, 0], res[:, 1]), loss, f_scale_px)
    ja, jp = problem.blocks(ev)
    jaw, jpw = ja * w[:, None, None], jp * w[:, None, None]
    v = _gram_sums(tid, jpw, jp, nt)
    g_p = _dot_sums(tid, jpw, res, nt)
    if problem.gauge_u is not None:
        g_p += problem.gauge_u * problem.prior_residual(ev.params)
    fsel = cam >= 0
    cam_f, jaw_f = cam[fsel], jaw[fsel]
    u = _gram_sums(cam_f, jaw_f, ja[fsel], nf)
    g_a = _dot_sums(cam_f, jaw_f, res[fsel], nf)
    w_track = _gram_sums(tid[fsel] * nf + cam_f, jaw_f, jp[fsel], nt * nf).reshape(nt, nf, 3, 3)
    return _Normal(u, v, w_track, g_a, g_p)


def _damped_step(problem: _Problem, ne: _Normal, lam: float) -> tuple[NDArrayf, NDArrayf]:
    """The Levenberg-Marquardt step ``(d_angles (3 n_free,), d_points (n_tracks, 3))`` at damping ``lam``.

    The point blocks are eliminated (Schur complement), the reduced camera system solved, then the
    points back-substituted; the gauge prior's rank-one point term by Sherman-Morrison.  With ``W_k``
    the ``(3 n_free, 3)`` coupling of track ``k`` (:attr:`_Normal.w_track`), the reduced system is
    ``S = U - sum_k W_k V_k^-1 W_k^T`` (one matrix product over the tracks).

    :raises numpy.linalg.LinAlgError: when the reduced system is singular (raise the damping).
    """
    nf, nt = problem.n_free, problem.n_tracks
    gu, g_p = problem.gauge_u, ne.g_p
    w_k = ne.w_track.reshape(nt, 3 * nf, 3)  # rows: camera angles, columns: point coordinates
    vd = ne.v + lam * np.einsum("nii->ni", ne.v)[:, :, None] * np.eye(3) + 1e-12 * np.eye(3)
    v_inv = np.linalg.inv(vd)
    ud = ne.u + lam * np.einsum("nii->ni", ne.u)[:, :, None] * np.eye(3)
    s_mat = np.zeros((3 * nf, 3 * nf))
    for m in range(nf):
        s_mat[3 * m : 3 * m + 3, 3 * m : 3 * m + 3] = ud[m]
    y_k = np.matmul(w_k, v_inv)  # W_k V_k^-1, (n_tracks, 3 n_free, 3)
    s_mat -= np.tensordot(y_k, w_k, axes=([0, 2], [0, 2]))
    vg = np.einsum("nij,nj->ni", v_inv, g_p)  # V^-1 g_p per track
    b = ne.g_a.ravel() - np.einsum("nai,ni->a", w_k, vg)
    if gu is not None:
        # (V + u u^T)^-1 = V^-1 - z z^T / beta with z = V^-1 u, beta = 1 + u^T z
        z = np.einsum("nij,nj->ni", v_inv, gu)
        beta = 1.0 + float(np.sum(gu * z))
        wz = np.einsum("nai,ni->a", w_k, z)
        s_mat += np.outer(wz, wz) / beta
        b += wz * (float(np.sum(z * g_p)) / beta)
    da = -np.linalg.solve(s_mat, b) if nf else np.zeros(0)
    # back-substitution: dp_k = -V_k^-1 (g_p_k + W_k^T da)
    acc = g_p + np.einsum("nai,a->ni", w_k, da)
    dp = -np.einsum("nij,nj->ni", v_inv, acc)
    if gu is not None:
        dp += z * (float(np.sum(z * acc)) / beta)
    return da, dp


def _cost(problem: _Problem, params: NDArrayf, res: NDArrayf, loss: str, f_scale_px: float) -> float:
    """Robust reprojection cost plus the gauge prior's ``r^2 / 2`` (``res``: ``(n_obs, 2)`` pixels)."""
    return _robust_cost(np.hypot(res[:, 0], res[:, 1]), loss, f_scale_px) + 0.5 * problem.prior_residual(params) ** 2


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
    system exactly (:func:`_damped_step`), so it converges in a few iterations even along the
    weakly observed rotation about each boresight (where an iterative sparse solver crawls).  The
    robust loss (one of scipy's, on each observation's error norm) enters by iteratively re-weighted
    least squares (:func:`_normal_equations`).  The gauge prior (:func:`gauge_prior`), which couples
    all the points, is a rank-one term of the point block, inverted by the Sherman-Morrison formula
    (the reduced system gets a rank-one update).  Returns ``(params, converged)``.
    """
    params = params0.copy()
    ev = problem.evaluate(params)
    cost = _cost(problem, params, ev.res, loss, f_scale_px)
    lam, converged = 1e-3, False
    for it in range(max_iter):
        ne = _normal_equations(problem, ev, loss, f_scale_px)
        while True:
            try:
                da, dp = _damped_step(problem, ne, lam)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            new_params = params + np.concatenate([da, dp.ravel()])
            new_ev = problem.evaluate(new_params)
            new_cost = _cost(problem, new_params, new_ev.res, loss, f_scale_px)
            if new_cost <= cost:
                break
            lam *= 4.0
            if lam > 1e12:
                log.debug("solve_schur: damping exhausted at iteration %d", it)
                return params, converged
        rel = (cost - new_cost) / max(cost, 1e-300)
        params, ev, cost = new_params, new_ev, new_cost
        lam = max(lam / 3.0, 1e-9)
        log.info("solve_schur: iteration %d cost %.6g (rel. decrease %.2e, damping %.1e)", it, cost, rel, lam)
        tiny_step = (da.size == 0 or np.max(np.abs(da)) < 1e-11) and np.max(np.abs(dp)) < 1e-5
        if rel < rtol or tiny_step:  # relative cost decrease, or steps below 1e-11 rad and 10 um
            converged = True
            break
    return params, converged
