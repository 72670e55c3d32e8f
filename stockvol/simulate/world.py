"""The synthetic stockyard: shapes with exact volumes, the site layout, per-date worlds.

Every object is a height field *above the ground* ``h(x, y) >= 0`` (metres) over UTM
``(x, y)`` metres.  The true DSM is ``ground(x, y) + max_objects h(x, y)`` (a 2.5-D world:
the renderer sees a machine's boom as a thin wall).  Stockpiles never overlap each other or
any structure, so the true stockpile volume is the sum of their exact volumes
(:meth:`Windrow.volume_m3`, ...), independent of the ground's tilt.  Machines and structures
are in the DSM but never in the volume.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Protocol

import cv2
import numpy as np
from scipy import integrate

from stockvol._typing import NDArrayf
from stockvol.grid import Grid
from stockvol.simulate.config import SimConfig

log = logging.getLogger(__name__)

#: material codes of :attr:`World.material`
GROUND, COAL, ROOF, CONCRETE, MACHINE, SOIL, BALLAST = range(7)
#: mean albedo of each material code
ALBEDO = np.array([0.32, 0.075, 0.55, 0.42, 0.62, 0.24, 0.36], dtype=np.float32)
#: log-albedo texture amplitude of each material code
TEXTURE_AMP = np.array([0.22, 0.40, 0.06, 0.10, 0.05, 0.25, 0.30], dtype=np.float32)


class Shape(Protocol):
    """A height field above the ground, metres, with a UTM bounding box."""

    material: int

    def height(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf: ...

    def bbox(self) -> tuple[float, float, float, float]: ...


def _local(x_m: NDArrayf, y_m: NDArrayf, cx: float, cy: float, azimuth_rad: float) -> tuple[NDArrayf, NDArrayf]:
    """Coordinates along (``u``) and across (``v``) an axis at ``azimuth_rad`` (from east, CCW)."""
    c, s = math.cos(azimuth_rad), math.sin(azimuth_rad)
    dx, dy = x_m - cx, y_m - cy
    return dx * c + dy * s, -dx * s + dy * c


def _rect_bbox(cx: float, cy: float, length: float, width: float, az: float) -> tuple[float, float, float, float]:
    c, s = abs(math.cos(az)), abs(math.sin(az))
    hx = 0.5 * (length * c + width * s)
    hy = 0.5 * (length * s + width * c)
    return (cx - hx, cy - hy, cx + hx, cy + hy)


@dataclass(frozen=True)
class Windrow:
    """A hipped windrow: ``h = min(H, t d, t_f (cut - u))``, ``d`` = distance to the base rectangle's edge.

    The base is a ``length_m x width_m`` rectangle centred at UTM ``(x_m, y_m)`` with its long
    axis at ``azimuth_rad`` (from east, counter-clockwise); ``u`` runs along it from the start
    end (``u = 0``) to ``length_m``.  Side and end slopes are ``slope = tan(repose)``; the
    section is triangular when ``height_m = slope width_m / 2`` and trapezoidal below.
    A reclaimer's cut face at ``u = cut_m`` with slope ``face_slope`` truncates the far end.
    Berms and rail ballast use the same shape.
    """

    x_m: float
    y_m: float
    length_m: float
    width_m: float
    height_m: float
    slope: float
    azimuth_rad: float = 0.0
    cut_m: float = math.inf
    face_slope: float = 1.7
    material: int = COAL

    def height(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        u, v = _local(x_m, y_m, self.x_m, self.y_m, self.azimuth_rad)
        u = u + 0.5 * self.length_m
        v = v + 0.5 * self.width_m
        d = np.minimum(np.minimum(u, self.length_m - u), np.minimum(v, self.width_m - v))
        h = np.minimum(self.height_m, self.slope * d)
        if math.isfinite(self.cut_m):
            h = np.minimum(h, self.face_slope * (self.cut_m - u))
        return np.maximum(h, 0.0)

    def area_at(self, z: float) -> float:
        """Horizontal section area at height ``z`` above the ground, m²."""
        t = self.slope
        end = self.length_m - z / t
        if math.isfinite(self.cut_m):
            end = min(end, self.cut_m - z / self.face_slope)
        return max(0.0, end - z / t) * max(0.0, self.width_m - 2.0 * z / t)

    def volume_m3(self) -> float:
        """Exact volume, m³: ``∫ A(z) dz`` of the piecewise-quadratic section area."""
        top = min(self.height_m, 0.5 * self.slope * self.width_m)
        breaks = []
        if math.isfinite(self.cut_m):
            # where the face stops meeting the hipped end, and where the cut face meets the start
            k = 1.0 / self.slope - 1.0 / self.face_slope
            if k > 0:
                breaks.append((self.length_m - self.cut_m) / k)
            breaks.append(self.cut_m / (1.0 / self.slope + 1.0 / self.face_slope))
        breaks = [b for b in breaks if 0.0 < b < top]
        value, _ = integrate.quad(self.area_at, 0.0, top, points=breaks or None, epsabs=0.0, epsrel=1e-12, limit=200)
        return float(value)

    def bbox(self) -> tuple[float, float, float, float]:
        return _rect_bbox(self.x_m, self.y_m, self.length_m, self.width_m, self.azimuth_rad)


@dataclass(frozen=True)
class Cone:
    """A (truncated) cone: ``h = min(H, t (R - r))`` centred at UTM ``(x_m, y_m)``."""

    x_m: float
    y_m: float
    radius_m: float
    height_m: float
    slope: float
    material: int = COAL

    def height(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        r = np.hypot(x_m - self.x_m, y_m - self.y_m)
        return np.maximum(np.minimum(self.height_m, self.slope * (self.radius_m - r)), 0.0)

    def volume_m3(self) -> float:
        """Exact volume, m³: ``π (R² h - R h²/t + h³/(3 t²))`` with ``h = min(H, t R)``."""
        t, r0 = self.slope, self.radius_m
        h = min(self.height_m, t * r0)
        return float(math.pi * (r0 * r0 * h - r0 * h * h / t + h**3 / (3.0 * t * t)))

    def bbox(self) -> tuple[float, float, float, float]:
        r = self.radius_m
        return (self.x_m - r, self.y_m - r, self.x_m + r, self.y_m + r)


@dataclass(frozen=True)
class IrregularPile:
    """A star-shaped pile: ``h = min(H, t R (1 - r / ρ(θ)))`` with ``ρ(θ) = R (1 + Σ a_k cos(kθ + φ_k))``.

    The harmonics ``k = 2, 3, ...`` make the footprint lobed; the slope along each azimuth is
    ``t R / ρ(θ)``, about the angle of repose.  Exact volume
    ``(∫ρ² dθ) ∫_0^1 min(H, t R (1 - s)) s ds`` with ``∫ρ² dθ = R² π (2 + Σ a_k²)``.
    """

    x_m: float
    y_m: float
    radius_m: float
    height_m: float
    slope: float
    amps: tuple[float, ...]
    phases: tuple[float, ...]
    material: int = COAL

    def _rho(self, theta: NDArrayf) -> NDArrayf:
        rho = np.ones_like(theta)
        for k, (a, p) in enumerate(zip(self.amps, self.phases), start=2):
            rho = rho + a * np.cos(k * theta + p)
        return self.radius_m * rho

    def height(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        dx, dy = x_m - self.x_m, y_m - self.y_m
        s = np.hypot(dx, dy) / self._rho(np.arctan2(dy, dx))
        apex = self.slope * self.radius_m
        return np.maximum(np.minimum(self.height_m, apex * (1.0 - s)), 0.0)

    def volume_m3(self) -> float:
        apex = self.slope * self.radius_m
        cap = min(self.height_m, apex)
        q = 1.0 - cap / apex
        radial = cap * q * q / 2.0 + apex * (1.0 / 6.0 - q * q / 2.0 + q**3 / 3.0)
        angular = self.radius_m**2 * math.pi * (2.0 + sum(a * a for a in self.amps))
        return float(angular * radial)

    def bbox(self) -> tuple[float, float, float, float]:
        r = self.radius_m * (1.0 + sum(abs(a) for a in self.amps))
        return (self.x_m - r, self.y_m - r, self.x_m + r, self.y_m + r)


@dataclass(frozen=True)
class Box:
    """A rectangular block (building, conveyor gallery, machine part), optional pitched roof.

    ``h = height_m + ridge_m (1 - 2|v| / width_m)`` inside the ``length_m x width_m`` rectangle
    centred at UTM ``(x_m, y_m)``, long axis at ``azimuth_rad`` (from east, CCW).
    """

    x_m: float
    y_m: float
    length_m: float
    width_m: float
    height_m: float
    azimuth_rad: float = 0.0
    ridge_m: float = 0.0
    material: int = ROOF

    def height(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        u, v = _local(x_m, y_m, self.x_m, self.y_m, self.azimuth_rad)
        inside = (np.abs(u) <= 0.5 * self.length_m) & (np.abs(v) <= 0.5 * self.width_m)
        h = self.height_m + self.ridge_m * (1.0 - 2.0 * np.abs(v) / self.width_m)
        return np.where(inside, h, 0.0)

    def bbox(self) -> tuple[float, float, float, float]:
        return _rect_bbox(self.x_m, self.y_m, self.length_m, self.width_m, self.azimuth_rad)


Pile = Windrow | Cone | IrregularPile


@dataclass(frozen=True)
class PileSlot:
    """A place in the yard that holds at most one pile; its shape changes from date to date.

    :ivar name: column name in ``volumes.csv`` (``W01``..., ``C01``..., ``I01``...).
    :ivar kind: ``"windrow"``, ``"cone"`` or ``"irregular"``.
    :ivar base: the pile at its largest (full length / radius).
    """

    name: str
    kind: str
    base: Pile


@dataclass(frozen=True)
class Road:
    """A painted road strip (albedo only): axis-aligned centre line from ``(x0, y0)`` to ``(x1, y1)``."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    width_m: float


@dataclass(frozen=True)
class Lane:
    """A machine lane (rail track) along x between ``x0_m`` and ``x1_m`` at northing ``y_m``."""

    x0_m: float
    x1_m: float
    y_m: float
    boom_m: float  #: reach of a machine boom over the piles, metres


@dataclass(frozen=True)
class SiteLayout:
    """Everything static about the site (UTM metres, EPSG ``epsg``)."""

    epsg: int
    aoi_bounds: tuple[float, float, float, float]  #: (xmin, ymin, xmax, ymax) of the AOI
    structures: tuple[Box | Windrow, ...]  #: buildings, conveyors, berms, rail ballast
    roads: tuple[Road, ...]
    lanes: tuple[Lane, ...]
    slots: tuple[PileSlot, ...]
    ground_alt_m: float
    tilt_x: float
    tilt_y: float
    undulation_m: float
    undulation_wavelength_m: float

    @property
    def center(self) -> tuple[float, float]:
        b = self.aoi_bounds
        return (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))

    def ground_grid(self, grid: Grid) -> NDArrayf:
        """:meth:`ground` at every cell centre of ``grid``, ``(H, W)`` (separable: fast)."""
        cx, cy = self.center
        dx = grid.x0_m + (np.arange(grid.width) + 0.5) * grid.gsd_m - cx
        dy = grid.y0_m - (np.arange(grid.height) + 0.5) * grid.gsd_m - cy
        g = self.ground_alt_m + self.tilt_x * dx[None, :] + self.tilt_y * dy[:, None]
        if self.undulation_m:
            k = 2.0 * math.pi / self.undulation_wavelength_m
            g = g + self.undulation_m * np.sin(k * dx + 0.7)[None, :] * np.cos(0.8 * k * dy - 0.3)[:, None]
        return np.broadcast_to(g, grid.shape).astype(np.float64)

    def ground(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        """Ground height above the ellipsoid, metres, at UTM ``(x_m, y_m)``."""
        cx, cy = self.center
        dx, dy = np.asarray(x_m) - cx, np.asarray(y_m) - cy
        g = self.ground_alt_m + self.tilt_x * dx + self.tilt_y * dy
        if self.undulation_m:
            k = 2.0 * math.pi / self.undulation_wavelength_m
            g = g + self.undulation_m * np.sin(k * dx + 0.7) * np.cos(0.8 * k * dy - 0.3)
        return g


@dataclass(frozen=True)
class DateState:
    """The changing part of one date: the piles present (with slot names) and the machines."""

    piles: tuple[tuple[str, Pile], ...]
    machines: tuple[Box, ...]

    def volumes_m3(self) -> dict[str, float]:
        """Exact volume of each pile present, m³, by slot name."""
        return {name: p.volume_m3() for name, p in self.piles}

    @property
    def volume_m3(self) -> float:
        return float(sum(self.volumes_m3().values()))


def evolve_piles(layout: SiteLayout, cfg: SimConfig, n_dates: int, rng: np.random.Generator) -> list[DateState]:
    """The piles and machines of each date: stacking (growth), reclaiming (cuts), moves.

    Windrows grow or shrink from their start end (a random walk of the length fraction
    in [0.35, 1]), are partly reclaimed with a cut face at random, and sometimes absent; cones
    and irregular piles change height; machines move along their lanes.
    """
    p = cfg.piles
    frac = {s.name: float(rng.uniform(0.5, 1.0)) for s in layout.slots}
    hfac = {s.name: float(rng.uniform(0.75, 1.0)) for s in layout.slots}
    heights_machine = [float(rng.uniform(22.0, 38.0)) for _ in layout.lanes]
    states = []
    for _ in range(n_dates):
        piles: list[tuple[str, Pile]] = []
        for slot in layout.slots:
            frac[slot.name] = float(np.clip(frac[slot.name] + rng.normal(0.0, 0.15), 0.35, 1.0))
            hfac[slot.name] = float(np.clip(hfac[slot.name] + rng.normal(0.0, 0.08), 0.6, 1.0))
            if rng.uniform() < p.absent_probability:
                continue
            base = slot.base
            if isinstance(base, Windrow):
                length = base.length_m * frac[slot.name]
                start = base.x_m - base.length_m / 2
                height = max(p.height_m[0], base.height_m * hfac[slot.name])
                width = min(base.width_m, 2.0 * height / base.slope + (base.width_m - 2.0 * base.height_m / base.slope))
                cut = math.inf
                if rng.uniform() < p.reclaim_probability:
                    cut = float(rng.uniform(0.4, 0.9)) * length + height / base.face_slope
                pile: Pile = replace(base, x_m=start + length / 2, length_m=length, width_m=width, height_m=height, cut_m=cut)
            elif isinstance(base, Cone):
                pile = replace(base, height_m=max(p.height_m[0] * 0.8, base.height_m * hfac[slot.name]))
            else:
                pile = replace(base, height_m=base.height_m * (0.7 + 0.3 * hfac[slot.name]))
            piles.append((slot.name, pile))
        machines: list[Box] = []
        n_m = min(cfg.site.n_machines, len(layout.lanes))
        for li in sorted(rng.choice(len(layout.lanes), size=n_m, replace=False)) if n_m else []:
            lane = layout.lanes[li]
            mh = heights_machine[li]
            mx = float(rng.uniform(lane.x0_m + 20.0, lane.x1_m - 20.0))
            side = 1.0 if (li == 0 or rng.uniform() < 0.6) else -1.0
            az = side * math.pi / 2 + float(rng.uniform(-0.35, 0.35))
            reach = 0.8 * lane.boom_m
            ca, sa = math.cos(az), math.sin(az)
            machines.append(Box(mx, lane.y_m, 4.0, 4.0, mh, 0.0, 0.0, MACHINE))
            machines.append(Box(mx + ca * reach / 2, lane.y_m + sa * reach / 2, reach, 2.5, mh - 6.0, az, 0.0, MACHINE))
            machines.append(Box(mx - ca * 7.0, lane.y_m - sa * 7.0, 6.0, 5.0, mh * 0.45, az, 0.0, MACHINE))
        # one crane on the north band, its jib turning between dates
        b = layout.aoi_bounds
        crx, cry = 0.5 * (b[0] + b[2]) + 0.25 * (b[2] - b[0]), b[3] - 0.35 * max(0.12 * (b[3] - b[1]), 22.0)
        jaz = float(rng.uniform(0, 2 * math.pi))
        jib = min(40.0, 0.15 * (b[2] - b[0]))
        machines.append(Box(crx, cry, 2.5, 2.5, 36.0, 0.0, 0.0, MACHINE))
        machines.append(Box(crx + math.cos(jaz) * jib / 2, cry + math.sin(jaz) * jib / 2, jib, 2.0, 33.0, jaz, 0.0, MACHINE))
        states.append(DateState(tuple(piles), tuple(machines)))
    return states


@dataclass(frozen=True)
class World:
    """One date's world on a UTM grid (cell centres).

    :ivar grid: the world grid (covers every scene footprint).
    :ivar ground: ``(H, W)`` ground height, metres above the ellipsoid.
    :ivar dsm: ``(H, W)`` true surface height, metres above the ellipsoid.
    :ivar pile_h: ``(H, W)`` stockpile height above the ground (0 elsewhere), metres.
    :ivar albedo: ``(H, W)`` float32 surface albedo in (0, 1).
    """

    grid: Grid
    ground: NDArrayf
    dsm: NDArrayf
    pile_h: NDArrayf
    albedo: NDArrayf


def _window(grid: Grid, bbox: tuple[float, float, float, float]) -> tuple[slice, slice] | None:
    r0, c0 = grid.index(bbox[0], bbox[3])
    r1, c1 = grid.index(bbox[2], bbox[1])
    r0, c0 = max(int(r0), 0), max(int(c0), 0)
    r1, c1 = min(int(r1) + 1, grid.height), min(int(c1) + 1, grid.width)
    if r0 >= r1 or c0 >= c1:
        return None
    return slice(r0, r1), slice(c0, c1)


def _paint(grid: Grid, shapes: list[tuple[int, object]], hmax: NDArrayf, owner: NDArrayf, material: NDArrayf) -> None:
    """Z-buffer ``shapes`` (index, shape) into ``hmax`` (height above ground), recording owner and material."""
    xs = grid.x0_m + (np.arange(grid.width) + 0.5) * grid.gsd_m
    ys = grid.y0_m - (np.arange(grid.height) + 0.5) * grid.gsd_m
    for idx, shape in shapes:
        win = _window(grid, shape.bbox())  # type: ignore[attr-defined]
        if win is None:
            continue
        xx, yy = np.meshgrid(xs[win[1]], ys[win[0]])
        h = shape.height(xx, yy)  # type: ignore[attr-defined]
        sub = hmax[win]
        upd = h > sub
        sub[upd] = h[upd]
        owner[win][upd] = idx
        material[win][upd] = shape.material  # type: ignore[attr-defined]


def fractal_noise(shape: tuple[int, int], scales_cells: tuple[float, ...], weights: tuple[float, ...],
                  rng: np.random.Generator) -> NDArrayf:  # fmt: skip
    """Sum of smooth random fields (bicubic up-sampled white noise), unit standard deviation.

    :param shape: ``(rows, cols)`` output.
    :param scales_cells: feature size of each octave, in cells.
    :param weights: amplitude of each octave.
    :returns: float32 ``shape`` array with mean ~0 and std 1.
    """
    out = np.zeros(shape, np.float32)
    for scale, w in zip(scales_cells, weights):
        if scale <= 1.0:  # white noise (uniform: cheaper, unit variance after scaling)
            out += (w * math.sqrt(12.0)) * (rng.random(shape, dtype=np.float32) - np.float32(0.5))
            continue
        small = rng.standard_normal((int(shape[0] / scale) + 3, int(shape[1] / scale) + 3), dtype=np.float32)
        big = cv2.resize(small, (int(small.shape[1] * scale), int(small.shape[0] * scale)), interpolation=cv2.INTER_CUBIC)
        out += w * big[: shape[0], : shape[1]] / 0.55
    out -= out.mean()
    out /= max(float(out.std()), 1e-6)
    return out


def ground_albedo(grid: Grid, layout: SiteLayout, rng: np.random.Generator) -> NDArrayf:
    """Static ground albedo: multi-scale soil/gravel noise, darker roads with white markings."""
    g = grid.gsd_m
    noise = fractal_noise(grid.shape, (1.0, 4.0 / g, 16.0 / g, 80.0 / g), (0.5, 0.8, 0.7, 0.6), rng)
    alb = ALBEDO[GROUND] * np.exp(TEXTURE_AMP[GROUND] * noise)
    xs = grid.x0_m + (np.arange(grid.width) + 0.5) * g
    ys = grid.y0_m - (np.arange(grid.height) + 0.5) * g
    for road in layout.roads:
        horizontal = abs(road.y1_m - road.y0_m) < abs(road.x1_m - road.x0_m)
        bbox = (min(road.x0_m, road.x1_m) - road.width_m, min(road.y0_m, road.y1_m) - road.width_m,
                max(road.x0_m, road.x1_m) + road.width_m, max(road.y0_m, road.y1_m) + road.width_m)  # fmt: skip
        win = _window(grid, bbox)
        if win is None:
            continue
        xx, yy = np.meshgrid(xs[win[1]], ys[win[0]])
        across = (yy - road.y0_m) if horizontal else (xx - road.x0_m)
        along = xx if horizontal else yy
        lo = min(road.x0_m, road.x1_m) if horizontal else min(road.y0_m, road.y1_m)
        hi = max(road.x0_m, road.x1_m) if horizontal else max(road.y0_m, road.y1_m)
        on = (np.abs(across) < road.width_m / 2) & (along >= lo) & (along <= hi)
        sub = alb[win]
        sub[on] = (0.14 * np.exp(0.12 * noise[win][on])).astype(np.float32)
        dash = on & (np.abs(across) < 0.3) & (np.mod(along, 9.0) < 3.0)
        edge = on & (np.abs(np.abs(across) - (road.width_m / 2 - 0.6)) < 0.25)
        sub[dash | edge] = 0.65
    return alb.astype(np.float32)


def build_world(
    layout: SiteLayout, state: DateState, grid: Grid, ground_alb: NDArrayf, rng: np.random.Generator
) -> World:
    """Rasterise one date on ``grid``: ground, DSM, pile heights and albedo.

    :param ground_alb: the static ground albedo on ``grid`` (:func:`ground_albedo`).
    :param rng: the date's generator (coal texture changes with every re-stacking).
    """
    ground = layout.ground_grid(grid)
    hmax = np.zeros(grid.shape, np.float64)
    owner = np.full(grid.shape, -1, np.int32)
    material = np.zeros(grid.shape, np.int8)
    piles = [p for _, p in state.piles]
    _paint(grid, list(enumerate(piles)), hmax, owner, material)
    pile_h = np.where(owner >= 0, hmax, 0.0)
    others = list(layout.structures) + list(state.machines)
    _paint(grid, [(len(piles) + i, s) for i, s in enumerate(others)], hmax, owner, material)
    dsm = ground + hmax
    g = grid.gsd_m
    coal_noise = fractal_noise(grid.shape, (1.0, 2.0, 1.5 / g, 6.0 / g), (0.8, 0.6, 0.5, 0.4), rng)
    rest_noise = fractal_noise(grid.shape, (1.0, 3.0 / g), (0.5, 0.5), rng)
    amp = TEXTURE_AMP[material.astype(np.intp)]
    base = ALBEDO[material.astype(np.intp)]
    noise = np.where(material == COAL, coal_noise, rest_noise)
    albedo = np.where(material == GROUND, ground_alb, base * np.exp(amp * noise)).astype(np.float32)
    return World(grid, ground, dsm, pile_h, albedo)
