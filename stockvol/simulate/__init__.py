"""Synthetic SkySat time series of a stockyard with exact ground truth (``stockvol simulate``).

Pure core (no files): :func:`plan_site` lays out the yard, the dates and every scene's
cameras/RPCs; :func:`simulate_date` rasterises one date's world and renders its scenes;
:func:`measurement_records` draws the tonnage records.  :func:`run_simulation` writes a
Planet-like delivery plus ``truth/`` through :mod:`stockvol.io`, one date at a time.

Output layout (``OUTDIR``)::

    aoi.geojson                     FeatureCollection, one lon/lat Polygon, {name, ground_alt_m}
    measurements.csv                date,tonnes
    <YYYY-MM-DD>/<stem>_basic_panchromatic_dn.tif   uint16 12-bit DN, no georeferencing
    <YYYY-MM-DD>/<stem>_basic_panchromatic_dn_RPC.TXT
    <YYYY-MM-DD>/<stem>_basic_panchromatic_dn_metadata.json
    truth/site.json                 epsg, grids, density, offset, seed, per-date sun and volume...
    truth/volumes.csv               date,volume_m3,<slot>...  (exact, m³)
    truth/dsm/<YYYY-MM-DD>.tif      true DSM over the AOI (UTM, ellipsoidal metres)
    truth/ground/<YYYY-MM-DD>.tif   true ground (DTM) over the AOI
    truth/cameras/<YYYY-MM-DD>.json per scene: K, R, center_ecef, perturbation, RPC fit errors...

``<stem>`` is ``<YYYYMMDD_HHMMSS>_ssc<N>d<M>_<frame>``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.grid import Grid
from stockvol.simulate.config import ConfigError, SimConfig, config_from_dict
from stockvol.simulate.layout import generate_layout
from stockvol.simulate.render import cast_rays, form_image, radiance_map
from stockvol.simulate.sensor import CoverageReport, Scene, check_coverage, footprint_lonlat, plan_pass, sun_position
from stockvol.simulate.world import DateState, SiteLayout, World, build_world, evolve_piles, ground_albedo

__all__ = [
    "ConfigError", "SimConfig", "config_from_dict", "SitePlan", "DatePlan", "SimulatedDate", "plan_site",
    "simulate_date", "measurement_records", "run_simulation", "load_config", "PRESET_DIR",
]  # fmt: skip

log = logging.getLogger(__name__)

#: where the presets ``tiny``, ``small``, ``skysat`` live (repository ``config/sim``)
PRESET_DIR = Path(__file__).resolve().parents[2] / "config" / "sim"
PRODUCT_SUFFIX = "_basic_panchromatic_dn"

# random streams (SeedSequence keys): one generator per purpose, per date, per scene
_LAYOUT, _EVOLVE, _GROUND, _SCHEDULE, _PASS, _TEXTURE, _NOISE, _RECORDS = range(8)


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([seed, *keys])


@dataclass(frozen=True)
class DatePlan:
    """One acquisition date: time, sun, scenes, the piles and machines, pass coverage."""

    date: dt.date
    acquired: dt.datetime  #: closest approach of the pass (UTC)
    sun_elevation_deg: float
    sun_azimuth_deg: float
    scenes: tuple[Scene, ...]
    state: DateState
    coverage: CoverageReport


@dataclass(frozen=True)
class SitePlan:
    """Everything decided before rendering.

    :ivar world_grid: UTM grid rendered (covers every scene footprint of every date).
    :ivar aoi_grid: UTM grid of the truth rasters (the AOI, aligned with ``world_grid``).
    :ivar alt_range_m: heights covered by the RPCs, metres.
    """

    cfg: SimConfig
    epsg: int
    layout: SiteLayout
    world_grid: Grid
    aoi_grid: Grid
    alt_range_m: tuple[float, float]
    dates: tuple[DatePlan, ...]


@dataclass(frozen=True)
class SimulatedDate:
    """One rendered date.

    :ivar images: one ``(height, width)`` uint16 DN image per scene of ``plan.scenes``.
    :ivar world: the world rasters (full world grid).
    :ivar volume_raster_m3: pile heights integrated on the AOI grid (a check of the exact volume).
    """

    plan: DatePlan
    images: tuple[NDArrayf, ...]
    world: World
    volume_raster_m3: float


def _schedule(cfg: SimConfig) -> list[dt.datetime]:
    sc = cfg.schedule
    rng = _rng(cfg.seed, _SCHEDULE)
    day = dt.date.fromisoformat(sc.start_date)
    out = []
    for k in range(sc.n_dates):
        if k:
            day = day + dt.timedelta(days=max(1, round(sc.interval_days + rng.uniform(-1, 1) * sc.jitter_days)))
        hours = sc.time_utc_h + float(rng.uniform(-1, 1)) * sc.time_jitter_h
        ms = round(hours * 3_600_000)
        base = dt.datetime(day.year, day.month, day.day, tzinfo=dt.timezone.utc)
        out.append(base + dt.timedelta(milliseconds=ms))
    return out


def plan_site(cfg: SimConfig) -> SitePlan:
    """Lay out the site, the pile evolution and every date's pass (no rendering).

    :raises ConfigError: when a date's pass misses the stereo requirements (a pair with
        convergence in ``[min_convergence_deg, max_convergence_deg]`` and AOI overlap above
        ``min_pair_overlap_m`` in x and y for every AOI point; all scenes linked by overlaps).
    """
    s, n = cfg.site, cfg.sensor
    epsg = geo.utm_epsg(s.center_lon, s.center_lat)
    cx, cy = (float(v) for v in geo.lonlat_to_utm(s.center_lon, s.center_lat, epsg))
    layout = generate_layout(cfg, epsg, (cx, cy), _rng(cfg.seed, _LAYOUT))
    states = evolve_piles(layout, cfg, cfg.schedule.n_dates, _rng(cfg.seed, _EVOLVE))
    # ground height range over a generous area (the ground is smooth)
    half = 0.5 * max(s.width_m, s.height_m) + 0.6 * n.width_px * n.gsd_m + 400.0
    gx, gy = np.meshgrid(np.linspace(cx - half, cx + half, 81), np.linspace(cy - half, cy + half, 81))
    g = layout.ground(gx, gy)
    alt_range = (float(np.min(g)) + n.rpc_alt_margin_m[0], float(np.max(g)) + n.rpc_alt_margin_m[1])
    dates = []
    xs_all: list[NDArrayf] = []
    ys_all: list[NDArrayf] = []
    for k, when in enumerate(_schedule(cfg)):
        el, az = sun_position(when, s.center_lon, s.center_lat)
        scenes = plan_pass(n, (s.center_lon, s.center_lat), s.ground_alt_m, alt_range, when, epsg,
                           _rng(cfg.seed, _PASS, k))  # fmt: skip
        cov = check_coverage(scenes, layout.aoi_bounds, epsg, s.ground_alt_m, n.min_convergence_deg,
                             n.max_convergence_deg, n.min_pair_overlap_m)  # fmt: skip
        if cov.uncovered_fraction > 0 or not cov.connected:
            raise ConfigError(
                f"{cfg.name}: date {when:%Y-%m-%d}: {100 * cov.uncovered_fraction:.0f}% of the AOI has no pair with "
                f"convergence in [{n.min_convergence_deg}, {n.max_convergence_deg}] deg and overlap > "
                f"{n.min_pair_overlap_m} m (connected: {cov.connected}); enlarge the scenes, shrink the AOI or "
                "reduce sensor.target_spread_m"
            )
        g_lo, g_hi = float(np.min(g)) - 1.0, float(np.max(g)) + 45.0
        for sc in scenes:
            lon, lat = footprint_lonlat(sc.camera, sc.width, sc.height, (g_lo, g_hi))
            x, y = geo.lonlat_to_utm(lon, lat, epsg)
            xs_all.append(x)
            ys_all.append(y)
        dates.append(DatePlan(when.date(), when, el, az, tuple(scenes), states[k], cov))
    x_all, y_all = np.concatenate(xs_all), np.concatenate(ys_all)
    gsd = s.dsm_gsd_m
    world_grid = Grid.from_bounds(epsg, x_all.min() - 10, y_all.min() - 10, x_all.max() + 10, y_all.max() + 10, gsd)
    aoi_grid = Grid.from_bounds(epsg, *layout.aoi_bounds, gsd)
    return SitePlan(cfg, epsg, layout, world_grid, aoi_grid, alt_range, tuple(dates))


def _aoi_window(plan: SitePlan) -> tuple[slice, slice]:
    w, a = plan.world_grid, plan.aoi_grid
    c0 = round((a.x0_m - w.x0_m) / w.gsd_m)
    r0 = round((w.y0_m - a.y0_m) / w.gsd_m)
    return slice(r0, r0 + a.height), slice(c0, c0 + a.width)


def static_ground_albedo(plan: SitePlan) -> NDArrayf:
    """The ground albedo on the world grid (the same every date)."""
    return ground_albedo(plan.world_grid, plan.layout, _rng(plan.cfg.seed, _GROUND))


def simulate_date(plan: SitePlan, k: int, ground_alb: NDArrayf | None = None) -> SimulatedDate:
    """Rasterise date ``k``'s world and render its scenes (threads: ``render.workers``).

    :param ground_alb: :func:`static_ground_albedo` (computed when omitted).
    """
    cfg, dp = plan.cfg, plan.dates[k]
    t0 = time.perf_counter()
    if ground_alb is None:
        ground_alb = static_ground_albedo(plan)
    world = build_world(plan.layout, dp.state, plan.world_grid, ground_alb, _rng(cfg.seed, _TEXTURE, k))
    r = cfg.render
    pix_cells = cfg.sensor.gsd_m / plan.world_grid.gsd_m
    rad = radiance_map(world.dsm, world.albedo, plan.world_grid.gsd_m, dp.sun_elevation_deg, dp.sun_azimuth_deg,
                       r.ambient, 0.4 * pix_cells)  # fmt: skip
    t1 = time.perf_counter()

    def render(si: int) -> NDArrayf:
        sc = dp.scenes[si]
        i, j, _ = cast_rays(sc.camera, sc.width, sc.height, plan.world_grid, world.dsm, r.coarse_step_px)
        return form_image(rad, i, j, r.psf_sigma_px, r.dn_per_unit_radiance, r.dark_dn, r.electrons_per_dn,
                          r.read_noise_dn, _rng(cfg.seed, _NOISE, k, si))  # fmt: skip

    with ThreadPoolExecutor(max_workers=r.workers) as pool:
        images = tuple(pool.map(render, range(len(dp.scenes))))
    win = _aoi_window(plan)
    vol_raster = float(np.sum(world.pile_h[win], dtype=np.float64) * plan.world_grid.gsd_m**2)
    log.info("%s: world %.1f s, %d scenes rendered %.1f s; volume %.0f m3 (raster %.0f m3)", dp.date,
             t1 - t0, len(images), time.perf_counter() - t1, dp.state.volume_m3, vol_raster)  # fmt: skip
    return SimulatedDate(dp, images, world, vol_raster)


def measurement_records(plan: SitePlan) -> list[tuple[dt.date, float]]:
    """On-site tonnage records every ``measurements.interval_days`` from the first acquisition.

    ``tonnes = density * V(date) + offset + N(0, noise)``, ``V`` the true volume linearly
    interpolated between acquisition dates; records therefore coincide with acquisitions only
    where the two calendars meet.
    """
    m = plan.cfg.measurements
    days = np.array([(d.date - plan.dates[0].date).days for d in plan.dates], float)
    vols = np.array([d.state.volume_m3 for d in plan.dates])
    rng = _rng(plan.cfg.seed, _RECORDS)
    out = []
    t = 0.0
    while t <= days[-1] + 1e-9:
        v = float(np.interp(t, days, vols))
        day = plan.dates[0].date + dt.timedelta(days=round(t))
        out.append((day, m.density_t_m3 * v + m.offset_t + float(rng.normal(0.0, m.noise_t))))
        t += m.interval_days
    return out


# ----------------------------------------------------------------------------- output (edge)
def _iso_ms(when: dt.datetime) -> str:
    return when.astimezone(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"


def _satellite_id(stem: str) -> str:
    match = re.search(r"_ssc(\d+)d(\d+)_", stem)
    return f"ssc{match.group(1)}" if match else "unknown"


def scene_metadata(sc: Scene, dp: DatePlan) -> dict[str, Any]:
    """The Planet-like ``_metadata.json`` of a scene."""
    return {
        "id": sc.stem, "acquired": _iso_ms(sc.acquired), "satellite_id": _satellite_id(sc.stem),
        "view_angle_deg": round(sc.view_angle_deg, 4), "sun_elevation_deg": round(dp.sun_elevation_deg, 4),
        "sun_azimuth_deg": round(dp.sun_azimuth_deg, 4), "gsd_m": round(sc.gsd_m, 4), "width": sc.width,
        "height": sc.height,
    }  # fmt: skip


def scene_truth(sc: Scene) -> dict[str, Any]:
    """The truth record of a scene (``truth/cameras/<date>.json``)."""
    return {
        "id": sc.stem, "acquired": _iso_ms(sc.acquired), "width": sc.width, "height": sc.height,
        "K": sc.camera.K.tolist(), "R": sc.camera.R.tolist(), "center_ecef": sc.camera.center_ecef.tolist(),
        "perturbation_euler_rad": list(sc.euler_rad), "R_pert": sc.R_pert.tolist(),
        "rpc_fit_err_px": sc.rpc_fit_err_px, "rpc_true_fit_err_px": sc.rpc_true_fit_err_px,
        "rpc_true": sc.rpc_true.to_dict(), "geolocation_error_m": sc.geolocation_error_m,
        "incidence_deg": sc.incidence_deg, "view_angle_deg": sc.view_angle_deg, "azimuth_deg": sc.azimuth_deg,
        "target_utm": list(sc.target_utm), "gsd_m": sc.gsd_m,
    }  # fmt: skip


CAMERA_CONVENTION = (
    "Pinhole camera x ~ K R (X - C): X ECEF metres (EPSG:4978), (col,row) pixels with (0,0) the top-left "
    "corner of the top-left pixel. The delivered RPC models the perturbed camera: it projects X as "
    "true_cam(R_pert (X - C) + C), R_pert = euler_to_matrix(phi, theta, alpha) = Rx(phi) Ry(theta) Rz(alpha) "
    "(ECEF axes, radians, perturbation_euler_rad = [phi, theta, alpha]); the bundle-adjustment correction "
    "about C that restores the truth is R_pert^T. rpc_true is the same RPC fit to the unperturbed camera."
)


def run_simulation(cfg: SimConfig, outdir: str | Path, plan: SitePlan | None = None) -> SitePlan:
    """Generate the whole delivery and truth into ``outdir`` (files via :mod:`stockvol.io`).

    Dates are written one by one, so an interruption keeps the dates already finished.

    :param plan: :func:`plan_site`'s plan of ``cfg`` with its layout or piles replaced (e.g. another yard's
        objects, ``bench/zoo_rendered.py``); default ``plan_site(cfg)``.
    """
    from stockvol import io

    outdir = Path(outdir)
    t0 = time.perf_counter()
    plan = plan_site(cfg) if plan is None else plan
    s = cfg.site
    log.info("%s: %d dates x %d scenes of %d x %d px; world grid %d x %d at %.2f m; planned in %.1f s", cfg.name,
             len(plan.dates), cfg.sensor.n_scenes, cfg.sensor.width_px, cfg.sensor.height_px, plan.world_grid.width,
             plan.world_grid.height, plan.world_grid.gsd_m, time.perf_counter() - t0)  # fmt: skip
    xmin, ymin, xmax, ymax = plan.layout.aoi_bounds
    lon, lat = geo.utm_to_lonlat(np.array([xmin, xmax, xmax, xmin, xmin]), np.array([ymin, ymin, ymax, ymax, ymin]),
                                 plan.epsg)  # fmt: skip
    io.write_json(outdir / "aoi.geojson", {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": {"name": cfg.name, "ground_alt_m": s.ground_alt_m},
                      "geometry": {"type": "Polygon", "coordinates": [[[float(a), float(b)] for a, b in zip(lon, lat)]]}}],
    })  # fmt: skip
    ground_alb = static_ground_albedo(plan)
    win = _aoi_window(plan)
    slot_names = [sl.name for sl in plan.layout.slots]
    vol_rows, date_info = [], []
    for k, dp in enumerate(plan.dates):
        sim = simulate_date(plan, k, ground_alb)
        folder = outdir / f"{dp.date:%Y-%m-%d}"
        for sc, img in zip(dp.scenes, sim.images):
            stem = sc.stem + PRODUCT_SUFFIX
            io.write_image_uint16(folder / f"{stem}.tif", img)
            io.write_rpc(folder / f"{stem}_RPC.TXT", sc.rpc)
            io.write_json(folder / f"{stem}_metadata.json", scene_metadata(sc, dp))
        io.write_raster(outdir / "truth" / "dsm" / f"{dp.date:%Y-%m-%d}.tif", sim.world.dsm[win], plan.aoi_grid)
        io.write_raster(outdir / "truth" / "ground" / f"{dp.date:%Y-%m-%d}.tif", sim.world.ground[win], plan.aoi_grid)
        io.write_json(outdir / "truth" / "cameras" / f"{dp.date:%Y-%m-%d}.json", {
            "convention": CAMERA_CONVENTION, "date": f"{dp.date:%Y-%m-%d}", "scenes": [scene_truth(sc) for sc in dp.scenes],
            "pairs": [{"i": p.i, "j": p.j, "convergence_deg": p.convergence_deg, "overlap_x_m": p.overlap_x_m,
                       "overlap_y_m": p.overlap_y_m, "good": n in dp.coverage.good_pairs}
                      for n, p in enumerate(dp.coverage.pairs)],
        })  # fmt: skip
        vols = dp.state.volumes_m3()
        vol_rows.append([f"{dp.date:%Y-%m-%d}", dp.state.volume_m3] + [vols.get(nm, 0.0) for nm in slot_names])
        date_info.append({"date": f"{dp.date:%Y-%m-%d}", "acquired": _iso_ms(dp.acquired),
                          "sun_elevation_deg": dp.sun_elevation_deg, "sun_azimuth_deg": dp.sun_azimuth_deg,
                          "volume_m3": dp.state.volume_m3, "volume_raster_m3": sim.volume_raster_m3,
                          "n_piles": len(dp.state.piles), "n_machines_parts": len(dp.state.machines)})  # fmt: skip
        del sim
    io.write_csv(outdir / "truth" / "volumes.csv", ["date", "volume_m3"] + slot_names, vol_rows)
    recs = measurement_records(plan)
    io.write_csv(outdir / "measurements.csv", ["date", "tonnes"], [[f"{d:%Y-%m-%d}", round(t, 1)] for d, t in recs])
    io.write_json(outdir / "truth" / "site.json", {
        "preset": cfg.name, "seed": cfg.seed, "epsg": plan.epsg, "ground_alt_m": s.ground_alt_m,
        "ground": {"tilt_x": s.tilt_x, "tilt_y": s.tilt_y, "undulation_m": s.undulation_m,
                   "undulation_wavelength_m": s.undulation_wavelength_m, "flat": not (s.tilt_x or s.tilt_y or s.undulation_m)},
        "aoi_bounds_utm": list(plan.layout.aoi_bounds), "aoi_grid": plan.aoi_grid.to_dict(),
        "world_grid": plan.world_grid.to_dict(), "rpc_alt_range_m": list(plan.alt_range_m),
        "density_t_m3": cfg.measurements.density_t_m3, "offset_t": cfg.measurements.offset_t,
        "noise_t": cfg.measurements.noise_t, "heights": "ellipsoidal (WGS84) metres",
        "volume": "sum of exact pile volumes above the ground; machines and structures excluded",
        "piles": [{"name": sl.name, "kind": sl.kind} for sl in plan.layout.slots],
        "dates": date_info, "config": cfg.to_dict(),
    })  # fmt: skip
    log.info("%s: wrote %s in %.1f s", cfg.name, outdir, time.perf_counter() - t0)
    return plan


def load_config(name_or_path: str | Path) -> SimConfig:
    """A preset name (``tiny``, ``small``, ``skysat``) or a YAML path -> validated config."""
    from stockvol import io

    path = Path(name_or_path)
    if not path.exists() and (PRESET_DIR / f"{name_or_path}.yaml").exists():
        path = PRESET_DIR / f"{name_or_path}.yaml"
    return config_from_dict(io.read_yaml(path), source=str(path))


# ----------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="YAML config file, or a preset name: tiny, small, skysat")
    parser.add_argument("outdir", help="output folder (Planet-like delivery + truth/)")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--dates", type=int, help="override schedule.n_dates")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from stockvol import io

    try:
        cfg = load_config(args.config)
        if args.seed is not None:
            cfg = replace(cfg, seed=args.seed)
        if args.dates is not None:
            if args.dates < 1:
                raise ConfigError(f"--dates must be >= 1, got {args.dates}")
            cfg = replace(cfg, schedule=replace(cfg.schedule, n_dates=args.dates))
        run_simulation(cfg, args.outdir)
    except (ConfigError, io.InputError) as exc:
        log.error("%s", exc)
        return 2
    return 0

