"""Synthetic stockyards with analytic truth for the time-series tests (align, volume, validate)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stockvol import shapes
from stockvol.grid import Grid

EPSG = 32631  # UTM 31N
X0, Y0 = 500_000.0, 4_000_000.0


def grid(width: int = 400, height: int = 300) -> Grid:
    return Grid(EPSG, X0, Y0, 1.0, width, height)


@dataclass(frozen=True)
class Box:
    """A static structure (building, bunker): a flat-topped box, ``height_m`` above the ground."""

    cx_m: float
    cy_m: float
    half_x_m: float
    half_y_m: float
    height_m: float


@dataclass(frozen=True)
class Crane:
    """A tall thin object: a boom ``width_m`` wide at ``height_m`` above ground along a segment."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    width_m: float = 2.0
    height_m: float = 42.0


BOXES = (Box(X0 + 50, Y0 - 40, 9, 5, 8.0), Box(X0 + 350, Y0 - 45, 6, 10, 12.0), Box(X0 + 220, Y0 - 270, 14, 6, 6.0),
         Box(X0 + 30, Y0 - 250, 5, 5, 15.0))  # fmt: skip


def render(g: Grid, piles: list[shapes.Pile], boxes: tuple[Box, ...] = BOXES, cranes: tuple[Crane, ...] = (),
           z0_m: float = 100.0, gx: float = 0.0, gy: float = 0.0, offset_m: tuple[float, float] = (0.0, 0.0),
           supersample: int = 3) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Yard DSM (and ground) on ``g``, area-averaged over ``supersample**2`` sub-cells (smooth edges).

    ``offset_m = (ox, oy)`` moves the whole surface by ``+ox`` east, ``+oy`` north (UTM metres):
    the result is ``S(x - ox, y - oy)`` with ``S`` the unmoved surface.
    """
    ss = supersample
    fine = Grid(g.epsg, g.x0_m - offset_m[0], g.y0_m - offset_m[1], g.gsd_m / ss, g.width * ss, g.height * ss)
    dsm, ground = shapes.render(fine, piles, z0_m, gx, gy, origin_xy_m=(X0, Y0))
    x, y = fine.cell_centers()
    half = fine.gsd_m / 2
    xs, ys = x[0, :], y[:, 0]
    for b in boxes:  # exact area coverage of each cell by the box footprint (no aliasing of its edges)
        fx = np.clip(np.minimum(xs + half, b.cx_m + b.half_x_m) - np.maximum(xs - half, b.cx_m - b.half_x_m), 0, None)
        fy = np.clip(np.minimum(ys + half, b.cy_m + b.half_y_m) - np.maximum(ys - half, b.cy_m - b.half_y_m), 0, None)
        cols, rows = np.nonzero(fx)[0], np.nonzero(fy)[0]
        if cols.size == 0 or rows.size == 0:
            continue
        rs, cs = slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
        cover = np.outer(fy[rs], fx[cs]) / fine.gsd_m**2
        sub = dsm[rs, cs]
        dsm[rs, cs] = (1 - cover) * sub + cover * np.maximum(sub, ground[rs, cs] + b.height_m)
    for c in cranes:
        d = np.array([c.x1_m - c.x0_m, c.y1_m - c.y0_m])
        length = float(np.hypot(*d))
        u = ((x - c.x0_m) * d[0] + (y - c.y0_m) * d[1]) / length
        v = np.abs(-(x - c.x0_m) * d[1] + (y - c.y0_m) * d[0]) / length
        on = (u >= 0) & (u <= length) & (v <= c.width_m / 2)
        dsm = np.where(on, ground + c.height_m, dsm)

    def block(a: np.ndarray) -> np.ndarray:
        return a.reshape(g.height, ss, g.width, ss).mean(axis=(1, 3))

    return block(dsm), block(ground)


def noisy(dsm: np.ndarray, sigma_m: float, rng: np.random.Generator, corr_px: float = 0.0) -> np.ndarray:
    """Add Gaussian height noise (optionally spatially correlated, Gaussian kernel of ``corr_px``)."""
    n = rng.normal(0.0, 1.0, dsm.shape)
    if corr_px > 0:
        import cv2

        n = cv2.GaussianBlur(n, (0, 0), corr_px)
        n /= n.std()
    return dsm + sigma_m * n


def default_piles() -> list[shapes.Pile]:
    """Three disjoint piles well inside the 400 x 300 grid."""
    return [
        shapes.Windrow(X0 + 150, Y0 - 110, 160, 30, 10.0),
        shapes.Cone(X0 + 320, Y0 - 170, 18.0),
        shapes.Windrow(X0 + 140, Y0 - 200, 110, 40, 9.0, azimuth_deg=15),
    ]
