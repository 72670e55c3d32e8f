"""The SkySat-like sensor: one pass per date, a true pinhole camera per scene, perturbed RPCs.

Camera frame: ``x`` = columns (cross-track), ``y`` = rows (against the flight direction, as in
the real SkySat L1B scenes: rows run backwards along track), ``z`` = boresight towards the
scene's aim point.  ``K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]]`` with ``f = orbit_alt / gsd``
pixels (top-left-corner pixel convention, the principal point at the image centre).

Delivered RPC convention: the RPC of a scene models the camera
``true.rotated_about_center(R_pert)``, i.e. it projects a ground point ``X`` (ECEF) to
``true_cam(R_pert (X - C) + C)`` with ``C`` the true camera centre and
``R_pert = euler_to_matrix(phi, theta, alpha)`` (paper eq. 2, ECEF axes).  The bundle
adjustment's correction rotation about ``C`` (paper eq. 1) that restores the truth is
therefore ``R_pert.T``.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
from dataclasses import dataclass

import numpy as np

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.camera import PinholeCamera, euler_to_matrix, matrix_to_euler
from stockvol.rpc import RPCModel, fit_rpc
from stockvol.simulate.config import SensorConfig

log = logging.getLogger(__name__)

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class Scene:
    """One scene's true and delivered geometry.

    :ivar stem: Planet file stem ``<YYYYMMDD_HHMMSS>_ssc<N>d<M>_<frame>``.
    :ivar acquired: acquisition time (UTC, timezone-aware).
    :ivar camera: the true pinhole camera (ECEF).
    :ivar euler_rad: ``(phi, theta, alpha)`` of the attitude error ``R_pert`` (radians).
    :ivar rpc: the delivered RPC (fitted to the perturbed camera).
    :ivar rpc_true: an RPC fitted the same way to the true camera (truth only).
    :ivar rpc_fit_err_px: max error of ``rpc`` to the perturbed camera, pixels.
    :ivar rpc_true_fit_err_px: same for ``rpc_true`` and the true camera.
    :ivar target_utm: ``(x, y)`` aim point of the boresight on the ground, UTM metres.
    :ivar view_angle_deg: off-nadir angle at the satellite, degrees.
    :ivar incidence_deg: angle between the view ray and the local vertical at the aim point.
    :ivar azimuth_deg: azimuth from the aim point to the satellite, degrees clockwise from north.
    :ivar gsd_m: ground sample distance at the aim point (square root of the pixel area), metres.
    :ivar geolocation_error_m: ground displacement of the aim point by the attitude error, metres.
    """

    stem: str
    acquired: dt.datetime
    camera: PinholeCamera
    euler_rad: tuple[float, float, float]
    rpc: RPCModel
    rpc_true: RPCModel
    rpc_fit_err_px: float
    rpc_true_fit_err_px: float
    target_utm: tuple[float, float]
    view_angle_deg: float
    incidence_deg: float
    azimuth_deg: float
    gsd_m: float
    geolocation_error_m: float
    width: int
    height: int

    @property
    def delivered_camera(self) -> PinholeCamera:
        """The camera the delivered RPC models: ``true_cam(R_pert (X - C) + C)``."""
        return self.camera.rotated_about_center(euler_to_matrix(*self.euler_rad))

    @property
    def R_pert(self) -> NDArrayf:  # noqa: N802 - the paper's symbol
        return euler_to_matrix(*self.euler_rad)


def sun_position(when: dt.datetime, lon: float, lat: float) -> tuple[float, float]:
    """Solar elevation and azimuth (degrees; azimuth clockwise from north), NOAA approximation.

    Accurate to a few tenths of a degree, plenty for shading.

    At the equinox, 45° N on the Greenwich meridian: due south at 45° at solar noon (12:07 UTC, the
    equation of time), setting due west six hours later.

    >>> noon = dt.datetime(2020, 3, 20, 12, 7, tzinfo=dt.timezone.utc)
    >>> [round(v) for v in sun_position(noon, 0.0, 45.0)]
    [45, 180]
    >>> [round(v) for v in sun_position(noon + dt.timedelta(hours=6), 0.0, 45.0)]
    [0, 270]
    """
    when = when.astimezone(dt.timezone.utc)
    doy = when.timetuple().tm_yday
    hour = when.hour + when.minute / 60 + when.second / 3600
    g = 2 * math.pi / 365.0 * (doy - 1 + (hour - 12) / 24)
    eqtime = 229.18 * (0.000075 + 0.001868 * math.cos(g) - 0.032077 * math.sin(g)
                       - 0.014615 * math.cos(2 * g) - 0.040849 * math.sin(2 * g))  # fmt: skip
    decl = (0.006918 - 0.399912 * math.cos(g) + 0.070257 * math.sin(g) - 0.006758 * math.cos(2 * g)
            + 0.000907 * math.sin(2 * g) - 0.002697 * math.cos(3 * g) + 0.00148 * math.sin(3 * g))  # fmt: skip
    tst = hour * 60 + eqtime + 4 * lon
    ha = math.radians(tst / 4 - 180)
    phi = math.radians(lat)
    cos_zen = math.sin(phi) * math.sin(decl) + math.cos(phi) * math.cos(decl) * math.cos(ha)
    zen = math.acos(max(-1.0, min(1.0, cos_zen)))
    az = math.degrees(math.atan2(math.sin(ha), math.cos(ha) * math.sin(phi) - math.tan(decl) * math.cos(phi))) + 180
    return 90.0 - math.degrees(zen), az % 360.0


def look_at_camera(center_ecef: NDArrayf, target_ecef: NDArrayf, flight_ecef: NDArrayf, f_px: float,
                   width: int, height: int) -> PinholeCamera:  # fmt: skip
    """A pinhole camera at ``center_ecef`` aimed at ``target_ecef``; rows run against ``flight_ecef``.

    :returns: ``PinholeCamera(K, R, C)`` projecting the target to the image centre ``(W/2, H/2)``.
    """
    z = target_ecef - center_ecef
    z = z / np.linalg.norm(z)
    y = -(flight_ecef - np.dot(flight_ecef, z) * z)
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    k = np.array([[f_px, 0.0, width / 2.0], [0.0, f_px, height / 2.0], [0.0, 0.0, 1.0]])
    return PinholeCamera(k, np.stack([x, y, z]), np.asarray(center_ecef, dtype=np.float64))


def ray_at_altitude(camera: PinholeCamera, col: NDArrayf, row: NDArrayf, alt_m: float | NDArrayf,
                    n_iter: int = 6) -> NDArrayf:  # fmt: skip
    """ECEF points ``(..., 3)`` where the rays through ``(col, row)`` reach ellipsoidal height ``alt_m``.

    Newton iterations on the distance along the ray (converged to < 1 mm).
    """
    d = camera.ray_directions(col, row)
    c = camera.center_ecef
    lon_c, lat_c, alt_c = geo.ecef_to_lonlatalt(*c)
    up = geo.enu_basis(float(lon_c), float(lat_c))[2]
    s = (float(alt_c) - np.asarray(alt_m)) / np.maximum(-(d @ up), 1e-6)
    for _ in range(n_iter):
        p = c + s[..., None] * d
        lon, lat, alt = geo.ecef_to_lonlatalt(p[..., 0], p[..., 1], p[..., 2])
        lo, la = np.radians(lon), np.radians(lat)
        up_p = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)
        s = s + (alt - alt_m) / np.maximum(-np.sum(d * up_p, axis=-1), 1e-6)
    return c + s[..., None] * d


def footprint_lonlat(camera: PinholeCamera, width: int, height: int, alt_range: tuple[float, float],
                     n: int = 9) -> tuple[NDArrayf, NDArrayf]:  # fmt: skip
    """``lon, lat`` (degrees) of the image border rays at both heights of ``alt_range``."""
    t = np.linspace(0.0, 1.0, n)
    col = np.concatenate([t * width, np.full(n, width), t[::-1] * width, np.zeros(n)])
    row = np.concatenate([np.zeros(n), t * height, np.full(n, height), t[::-1] * height])
    lons, lats = [], []
    for alt in alt_range:
        p = ray_at_altitude(camera, col, row, alt)
        lon, lat, _ = geo.ecef_to_lonlatalt(p[:, 0], p[:, 1], p[:, 2])
        lons.append(lon)
        lats.append(lat)
    return np.concatenate(lons), np.concatenate(lats)


def _random_rotation(los: NDArrayf, range_m: float, err_range_m: tuple[float, float],
                     rng: np.random.Generator) -> NDArrayf:  # fmt: skip
    """A random small rotation moving a point ``range_m`` away along ``los`` by ``U(err_range_m)`` metres.

    Its axis is random perpendicular to the line of sight, plus a roll about the boresight of
    half that size (which rotates the image).
    """
    a = rng.standard_normal(3)
    a -= np.dot(a, los) * los
    a /= np.linalg.norm(a)
    mag = float(rng.uniform(*err_range_m)) / range_m
    w = a * mag + los * float(rng.normal(0.0, 0.5 * mag))
    theta = float(np.linalg.norm(w))
    if theta == 0.0:
        return np.eye(3)
    kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / theta
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


def _scene_angles(camera: PinholeCamera, target_ecef: NDArrayf, lon: float, lat: float) -> tuple[float, float, float]:
    """``(view_angle, incidence, azimuth)`` degrees of a camera aimed at a ground point."""
    to_sat = camera.center_ecef - target_ecef
    to_sat = to_sat / np.linalg.norm(to_sat)
    enu = geo.enu_basis(lon, lat) @ to_sat
    incidence = math.degrees(math.acos(enu[2]))
    azimuth = math.degrees(math.atan2(enu[0], enu[1])) % 360.0
    lon_c, lat_c, _ = geo.ecef_to_lonlatalt(*camera.center_ecef)
    nadir = -geo.enu_basis(float(lon_c), float(lat_c))[2]
    view = math.degrees(math.acos(float(np.dot(nadir, -to_sat))))
    return view, incidence, azimuth


def plan_pass(
    cfg: SensorConfig,
    center_lonlat: tuple[float, float],
    ground_alt_m: float,
    alt_range_m: tuple[float, float],
    acquired: dt.datetime,
    epsg: int,
    rng: np.random.Generator,
) -> list[Scene]:
    """The scenes of one date: cameras along a straight pass, aim points, perturbed RPCs.

    Scene ``k`` is taken at ``t_k = -T/2 + k T / (n - 1)`` seconds from the closest approach
    (``T = pass_duration_s``); the sub-satellite point moves along ``track_azimuth_deg`` at
    ``ground_speed_m_s``, ``cross_track_offset_m`` to the side of the AOI centre.  The
    attitude error of scene ``k`` is ``R_pert = R_rel,k R_bias``: a bias common to the pass
    (moving the ground by ``geolocation_error_m``) and a per-scene part (``relative_error_m``).  Aim points
    cycle through ``ceil(n / 2)`` along-track positions spread over ``target_spread_m``, so that
    scenes ``k`` and ``k + ceil(n/2)`` see the same area from directions a half-pass apart.

    :param center_lonlat: AOI centre, degrees.
    :param alt_range_m: heights (m, ellipsoidal) the RPCs must cover.
    :param acquired: time of the closest approach (UTC).
    :param rng: the date's generator (aim jitter, attitude errors, satellite/detector ids).
    """
    lon0, lat0 = center_lonlat
    enu = geo.enu_basis(lon0, lat0)
    az = math.radians(cfg.track_azimuth_deg)
    along = np.array([math.sin(az), math.cos(az)])  # (east, north)
    cross = np.array([math.cos(az), -math.sin(az)])  # right of track
    flight_ecef = along[0] * enu[0] + along[1] * enu[1]
    n = cfg.n_scenes
    n_rows = math.ceil(n / 2)
    x_c, y_c = geo.lonlat_to_utm(lon0, lat0, epsg)
    sat_id = int(rng.integers(1, 20))
    det_id = int(rng.integers(1, 4))
    f_px = cfg.orbit_alt_m / cfg.gsd_m
    scenes = []
    common: NDArrayf | None = None
    for k in range(n):
        t_s = -cfg.pass_duration_s / 2 + k * cfg.pass_duration_s / max(n - 1, 1)
        when = acquired + dt.timedelta(seconds=t_s)
        # sub-satellite point (local tangent plane offsets -> lon/lat), orbit height above it
        en = cfg.cross_track_offset_m * cross + cfg.ground_speed_m_s * t_s * along
        lat_s = lat0 + math.degrees(en[1] / EARTH_RADIUS_M)
        lon_s = lon0 + math.degrees(en[0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        c_ecef = np.array(geo.lonlatalt_to_ecef(lon_s, lat_s, cfg.orbit_alt_m), dtype=np.float64)
        pos = (k % n_rows) / max(n_rows - 1, 1) - 0.5 if n_rows > 1 else 0.0
        off = pos * cfg.target_spread_m * along + float(rng.uniform(-1, 1)) * cfg.target_jitter_m * cross
        tx, ty = float(x_c + off[0]), float(y_c + off[1])
        tlon, tlat = geo.utm_to_lonlat(tx, ty, epsg)
        t_ecef = np.array(geo.lonlatalt_to_ecef(tlon, tlat, ground_alt_m), dtype=np.float64)
        cam = look_at_camera(c_ecef, t_ecef, flight_ecef, f_px, cfg.width_px, cfg.height_px)
        los = t_ecef - c_ecef
        range_m = float(np.linalg.norm(los))
        if common is None:  # the pass-wide attitude bias (absolute geolocation error)
            common = _random_rotation(los / range_m, range_m, cfg.geolocation_error_m, rng)
        euler = matrix_to_euler(_random_rotation(los / range_m, range_m, cfg.relative_error_m, rng) @ common)
        cam_d = cam.rotated_about_center(euler_to_matrix(*euler))
        lon_f, lat_f = footprint_lonlat(cam, cfg.width_px, cfg.height_px, alt_range_m)
        lon_g, lat_g = footprint_lonlat(cam_d, cfg.width_px, cfg.height_px, alt_range_m)
        lon_all, lat_all = np.concatenate([lon_f, lon_g]), np.concatenate([lat_f, lat_g])
        pad_lon, pad_lat = 0.02 * np.ptp(lon_all), 0.02 * np.ptp(lat_all)
        lon_r = (float(lon_all.min() - pad_lon), float(lon_all.max() + pad_lon))
        lat_r = (float(lat_all.min() - pad_lat), float(lat_all.max() + pad_lat))
        rpc, err = fit_rpc(cam_d.project, lon_r, lat_r, alt_range_m, n_xy=11, n_alt=5)
        rpc_t, err_t = fit_rpc(cam.project, lon_r, lat_r, alt_range_m, n_xy=11, n_alt=5)
        # geolocation error of the aim point: where the delivered model puts the true pixel
        col_t, row_t = cam.project_ecef(t_ecef)
        p_d = ray_at_altitude(cam_d, col_t, row_t, ground_alt_m)
        geo_err = float(np.linalg.norm(p_d - t_ecef))
        view, inc, azi = _scene_angles(cam, t_ecef, float(tlon), float(tlat))
        gsd = cfg.orbit_alt_m / math.cos(math.radians(view)) / f_px / math.sqrt(math.cos(math.radians(inc)))
        stem = f"{when:%Y%m%d_%H%M%S}_ssc{sat_id}d{det_id}_{k + 1:04d}"
        scenes.append(
            Scene(stem, when, cam, euler, rpc, rpc_t, err, err_t, (tx, ty), view, inc, azi, gsd, geo_err,
                  cfg.width_px, cfg.height_px)  # fmt: skip
        )
        log.debug("%s: view %.1f deg, incidence %.1f deg, geolocation error %.1f m, rpc fit %.2g px",
                  stem, view, inc, geo_err, err)  # fmt: skip
    return scenes


@dataclass(frozen=True)
class PairInfo:
    """A pair of scenes of one date and how usable it is for stereo over the AOI."""

    i: int
    j: int
    convergence_deg: float
    overlap_x_m: float  #: extent in UTM x of footprint_i ∩ footprint_j ∩ AOI, metres
    overlap_y_m: float


@dataclass(frozen=True)
class CoverageReport:
    """Checks of the pass against the pipeline's requirements.

    :ivar pairs: every pair with its convergence and AOI overlap.
    :ivar good_pairs: indices into ``pairs`` meeting the convergence and overlap limits.
    :ivar uncovered_fraction: fraction of AOI sample points seen by no good pair.
    :ivar connected: every scene linked to every other by overlapping scenes.
    """

    pairs: tuple[PairInfo, ...]
    good_pairs: tuple[int, ...]
    uncovered_fraction: float
    connected: bool


def check_coverage(
    scenes: list[Scene], aoi_bounds: tuple[float, float, float, float], epsg: int, ground_alt_m: float,
    min_conv_deg: float, max_conv_deg: float, min_overlap_m: float, n_samples: int = 41,
) -> CoverageReport:  # fmt: skip
    """Sample the AOI on a grid and test which scenes see each point (true cameras)."""
    xmin, ymin, xmax, ymax = aoi_bounds
    xs, ys = np.meshgrid(np.linspace(xmin, xmax, n_samples), np.linspace(ymin, ymax, n_samples))
    lon, lat = geo.utm_to_lonlat(xs.ravel(), ys.ravel(), epsg)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, np.full(lon.shape, ground_alt_m)), axis=-1)
    center = xyz[len(xyz) // 2]
    seen = []
    dirs = []
    for s in scenes:
        c, r = s.camera.project_ecef(xyz)
        seen.append((c >= 0) & (c <= s.width) & (r >= 0) & (r <= s.height))
        d = s.camera.center_ecef - center
        dirs.append(d / np.linalg.norm(d))
    pairs, good = [], []
    covered = np.zeros(len(xyz), bool)
    n = len(scenes)
    adj = np.eye(n, dtype=bool)
    for i in range(n):
        for j in range(i + 1, n):
            both = seen[i] & seen[j]
            conv = math.degrees(math.acos(float(np.clip(np.dot(dirs[i], dirs[j]), -1, 1))))
            ox = float(np.ptp(xs.ravel()[both])) if both.any() else 0.0
            oy = float(np.ptp(ys.ravel()[both])) if both.any() else 0.0
            pairs.append(PairInfo(i, j, conv, ox, oy))
            adj[i, j] = adj[j, i] = both.any()
            if min_conv_deg <= conv <= max_conv_deg and ox > min_overlap_m and oy > min_overlap_m:
                good.append(len(pairs) - 1)
                covered |= both
    reach = adj.copy()
    for _ in range(n):
        reach = reach | ((reach.astype(int) @ adj.astype(int)) > 0)
    return CoverageReport(tuple(pairs), tuple(good), float(1.0 - covered.mean()), bool(reach.all()))
