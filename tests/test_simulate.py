"""Tests of the synthetic SkySat simulator (stockvol.simulate) on a very small in-test site."""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from stockvol import geo, io
from stockvol.camera import euler_to_matrix, triangulate_rpc
from stockvol.simulate import config_from_dict, load_config, plan_site, run_simulation, simulate_date
from stockvol.simulate.config import ConfigError
from stockvol.simulate.render import _bilinear, cast_rays
from stockvol.simulate.world import Box, Cone, IrregularPile, Windrow

MICRO = {
    "name": "micro",
    "seed": 3,
    "site": {"width_m": 120.0, "height_m": 90.0, "dsm_gsd_m": 0.5, "n_buildings": 2, "n_machines": 1},
    "piles": {"height_m": [3.0, 6.0], "length_m": [30.0, 45.0], "top_width_m": [0.0, 2.0], "lane_m": 8.0,
              "gap_m": 6.0, "cone_yard_fraction": 0.25, "absent_probability": 0.0, "reclaim_probability": 0.5},
    "sensor": {"n_scenes": 3, "width_px": 300, "height_px": 200, "pass_duration_s": 30.0,
               "cross_track_offset_m": 100000.0, "target_spread_m": 15.0, "target_jitter_m": 5.0,
               "min_pair_overlap_m": 60.0},
    "schedule": {"n_dates": 2, "interval_days": 5.0, "jitter_days": 1.0},
    "measurements": {"interval_days": 2.0, "offset_t": 100.0, "noise_t": 10.0},
}  # fmt: skip


@pytest.fixture(scope="module")
def cfg():
    return config_from_dict(MICRO, source="MICRO")


@pytest.fixture(scope="module")
def plan(cfg):
    return plan_site(cfg)


@pytest.fixture(scope="module")
def sim0(plan):
    return simulate_date(plan, 0)


@pytest.fixture(scope="module")
def delivery(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "a"
    run_simulation(cfg, out)
    return out


def _grid_xyz(grid, i, j, h):
    x = grid.x0_m + (np.asarray(j) + 0.5) * grid.gsd_m
    y = grid.y0_m - (np.asarray(i) + 0.5) * grid.gsd_m
    lon, lat = geo.utm_to_lonlat(x, y, grid.epsg)
    return lon, lat, np.asarray(h, float)


# ------------------------------------------------------------------ shapes and volumes
@pytest.mark.parametrize(
    "shape",
    [
        Windrow(0.0, 0.0, 60.0, 20.0, 7.0, math.tan(math.radians(37)), 0.3),  # trapezoidal section
        Windrow(0.0, 0.0, 60.0, 20.0, 9.0, math.tan(math.radians(36)), -0.2),  # triangular (capped at t W/2)
        Windrow(0.0, 0.0, 60.0, 20.0, 6.0, math.tan(math.radians(37)), 0.0, cut_m=35.0, face_slope=1.73),
        Windrow(0.0, 0.0, 60.0, 20.0, 6.0, math.tan(math.radians(37)), 0.0, cut_m=58.0, face_slope=1.73),
        Cone(0.0, 0.0, 15.0, 8.0, math.tan(math.radians(36))),
        Cone(0.0, 0.0, 15.0, 30.0, math.tan(math.radians(36))),
        IrregularPile(0.0, 0.0, 14.0, 8.0, 0.75, (0.06, -0.05, 0.04), (0.3, 1.0, 2.0)),
    ],
)
def test_exact_volume_matches_fine_integration(shape):
    """The closed-form / quadrature volume equals a 5 cm Riemann sum within 0.1 %."""
    x0, y0, x1, y1 = shape.bbox()
    g = 0.05
    xs = np.arange(x0 - 1 + g / 2, x1 + 1, g)
    ys = np.arange(y0 - 1 + g / 2, y1 + 1, g)
    vol_num = 0.0
    for k in range(0, len(ys), 400):  # in row blocks to bound memory
        xx, yy = np.meshgrid(xs, ys[k : k + 400])
        vol_num += float(shape.height(xx, yy).sum()) * g * g
    assert shape.volume_m3() == pytest.approx(vol_num, rel=1e-3)


def test_truth_volume_equals_shapes_and_raster(plan, sim0):
    dp = plan.dates[0]
    assert dp.state.volume_m3 == pytest.approx(sum(p.volume_m3() for _, p in dp.state.piles), rel=1e-12)
    assert sim0.volume_raster_m3 == pytest.approx(dp.state.volume_m3, rel=1e-3)
    kinds = {type(p).__name__ for _, p in dp.state.piles}
    assert {"Windrow", "Cone"} <= kinds
    # machines are in the DSM but never in the pile layer
    assert any(isinstance(m, Box) for m in dp.state.machines)
    assert float(np.max(sim0.world.dsm - sim0.world.ground)) > 20.0  # a machine mast
    assert float(np.max(sim0.world.pile_h)) <= MICRO["piles"]["height_m"][1] + 1e-9


# ------------------------------------------------------------------ cameras and RPCs
def test_rpc_fits_true_and_perturbed_cameras(plan, sim0):
    """A true DSM point projected by the true camera and by the unperturbed RPC agree to <= 0.01 px."""
    grid = plan.world_grid
    rng = np.random.default_rng(0)
    i = rng.uniform(0, grid.height - 1, 500)
    j = rng.uniform(0, grid.width - 1, 500)
    lon, lat, alt = _grid_xyz(grid, i, j, _bilinear(sim0.world.dsm, i, j))
    for sc in plan.dates[0].scenes:
        c_cam, r_cam = sc.camera.project(lon, lat, alt)
        c_rpc, r_rpc = sc.rpc_true.projection(lon, lat, alt)
        assert np.max(np.hypot(c_cam - c_rpc, r_cam - r_rpc)) <= 0.01
        c_d, r_d = sc.delivered_camera.project(lon, lat, alt)
        c_rd, r_rd = sc.rpc.projection(lon, lat, alt)
        assert np.max(np.hypot(c_d - c_rd, r_d - r_rd)) <= 0.01
        assert sc.rpc_fit_err_px <= 0.01
        # the attitude error moves the ground footprint by metres (10-30 m bias + 1-3 m per scene)
        assert 6.0 < sc.geolocation_error_m < 34.0
        assert 5.0 < sc.incidence_deg < 35.0


def test_triangulation_true_vs_delivered(plan, sim0):
    """Unperturbed RPCs triangulate a known point to <= 5 cm; the delivered ones are off by metres."""
    dp = plan.dates[0]
    i, j = np.array([plan.world_grid.height / 2]), np.array([plan.world_grid.width / 2])
    lon, lat, alt = _grid_xyz(plan.world_grid, i, j, _bilinear(sim0.world.dsm, i, j))
    truth = np.stack(geo.lonlatalt_to_ecef(lon, lat, alt), axis=-1)
    pair = max(dp.coverage.good_pairs, key=lambda n: dp.coverage.pairs[n].convergence_deg)
    sa, sb = dp.scenes[dp.coverage.pairs[pair].i], dp.scenes[dp.coverage.pairs[pair].j]
    cols, rows = np.zeros((1, 2)), np.zeros((1, 2))
    for k, sc in enumerate((sa, sb)):
        c, r = sc.camera.project(lon, lat, alt)
        cols[:, k], rows[:, k] = c, r
    xyz_t, _ = triangulate_rpc([sa.rpc_true, sb.rpc_true], cols, rows, plan.alt_range_m)
    xyz_d, _ = triangulate_rpc([sa.rpc, sb.rpc], cols, rows, plan.alt_range_m)
    assert np.linalg.norm(xyz_t - truth) <= 0.05
    assert np.linalg.norm(xyz_d - truth) > 5.0  # the pass-wide bias: absolute error of metres


def test_pairs_disagree_in_height_by_metres(plan):
    """Uncorrected, the stereo heights of a ground point from different pairs differ by metres."""
    dp = plan.dates[0]
    lon, lat = geo.utm_to_lonlat(*plan.layout.center, plan.epsg)
    heights = []
    for n in dp.coverage.good_pairs:
        p = dp.coverage.pairs[n]
        a, b = dp.scenes[p.i], dp.scenes[p.j]
        cols, rows = np.zeros((1, 2)), np.zeros((1, 2))
        for k, sc in enumerate((a, b)):
            c, r = sc.camera.project(lon, lat, 30.0)
            cols[0, k], rows[0, k] = c, r
        xyz, _ = triangulate_rpc([a.rpc, b.rpc], cols, rows, plan.alt_range_m)
        heights.append(float(geo.ecef_to_lonlatalt(*xyz[0])[2]))
    assert np.ptp(heights) > 1.0
    # the stored Euler angles reproduce the delivered camera
    sc = dp.scenes[0]
    assert np.allclose(sc.delivered_camera.R, sc.camera.R @ euler_to_matrix(*sc.euler_rad))


def test_coverage_requirements(plan, cfg):
    for dp in plan.dates:
        cov = dp.coverage
        assert cov.connected and cov.uncovered_fraction == 0.0
        good = [cov.pairs[n] for n in cov.good_pairs]
        assert good and all(5.0 <= p.convergence_deg <= 35.0 for p in good)
        assert all(p.overlap_x_m > cfg.sensor.min_pair_overlap_m for p in good)


# ------------------------------------------------------------------ rendering
def test_ray_casting_geometry(plan, sim0):
    """Each pixel's hit lies on the DSM surface and projects back to its pixel centre (< 0.01 px).

    The hit is on the ray by construction; its height is exact to < 1 mm except within a cell
    of a vertical wall (a kink of the bilinear surface), where it stays < 2 cm.
    """
    sc = plan.dates[0].scenes[0]
    grid = plan.world_grid
    i, j, h = cast_rays(sc.camera, sc.width, sc.height, grid, sim0.world.dsm, 16)
    err = np.abs(h - _bilinear(sim0.world.dsm, i, j))
    assert np.mean(err > 1e-3) < 1e-3 and np.max(err) < 0.02
    rows, cols = np.mgrid[0 : sc.height : 7, 0 : sc.width : 7]
    lon, lat, alt = _grid_xyz(grid, i[rows, cols], j[rows, cols], h[rows, cols])
    c, r = sc.camera.project(lon, lat, alt)
    assert np.max(np.hypot(c - (cols + 0.5), r - (rows + 0.5))) < 0.01


def test_images_textured_and_12bit(plan, sim0):
    dp = plan.dates[0]
    name, pile = max(dp.state.piles, key=lambda p: p[1].volume_m3())
    for sc, img in zip(dp.scenes, sim0.images):
        assert img.dtype == np.uint16 and img.shape == (sc.height, sc.width)
        assert int(img.max()) <= 4095 and int(img.min()) >= 0
        assert float(np.mean(img >= 4095)) < 0.001  # no saturation
        lon, lat = geo.utm_to_lonlat(pile.x_m, pile.y_m, plan.epsg)
        c, r = sc.camera.project(lon, lat, MICRO["site"].get("ground_alt_m", 30.0) + pile.height_m * 0.5)
        c, r = int(c), int(r)
        patch = img[r - 4 : r + 5, c - 4 : c + 5].astype(float)
        gy, gx = np.gradient(patch)
        noise = math.sqrt(patch.mean() / 10.0 + 4.0)  # shot + read noise, DN
        assert np.std(np.hypot(gx, gy)) > 2.0 * noise, name  # texture well above the noise
        assert patch.mean() < np.median(img)  # coal is darker than the ground


# ------------------------------------------------------------------ files
STEM = re.compile(r"^(\d{8})_(\d{6})_ssc\d+d\d_\d{4}_basic_panchromatic_dn$")


def test_planet_like_layout(delivery, plan, cfg):
    folders = sorted(p.name for p in delivery.iterdir() if p.is_dir() and p.name != "truth")
    assert folders == [f"{d.date:%Y-%m-%d}" for d in plan.dates]
    for folder in folders:
        tifs = sorted((delivery / folder).glob("*.tif"))
        assert len(tifs) == cfg.sensor.n_scenes
        for tif in tifs:
            m = STEM.match(tif.stem)
            assert m and m.group(1) == folder.replace("-", "")
            rpc = io.read_rpc(tif.with_name(tif.stem + "_RPC.TXT"))
            meta = json.loads(tif.with_name(tif.stem + "_metadata.json").read_text())
            assert set(meta) >= {"id", "acquired", "satellite_id", "view_angle_deg", "sun_elevation_deg",
                                 "sun_azimuth_deg", "gsd_m", "width", "height"}  # fmt: skip
            assert re.match(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z$", meta["acquired"])
            img = io.read_image(tif)
            assert img.dtype == np.uint16 and img.shape == (meta["height"], meta["width"])
            assert abs(rpc.lon_off - cfg.site.center_lon) < 0.05
        cams = io.read_json(delivery / "truth" / "cameras" / f"{folder}.json")
        assert len(cams["scenes"]) == cfg.sensor.n_scenes and "R_pert" in cams["convention"]
        dsm, grid = io.read_raster(delivery / "truth" / "dsm" / f"{folder}.tif")
        assert grid.epsg == 32736 and np.isfinite(dsm).all()
    aoi = io.read_json(delivery / "aoi.geojson")
    feat = aoi["features"][0]
    assert aoi["type"] == "FeatureCollection" and feat["geometry"]["type"] == "Polygon"
    assert feat["properties"]["ground_alt_m"] == cfg.site.ground_alt_m
    site = io.read_json(delivery / "truth" / "site.json")
    assert site["epsg"] == 32736 and site["density_t_m3"] == cfg.measurements.density_t_m3
    vols = (delivery / "truth" / "volumes.csv").read_text().splitlines()
    assert vols[0].startswith("date,volume_m3") and len(vols) == 1 + len(plan.dates)
    meas = (delivery / "measurements.csv").read_text().splitlines()
    dates = [line.split(",")[0] for line in meas[1:]]
    assert meas[0] == "date,tonnes" and set(dates) & set(folders) and set(dates) - set(folders)


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def test_deterministic(delivery, cfg, tmp_path):
    run_simulation(cfg, tmp_path / "b")
    assert _digest(delivery) == _digest(tmp_path / "b")
    run_simulation(replace(cfg, seed=cfg.seed + 1, schedule=replace(cfg.schedule, n_dates=1)), tmp_path / "c")
    assert _digest(tmp_path / "c")["truth/volumes.csv"] != _digest(delivery)["truth/volumes.csv"]


# ------------------------------------------------------------------ config
def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"sensor.*unknown key 'n_scene'"):
        config_from_dict({"sensor": {"n_scene": 3}}, source="x.yaml")
    with pytest.raises(ConfigError, match=r"x.yaml: site.width_m: expected a number"):
        config_from_dict({"site": {"width_m": "wide"}}, source="x.yaml")
    with pytest.raises(ConfigError, match="unknown key 'sites'"):
        config_from_dict({"sites": {}}, source="x.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("piles:\n  height_m: [9, 3]\n")
    with pytest.raises(ConfigError, match="min 9.0 > max 3.0"):
        load_config(bad)


@pytest.mark.parametrize("preset", ["tiny", "small", "skysat"])
def test_presets_load_every_value_of_their_file(preset):
    """Each preset's file reaches the config whole: every key it sets, not a default, with its type."""
    import yaml

    raw = yaml.safe_load((Path(__file__).parents[1] / "config" / "sim" / f"{preset}.yaml").read_text())
    cfg = load_config(preset)
    assert (cfg.name, cfg.seed) == (raw["name"], raw["seed"])
    sections = {k: v for k, v in raw.items() if isinstance(v, dict)}
    assert sections and sum(len(v) for v in sections.values()) > 10
    for section, values in sections.items():
        for key, value in values.items():
            got = getattr(getattr(cfg, section), key)
            expected = tuple(float(v) for v in value) if isinstance(value, list) else value
            assert got == expected and (type(got) is type(expected) or (type(got), type(value)) == (float, int)), (
                f"{preset}: {section}.{key} = {got!r}, the file says {value!r}")


def test_a_zoo_yard_turned_into_the_simulator_holds_the_zoo_stock() -> None:
    """bench/zoo_rendered.py's adapter: a zoo yard's objects, turned by its orientation about a UTM centre,
    painted by the simulator's world builder, hold the stock volume the zoo draws (its union of piles)."""
    from yard_zoo import TurnedThing, make_yard, yard_objects

    from stockvol.grid import Grid
    from stockvol.simulate.world import COAL, _paint

    seed = 3
    _, az, per_date, _ = yard_objects(seed)
    cx, cy = 500_000.0, 7_000_000.0
    grid = Grid.from_bounds(32736, cx - 260.0, cy - 260.0, cx + 260.0, cy + 260.0, 0.5)
    piles = [TurnedThing(th, cx, cy, az, COAL) for th in per_date[0] if th.stock]
    hmax, owner, material = np.zeros(grid.shape), np.full(grid.shape, -1, np.int32), np.zeros(grid.shape, np.int8)
    _paint(grid, list(enumerate(piles)), hmax, owner, material)
    truth = float(make_yard(seed).truth_m3[0])
    assert float(hmax.sum()) * 0.25 == pytest.approx(truth, rel=5e-3)
    bbox = piles[0].bbox()  # the turned bounding box holds the object
    assert bbox[0] < bbox[2] and bbox[1] < bbox[3] and piles[0].volume_m3() > 0


def test_a_zoo_yards_floor_holds_the_noise_drawn_into_its_dsms() -> None:
    """``Yard.noise_m`` is the noise in the DSMs (on the bare ground far from every object the DSM is the
    ground plus it), and ``floor_m3`` moves the compressed truth by that noise over the stock's footprint."""
    import cv2
    from yard_zoo import make_yard

    y = make_yard(5, n_dates=2)
    assert y.noise_m is not None and y.stock_m is not None and y.kind_m is not None and y.ground_m is not None
    objects = ((y.stock_m[0] > 0) | (y.kind_m[0] >= 0)).astype(np.uint8)
    bare = (cv2.dilate(objects, np.ones((31, 31), np.uint8)) == 0) & np.isfinite(y.dsms[0])
    assert bare.sum() > 10_000
    residual = y.dsms[0][bare] - y.ground_m[0][bare] - y.noise_m[0][bare]
    assert np.percentile(np.abs(residual), 99) < 0.02  # the blurred ground only (its undulation, float32)
    assert float(np.std(y.dsms[0][bare] - y.ground_m[0][bare])) > 0.05  # while the noise itself is there
    moved = y.floor_m3 - y.compressed_truth_m3
    assert np.all(moved != 0) and np.all(np.abs(moved) < 0.05 * y.compressed_truth_m3)
