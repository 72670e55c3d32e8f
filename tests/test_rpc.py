"""RPC model: GDAL agreement on the real RPCs, round trips, bad files, and RPC fitting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rasterio.rpc import RPC
from rasterio.transform import RPCTransformer

from stockvol import geo
from stockvol.camera import approximate_rpc, euler_to_matrix
from stockvol.rpc import RPCError, RPCModel, fit_rpc

SKYSAT = [
    "skysat_rpc/20200413_151408_ssc4d2_0011_basic_panchromatic_dn.rpc",
    "skysat_rpc/20200413_151442_ssc4d2_0011_basic_panchromatic_dn.rpc",
]
REAL = [("s2p_pair/img_01.tif", 1024, 1024), ("s2p_pair/img_02.tif", 1024, 1024)] + [(p, 3199, 1349) for p in SKYSAT]


def _gdal(rpc: RPCModel) -> RPC:
    d = rpc.to_dict()
    return RPC(**{k.lower().replace("long_", "long_"): v for k, v in d.items()})


@pytest.mark.parametrize(("name", "width", "height"), REAL)
def test_agrees_with_gdal(shared_data: Path, name: str, width: int, height: int) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    cols, rows, alts = np.meshgrid(
        np.linspace(0, width, 9),
        np.linspace(0, height, 9),
        np.linspace(rpc.alt_off - rpc.alt_scale, rpc.alt_off + rpc.alt_scale, 5),
        indexing="ij",
    )
    cols, rows, alts = cols.ravel(), rows.ravel(), alts.ravel()
    lon, lat = rpc.localization(cols, rows, alts)
    with RPCTransformer(_gdal(rpc), RPC_PIXEL_ERROR_THRESHOLD=1e-8, RPC_MAX_ITERATIONS=100) as t:
        g_rows, g_cols = t.rowcol(lon, lat, zs=alts, op=lambda v: v)
        g_lon, g_lat = t.xy(rows, cols, zs=alts, offset="ul")
    assert np.max(np.abs(np.asarray(g_cols) - cols)) <= 1e-3
    assert np.max(np.abs(np.asarray(g_rows) - rows)) <= 1e-3
    # ground distance between our localization and GDAL's, metres
    e0, n0 = geo.lonlat_to_utm(lon, lat, geo.utm_epsg(rpc.lon_off, rpc.lat_off))
    e1, n1 = geo.lonlat_to_utm(np.asarray(g_lon), np.asarray(g_lat), geo.utm_epsg(rpc.lon_off, rpc.lat_off))
    assert np.max(np.hypot(e1 - e0, n1 - n0)) <= 1e-3
    # localization is the inverse of projection to < 1e-6 px
    c, r = rpc.projection(lon, lat, alts)
    assert np.max(np.hypot(c - cols, r - rows)) < 1e-6


@pytest.mark.parametrize("name", SKYSAT)
def test_analytic_partials_match_central_differences(shared_data: Path, name: str) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    rng = np.random.default_rng(3)
    lon = rpc.lon_off + rpc.lon_scale * rng.uniform(-1, 1, 200)
    lat = rpc.lat_off + rpc.lat_scale * rng.uniform(-1, 1, 200)
    alt = rpc.alt_off + rpc.alt_scale * rng.uniform(-1, 1, 200)
    col, row, jac = rpc.projection_partials(lon, lat, alt)
    assert np.array_equal(np.stack([col, row]), np.stack(rpc.projection(lon, lat, alt)))
    num = np.zeros_like(jac)
    for k, step in enumerate((1e-6, 1e-6, 1.0)):  # degrees, degrees, metres
        hi, lo = [lon, lat, alt], [lon, lat, alt]
        hi[k], lo[k] = hi[k] + step, lo[k] - step
        c_hi, r_hi = rpc.projection(*hi)
        c_lo, r_lo = rpc.projection(*lo)
        num[:, :, k] = np.stack([c_hi - c_lo, r_hi - r_lo], -1) / (2 * step)
    np.testing.assert_allclose(jac, num, rtol=0, atol=1e-7 * np.abs(num).max())
    assert rpc.projection_partials(lon[:3].reshape(3, 1), lat[:3], alt[0])[2].shape == (3, 3, 2, 3)


def test_geodetic_partials_invert_pyprojs_conversion() -> None:
    rng = np.random.default_rng(4)
    lon, lat, alt = rng.uniform(-180, 180, 300), rng.uniform(-85, 85, 300), rng.uniform(-500, 9000, 300)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, alt), -1)
    jac = geo.lonlatalt_partials(lon, lat, alt)
    num = np.zeros_like(jac)
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1.0  # metre
        hi = np.stack(geo.ecef_to_lonlatalt(*(xyz + step).T), -1)
        num[:, :, k] = (hi - np.stack(geo.ecef_to_lonlatalt(*(xyz - step).T), -1)) / 2.0
    np.testing.assert_allclose(jac[:, :2], num[:, :2], rtol=0, atol=1e-12)  # degrees per metre (~1e-5)
    np.testing.assert_allclose(jac[:, 2], num[:, 2], rtol=0, atol=1e-8)  # metres per metre


def _localization_by_plain_projections(rpc: RPCModel, col, row, alt, tol_px: float = 1e-7, max_iter: int = 30):
    """The Newton iterations of :meth:`RPCModel.localization`, every projection evaluated from scratch."""
    col, row, alt = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (col, row, alt)))
    lon, lat = np.full(col.shape, rpc.lon_off), np.full(col.shape, rpc.lat_off)
    for _ in range(max_iter):
        c, r = rpc.projection(lon, lat, alt)
        dc, dr = col - c, row - r
        if np.all(np.abs(dc) < tol_px) and np.all(np.abs(dr) < tol_px):
            break
        (c1, r1), (c0, r0) = rpc.projection(lon + 1e-7, lat, alt), rpc.projection(lon - 1e-7, lat, alt)
        (c3, r3), (c2, r2) = rpc.projection(lon, lat + 1e-7, alt), rpc.projection(lon, lat - 1e-7, alt)
        a, b, cc, d = (c1 - c0) / 2e-7, (c3 - c2) / 2e-7, (r1 - r0) / 2e-7, (r3 - r2) / 2e-7
        det = a * d - b * cc
        lon = lon + (d * dc - b * dr) / det
        lat = lat + (-cc * dc + a * dr) / det
    return lon, lat


@pytest.mark.parametrize("name", [SKYSAT[0], "s2p_pair/img_01.tif"])
def test_localization_shares_cubes_to_the_bit(shared_data: Path, name: str) -> None:
    """Localization reuses the cubes of its monomials across the Jacobian's shifted points: the same bits."""
    rpc = RPCModel.from_file(shared_data / name)
    rng = np.random.default_rng(5)
    col, row = rng.uniform(0, 1024, 500), rng.uniform(0, 1024, 500)
    for alt in (rpc.alt_off - 30.0, np.linspace(-50.0, 80.0, 500) + rpc.alt_off):
        got, expected = rpc.localization(col, row, alt), _localization_by_plain_projections(rpc, col, row, alt)
        assert all(g.tobytes() == e.tobytes() for g, e in zip(got, expected))
    got = rpc.localization(10.5, 20.0, rpc.alt_off)  # 0-d
    assert all(g.tobytes() == e.tobytes() for g, e in zip(got, _localization_by_plain_projections(rpc, 10.5, 20.0,
                                                                                               rpc.alt_off)))


def test_broadcasting_shapes(shared_data: Path) -> None:
    rpc = RPCModel.from_file(shared_data / SKYSAT[0])
    col, row = rpc.projection(np.full((2, 3), rpc.lon_off), rpc.lat_off, np.zeros((1, 3)))
    assert col.shape == row.shape == (2, 3)
    lon, lat = rpc.localization(np.zeros((4, 1)), np.arange(5.0), 10.0)
    assert lon.shape == (4, 5)


@pytest.mark.parametrize("name", [SKYSAT[0], "s2p_pair/img_01.tif"])
def test_text_round_trip_is_exact(shared_data: Path, tmp_path: Path, name: str) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    out = tmp_path / "x.rpc"
    rpc.to_file(out)
    back = RPCModel.from_file(out)
    assert back == rpc
    for a in ("row_num", "row_den", "col_num", "col_den"):
        np.testing.assert_array_equal(getattr(back, a), getattr(rpc, a))


def test_rpb_matches_text(shared_data: Path, tmp_path: Path) -> None:
    rpc = RPCModel.from_file(shared_data / SKYSAT[0])

    def coefs(a: np.ndarray) -> str:
        return ",\n".join(f"    {float(v)!r}" for v in a)

    rpb = (
        'satId = "X";\nBEGIN_GROUP = IMAGE\n'
        f"  lineOffset = {rpc.row_off!r};\n  sampOffset = {rpc.col_off!r};\n  latOffset = {rpc.lat_off!r};\n"
        f"  longOffset = {rpc.lon_off!r};\n  heightOffset = {rpc.alt_off!r};\n  lineScale = {rpc.row_scale!r};\n"
        f"  sampScale = {rpc.col_scale!r};\n  latScale = {rpc.lat_scale!r};\n  longScale = {rpc.lon_scale!r};\n"
        f"  heightScale = {rpc.alt_scale!r};\n"
        f"  lineNumCoef = (\n{coefs(rpc.row_num)});\n  lineDenCoef = (\n{coefs(rpc.row_den)});\n"
        f"  sampNumCoef = (\n{coefs(rpc.col_num)});\n  sampDenCoef = (\n{coefs(rpc.col_den)});\n"
        "END_GROUP = IMAGE\nEND;\n"
    )
    path = tmp_path / "scene.RPB"
    path.write_text(rpb)
    assert RPCModel.from_file(path) == rpc


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda t: "\n".join(line for line in t.splitlines() if not line.startswith("LAT_OFF")), "missing RPC keys LAT_OFF"),
        (lambda t: t.replace("LINE_SCALE: 675.124537037037", "LINE_SCALE: 0.0"), "row_scale must be finite and non-zero"),
        (lambda t: t.replace("LINE_NUM_COEFF_3: 223.006839055790", "LINE_NUM_COEFF_3: nan"), "NaN"),
        (lambda t: t.replace("SAMP_DEN_COEFF_7:", "SAMP_DEN_COEFF_77:"), "SAMP_DEN_COEFF must have terms 1..20"),
        (lambda t: t + "garbage line\n", "is not 'KEY: value'"),
    ],
)
def test_malformed_rpc_names_file_and_reason(shared_data: Path, tmp_path: Path, edit, reason: str) -> None:
    bad = tmp_path / "bad_RPC.TXT"
    bad.write_text(edit((shared_data / SKYSAT[0]).read_text()))
    with pytest.raises(RPCError, match=reason) as info:
        RPCModel.from_file(bad)
    assert str(bad) in str(info.value)


def test_missing_rpc_file(tmp_path: Path) -> None:
    with pytest.raises(RPCError, match="not found"):
        RPCModel.from_file(tmp_path / "none.rpc")


def test_geotiff_without_rpc(tmp_path: Path) -> None:
    import warnings

    import rasterio

    path = tmp_path / "plain.tif"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(path, "w", driver="GTiff", width=4, height=4, count=1, dtype="uint16") as ds:
            ds.write(np.zeros((1, 4, 4), dtype=np.uint16))
    with pytest.raises(RPCError, match="no RPC tags"):
        RPCModel.from_file(path)


@pytest.mark.parametrize("name", SKYSAT)
def test_refit_to_rotated_camera_reproduces_it(shared_data: Path, name: str) -> None:
    """An RPC refitted to ``P(R (X - C) + C)`` reproduces that projection to <= 0.01 px."""
    rpc = RPCModel.from_file(shared_data / name)
    approx = approximate_rpc(rpc, 3199, 1349)
    rot = euler_to_matrix(2e-5, -3e-5, 1e-5)
    c = approx.center_ecef

    def rotated(lon: np.ndarray, lat: np.ndarray, alt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, alt), axis=-1)
        xr = (xyz - c) @ rot.T + c
        return rpc.projection(*geo.ecef_to_lonlatalt(xr[..., 0], xr[..., 1], xr[..., 2]))

    lon, lat = rpc.localization(np.array([0.0, 3199.0, 0.0, 3199.0]), np.array([0.0, 0.0, 1349.0, 1349.0]), 0.0)
    refit, err_px = fit_rpc(rotated, (lon.min(), lon.max()), (lat.min(), lat.max()), (-100.0, 300.0))
    assert err_px <= 0.01
    lo = np.random.default_rng(1).uniform(lon.min(), lon.max(), 500)
    la = np.random.default_rng(2).uniform(lat.min(), lat.max(), 500)
    al = np.random.default_rng(3).uniform(-100, 300, 500)
    c0, r0 = rotated(lo, la, al)
    c1, r1 = refit.projection(lo, la, al)
    assert np.max(np.hypot(c1 - c0, r1 - r0)) <= 0.01
    # and the rotation really moved the projection (by pixels, not nothing)
    c2, r2 = rpc.projection(lo, la, al)
    assert np.median(np.hypot(c2 - c0, r2 - r0)) > 1.0


def test_rpc_errors_are_input_errors(tmp_path) -> None:
    """One error class for bad inputs: a stage that catches io.InputError also catches a bad RPC."""
    from stockvol import io

    with pytest.raises(io.InputError, match="RPC file not found"):
        io.read_rpc(tmp_path / "missing_RPC.TXT")
