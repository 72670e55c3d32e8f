"""Simulator configuration: frozen dataclasses, one per YAML section, validated on load.

A config file (``config/sim/<preset>.yaml``) has the top-level keys ``name``, ``seed`` and the
sections ``site``, ``piles``, ``sensor``, ``schedule``, ``render`` and ``measurements``; every
key of a section is a field below (unit in its name or comment).  Missing keys take the
defaults (the full-size ``skysat`` preset); an unknown key or a value of the wrong type raises
:class:`ConfigError` naming the file, the key and the allowed keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, get_type_hints


class ConfigError(ValueError):
    """A bad simulator configuration; the message names the file and the key."""


@dataclass(frozen=True)
class SiteConfig:
    """The stockyard (AOI) and its ground.

    Ground height is ellipsoidal (WGS84) metres: ``ground_alt_m + tilt_x * dx_m + tilt_y * dy_m +
    undulation`` with ``dx_m, dy_m`` the UTM offsets from the AOI centre.
    """

    center_lon: float = 32.02  #: AOI centre longitude, degrees
    center_lat: float = -28.80  #: AOI centre latitude, degrees
    width_m: float = 1600.0  #: AOI extent east-west, metres
    height_m: float = 1000.0  #: AOI extent north-south, metres
    ground_alt_m: float = 30.0  #: ground height above the ellipsoid at the AOI centre, metres
    tilt_x: float = 0.0  #: ground slope towards east, m/m
    tilt_y: float = 0.0  #: ground slope towards north, m/m
    undulation_m: float = 0.0  #: amplitude of a gentle sinusoidal undulation, metres
    undulation_wavelength_m: float = 400.0  #: its wavelength, metres
    dsm_gsd_m: float = 0.5  #: cell size of the true DSM and of the rendered world, metres
    n_buildings: int = 8  #: buildings in the northern service band
    n_machines: int = 4  #: stacker/reclaimers moving between dates (one per lane at most)


@dataclass(frozen=True)
class PileConfig:
    """Stockpile shapes (all heights above ground, metres; angles degrees)."""

    height_m: tuple[float, float] = (5.0, 20.0)  #: windrow/cone height range
    length_m: tuple[float, float] = (100.0, 500.0)  #: windrow base length range
    repose_deg: tuple[float, float] = (35.0, 38.0)  #: angle of repose range
    top_width_m: tuple[float, float] = (0.0, 8.0)  #: flat-top width (0 = triangular section)
    reclaim_face_deg: float = 60.0  #: slope of a reclaimer's cut face
    reclaim_probability: float = 0.35  #: chance a windrow is partly reclaimed on a date
    absent_probability: float = 0.08  #: chance a pile slot is empty on a date
    cone_yard_fraction: float = 0.2  #: western fraction of the yard holding cones/irregular piles
    lane_m: float = 12.0  #: machine lane between bays (rail + clearance)
    gap_m: float = 15.0  #: minimum gap between piles of one bay


@dataclass(frozen=True)
class SensorConfig:
    """One SkySat-like pass per date: a pinhole frame camera per scene."""

    n_scenes: int = 8  #: scenes per date (6-10 for SkySat)
    width_px: int = 3199  #: scene columns
    height_px: int = 1349  #: scene rows
    gsd_m: float = 0.72  #: nadir ground sample distance, metres (sets the focal length)
    orbit_alt_m: float = 500_000.0  #: orbit height above the ellipsoid, metres
    ground_speed_m_s: float = 7060.0  #: sub-satellite point speed, m/s
    cross_track_offset_m: float = 120_000.0  #: ground-track distance from the AOI (sets the roll)
    track_azimuth_deg: float = 190.0  #: heading of the ground track, degrees clockwise from north
    pass_duration_s: float = 40.0  #: time between the first and last scene, seconds
    target_spread_m: float = 600.0  #: along-track spread of the scene aim points, metres
    target_jitter_m: float = 150.0  #: random cross-track shift of the aim points, metres
    geolocation_error_m: tuple[float, float] = (10.0, 30.0)  #: pass-wide attitude bias, ground metres
    relative_error_m: tuple[float, float] = (1.0, 3.0)  #: extra per-scene attitude error, ground metres
    rpc_alt_margin_m: tuple[float, float] = (-50.0, 100.0)  #: RPC height range about the ground
    min_convergence_deg: float = 5.0  #: pair requirement: minimum convergence angle
    max_convergence_deg: float = 35.0  #: pair requirement: maximum convergence angle
    min_pair_overlap_m: float = 200.0  #: pair requirement: footprint ∩ AOI extent in x and y


@dataclass(frozen=True)
class ScheduleConfig:
    """Acquisition dates and times."""

    start_date: str = "2020-04-13"  #: first acquisition date (ISO)
    n_dates: int = 5  #: number of acquisition dates
    interval_days: float = 14.0  #: mean spacing of the dates, days
    jitter_days: float = 3.0  #: random spread of the spacing, days
    time_utc_h: float = 7.8  #: mean acquisition time of day, hours UTC
    time_jitter_h: float = 0.6  #: random spread of the time of day, hours


@dataclass(frozen=True)
class RenderConfig:
    """Image formation."""

    coarse_step_px: int = 16  #: grid step of the exact ray computations, pixels
    psf_sigma_px: float = 0.6  #: Gaussian PSF standard deviation, pixels
    ambient: float = 0.25  #: sky-light fraction of the Lambertian shading
    dn_per_unit_radiance: float = 5200.0  #: DN of albedo 1 under a sun at zenith
    dark_dn: float = 60.0  #: dark offset, DN
    electrons_per_dn: float = 10.0  #: gain for the shot noise, e-/DN
    read_noise_dn: float = 2.0  #: read noise standard deviation, DN
    workers: int = 2  #: scenes rendered in parallel (threads)


@dataclass(frozen=True)
class MeasurementConfig:
    """On-site tonnage records (``measurements.csv``)."""

    density_t_m3: float = 0.85  #: bulk density, tonnes per cubic metre
    offset_t: float = 25_000.0  #: constant offset (stock outside the AOI), tonnes
    noise_t: float = 2_000.0  #: standard deviation of the record noise, tonnes
    interval_days: float = 7.0  #: spacing of the records, days (from the first acquisition)


@dataclass(frozen=True)
class SimConfig:
    """A whole simulation: the sections above plus a name and a seed."""

    name: str = "skysat"
    seed: int = 1
    site: SiteConfig = field(default_factory=SiteConfig)
    piles: PileConfig = field(default_factory=PileConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    measurements: MeasurementConfig = field(default_factory=MeasurementConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), as in the YAML file."""
        return _to_plain(dataclasses.asdict(self))


def _to_plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    return obj


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check/convert one scalar or pair value against its type hint."""
    hint_s = str(hint)
    if hint_s.startswith("tuple"):
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise ConfigError(f"{where}: expected a list of two numbers [min, max], got {value!r}")
        lo, hi = (_coerce(v, float, where) for v in value)
        if lo > hi:
            raise ConfigError(f"{where}: min {lo} > max {hi}")
        return (lo, hi)
    if hint is bool or hint_s == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is int or hint_s == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float or hint_s == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str or hint_s == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {hint_s}")  # pragma: no cover


def _section(cls: type, data: Any, where: str) -> Any:
    if data is None:
        return cls()
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of keys, got {type(data).__name__}")
    hints = get_type_hints(cls)
    allowed = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        if key not in allowed:
            raise ConfigError(f"{where}: unknown key {key!r} (allowed: {', '.join(allowed)})")
        kwargs[key] = _coerce(value, hints[key], f"{where}.{key}")
    return cls(**kwargs)


_SECTIONS = {
    "site": SiteConfig,
    "piles": PileConfig,
    "sensor": SensorConfig,
    "schedule": ScheduleConfig,
    "render": RenderConfig,
    "measurements": MeasurementConfig,
}


def config_from_dict(data: Any, source: str = "<config>") -> SimConfig:
    """Validate a parsed YAML mapping into a :class:`SimConfig`.

    :param data: the mapping (``name``, ``seed`` and the section mappings).
    :param source: file name used in error messages.
    :raises ConfigError: unknown key, wrong type or an inconsistent value.

    >>> config_from_dict({"name": "t", "sensor": {"n_scenes": 3}}).sensor.n_scenes
    3
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the config must be a mapping of sections")
    top = {"name", "seed", *_SECTIONS}
    for key in data:
        if key not in top:
            raise ConfigError(f"{source}: unknown key {key!r} (allowed: {', '.join(sorted(top))})")
    kwargs: dict[str, Any] = {name: _section(cls, data.get(name), f"{source}: {name}") for name, cls in _SECTIONS.items()}
    if "name" in data:
        kwargs["name"] = _coerce(data["name"], str, f"{source}: name")
    if "seed" in data:
        kwargs["seed"] = _coerce(data["seed"], int, f"{source}: seed")
    cfg = SimConfig(**kwargs)
    _check(cfg, source)
    return cfg


def _check(cfg: SimConfig, source: str) -> None:
    """Value checks that the types cannot express."""
    s, p, n, sc = cfg.site, cfg.piles, cfg.sensor, cfg.schedule
    positive = {
        "site.width_m": s.width_m, "site.height_m": s.height_m, "site.dsm_gsd_m": s.dsm_gsd_m,
        "sensor.width_px": n.width_px, "sensor.height_px": n.height_px, "sensor.gsd_m": n.gsd_m,
        "sensor.orbit_alt_m": n.orbit_alt_m, "schedule.n_dates": sc.n_dates, "sensor.n_scenes": n.n_scenes,
        "render.coarse_step_px": cfg.render.coarse_step_px, "piles.height_m[0]": p.height_m[0],
        "piles.length_m[0]": p.length_m[0], "render.workers": cfg.render.workers,
    }  # fmt: skip
    for key, value in positive.items():
        if not value > 0:
            raise ConfigError(f"{source}: {key} must be > 0, got {value}")
    if n.n_scenes < 2:
        raise ConfigError(f"{source}: sensor.n_scenes must be >= 2 for stereo, got {n.n_scenes}")
    if not (0.0 < p.repose_deg[0] and p.repose_deg[1] < 60.0):
        raise ConfigError(f"{source}: piles.repose_deg must lie in (0, 60) degrees, got {p.repose_deg}")
    if not p.repose_deg[1] < p.reclaim_face_deg < 90.0:
        raise ConfigError(f"{source}: piles.reclaim_face_deg must lie between the repose angle and 90")
    if not 0.0 <= p.cone_yard_fraction < 0.6:
        raise ConfigError(f"{source}: piles.cone_yard_fraction must lie in [0, 0.6)")
    if not 0.25 <= s.dsm_gsd_m <= 1.0:
        raise ConfigError(f"{source}: site.dsm_gsd_m must lie in [0.25, 1.0] m, got {s.dsm_gsd_m}")
    try:
        import datetime as _dt

        _dt.date.fromisoformat(sc.start_date)
    except ValueError as exc:
        raise ConfigError(f"{source}: schedule.start_date {sc.start_date!r} is not an ISO date") from exc
