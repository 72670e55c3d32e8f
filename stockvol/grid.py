"""The site-wide UTM raster grid shared by every pair, date and stage.

A :class:`Grid` is north-up with square cells of ``gsd_m`` metres.  ``(x0_m, y0_m)`` is the
**top-left corner** of the top-left cell (GDAL convention); the centre of cell ``[i, j]``
(row ``i``, column ``j``) is at ``(x0_m + (j + 0.5) gsd_m, y0_m - (i + 0.5) gsd_m)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from affine import Affine

from stockvol._typing import NDArrayb, NDArrayf
from stockvol.params import GridParams

if TYPE_CHECKING:
    from stockvol.aoi import AOI


@dataclass(frozen=True)
class Grid:
    """North-up UTM grid.

    :ivar epsg: EPSG code of the UTM zone.
    :ivar x0_m: easting of the top-left corner, metres.
    :ivar y0_m: northing of the top-left corner, metres.
    :ivar gsd_m: cell size, metres.
    :ivar width: number of columns.
    :ivar height: number of rows.
    """

    epsg: int
    x0_m: float
    y0_m: float
    gsd_m: float
    width: int
    height: int

    @classmethod
    def from_bounds(cls, epsg: int, xmin_m: float, ymin_m: float, xmax_m: float, ymax_m: float, gsd_m: float) -> Grid:
        """Smallest grid aligned on multiples of ``gsd_m`` that covers the bounds.

        Snapping the origin to multiples of the GSD gives every date and pair the same cells.

        >>> g = Grid.from_bounds(32736, 100.2, 50.0, 110.9, 60.4, 1.0)
        >>> (g.x0_m, g.y0_m, g.width, g.height)
        (100.0, 61.0, 11, 11)
        """
        x0 = math.floor(xmin_m / gsd_m) * gsd_m
        y0 = math.ceil(ymax_m / gsd_m) * gsd_m
        width = int(math.ceil((xmax_m - x0) / gsd_m))
        height = int(math.ceil((y0 - ymin_m) / gsd_m))
        return cls(epsg, float(x0), float(y0), float(gsd_m), max(width, 1), max(height, 1))

    @property
    def transform(self) -> Affine:
        """The GDAL/rasterio affine transform (pixel corner to UTM)."""
        return Affine(self.gsd_m, 0.0, self.x0_m, 0.0, -self.gsd_m, self.y0_m)

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``."""
        return (self.height, self.width)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` metres."""
        return (self.x0_m, self.y0_m - self.height * self.gsd_m, self.x0_m + self.width * self.gsd_m, self.y0_m)

    def cell_centers(self) -> tuple[NDArrayf, NDArrayf]:
        """``(x_m, y_m)`` of every cell centre, each of shape ``(height, width)``."""
        xs = self.x0_m + (np.arange(self.width) + 0.5) * self.gsd_m
        ys = self.y0_m - (np.arange(self.height) + 0.5) * self.gsd_m
        return np.meshgrid(xs, ys)

    def index(self, x_m: NDArrayf, y_m: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        """Integer ``(row, col)`` of the cells containing ``(x_m, y_m)`` (may be out of range)."""
        col = np.floor((np.asarray(x_m) - self.x0_m) / self.gsd_m).astype(np.int64)
        row = np.floor((self.y0_m - np.asarray(y_m)) / self.gsd_m).astype(np.int64)
        return row, col

    def to_dict(self) -> dict[str, float | int]:
        return {"epsg": self.epsg, "x0_m": self.x0_m, "y0_m": self.y0_m, "gsd_m": self.gsd_m,
                "width": self.width, "height": self.height}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, float | int]) -> Grid:
        return cls(int(d["epsg"]), float(d["x0_m"]), float(d["y0_m"]), float(d["gsd_m"]), int(d["width"]),
                   int(d["height"]))  # fmt: skip


def grid_for_aoi(aoi_lonlat: NDArrayf, gsd_m: float = GridParams.gsd_m,
                 margin_m: float = GridParams.margin_m) -> Grid:  # fmt: skip
    """The site-wide grid: the AOI's bounding box in its UTM zone, plus a margin, snapped to the GSD.

    :param aoi_lonlat: ``(k, 2)`` AOI polygon vertices, ``lon, lat`` degrees.
    :param gsd_m: cell size, metres (the paper uses 1 m).
    :param margin_m: margin added on every side, metres.

    >>> g = grid_for_aoi(np.array([[32.0, -28.8], [32.01, -28.8], [32.01, -28.79], [32.0, -28.79]]), 1.0, 0.0)
    >>> g.epsg, g.width, g.height
    (32736, 986, 1117)
    """
    from stockvol import geo

    aoi = np.asarray(aoi_lonlat, dtype=np.float64)
    epsg = geo.utm_epsg(float(aoi[:, 0].mean()), float(aoi[:, 1].mean()))
    x, y = geo.lonlat_to_utm(aoi[:, 0], aoi[:, 1], epsg)
    return Grid.from_bounds(
        epsg, x.min() - margin_m, y.min() - margin_m, x.max() + margin_m, y.max() + margin_m, gsd_m
    )


def aoi_cells(grid: Grid, aoi: AOI | NDArrayf) -> NDArrayb:
    """Cells of ``grid`` whose centre lies inside the AOI, bool ``(H, W)``.

    :param aoi: an :class:`~stockvol.aoi.AOI` (holes and the gaps between its parts are outside) or
        one ``(k, 2)`` lon/lat ring.

    >>> g = Grid(32736, 0.0, 10.0, 1.0, 10, 10)
    >>> from stockvol import geo
    >>> lon, lat = geo.utm_to_lonlat(np.array([2.0, 8.0, 8.0, 2.0]), np.array([2.0, 2.0, 8.0, 8.0]), 32736)
    >>> int(aoi_cells(g, np.stack([lon, lat], axis=1)).sum())
    36
    """
    from stockvol.aoi import AOI

    return (aoi if isinstance(aoi, AOI) else AOI.from_ring(aoi)).cells(grid)
