"""Frame (pinhole) cameras in ECEF, their fit to an RPC (normalised DLT), rotations, and rays.

A :class:`PinholeCamera` maps ECEF points ``X`` (metres, shape ``(..., 3)``) to ``(col, row)``
pixels (top-left-corner convention, as :mod:`stockvol.rpc`) by ``x ~ K R (X - C)``.
Internally the camera keeps a local origin ``origin_ecef`` (near the scene) and works with
``X - origin`` so that the 3x4 matrix stays well conditioned.

The bundle adjustment corrects an RPC ``P`` by a rotation ``R_m`` about the camera centre
``C_m`` (paper eq. 1): ``x = P(R_m (X - C_m) + C_m)``; :func:`euler_to_matrix` is eq. 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.rpc import RPCModel


def axis_rotations(phi: float, theta: float, alpha: float) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """The three factors ``Rx(phi), Ry(theta), Rz(alpha)`` of paper eq. 2, each ``(3, 3)``."""
    cp, sp = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    return rx, ry, rz


def euler_to_matrix(phi: float, theta: float, alpha: float) -> NDArrayf:
    """Rotation ``R = Rx(phi) Ry(theta) Rz(alpha)`` (paper eq. 2), angles in radians.

    >>> np.allclose(euler_to_matrix(0.0, 0.0, 0.0), np.eye(3))
    True
    """
    rx, ry, rz = axis_rotations(phi, theta, alpha)
    return rx @ ry @ rz


def matrix_to_euler(rot: NDArrayf) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_matrix` (``|theta| < pi/2``), radians."""
    theta = float(np.arcsin(np.clip(rot[0, 2], -1.0, 1.0)))
    phi = float(np.arctan2(-rot[1, 2], rot[2, 2]))
    alpha = float(np.arctan2(-rot[0, 1], rot[0, 0]))
    return phi, theta, alpha


@dataclass(frozen=True)
class PinholeCamera:
    """``x ~ K R (X - C)`` with ``X`` in ECEF metres.

    :ivar K: ``(3, 3)`` calibration, pixels (top-left-corner convention for the principal point).
    :ivar R: ``(3, 3)`` world(ECEF)-to-camera rotation.
    :ivar center_ecef: ``(3,)`` camera centre, ECEF metres.
    """

    K: NDArrayf
    R: NDArrayf
    center_ecef: NDArrayf

    def projection_matrix(self, origin_ecef: NDArrayf) -> NDArrayf:
        """``(3, 4)`` matrix acting on ``[X - origin_ecef, 1]``."""
        c_local = np.asarray(self.center_ecef) - np.asarray(origin_ecef)
        return self.K @ np.hstack([self.R, -(self.R @ c_local)[:, None]])

    def project_ecef(self, xyz_ecef: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Project ECEF points ``(..., 3)`` to ``(col, row)`` pixels."""
        d = (np.asarray(xyz_ecef, dtype=np.float64) - self.center_ecef) @ self.R.T @ self.K.T
        return d[..., 0] / d[..., 2], d[..., 1] / d[..., 2]

    def project(self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Project WGS84 ``lon, lat`` (degrees), ``alt`` (m) to ``(col, row)`` pixels."""
        x, y, z = geo.lonlatalt_to_ecef(lon, lat, alt)
        return self.project_ecef(np.stack(np.broadcast_arrays(x, y, z), axis=-1))

    def ray_directions(self, col: NDArrayf, row: NDArrayf) -> NDArrayf:
        """Unit ECEF directions ``(..., 3)`` of the rays through pixels ``(col, row)``."""
        pix = np.stack(np.broadcast_arrays(np.asarray(col, float), np.asarray(row, float), np.ones(1)), axis=-1)
        d = pix @ np.linalg.inv(self.K).T @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def rotated_about_center(self, rot: NDArrayf) -> PinholeCamera:
        """The camera seeing ``X`` where this one saw ``rot (X - C) + C``: ``R' = R rot``."""
        return PinholeCamera(self.K, self.R @ rot, self.center_ecef)


def fit_projective(xyz_local: NDArrayf, col: NDArrayf, row: NDArrayf) -> NDArrayf:
    """Normalised DLT (Hartley & Zisserman alg. 7.1) from ``n >= 6`` correspondences.

    :param xyz_local: ``(n, 3)`` points, metres, in a local frame (ECEF minus an origin).
    :param col: ``(n,)`` pixel columns.
    :param row: ``(n,)`` pixel rows.
    :returns: ``(3, 4)`` camera matrix with ``||P|| = 1`` and ``P[2, :3] . d > 0`` for points in front.
    """
    xyz = np.asarray(xyz_local, dtype=np.float64)
    uv = np.stack([col, row], axis=-1).astype(np.float64)
    mx, my = xyz.mean(0), uv.mean(0)
    sx = np.sqrt(3) / np.mean(np.linalg.norm(xyz - mx, axis=1))
    su = np.sqrt(2) / np.mean(np.linalg.norm(uv - my, axis=1))
    tx = np.diag([sx, sx, sx, 1.0])
    tx[:3, 3] = -sx * mx
    tu = np.diag([su, su, 1.0])
    tu[:2, 2] = -su * my
    xn = (xyz - mx) * sx
    un = (uv - my) * su
    n = len(xn)
    xh = np.hstack([xn, np.ones((n, 1))])
    a = np.zeros((2 * n, 12))
    a[0::2, 0:4] = xh
    a[0::2, 8:12] = -un[:, :1] * xh
    a[1::2, 4:8] = xh
    a[1::2, 8:12] = -un[:, 1:] * xh
    _, _, vt = np.linalg.svd(a, full_matrices=False)
    pn = vt[-1].reshape(3, 4)
    p = np.linalg.inv(tu) @ pn @ tx
    return p / np.linalg.norm(p)


def decompose_projective(p: NDArrayf, origin_ecef: NDArrayf) -> PinholeCamera:
    """Split a ``(3, 4)`` matrix acting on ``X - origin_ecef`` into ``K``, ``R`` and ``C`` (ECEF).

    ``K`` has a positive diagonal and ``K[2, 2] = 1``; ``R`` is a proper rotation.
    """
    m = p[:, :3]
    center_local = -np.linalg.solve(m, p[:, 3])
    k, r = scipy.linalg.rq(m)
    signs = np.diag(np.sign(np.diag(k)))
    k, r = k @ signs, signs @ r
    if np.linalg.det(r) < 0:
        r = -r
    k = k / k[2, 2]
    return PinholeCamera(k, r, center_local + np.asarray(origin_ecef, dtype=np.float64))


@dataclass(frozen=True)
class ProjectiveApprox:
    """A pinhole approximation of an RPC and how well it fits.

    :ivar camera: the DLT camera (``K``, ``R`` and its centre, ECEF).
    :ivar origin_ecef: local origin used for the fit, ECEF metres.
    :ivar rms_px: RMS reprojection residual of the DLT on the fitting grid, pixels.
    :ivar max_px: maximum residual of the DLT on the fitting grid, pixels.
    :ivar center_ecef: the perspective centre, ECEF metres: the least-squares meeting point of
        the RPC's viewing rays over the image.  For a frame camera (SkySat) it equals the DLT
        centre to centimetres; for a pushbroom (Pléiades) the DLT centre is ill-posed (its rays
        do not meet along track) and this one stays near the orbit.  The bundle adjustment
        rotates about it.
    :ivar center_ray_rms_m: RMS distance of the rays to ``center_ecef``, metres.
    """

    camera: PinholeCamera
    origin_ecef: NDArrayf
    rms_px: float
    max_px: float
    center_ecef: NDArrayf
    center_ray_rms_m: float

    @property
    def center_alt_m(self) -> float:
        """Altitude of the perspective centre above the ellipsoid, metres."""
        return float(geo.ecef_to_lonlatalt(*self.center_ecef)[2])


def rpc_grid(
    rpc: RPCModel, width: int, height: int, alt_range: tuple[float, float], n_xy: int = 11, n_alt: int = 5
) -> tuple[NDArrayf, NDArrayf, NDArrayf, NDArrayf, NDArrayf]:
    """A 3-D grid of RPC correspondences over an image and a height range.

    :returns: ``lon, lat, alt, col, row`` flat arrays (degrees, metres, pixels).
    """
    c, r, a = np.meshgrid(
        np.linspace(0, width, n_xy), np.linspace(0, height, n_xy), np.linspace(*alt_range, n_alt), indexing="ij"
    )
    c, r, a = c.ravel(), r.ravel(), a.ravel()
    lon, lat = rpc.localization(c, r, a)
    return lon, lat, a, c, r


def approximate_rpc(
    rpc: RPCModel, width: int, height: int, alt_range: tuple[float, float] | None = None
) -> ProjectiveApprox:
    """Fit a projective camera to an RPC on a 3-D grid around its footprint (normalised DLT).

    :param width: image width, pixels (columns).
    :param height: image height, pixels (rows).
    :param alt_range: ``(min, max)`` heights of the grid, metres; default the RPC's offset ± half
        its height scale, clipped to ± 500 m (a local ground volume: the projective model is an
        approximation that holds locally).
    """
    if alt_range is None:
        half = min(rpc.alt_scale / 2.0, 500.0)
        alt_range = (rpc.alt_off - half, rpc.alt_off + half)
    lon, lat, alt, col, row = rpc_grid(rpc, width, height, alt_range)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, alt), axis=-1)
    origin = xyz.mean(axis=0)
    p = fit_projective(xyz - origin, col, row)
    cam = decompose_projective(p, origin)
    c_fit, r_fit = cam.project_ecef(xyz)
    err = np.hypot(c_fit - col, r_fit - row)
    cg, rg = np.meshgrid(np.linspace(0, width, 11), np.linspace(0, height, 11))
    p0, p1 = rpc_rays_ecef(rpc, cg.ravel(), rg.ravel(), alt_range)
    center, ray_rms = intersect_rays(p0[None], (p1 - p0)[None])
    return ProjectiveApprox(
        cam, origin, float(np.sqrt(np.mean(err**2))), float(np.max(err)), center[0], float(ray_rms[0])
    )


def rpc_rays_ecef(
    rpc: RPCModel, col: NDArrayf, row: NDArrayf, alt_range: tuple[float, float]
) -> tuple[NDArrayf, NDArrayf]:
    """The rays of an RPC through ``(col, row)``: points at the two heights of ``alt_range``.

    :returns: ``(p0, p1)`` ECEF points ``(..., 3)`` at ``alt_range[0]`` and ``alt_range[1]``.
    """
    out = []
    for alt in alt_range:
        lon, lat = rpc.localization(col, row, np.full(np.shape(col), alt, dtype=np.float64))
        out.append(np.stack(geo.lonlatalt_to_ecef(lon, lat, np.full(np.shape(lon), alt)), axis=-1))
    return out[0], out[1]


def intersect_rays(points: NDArrayf, directions: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
    """Least-squares intersection of ``m`` rays, for ``n`` independent points at once.

    With two rays the point is the middle of their common perpendicular (closed form, no 3 x 3
    solves: the stereo stage intersects millions of pixel pairs); with more, the normal equations
    of the sum of squared distances are solved point by point.

    :param points: ``(n, m, 3)`` a point on each ray (any Cartesian frame, e.g. ECEF metres).
    :param directions: ``(n, m, 3)`` ray directions (need not be unit).
    :returns: ``(xyz, dist)``: ``(n, 3)`` the point minimising the sum of squared distances to the
        rays, and ``(n,)`` the RMS distance from it to the rays, metres.

    >>> xyz, dist = intersect_rays(np.array([[[0.0, 0, 0], [0, 2, 1]]]), np.array([[[1.0, 0, 0], [0, 0, 1]]]))
    >>> xyz.round(6).tolist(), dist.round(6).tolist()
    ([[0.0, 1.0, 0.0]], [1.0])
    """
    if points.shape[1] == 2:
        return _intersect_two(points[:, 0], directions[:, 0], points[:, 1], directions[:, 1])
    d = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    proj = np.eye(3) - d[..., :, None] * d[..., None, :]  # (n, m, 3, 3)
    a = proj.sum(axis=1)
    b = np.einsum("nmij,nmj->ni", proj, points)
    xyz = np.linalg.solve(a, b[..., None])[..., 0]
    resid = np.einsum("nmij,nmj->nmi", proj, xyz[:, None, :] - points)
    dist = np.sqrt(np.mean(np.sum(resid**2, axis=-1), axis=1))
    return xyz, dist


def _intersect_two(p_a: NDArrayf, d_a: NDArrayf, p_b: NDArrayf, d_b: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
    """Two rays per point: the middle of the common perpendicular and half the rays' distance."""

    def dot(u: NDArrayf, v: NDArrayf) -> NDArrayf:
        return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1] + u[:, 2] * v[:, 2]

    w = p_a - p_b
    a, b, c, d, e = dot(d_a, d_a), dot(d_a, d_b), dot(d_b, d_b), dot(d_a, w), dot(d_b, w)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * e - c * d) / den
        t = (a * e - b * d) / den
    qa = p_a + s[:, None] * d_a
    qb = p_b + t[:, None] * d_b
    diff = qa - qb
    return 0.5 * (qa + qb), 0.5 * np.sqrt(dot(diff, diff))


def triangulate_rpc(
    rpcs: list[RPCModel], cols: NDArrayf, rows: NDArrayf, alt_range: tuple[float, float]
) -> tuple[NDArrayf, NDArrayf]:
    """Triangulate ``n`` points each seen in ``m`` RPC images by intersecting the RPC rays.

    :param rpcs: ``m`` RPC models.
    :param cols: ``(n, m)`` columns, pixels.
    :param rows: ``(n, m)`` rows, pixels.
    :param alt_range: heights (m) at which the rays are sampled; should bracket the scene.
    :returns: ``(xyz_ecef (n, 3), dist_m (n,))`` the points and their RMS ray distance.
    """
    p_all, d_all = [], []
    for j, rpc in enumerate(rpcs):
        p0, p1 = rpc_rays_ecef(rpc, cols[:, j], rows[:, j], alt_range)
        p_all.append(p0)
        d_all.append(p1 - p0)
    return intersect_rays(np.stack(p_all, axis=1), np.stack(d_all, axis=1))
