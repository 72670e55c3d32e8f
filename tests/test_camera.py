"""Projective approximation of real RPCs, Euler angles, ray intersection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stockvol import geo
from stockvol.camera import (
    PinholeCamera,
    approximate_rpc,
    euler_to_matrix,
    intersect_rays,
    matrix_to_euler,
    triangulate_rpc,
)
from stockvol.rpc import RPCModel, fit_rpc

SKYSAT = sorted(Path("skysat_rpc").joinpath(n) for n in [
    "20200413_151408_ssc4d2_0011_basic_panchromatic_dn.rpc",
    "20200413_151442_ssc4d2_0011_basic_panchromatic_dn.rpc",
])  # fmt: skip


@pytest.mark.parametrize("name", SKYSAT)
def test_skysat_projective_approx(shared_data: Path, name: Path) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    approx = approximate_rpc(rpc, 3199, 1349)
    assert approx.max_px < 0.05  # a SkySat scene is a frame camera
    assert 450e3 <= approx.center_alt_m <= 550e3
    assert approx.center_ray_rms_m < 1.0
    # DLT centre and ray-meeting centre agree for a frame camera
    assert np.linalg.norm(approx.camera.center_ecef - approx.center_ecef) < 50.0


@pytest.mark.parametrize("name", ["s2p_pair/img_01.tif", "s2p_pair/img_02.tif"])
def test_pleiades_projective_approx(shared_data: Path, name: str) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    approx = approximate_rpc(rpc, 1024, 1024)
    assert approx.rms_px < 0.5
    # Pléiades orbits at ~694 km; the ray-meeting centre of a 1024-px pushbroom crop lands within 15 %
    assert 590e3 <= approx.center_alt_m <= 800e3


def test_euler_round_trip() -> None:
    angles = (1e-4, -2e-4, 3e-5)
    rot = euler_to_matrix(*angles)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(matrix_to_euler(rot), angles, rtol=1e-9)


def test_intersect_rays_exact() -> None:
    target = np.array([[1.0, 2.0, 3.0], [-5.0, 0.5, 10.0]])
    origins = np.array([[[0, 0, 0], [10, 0, 0], [0, 10, 0]], [[0, 0, 0], [3, 3, 3], [9, -9, 1]]], dtype=float)
    xyz, dist = intersect_rays(origins, target[:, None, :] - origins)
    np.testing.assert_allclose(xyz, target, atol=1e-9)
    assert np.all(dist < 1e-9)


def test_pinhole_rpc_triangulation_exact() -> None:
    """Two synthetic frame cameras fitted by RPCs triangulate a ground point to millimetres."""
    lon0, lat0 = 32.0, -28.8
    up = geo.enu_basis(lon0, lat0)
    ground = np.array(geo.lonlatalt_to_ecef(lon0, lat0, 0.0))
    cams = []
    for tilt in (-0.15, 0.15):
        center = ground + 500e3 * (up[2] + tilt * up[1])
        z = (ground - center) / np.linalg.norm(ground - center)
        x = np.cross(z, up[1])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        k = np.array([[694e3, 0, 500.0], [0, 694e3, 300.0], [0, 0, 1]])
        cams.append(PinholeCamera(k, np.stack([x, y, z]), center))
    rpcs = []
    for cam in cams:
        rpc, err = fit_rpc(cam.project, (lon0 - 0.01, lon0 + 0.01), (lat0 - 0.01, lat0 + 0.01), (-50.0, 150.0))
        assert err < 0.01
        rpcs.append(rpc)
    truth = (lon0 + 0.002, lat0 - 0.001, 37.0)
    cols = np.array([[float(c.project(*truth)[0]) for c in cams]])
    rows = np.array([[float(c.project(*truth)[1]) for c in cams]])
    xyz, dist = triangulate_rpc(rpcs, cols, rows, (-50.0, 150.0))
    lon, lat, alt = geo.ecef_to_lonlatalt(*xyz[0])
    assert abs(alt - 37.0) < 0.01
    e0, n0 = geo.lonlat_to_utm(lon, lat, 32736)
    e1, n1 = geo.lonlat_to_utm(truth[0], truth[1], 32736)
    assert np.hypot(e1 - e0, n1 - n0) < 0.01
