"""Rational Polynomial Camera (RPC00B) model: projection, localization, fitting, file I/O.

Pixel convention (the same as GDAL's RPC transformer): image coordinates are ``(col, row)``
floats with ``(0, 0)`` at the **top-left corner** of the top-left pixel, so the centre of the
array element ``img[r, c]`` is at ``(c + 0.5, r + 0.5)``.  The RPC00B polynomials themselves
use the centre-of-pixel convention (``SAMP_OFF``/``LINE_OFF`` address pixel centres), so
:meth:`RPCModel.projection` adds half a pixel to the polynomial output and
:meth:`RPCModel.localization` removes it — exactly what GDAL does (``gdal_rpc.cpp``).

Ground coordinates are WGS84 ``lon, lat`` in degrees and ``alt`` in metres above the
ellipsoid.  Everything broadcasts over numpy arrays of any shape.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from stockvol._typing import NDArrayf
from stockvol.errors import InputError

log = logging.getLogger(__name__)

#: Pixel offset between the RPC00B (pixel-centre) convention and stockvol/GDAL (pixel-corner).
HALF_PIXEL = 0.5

_SCALAR_KEYS = (
    "LINE_OFF",
    "SAMP_OFF",
    "LAT_OFF",
    "LONG_OFF",
    "HEIGHT_OFF",
    "LINE_SCALE",
    "SAMP_SCALE",
    "LAT_SCALE",
    "LONG_SCALE",
    "HEIGHT_SCALE",
)
_COEF_KEYS = ("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF")
_UNITS = {"LINE": "pixels", "SAMP": "pixels", "LAT": "degrees", "LONG": "degrees", "HEIGHT": "meters"}


class RPCError(InputError):
    """Raised for a missing, malformed or degenerate RPC; the message names the source (an :class:`InputError`)."""


#: Rows of the cubes ``x**3, y**3, z**3`` in :func:`_monomials`' output.
_CUBE_ROWS = (11, 15, 19)


def _monomials(
    x: NDArrayf, y: NDArrayf, z: NDArrayf, cubes: tuple[NDArrayf | None, NDArrayf | None, NDArrayf | None] = (None,) * 3
) -> NDArrayf:
    """The 20 RPC00B monomials of normalised ``x = lon``, ``y = lat``, ``z = alt``.

    Each term is written into its row of the output (no stack of temporaries), the cubic ones from the
    quadratic ones by the same products, in the same order, as ``x * y * y`` etc. (bit for bit).

    :param cubes: ``x**3, y**3, z**3`` already computed by this function (its rows :data:`_CUBE_ROWS`) for the
        same ``x``, ``y`` or ``z``, else ``None``: copied, not computed again.  The cubes are libm's ``pow``,
        60-80 ns a value, 30 times a product: most of the time of the monomials, which
        :meth:`RPCModel.localization` evaluates at five points per step that share a coordinate or two.
    :returns: array of shape ``(20,) + broadcast shape``, in the RPC00B term order.

    >>> x, y, z = np.array([0.3, -0.7]), np.array([0.1, 0.2]), np.array([0.5, 0.5])
    >>> m = _monomials(x, y, z)
    >>> bool(np.array_equal(_monomials(x + 1e-3, y, z, (None, m[15], m[19])), _monomials(x + 1e-3, y, z)))
    True
    """
    x, y, z = np.broadcast_arrays(x, y, z)
    out = np.empty((20,) + x.shape, dtype=np.result_type(x, y, z))
    row = [out[k, ...] for k in range(20)]  # views, 0-d for scalar inputs
    row[0][...] = 1
    row[1][...], row[2][...], row[3][...] = x, y, z
    for k, (a, b) in {4: (x, y), 5: (x, z), 6: (y, z), 7: (x, x), 8: (y, y), 9: (z, z)}.items():
        np.multiply(a, b, out=row[k])
    # (x y) z, (x y) y, (x z) z, (x x) y, (y z) z, (x x) z, (y y) z: the left-to-right order of ``x * y * z``
    for k, (a, b) in {10: (4, z), 12: (4, y), 13: (5, z), 14: (7, y), 16: (6, z), 17: (7, z), 18: (8, z)}.items():
        np.multiply(row[a], b, out=row[k])
    for k, a, cube in zip(_CUBE_ROWS, (x, y, z), cubes):
        if cube is None:
            np.power(a, 3, out=row[k])  # libm's pow, as ``x**3`` (not x * x * x, which rounds differently)
        else:
            row[k][...] = cube
    return out


def _monomial_partials(x: NDArrayf, y: NDArrayf, z: NDArrayf) -> NDArrayf:
    """Partial derivatives of :func:`_monomials` w.r.t. normalised ``x, y, z``.

    The terms are the last axis (each point's 20 contiguous), the layout of the dot products with the
    coefficients in :meth:`RPCModel.projection_partials` (one matrix for the four of them, no transposed copy).

    :returns: array of shape ``(3,) + broadcast shape + (20,)``: ``[d/dx, d/dy, d/dz]`` of each term.
    """
    x, y, z = np.broadcast_arrays(x, y, z)
    out = np.zeros((3,) + x.shape + (20,), dtype=np.result_type(x, y, z))
    one = np.ones_like(x)
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    xy2, xz2, yz2 = 2 * x * y, 2 * x * z, 2 * y * z  # (2 x) y: each product in the order written
    terms = (
        {1: one, 4: y, 5: z, 7: 2 * x, 10: yz, 11: 3 * x * x, 12: yy, 13: zz, 14: xy2, 17: xz2},
        {2: one, 4: x, 6: z, 8: 2 * y, 10: xz, 12: xy2, 14: xx, 15: 3 * y * y, 16: zz, 18: yz2},
        {3: one, 5: x, 6: y, 9: 2 * z, 10: xy, 13: xz2, 16: yz2, 17: xx, 18: yy, 19: 3 * z * z},
    )  # the non-zero terms of d/dx, d/dy, d/dz
    for axis, nonzero in enumerate(terms):
        for k, value in nonzero.items():
            out[axis, ..., k] = value
    return out


@dataclass(frozen=True, eq=False)
class RPCModel:
    """An RPC00B camera.  Offsets and scales in pixels, degrees and metres.

    Coefficient arrays have shape ``(20,)`` in the RPC00B term order; the ``row`` polynomials
    are the file's ``LINE_*`` and the ``col`` ones its ``SAMP_*``.
    """

    row_num: NDArrayf
    row_den: NDArrayf
    col_num: NDArrayf
    col_den: NDArrayf
    row_off: float
    col_off: float
    lat_off: float
    lon_off: float
    alt_off: float
    row_scale: float
    col_scale: float
    lat_scale: float
    lon_scale: float
    alt_scale: float
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        for name in ("row_num", "row_den", "col_num", "col_den"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.shape != (20,):
                raise RPCError(f"{self.source}: {name} has {arr.size} coefficients, expected 20")
            if not np.all(np.isfinite(arr)):
                raise RPCError(f"{self.source}: {name} contains NaN or infinite coefficients")
            object.__setattr__(self, name, arr)
        for name in ("row_off", "col_off", "lat_off", "lon_off", "alt_off"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise RPCError(f"{self.source}: {name} is not finite ({value})")
            object.__setattr__(self, name, value)
        for name in ("row_scale", "col_scale", "lat_scale", "lon_scale", "alt_scale"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value == 0.0:
                raise RPCError(f"{self.source}: {name} must be finite and non-zero, got {value}")
            object.__setattr__(self, name, value)
        if self.row_den[0] == 0.0 and not np.any(self.row_den):
            raise RPCError(f"{self.source}: LINE_DEN_COEFF are all zero")
        if self.col_den[0] == 0.0 and not np.any(self.col_den):
            raise RPCError(f"{self.source}: SAMP_DEN_COEFF are all zero")

    def __eq__(self, other: object) -> bool:
        """Exact equality of every offset, scale and coefficient (``source`` is ignored)."""
        if not isinstance(other, RPCModel):
            return NotImplemented
        a, b = self.to_dict(), other.to_dict()
        return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ model
    def _normalise(self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
        x = (np.asarray(lon, dtype=np.float64) - self.lon_off) / self.lon_scale
        y = (np.asarray(lat, dtype=np.float64) - self.lat_off) / self.lat_scale
        z = (np.asarray(alt, dtype=np.float64) - self.alt_off) / self.alt_scale
        return x, y, z

    def monomials(self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> NDArrayf:
        """The ``(20,) + S`` RPC00B monomials of the normalised ground coordinates (degrees, metres).

        What :meth:`projection` and :meth:`projection_partials` evaluate: a caller that needs both at the
        same points (the bundle adjustment) computes them once and passes them to each.
        """
        return _monomials(*self._normalise(lon, lat, alt))

    def projection(
        self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf, mono: NDArrayf | None = None
    ) -> tuple[NDArrayf, NDArrayf]:
        """Project ground points to the image.

        :param lon: longitude, degrees (WGS84).
        :param lat: latitude, degrees (WGS84).
        :param alt: height above the WGS84 ellipsoid, metres.
        :param mono: :meth:`monomials` of ``lon, lat, alt`` when already computed (the same result).
        :returns: ``(col, row)`` in pixels, (0, 0) = top-left corner of the top-left pixel.

        >>> rpc = RPCModel.identity_like()
        >>> [round(float(v), 6) for v in rpc.projection(0.001, 0.002, 0.0)]
        [1.5, 2.5]
        """
        if mono is None:
            mono = self.monomials(lon, lat, alt)
        col_n = np.tensordot(self.col_num, mono, axes=1) / np.tensordot(self.col_den, mono, axes=1)
        row_n = np.tensordot(self.row_num, mono, axes=1) / np.tensordot(self.row_den, mono, axes=1)
        col = col_n * self.col_scale + self.col_off + HALF_PIXEL
        row = row_n * self.row_scale + self.row_off + HALF_PIXEL
        return col, row

    def projection_partials(
        self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf, mono: NDArrayf | None = None
    ) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
        """:meth:`projection` and its analytic partial derivatives (the rational polynomials' quotient rule).

        :param lon: longitude, degrees (WGS84), any shape ``S``.
        :param lat: latitude, degrees.
        :param alt: height above the WGS84 ellipsoid, metres.
        :param mono: :meth:`monomials` of ``lon, lat, alt`` when already computed (the same result).
        :returns: ``(col, row, jac)``: ``col, row`` exactly as :meth:`projection` (pixels, top-left
            corner convention), and ``jac`` of shape ``S + (2, 3)``: rows ``(col, row)``, columns
            ``(lon, lat, alt)``, in pixels per degree, per degree and per metre.

        >>> rpc = RPCModel.identity_like()
        >>> col, row, jac = rpc.projection_partials(0.001, 0.002, 0.0)
        >>> jac.round(6).tolist()
        [[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0]]
        """
        x, y, z = self._normalise(lon, lat, alt)
        if mono is None:
            mono = _monomials(x, y, z)
        dmono = _monomial_partials(x, y, z)
        scales = np.array([self.lon_scale, self.lat_scale, self.alt_scale])
        out = []
        parts = []
        for num_c, den_c, scale, off in ((self.col_num, self.col_den, self.col_scale, self.col_off),
                                         (self.row_num, self.row_den, self.row_scale, self.row_off)):  # fmt: skip
            num, den = np.tensordot(num_c, mono, axes=1), np.tensordot(den_c, mono, axes=1)
            out.append(num / den * scale + off + HALF_PIXEL)
            d_num, d_den = np.tensordot(dmono, num_c, axes=([-1], [0])), np.tensordot(dmono, den_c, axes=([-1], [0]))
            # d(num/den) = (d_num den - num d_den) / den^2, per normalised unit -> per degree / metre
            parts.append((d_num * den - num * d_den) / (den * den) * (scale / scales.reshape((3,) + (1,) * den.ndim)))
        jac = np.moveaxis(np.stack(parts), (0, 1), (-2, -1))
        return out[0], out[1], jac

    def _projection_jacobian(
        self, lon: NDArrayf, lat: NDArrayf, alt: NDArrayf, step_deg: float = 1e-7, mono: NDArrayf | None = None
    ) -> tuple[NDArrayf, NDArrayf, NDArrayf, NDArrayf]:
        """Central-difference partials d(col,row)/d(lon,lat), pixels per degree.

        :param mono: :meth:`monomials` at ``(lon, lat, alt)`` (all of one shape), when known: its cubes serve
            the four shifted points, each of which shares two coordinates with it (the same result).
        """

        def shifted(d_lon: float, d_lat: float) -> tuple[NDArrayf, NDArrayf]:
            lon_s, lat_s = (lon + d_lon, lat) if d_lon else (lon, lat + d_lat)
            if mono is None:
                return self.projection(lon_s, lat_s, alt)
            x_cube, y_cube, z_cube = (mono[k] for k in _CUBE_ROWS)
            cubes = (None, y_cube, z_cube) if d_lon else (x_cube, None, z_cube)
            return self.projection(lon_s, lat_s, alt, mono=_monomials(*self._normalise(lon_s, lat_s, alt), cubes))

        c1, r1 = shifted(step_deg, 0.0)
        c0, r0 = shifted(-step_deg, 0.0)
        c3, r3 = shifted(0.0, step_deg)
        c2, r2 = shifted(0.0, -step_deg)
        h = 2.0 * step_deg
        return (c1 - c0) / h, (c3 - c2) / h, (r1 - r0) / h, (r3 - r2) / h

    def localization(
        self, col: NDArrayf, row: NDArrayf, alt: NDArrayf, tol_px: float = 1e-7, max_iter: int = 30
    ) -> tuple[NDArrayf, NDArrayf]:
        """Inverse of :meth:`projection` at a given height (Newton iterations).

        :param col: column, pixels (top-left-corner convention).
        :param row: row, pixels.
        :param alt: height above the WGS84 ellipsoid, metres.
        :param tol_px: stop when every point reprojects within this many pixels.
        :returns: ``(lon, lat)`` in degrees, reprojecting to ``(col, row)`` within ``tol_px``.

        >>> rpc = RPCModel.identity_like()
        >>> [round(float(v), 9) for v in rpc.localization(1.5, 2.5, 0.0)]
        [0.001, 0.002]
        """
        col, row, alt = np.broadcast_arrays(
            np.asarray(col, dtype=np.float64), np.asarray(row, dtype=np.float64), np.asarray(alt, dtype=np.float64)
        )
        # Initial guess: the affine part of the inverse at the scene centre.
        lon = np.full(col.shape, self.lon_off, dtype=np.float64)
        lat = np.full(col.shape, self.lat_off, dtype=np.float64)
        z_cube = None  # the height's cube: one for all steps
        for _ in range(max_iter):
            mono = _monomials(*self._normalise(lon, lat, alt), (None, None, z_cube))
            z_cube = mono[_CUBE_ROWS[2]]
            c, r = self.projection(lon, lat, alt, mono=mono)
            dc, dr = col - c, row - r
            if np.all(np.abs(dc) < tol_px) and np.all(np.abs(dr) < tol_px):
                break
            a, b, cc, d = self._projection_jacobian(lon, lat, alt, mono=mono)
            det = a * d - b * cc
            lon = lon + (d * dc - b * dr) / det
            lat = lat + (-cc * dc + a * dr) / det
        else:
            err = float(np.max(np.hypot(*(np.subtract(self.projection(lon, lat, alt), (col, row))))))
            if err > 1e-3:
                log.warning("%s: localization did not converge (max error %.3g px)", self.source, err)
        return lon, lat

    # ------------------------------------------------------------- utilities
    @classmethod
    def identity_like(cls) -> RPCModel:
        """A trivial RPC: col = 1000 * lon - 0.5 ... used in doctests (1 px = 1 mdeg)."""
        num_c = np.zeros(20)
        num_c[1] = 1.0
        num_r = np.zeros(20)
        num_r[2] = 1.0
        den = np.zeros(20)
        den[0] = 1.0
        return cls(num_r, den, num_c, den.copy(), 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.001, 0.001, 1.0)

    def to_dict(self) -> dict[str, float | list[float]]:
        """RPC00B key -> value (coefficient keys hold lists of 20)."""
        return {
            "LINE_OFF": self.row_off,
            "SAMP_OFF": self.col_off,
            "LAT_OFF": self.lat_off,
            "LONG_OFF": self.lon_off,
            "HEIGHT_OFF": self.alt_off,
            "LINE_SCALE": self.row_scale,
            "SAMP_SCALE": self.col_scale,
            "LAT_SCALE": self.lat_scale,
            "LONG_SCALE": self.lon_scale,
            "HEIGHT_SCALE": self.alt_scale,
            "LINE_NUM_COEFF": self.row_num.tolist(),
            "LINE_DEN_COEFF": self.row_den.tolist(),
            "SAMP_NUM_COEFF": self.col_num.tolist(),
            "SAMP_DEN_COEFF": self.col_den.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, object], source: str = "<dict>") -> RPCModel:
        """Build from RPC00B keys (as :meth:`to_dict`, or GDAL's RPC metadata domain).

        Coefficients may be lists of 20 numbers or whitespace-separated strings.
        """
        upper = {str(k).upper(): v for k, v in d.items()}
        missing = [k for k in _SCALAR_KEYS + _COEF_KEYS if k not in upper]
        if missing:
            raise RPCError(f"{source}: missing RPC keys {', '.join(missing)}")

        def num(key: str) -> float:
            try:
                return float(str(upper[key]).split()[0])
            except (ValueError, IndexError) as exc:
                raise RPCError(f"{source}: {key} is not a number ({upper[key]!r})") from exc

        def coefs(key: str) -> NDArrayf:
            val = upper[key]
            items = val.split() if isinstance(val, str) else list(val)  # type: ignore[call-overload]
            try:
                return np.array([float(v) for v in items], dtype=np.float64)
            except ValueError as exc:
                raise RPCError(f"{source}: {key} holds a non-number") from exc

        return cls(
            row_num=coefs("LINE_NUM_COEFF"),
            row_den=coefs("LINE_DEN_COEFF"),
            col_num=coefs("SAMP_NUM_COEFF"),
            col_den=coefs("SAMP_DEN_COEFF"),
            row_off=num("LINE_OFF"),
            col_off=num("SAMP_OFF"),
            lat_off=num("LAT_OFF"),
            lon_off=num("LONG_OFF"),
            alt_off=num("HEIGHT_OFF"),
            row_scale=num("LINE_SCALE"),
            col_scale=num("SAMP_SCALE"),
            lat_scale=num("LAT_SCALE"),
            lon_scale=num("LONG_SCALE"),
            alt_scale=num("HEIGHT_SCALE"),
            source=source,
        )

    def to_gdal_dict(self) -> dict[str, str]:
        """The GDAL ``RPC`` metadata domain (strings), e.g. for rasterio's ``RPC(**...)``."""
        out: dict[str, str] = {}
        for key, val in self.to_dict().items():
            out[key] = " ".join(repr(float(v)) for v in val) if isinstance(val, list) else repr(float(val))
        return out

    def to_text(self) -> str:
        """The ``.rpc`` / ``_RPC.TXT`` key: value text (RPC00B), full float precision."""
        lines = []
        d = self.to_dict()
        for key in _SCALAR_KEYS:
            unit = _UNITS[key.split("_")[0]]
            lines.append(f"{key}: {float(d[key])!r} {unit}")  # type: ignore[arg-type]
        for key in _COEF_KEYS:
            for i, v in enumerate(d[key], start=1):  # type: ignore[arg-type]
                lines.append(f"{key}_{i}: {float(v)!r}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_text(cls, text: str, source: str = "<text>") -> RPCModel:
        """Parse ``.rpc`` / ``_RPC.TXT`` (``KEY: value [unit]``) or ``.RPB`` (``key = value;``) text."""
        d: dict[str, object] = {}
        coef: dict[str, dict[int, float]] = {k: {} for k in _COEF_KEYS}
        if "=" in text and "BEGIN_GROUP" in text.upper():
            return cls._from_rpb(text, source)
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line:
                continue
            if ":" not in line:
                raise RPCError(f"{source}: line {lineno} is not 'KEY: value' ({line[:40]!r})")
            key, _, rest = line.partition(":")
            key = key.strip().upper()
            tokens = rest.split()
            if not tokens:
                raise RPCError(f"{source}: line {lineno}: {key} has no value")
            for ck in _COEF_KEYS:
                if key.startswith(ck + "_"):
                    try:
                        coef[ck][int(key[len(ck) + 1 :])] = float(tokens[0])
                    except ValueError as exc:
                        raise RPCError(f"{source}: line {lineno}: {key} is not a number") from exc
                    break
            else:
                d[key] = tokens[0]
        for ck, items in coef.items():
            if items:
                if sorted(items) != list(range(1, 21)):
                    raise RPCError(f"{source}: {ck} must have terms 1..20, found {len(items)}")
                d[ck] = [items[i] for i in range(1, 21)]
        return cls.from_dict(d, source=source)

    @classmethod
    def _from_rpb(cls, text: str, source: str) -> RPCModel:
        names = {
            "lineOffset": "LINE_OFF", "sampOffset": "SAMP_OFF", "latOffset": "LAT_OFF",
            "longOffset": "LONG_OFF", "heightOffset": "HEIGHT_OFF", "lineScale": "LINE_SCALE",
            "sampScale": "SAMP_SCALE", "latScale": "LAT_SCALE", "longScale": "LONG_SCALE",
            "heightScale": "HEIGHT_SCALE", "lineNumCoef": "LINE_NUM_COEFF", "lineDenCoef": "LINE_DEN_COEFF",
            "sampNumCoef": "SAMP_NUM_COEFF", "sampDenCoef": "SAMP_DEN_COEFF",
        }  # fmt: skip
        d: dict[str, object] = {}
        flat = text.replace("\n", " ")
        for rpb_key, key in names.items():
            idx = flat.find(rpb_key + " ")
            if idx < 0:
                idx = flat.find(rpb_key + "=")
            if idx < 0:
                continue
            value = flat[flat.index("=", idx) + 1 : flat.index(";", idx)]
            value = value.replace("(", " ").replace(")", " ").replace(",", " ")
            d[key] = value.split() if key in _COEF_KEYS else value.strip()
        return cls.from_dict(d, source=source)

    @classmethod
    def from_file(cls, path: str | Path) -> RPCModel:
        """Read an RPC from a GeoTIFF's tags, a ``.rpc``/``_RPC.TXT`` text file or a ``.RPB``.

        :raises RPCError: naming the file and the reason when it cannot be read.
        """
        path = Path(path)
        if not path.exists():
            raise RPCError(f"{path}: RPC file not found")
        if path.suffix.lower() in (".tif", ".tiff"):
            import warnings

            import rasterio

            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
                    with rasterio.open(path) as ds:
                        tags = ds.tags(ns="RPC")
            except rasterio.errors.RasterioIOError as exc:
                raise RPCError(f"{path}: cannot open as GeoTIFF ({exc})") from exc
            if not tags:
                raise RPCError(f"{path}: the GeoTIFF has no RPC tags")
            return cls.from_dict(tags, source=str(path))
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise RPCError(f"{path}: cannot read RPC text ({exc})") from exc
        return cls.from_text(text, source=str(path))

    def to_file(self, path: str | Path) -> None:
        """Write the ``.rpc`` key: value text; :meth:`from_file` reads it back exactly."""
        Path(path).write_text(self.to_text())


def fit_rpc(
    project: Callable[[NDArrayf, NDArrayf, NDArrayf], tuple[NDArrayf, NDArrayf]],
    lon_range: tuple[float, float],
    lat_range: tuple[float, float],
    alt_range: tuple[float, float],
    n_xy: int = 21,
    n_alt: int = 9,
    reg: float = 1e-10,
) -> tuple[RPCModel, float]:
    """Fit a third-order RPC to any projection function by linear least squares.

    The classic RPC fit (Tao & Hu 2001): for each image coordinate ``u = N(X) / D(X)`` with
    ``D[0] = 1`` the linear system ``N(X) - u * (D(X) - 1) = u`` is solved, then refined with a
    few iterations re-weighted by ``1 / D(X)`` so the residual minimised is the pixel error.

    :param project: ``(lon, lat, alt) -> (col, row)`` in the top-left-corner convention.
    :param lon_range: ``(min, max)`` longitudes, degrees, of the fitting volume.
    :param lat_range: ``(min, max)`` latitudes, degrees.
    :param alt_range: ``(min, max)`` heights, metres.
    :returns: the RPC and its maximum fit error in pixels on a denser check grid.
    """
    lon_g, lat_g, alt_g = np.meshgrid(
        np.linspace(*lon_range, n_xy), np.linspace(*lat_range, n_xy), np.linspace(*alt_range, n_alt), indexing="ij"
    )
    lon_g, lat_g, alt_g = lon_g.ravel(), lat_g.ravel(), alt_g.ravel()
    col, row = project(lon_g, lat_g, alt_g)
    col = np.asarray(col, dtype=np.float64) - HALF_PIXEL
    row = np.asarray(row, dtype=np.float64) - HALF_PIXEL
    lon_off, lat_off, alt_off = (float(np.mean(r)) for r in (lon_range, lat_range, alt_range))
    lon_scale = max((lon_range[1] - lon_range[0]) / 2, 1e-9)
    lat_scale = max((lat_range[1] - lat_range[0]) / 2, 1e-9)
    alt_scale = max((alt_range[1] - alt_range[0]) / 2, 1.0)
    col_off, row_off = float(np.mean(col)), float(np.mean(row))
    col_scale = max(float(np.max(np.abs(col - col_off))), 1.0)
    row_scale = max(float(np.max(np.abs(row - row_off))), 1.0)
    x = (lon_g - lon_off) / lon_scale
    y = (lat_g - lat_off) / lat_scale
    z = (alt_g - alt_off) / alt_scale
    mono = _monomials(x, y, z).T  # (n, 20)

    def solve(u: NDArrayf) -> tuple[NDArrayf, NDArrayf]:
        weights = np.ones_like(u)
        num = den = np.zeros(20)
        for _ in range(4):
            a = np.hstack([mono, -u[:, None] * mono[:, 1:]]) * weights[:, None]
            b = u * weights
            # Tikhonov-damped least squares, solved by SVD on the augmented system (stable, unlike
            # the normal equations: the 39 monomial columns are strongly correlated).
            a_aug = np.vstack([a, np.sqrt(reg) * np.eye(39)])
            b_aug = np.concatenate([b, np.zeros(39)])
            sol = np.linalg.lstsq(a_aug, b_aug, rcond=None)[0]
            num, den = sol[:20], np.concatenate([[1.0], sol[20:]])
            weights = 1.0 / np.abs(mono @ den)
        return num, den

    col_num, col_den = solve((col - col_off) / col_scale)
    row_num, row_den = solve((row - row_off) / row_scale)
    rpc = RPCModel(
        row_num, row_den, col_num, col_den, row_off, col_off, lat_off, lon_off, alt_off,
        row_scale, col_scale, lat_scale, lon_scale, alt_scale, source="fit_rpc",
    )  # fmt: skip
    # Check on a staggered grid (between the fitting nodes).
    rng = np.random.default_rng(0)
    lon_c = rng.uniform(*lon_range, 2000)
    lat_c = rng.uniform(*lat_range, 2000)
    alt_c = rng.uniform(*alt_range, 2000)
    c_true, r_true = project(lon_c, lat_c, alt_c)
    c_fit, r_fit = rpc.projection(lon_c, lat_c, alt_c)
    err_px = float(np.max(np.hypot(c_fit - c_true, r_fit - r_true)))
    return rpc, err_px
