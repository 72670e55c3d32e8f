"""Analytic stockpile shapes on the site grid, with their exact volumes (synthetic truth for tests and benches).

Heights are above a ground plane ``z = z0_m + gx * x + gy * y`` (UTM metres); every shape is a height
field ``h(x, y) >= 0`` sampled at the cell centres of a :class:`~stockvol.grid.Grid`, and its
``volume_m3`` is the exact integral of ``h`` (the cell-centre sum agrees to O(gsd / size)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stockvol._typing import NDArrayf
from stockvol.grid import Grid


@dataclass(frozen=True)
class Windrow:
    """A hip-ended windrow: trapezoidal cross-section, sloped ends, flat crest.

    ``h = min(height_m, tan(slope_deg) * d)`` where ``d`` is the distance inside the (optionally rotated)
    ``length_m x width_m`` base rectangle to its nearest side.

    :ivar cx_m: centre easting, metres. :ivar cy_m: centre northing, metres.
    :ivar length_m: base length along the axis. :ivar width_m: base width across it.
    :ivar height_m: crest height (needs ``2 height / tan(slope) <= width``).
    :ivar slope_deg: angle of repose. :ivar azimuth_deg: axis direction, degrees from east, anticlockwise.
    """

    cx_m: float
    cy_m: float
    length_m: float
    width_m: float
    height_m: float
    slope_deg: float = 36.0
    azimuth_deg: float = 0.0

    @property
    def radius_m(self) -> float:
        """Radius of a circle about the centre containing the footprint."""
        return math.hypot(self.length_m, self.width_m) / 2

    def heights(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        a = math.radians(self.azimuth_deg)
        u = (x_m - self.cx_m) * math.cos(a) + (y_m - self.cy_m) * math.sin(a)
        v = -(x_m - self.cx_m) * math.sin(a) + (y_m - self.cy_m) * math.cos(a)
        d = np.minimum(self.length_m / 2 - np.abs(u), self.width_m / 2 - np.abs(v))
        return np.clip(math.tan(math.radians(self.slope_deg)) * d, 0.0, self.height_m)

    @property
    def volume_m3(self) -> float:
        s = math.tan(math.radians(self.slope_deg))
        h_max = min(self.length_m, self.width_m) / 2 * s
        h = min(self.height_m, h_max)
        ln, wd = self.length_m, self.width_m
        return ln * wd * h - (ln + wd) * h**2 / s + 4.0 / 3.0 * h**3 / s**2


@dataclass(frozen=True)
class Cone:
    """A cone (or, with ``top_height_m`` below the apex, a frustum) of repose ``slope_deg``.

    :ivar cx_m: centre easting. :ivar cy_m: centre northing. :ivar radius_m: base radius.
    :ivar slope_deg: side slope. :ivar top_height_m: flat-top height (``None`` = sharp apex).
    """

    cx_m: float
    cy_m: float
    radius_m: float
    slope_deg: float = 36.0
    top_height_m: float | None = None

    @property
    def apex_m(self) -> float:
        return self.radius_m * math.tan(math.radians(self.slope_deg))

    @property
    def height_m(self) -> float:
        return self.apex_m if self.top_height_m is None else min(self.top_height_m, self.apex_m)

    def heights(self, x_m: NDArrayf, y_m: NDArrayf) -> NDArrayf:
        s = math.tan(math.radians(self.slope_deg))
        r = np.hypot(x_m - self.cx_m, y_m - self.cy_m)
        return np.clip(s * (self.radius_m - r), 0.0, self.height_m)

    @property
    def volume_m3(self) -> float:
        s, r, h = math.tan(math.radians(self.slope_deg)), self.radius_m, self.height_m
        return math.pi * (r * r * h - r * h * h / s + h**3 / (3 * s * s))


Pile = Windrow | Cone


def render(grid: Grid, piles: list[Pile] | tuple[Pile, ...], z0_m: float = 0.0, gx: float = 0.0, gy: float = 0.0,
           origin_xy_m: tuple[float, float] | None = None) -> tuple[NDArrayf, NDArrayf]:  # fmt: skip
    """Sample a yard on ``grid``: ground plane plus the union (maximum) of the piles.

    Overlapping piles are merged by the maximum of their heights, so give disjoint piles when the
    sum of ``volume_m3`` must be the truth.

    :param grid: site grid.
    :param piles: the shapes.
    :param z0_m: ground height at ``origin_xy_m``, metres.
    :param gx: ground slope along easting, m/m. :param gy: ground slope along northing, m/m.
    :param origin_xy_m: UTM ``(x, y)`` where the ground is ``z0_m``; default the grid's top-left corner.
    :returns: ``(dsm, ground)``: ``(H, W)`` float64 surface and ground-plane heights, metres.
    """
    x, y = grid.cell_centers()
    ox, oy = (grid.x0_m, grid.y0_m) if origin_xy_m is None else origin_xy_m
    ground = z0_m + gx * (x - ox) + gy * (y - oy)
    h = np.zeros(grid.shape)
    for p in piles:  # evaluated on the cells of the footprint's bounding square only
        r_m = p.radius_m + grid.gsd_m
        r0, c0 = grid.index(np.array(p.cx_m - r_m), np.array(p.cy_m + r_m))
        r1, c1 = grid.index(np.array(p.cx_m + r_m), np.array(p.cy_m - r_m))
        rs = slice(max(int(r0), 0), min(int(r1) + 1, grid.height))
        cs = slice(max(int(c0), 0), min(int(c1) + 1, grid.width))
        if rs.start < rs.stop and cs.start < cs.stop:
            h[rs, cs] = np.maximum(h[rs, cs], p.heights(x[rs, cs], y[rs, cs]))
    return ground + h, ground
