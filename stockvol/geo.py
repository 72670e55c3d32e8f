"""Geodesy helpers (pyproj): WGS84 lon/lat/alt <-> ECEF <-> UTM.

Conventions: ``lon, lat`` in degrees, ``alt`` in metres above the WGS84 ellipsoid, ECEF
``(x, y, z)`` in metres (EPSG:4978), UTM ``(easting, northing)`` in metres.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import CRS, Transformer

from stockvol._typing import NDArrayf

WGS84_3D = "EPSG:4979"
ECEF = "EPSG:4978"


@lru_cache(maxsize=32)
def _transformer(src: str, dst: str) -> Transformer:
    return Transformer.from_crs(src, dst, always_xy=True)


def lonlatalt_to_ecef(lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """WGS84 geodetic to ECEF metres.

    >>> x, y, z = lonlatalt_to_ecef(0.0, 0.0, 0.0)
    >>> round(float(x), 3), round(float(y), 3), round(float(z), 3)
    (6378137.0, 0.0, 0.0)
    """
    x, y, z = _transformer(WGS84_3D, ECEF).transform(
        np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64), np.asarray(alt, dtype=np.float64)
    )
    return np.asarray(x), np.asarray(y), np.asarray(z)


def ecef_to_lonlatalt(x: NDArrayf, y: NDArrayf, z: NDArrayf) -> tuple[NDArrayf, NDArrayf, NDArrayf]:
    """ECEF metres to WGS84 ``lon, lat`` (degrees) and ``alt`` (metres)."""
    lon, lat, alt = _transformer(ECEF, WGS84_3D).transform(
        np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), np.asarray(z, dtype=np.float64)
    )
    return np.asarray(lon), np.asarray(lat), np.asarray(alt)


@lru_cache(maxsize=1)
def _wgs84_axes() -> tuple[float, float]:
    """``(a, e^2)``: semi-major axis (metres) and first eccentricity squared of the WGS84 ellipsoid (pyproj's)."""
    ell = CRS.from_string(WGS84_3D).ellipsoid
    f = 1.0 / ell.inverse_flattening
    return float(ell.semi_major_metre), f * (2.0 - f)


def lonlatalt_partials(lon: NDArrayf, lat: NDArrayf, alt: NDArrayf) -> NDArrayf:
    """Closed-form partials of the ECEF -> geodetic conversion at geodetic ``(lon, lat, alt)``.

    The geodetic -> ECEF Jacobian has orthogonal columns ``(N + h) cos(lat) E``, ``(M + h) N_`` and
    ``U`` (``E, N_, U`` the East, North, Up unit vectors, ``N`` and ``M`` the prime-vertical and
    meridian radii of curvature), so its inverse has rows ``E / ((N + h) cos(lat))``,
    ``N_ / (M + h)`` and ``U``.

    :param lon: longitude, degrees (WGS84), any shape ``S``.
    :param lat: latitude, degrees.
    :param alt: height above the ellipsoid, metres.
    :returns: ``S + (3, 3)``: rows ``(lon, lat, alt)``, columns ECEF ``(x, y, z)``, in degrees per
        metre (the first two rows) and metres per metre.

    On the equator at longitude 0, East is ECEF ``+y`` (one degree of longitude per ``a`` radians' arc),
    North ``+z`` and Up ``+x``:

    >>> j = lonlatalt_partials(0.0, 0.0, 0.0)
    >>> round(float(np.degrees(1.0) / j[0, 1]), 3), np.argmax(np.abs(j), axis=1).tolist()
    (6378137.0, [1, 2, 0])
    """
    a, e2 = _wgs84_axes()
    lo, la = np.radians(np.asarray(lon, dtype=np.float64)), np.radians(np.asarray(lat, dtype=np.float64))
    h = np.asarray(alt, dtype=np.float64)
    lo, la, h = np.broadcast_arrays(lo, la, h)
    sl, cl, sp, cp = np.sin(lo), np.cos(lo), np.sin(la), np.cos(la)
    w2 = 1.0 - e2 * sp * sp
    n_m = a / np.sqrt(w2)
    m_m = a * (1.0 - e2) / (w2 * np.sqrt(w2))
    deg = 180.0 / np.pi
    k_lon = deg / ((n_m + h) * cp)
    k_lat = deg / (m_m + h)
    out = np.zeros(sl.shape + (3, 3))  # written in place (no stack of rows)
    out[..., 0, 0], out[..., 0, 1] = -sl * k_lon, cl * k_lon
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = -sp * cl * k_lat, -sp * sl * k_lat, cp * k_lat
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = cp * cl, cp * sl, sp
    return out


def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the WGS84 UTM zone containing ``(lon, lat)``.

    >>> utm_epsg(55.7, -21.2), utm_epsg(32.0, -28.8), utm_epsg(2.35, 48.85)
    (32740, 32736, 32631)
    """
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    return (32600 if lat >= 0 else 32700) + zone


def utm_crs(lon: float, lat: float) -> CRS:
    """The pyproj CRS of the UTM zone of ``(lon, lat)`` (e.g. the AOI centroid)."""
    return CRS.from_epsg(utm_epsg(lon, lat))


def lonlat_to_utm(lon: NDArrayf, lat: NDArrayf, epsg: int) -> tuple[NDArrayf, NDArrayf]:
    """WGS84 ``lon, lat`` to UTM ``(easting, northing)`` metres in ``EPSG:epsg``."""
    e, n = _transformer("EPSG:4326", f"EPSG:{epsg}").transform(
        np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
    )
    return np.asarray(e), np.asarray(n)


def utm_to_lonlat(easting: NDArrayf, northing: NDArrayf, epsg: int) -> tuple[NDArrayf, NDArrayf]:
    """UTM ``(easting, northing)`` metres in ``EPSG:epsg`` to WGS84 ``lon, lat`` degrees."""
    lon, lat = _transformer(f"EPSG:{epsg}", "EPSG:4326").transform(
        np.asarray(easting, dtype=np.float64), np.asarray(northing, dtype=np.float64)
    )
    return np.asarray(lon), np.asarray(lat)


def enu_basis(lon: float, lat: float) -> NDArrayf:
    """Rows are the ECEF unit vectors East, North, Up at ``(lon, lat)``; shape ``(3, 3)``."""
    lo, la = np.radians(lon), np.radians(lat)
    east = [-np.sin(lo), np.cos(lo), 0.0]
    north = [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)]
    up = [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]
    return np.array([east, north, up])
