"""Synthetic truth for the feature/track/bundle tests: frame cameras at 500 km over a site.

Known :class:`~stockvol.camera.PinholeCamera` s in ECEF look at a ground point from ~500 km; the
input RPCs are fitted to the true cameras composed with small injected rotations about their
centres, so that the bundle adjustment should recover those rotations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stockvol import camera, geo
from stockvol.camera import PinholeCamera
from stockvol.rpc import RPCModel, fit_rpc
from stockvol.tracks import Tracks

LON0, LAT0 = 32.02, -28.79


def look_at_camera(target_ecef: np.ndarray, center_ecef: np.ndarray, width: int, height: int,
                   focal_px: float = 694e3, roll_rad: float = 0.0) -> PinholeCamera:
    """A camera at ``center_ecef`` whose principal ray hits ``target_ecef``; rows ~ south."""
    up = geo.enu_basis(LON0, LAT0)
    z = target_ecef - center_ecef
    z = z / np.linalg.norm(z)
    x = np.cross(-up[1], z)  # image x ~ east
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ r
    k = np.array([[focal_px, 0, width / 2], [0, focal_px, height / 2], [0, 0, 1]])
    return PinholeCamera(k, r, np.asarray(center_ecef, dtype=np.float64))


def enu_to_ecef(e: np.ndarray, n: np.ndarray, u: np.ndarray) -> np.ndarray:
    basis = geo.enu_basis(LON0, LAT0)
    origin = np.array(geo.lonlatalt_to_ecef(LON0, LAT0, 0.0))
    return origin + np.stack([e, n, u], axis=-1) @ basis


@dataclass
class SyntheticDate:
    cams_true: list[PinholeCamera]
    perturb: list[np.ndarray]  # (3,) Euler angles (rad) injected per camera
    rpcs: list[RPCModel]
    shapes: list[tuple[int, int]]
    alt_range: tuple[float, float]


def make_date(n_cams: int = 4, width: int = 600, height: int = 400, sigma_urad: float = 20.0, seed: int = 0,
              offsets_e_m: list[float] | None = None, tilts: list[tuple[float, float]] | None = None,
              unperturbed: int | None = None) -> SyntheticDate:
    """Cameras along a north-south pass, each looking at a point of the site, RPCs perturbed.

    :param unperturbed: index of a camera given no perturbation (its RPC is exact).
    """
    rng = np.random.default_rng(seed)
    offsets_e_m = offsets_e_m or list(np.linspace(-60, 60, n_cams))
    tilts = tilts or [(-0.15 + 0.3 * i / max(n_cams - 1, 1), 0.02 * (-1) ** i) for i in range(n_cams)]
    cams, rpcs, perturb = [], [], []
    alt_range = (-50.0, 100.0)
    for i in range(n_cams):
        target = enu_to_ecef(np.array(offsets_e_m[i]), np.array(0.0), np.array(0.0))
        tn, te = tilts[i]
        center = enu_to_ecef(np.array(500e3 * te), np.array(500e3 * tn), np.array(500e3))
        cam = look_at_camera(target, center, width, height, roll_rad=0.01 * i)
        ang = rng.normal(0.0, sigma_urad * 1e-6, 3) * (0.0 if i == unperturbed else 1.0)
        rot = camera.euler_to_matrix(*ang)
        cam_in = cam.rotated_about_center(rot.T)  # input RPC: P_in(Y) = P_true(rot^T (Y - C) + C)
        lon, lat = cam_footprint(cam, width, height)
        rpc, err = fit_rpc(cam_in.project, lon, lat, alt_range)
        assert err < 1e-3
        cams.append(cam)
        rpcs.append(rpc)
        perturb.append(ang)
    return SyntheticDate(cams, perturb, rpcs, [(height, width)] * n_cams, alt_range)


def cam_footprint(cam: PinholeCamera, width: int, height: int, margin: float = 0.2,
                  half_extent_m: float = 4000.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """Lon/lat box (degrees) around the image footprint at height 0 (from a dense ground grid)."""
    e, n = np.meshgrid(np.linspace(-half_extent_m, half_extent_m, 201), np.linspace(-half_extent_m, half_extent_m, 201))
    xyz = enu_to_ecef(e.ravel(), n.ravel(), np.zeros(e.size))
    c, r = cam.project_ecef(xyz)
    ok = (c > 0) & (c < width) & (r > 0) & (r < height)
    lon, lat, _ = geo.ecef_to_lonlatalt(*xyz[ok].T)
    dl, dp = (lon.max() - lon.min()) * margin, (lat.max() - lat.min()) * margin
    return (lon.min() - dl, lon.max() + dl), (lat.min() - dp, lat.max() + dp)


def make_tracks(date: SyntheticDate, n_points: int = 300, noise_px: float = 0.1, seed: int = 1,
                extent_m: float = 150.0, relief_m: float = 30.0) -> tuple[Tracks, np.ndarray]:
    """Tie points seen by every camera they project into, observations jittered; ``(tracks, truth xyz)``."""
    rng = np.random.default_rng(seed)
    e = rng.uniform(-extent_m, extent_m, n_points)
    n = rng.uniform(-extent_m * 0.6, extent_m * 0.6, n_points)
    u = rng.uniform(0, relief_m, n_points)
    xyz = enu_to_ecef(e, n, u)
    tid, img, col, row = [], [], [], []
    for m, cam in enumerate(date.cams_true):
        h, w = date.shapes[m]
        c, r = cam.project_ecef(xyz)
        ok = (c > 0) & (c < w) & (r > 0) & (r < h)
        tid.append(np.flatnonzero(ok))
        img.append(np.full(ok.sum(), m))
        col.append(c[ok] + rng.normal(0, noise_px, ok.sum()))
        row.append(r[ok] + rng.normal(0, noise_px, ok.sum()))
    tid_a, img_a = np.concatenate(tid), np.concatenate(img)
    order = np.lexsort((img_a, tid_a))
    tracks = Tracks(tid_a[order], img_a[order], np.arange(tid_a.size), np.concatenate(col)[order],
                    np.concatenate(row)[order], np.full((n_points, 3), np.nan), len(date.cams_true))
    keep = np.bincount(tracks.track_id, minlength=n_points)[tracks.track_id] >= 2
    tracks = tracks.with_points(xyz).subset_observations(keep)
    alive = np.unique(tid_a[order][keep])
    return tracks.with_points(np.full((tracks.n_tracks, 3), np.nan)), xyz[alive]


def terrain_u(e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Synthetic relief above the tangent plane, metres: two mounds (so the F-matrix is not degenerate)."""
    return 18.0 * np.exp(-((e - 40) ** 2 + (n + 20) ** 2) / (2 * 45.0**2)) + 10.0 * np.exp(
        -((e + 70) ** 2 + (n - 40) ** 2) / (2 * 30.0**2)
    )


def texture(shape_cells: int = 1600, cell_m: float = 0.25, seed: int = 7) -> np.ndarray:
    """A multi-scale random albedo field on a (shape_cells, shape_cells) grid centred on the site."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = np.zeros((shape_cells, shape_cells), np.float32)
    for sigma, w in [(1.5, 0.5), (4.0, 1.0), (12.0, 0.8), (40.0, 0.6)]:
        tex += w * cv2.GaussianBlur(rng.normal(0, 1, tex.shape).astype(np.float32), (0, 0), sigma) * sigma
    return (tex - tex.mean()) / tex.std()


def render(cam: PinholeCamera, width: int, height: int, tex: np.ndarray, cell_m: float = 0.25) -> np.ndarray:
    """uint16 image of the textured relief seen by ``cam`` (ray casting onto the ENU relief)."""
    import cv2

    basis = geo.enu_basis(LON0, LAT0)
    origin = np.array(geo.lonlatalt_to_ecef(LON0, LAT0, 0.0))
    cc, rr = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = cam.ray_directions(cc.ravel(), rr.ravel()) @ basis.T  # ENU directions
    c = (cam.center_ecef - origin) @ basis.T
    u = np.zeros(d.shape[0])
    for _ in range(8):
        t = (u - c[2]) / d[:, 2]
        e, n = c[0] + t * d[:, 0], c[1] + t * d[:, 1]
        u = terrain_u(e, n)
    half = tex.shape[0] * cell_m / 2
    mx = ((e + half) / cell_m - 0.5).reshape(height, width).astype(np.float32)
    my = ((half - n) / cell_m - 0.5).reshape(height, width).astype(np.float32)
    alb = cv2.remap(tex, mx, my, cv2.INTER_LINEAR)
    return np.clip(2000 + 400 * alb, 1, 65535).astype(np.uint16)


def true_correspondence(cam_a: PinholeCamera, cam_b: PinholeCamera, xy_a: np.ndarray) -> np.ndarray:
    """Where the ground seen at ``xy_a`` (col, row) in ``cam_a`` appears in ``cam_b`` (col, row)."""
    basis = geo.enu_basis(LON0, LAT0)
    origin = np.array(geo.lonlatalt_to_ecef(LON0, LAT0, 0.0))
    d = cam_a.ray_directions(xy_a[:, 0], xy_a[:, 1]) @ basis.T
    c = (cam_a.center_ecef - origin) @ basis.T
    u = np.zeros(len(xy_a))
    for _ in range(12):
        t = (u - c[2]) / d[:, 2]
        e, n = c[0] + t * d[:, 0], c[1] + t * d[:, 1]
        u = terrain_u(e, n)
    col, row = cam_b.project_ecef(enu_to_ecef(e, n, u))
    return np.stack([col, row], axis=1)
