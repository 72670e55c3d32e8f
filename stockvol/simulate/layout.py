"""The simulated site's layout: service bands, a cone yard and bays of windrows (see :func:`generate_layout`)."""

from __future__ import annotations

import logging
import math

import numpy as np

from stockvol.simulate.config import SimConfig
from stockvol.simulate.world import (
    BALLAST,
    COAL,
    CONCRETE,
    ROOF,
    SOIL,
    Box,
    Cone,
    IrregularPile,
    Lane,
    PileSlot,
    Road,
    SiteLayout,
    Windrow,
)

log = logging.getLogger(__name__)


def generate_layout(cfg: SimConfig, epsg: int, center_utm: tuple[float, float], rng: np.random.Generator) -> SiteLayout:
    """Lay out a coal-terminal-like yard in the AOI.

    North band: buildings, a crane pad and a conveyor gallery with transfer towers.  South band:
    a berm and a rail line.  The yard between them: a western cone yard (cones and irregular
    piles on a grid of cells) and east-west bays of windrows separated by machine lanes.

    :param center_utm: AOI centre, UTM metres.
    :param rng: the site's random generator.
    """
    s, p = cfg.site, cfg.piles
    cx, cy = center_utm
    xmin, xmax = cx - s.width_m / 2, cx + s.width_m / 2
    ymin, ymax = cy - s.height_m / 2, cy + s.height_m / 2
    north = max(0.12 * s.height_m, 22.0)
    south = max(0.08 * s.height_m, 14.0)
    road_w = 8.0 if s.width_m > 500 else 6.0
    structures, roads = _service_bands(cfg, center_utm, north, south, road_w, rng)

    # the yard
    y_top = ymax - north - road_w
    y_bot = ymin + south
    x_split = xmin + p.cone_yard_fraction * s.width_m
    slots: list[PileSlot] = []
    if p.cone_yard_fraction > 0:
        roads.append(Road(x_split, y_bot, x_split, y_top, road_w))
        slots += _cone_yard(cfg, (xmin, y_bot, x_split, y_top), rng)
    x0 = (x_split + road_w / 2 + 3.0) if p.cone_yard_fraction > 0 else xmin + 5.0
    lanes, ballast, windrows, n_bays = _windrow_bays(cfg, (x0, y_bot, xmax - 5.0, y_top), rng)
    structures += ballast
    slots += windrows
    log.debug("layout: %d pile slots, %d bays, %d structures", len(slots), n_bays, len(structures))
    return SiteLayout(
        epsg, (xmin, ymin, xmax, ymax), tuple(structures), tuple(roads), tuple(lanes), tuple(slots),
        s.ground_alt_m, s.tilt_x, s.tilt_y, s.undulation_m, s.undulation_wavelength_m,
    )  # fmt: skip


def _cone_yard(cfg: SimConfig, box_m: tuple[float, float, float, float], rng: np.random.Generator) -> list[PileSlot]:
    """Cones and irregular piles, alternating on a grid of cells over ``box_m`` (xmin, ybot, xsplit, ytop)."""
    p = cfg.piles
    xmin, y_bot, x_split, y_top = box_m
    h_lo, h_hi = p.height_m
    t_min = math.tan(math.radians(p.repose_deg[0]))
    slots: list[PileSlot] = []
    r_max = h_hi / t_min
    cell = 2.0 * r_max + p.gap_m
    nx = max(1, int((x_split - xmin - 5.0) // cell))
    ny = max(1, int((y_top - y_bot) // cell))
    ic = ii = 0
    for j in range(ny):
        for i in range(nx):
            px = xmin + 5.0 + (i + 0.5) * (x_split - xmin - 5.0) / nx
            py = y_top - (j + 0.5) * (y_top - y_bot) / ny
            rep = math.tan(math.radians(rng.uniform(*p.repose_deg)))
            height = float(rng.uniform(h_lo, h_hi))
            if (i + j) % 2 == 0:
                ic += 1
                radius = height / rep * float(rng.uniform(1.0, 1.25))  # > H/t: a truncated cone
                radius = min(radius, r_max)
                slots.append(PileSlot(f"C{ic:02d}", "cone", Cone(px, py, radius, height, rep)))
            else:
                ii += 1
                amps = tuple(float(a) for a in rng.uniform(-0.07, 0.07, 3))
                radius = min(height / rep, r_max / (1.0 + sum(abs(a) for a in amps)))
                phases = tuple(float(a) for a in rng.uniform(0, 2 * math.pi, 3))
                slots.append(
                    PileSlot(f"I{ii:02d}", "irregular", IrregularPile(px, py, radius, height, rep, amps, phases))
                )
    return slots


def _windrow_bays(cfg: SimConfig, box_m: tuple[float, float, float, float],
                  rng: np.random.Generator) -> tuple[list[Lane], list[Box | Windrow], list[PileSlot], int]:  # fmt: skip
    """East-west bays over ``box_m`` (x0, ybot, x1, ytop), each a machine lane (with its rail ballast) south
    of a zone of windrows: ``(lanes, ballast, windrow slots, number of bays)``."""
    p = cfg.piles
    x0, y_bot, x1, y_top = box_m
    h_lo, h_hi = p.height_m
    t_min = math.tan(math.radians(p.repose_deg[0]))
    lanes: list[Lane] = []
    structures: list[Box | Windrow] = []
    slots: list[PileSlot] = []
    top_max = p.top_width_m[1]
    zone = 2.0 * h_hi / t_min + top_max + 2.0
    bay = zone + p.lane_m
    n_bays = max(1, int((y_top - y_bot) // bay))
    iw = 0
    for b in range(n_bays):
        y_lane = y_bot + b * bay + p.lane_m / 2
        y_zone = y_bot + b * bay + p.lane_m + zone / 2
        lanes.append(Lane(x0, x1, y_lane, zone))
        structures.append(Windrow((x0 + x1) / 2, y_lane, x1 - x0, 3.0, 0.5, 0.8, 0.0, material=BALLAST))
        x = x0
        while True:
            length = float(rng.uniform(*p.length_m))
            if x + length > x1:
                length = x1 - x
                if length < p.length_m[0] * 0.6:
                    break
            rep = math.tan(math.radians(rng.uniform(*p.repose_deg)))
            height = float(rng.uniform(h_lo, h_hi))
            top = float(rng.uniform(*p.top_width_m))
            width = 2.0 * height / rep + top
            iw += 1
            wr = Windrow(x + length / 2, y_zone, length, width, height, rep, 0.0, math.inf,
                         math.tan(math.radians(p.reclaim_face_deg)), COAL)  # fmt: skip
            slots.append(PileSlot(f"W{iw:02d}", "windrow", wr))
            x += length + p.gap_m
            if x >= x1:
                break
    return lanes, structures, slots, n_bays


def _service_bands(cfg: SimConfig, center_utm: tuple[float, float], north: float, south: float, road_w: float,
                   rng: np.random.Generator) -> tuple[list[Box | Windrow], list[Road]]:  # fmt: skip
    """North band: buildings along the top, a conveyor gallery with transfer towers on its southern edge,
    the road; south band: a berm along the edge and a rail line.  ``(structures, roads)``."""
    s = cfg.site
    cx, cy = center_utm
    xmin, xmax = cx - s.width_m / 2, cx + s.width_m / 2
    ymin, ymax = cy - s.height_m / 2, cy + s.height_m / 2
    structures: list[Box | Windrow] = []
    y_conv = ymax - north + 4.0
    n_b = s.n_buildings
    if n_b:
        slot_w = (s.width_m - 10.0) / n_b
        for i in range(n_b):
            length = float(rng.uniform(0.4, 0.8) * slot_w)
            depth = float(rng.uniform(0.35, 0.6) * (north - 12.0))
            bx = xmin + 5.0 + (i + 0.5) * slot_w
            by = ymax - 3.0 - depth / 2
            ridge = float(rng.choice([0.0, rng.uniform(1.0, 3.0)]))
            structures.append(Box(bx, by, length, depth, float(rng.uniform(5.0, 16.0)), 0.0, ridge, ROOF))
    structures.append(Box(cx, y_conv, s.width_m - 20.0, 3.5, 8.0, 0.0, 0.0, CONCRETE))
    for tx in (xmin + 10.0, cx, xmax - 10.0):
        structures.append(Box(tx, y_conv, 7.0, 7.0, 14.0, 0.0, 0.0, CONCRETE))
    roads = [Road(xmin, ymax - north - road_w / 2, xmax, ymax - north - road_w / 2, road_w)]
    structures.append(Windrow(cx, ymin + 5.0, s.width_m - 10.0, 8.0, 2.5, 0.6, 0.0, material=SOIL))
    structures.append(Windrow(cx, ymin + south - 4.0, s.width_m, 4.0, 0.6, 0.8, 0.0, material=BALLAST))
    return structures, roads
