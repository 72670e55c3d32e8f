"""Image formation: ray casting into the true DSM, Lambertian shading, PSF, noise, 12-bit DN.

Rays are straight lines in ECEF.  For a coarse grid of pixels (every ``coarse_step_px``) the
exact points where each ray reaches two ellipsoidal heights ``h_lo`` and ``h_hi`` are found
(:func:`stockvol.simulate.sensor.ray_at_altitude`) and converted to world-grid cell
coordinates; they are interpolated bilinearly to every pixel (the pixel-to-ground map of a
distant frame camera is smooth: the interpolation error is far below a millimetre).  Along
each ray the cell coordinates are then linear in ``h``.  The first crossing of the DSM
surface (bilinear between cell centres) is found by marching down from ``h_hi`` in steps that
move the ray by at most two cells, then refined by bisection and regula falsi to < 1 mm.

Pixel convention: the ray of ``img[r, c]`` goes through ``(c + 0.5, r + 0.5)``.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np
from scipy import ndimage

from stockvol import geo
from stockvol._typing import NDArrayf
from stockvol.camera import PinholeCamera
from stockvol.grid import Grid
from stockvol.simulate.sensor import ray_at_altitude

log = logging.getLogger(__name__)

DN_MAX = 4095


def radiance_map(dsm: NDArrayf, albedo: NDArrayf, gsd_m: float, sun_elevation_deg: float, sun_azimuth_deg: float,
                 ambient: float, prefilter_sigma_cells: float) -> NDArrayf:  # fmt: skip
    """Lambertian radiance of every DSM cell: ``albedo (ambient + (1 - ambient) max(0, n . s))``.

    :param dsm: ``(H, W)`` heights, metres, north-up grid of cell size ``gsd_m``.
    :param albedo: ``(H, W)`` albedo.
    :param sun_azimuth_deg: clockwise from north.
    :param prefilter_sigma_cells: Gaussian blur (cells) approximating the pixel footprint.
    :returns: ``(H, W)`` float32 radiance in units of a white flat surface under a zenith sun.
    """
    d = dsm.astype(np.float32)
    dzdx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / (8.0 * gsd_m)
    dzdy = -cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / (8.0 * gsd_m)
    el, az = math.radians(sun_elevation_deg), math.radians(sun_azimuth_deg)
    sx, sy, sz = math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)
    lam = (sz - dzdx * sx - dzdy * sy) / np.sqrt(1.0 + dzdx * dzdx + dzdy * dzdy)
    rad = albedo * (ambient + (1.0 - ambient) * np.maximum(lam, 0.0))
    if prefilter_sigma_cells > 0.3:
        rad = cv2.GaussianBlur(rad, (0, 0), prefilter_sigma_cells, borderType=cv2.BORDER_REPLICATE)
    return rad.astype(np.float32)


def _interp_matrix(nodes: NDArrayf, n: int) -> NDArrayf:
    """``(n, len(nodes))`` linear-interpolation weights from integer ``nodes`` to ``0..n-1``."""
    idx = np.arange(n, dtype=np.float64)
    k = np.clip(np.searchsorted(nodes, idx, side="right") - 1, 0, len(nodes) - 2)
    t = (idx - nodes[k]) / (nodes[k + 1] - nodes[k])
    m = np.zeros((n, len(nodes)))
    m[np.arange(n), k] = 1.0 - t
    m[np.arange(n), k + 1] = t
    return m


def _bilinear(arr: NDArrayf, i: NDArrayf, j: NDArrayf) -> NDArrayf:
    """Exact (float64) bilinear interpolation of ``arr`` at fractional (row ``i``, col ``j``) of cell
    centres, clamped to the array edge."""
    return ndimage.map_coordinates(arr, [i, j], order=1, mode="nearest", prefilter=False)


def pixel_ground_lines(camera: PinholeCamera, width: int, height: int, grid: Grid, h_lo: float, h_hi: float,
                       step_px: int) -> tuple[NDArrayf, NDArrayf, NDArrayf, NDArrayf]:  # fmt: skip
    """Per pixel, the world-grid cell coordinates of its ray as linear functions of height.

    :returns: ``(i_lo, di, j_lo, dj)``, each ``(height, width)`` float64: the ray of pixel
        ``[r, c]`` is at fractional cell (row ``i_lo + (h - h_lo) di``, col ``j_lo + (h - h_lo) dj``)
        at ellipsoidal height ``h`` (cell centres at integer coordinates).
    """
    cn = np.unique(np.r_[np.arange(0, width, step_px), width - 1]).astype(np.float64)
    rn = np.unique(np.r_[np.arange(0, height, step_px), height - 1]).astype(np.float64)
    cc, rr = np.meshgrid(cn + 0.5, rn + 0.5)
    out = []
    for h in (h_lo, h_hi):
        p = ray_at_altitude(camera, cc, rr, h)
        lon, lat, _ = geo.ecef_to_lonlatalt(p[..., 0], p[..., 1], p[..., 2])
        x, y = geo.lonlat_to_utm(lon, lat, grid.epsg)
        out.append(((grid.y0_m - y) / grid.gsd_m - 0.5, (x - grid.x0_m) / grid.gsd_m - 0.5))
    (i0, j0), (i1, j1) = out
    mr, mc = _interp_matrix(rn, height), _interp_matrix(cn, width)
    dh = h_hi - h_lo

    def full(a: NDArrayf) -> NDArrayf:
        return mr @ a @ mc.T

    return full(i0), full((i1 - i0) / dh), full(j0), full((j1 - j0) / dh)


def cast_rays(camera: PinholeCamera, width: int, height: int, grid: Grid, dsm: NDArrayf,
              step_px: int = 16, n_bisect: int = 9, n_secant: int = 3,
              max_step_cells: float = 2.0) -> tuple[NDArrayf, NDArrayf, NDArrayf]:  # fmt: skip
    """Where each pixel's ray first hits the DSM surface.

    :param dsm: ``(grid.height, grid.width)`` heights (metres, ellipsoidal) at cell centres;
        the surface between centres is bilinear.  Must cover the image footprint.
    :param step_px: pixel step of the exact ray computations (interpolated in between).
    :param max_step_cells: horizontal ray travel per march step, cells: objects thinner than
        this (1 m at 0.5 m cells) may be stepped over.
    :returns: ``(i, j, h)`` each ``(height, width)`` float64: fractional world-grid cell
        coordinates (row, col; centres at integers) and the height of the hit, metres.
    """
    h_lo = float(np.min(dsm)) - 1.0
    h_hi = float(np.max(dsm)) + 1.0
    i_lo, di, j_lo, dj = pixel_ground_lines(camera, width, height, grid, h_lo, h_hi, step_px)
    travel = float(np.max(np.hypot(di, dj)))  # cells per metre of height
    dh = min(max_step_cells / max(travel, 1e-6), h_hi - h_lo)
    n_steps = int(math.ceil((h_hi - h_lo) / dh))
    dh = (h_hi - h_lo) / n_steps
    dsm32 = dsm.astype(np.float32)
    i_lo32, di32, j_lo32, dj32 = (a.astype(np.float32) for a in (i_lo, di, j_lo, dj))
    mx = np.empty((height, width), np.float32)
    my = np.empty((height, width), np.float32)

    def sample32(hh: NDArrayf | float) -> NDArrayf:
        np.multiply(dj32, np.float32(hh) - np.float32(h_lo) if np.isscalar(hh) else (hh - h_lo), out=mx)
        np.add(mx, j_lo32, out=mx)
        np.multiply(di32, np.float32(hh) - np.float32(h_lo) if np.isscalar(hh) else (hh - h_lo), out=my)
        np.add(my, i_lo32, out=my)
        return cv2.remap(dsm32, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    hit = np.full((height, width), np.nan, np.float32)  # the highest sampled height at or below the surface
    found = np.zeros((height, width), bool)
    for k in range(1, n_steps + 1):
        hk = h_hi - k * dh
        below = sample32(hk) >= hk
        new = below & ~found
        if new.any():
            hit[new] = hk
            found |= new
        if found.all():
            break
    hit[~found] = h_lo
    lo = hit.astype(np.float64)  # g(lo) = lo - DSM <= 0
    hi = lo + dh  # g(hi) > 0
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        below = sample32(mid.astype(np.float32)) >= mid
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    # The bracket is now ~dh / 2^n_bisect wide, where g(h) = h - DSM is linear to far below a
    # millimetre; float32 sampling may have misplaced it by a few millimetres, which the
    # (unclipped) secant steps on the exact bilinear surface absorb.
    g_lo = lo - _bilinear(dsm, i_lo + (lo - h_lo) * di, j_lo + (lo - h_lo) * dj)
    g_hi = hi - _bilinear(dsm, i_lo + (hi - h_lo) * di, j_lo + (hi - h_lo) * dj)
    h = _secant(lo, g_lo, hi, g_hi)
    for _ in range(n_secant - 1):
        g_h = h - _bilinear(dsm, i_lo + (h - h_lo) * di, j_lo + (h - h_lo) * dj)
        near_lo = np.abs(h - lo) < np.abs(h - hi)
        other, g_other = np.where(near_lo, hi, lo), np.where(near_lo, g_hi, g_lo)
        lo, g_lo, hi, g_hi = h, g_h, other, g_other
        h = _secant(lo, g_lo, hi, g_hi)
    return i_lo + (h - h_lo) * di, j_lo + (h - h_lo) * dj, h


def _secant(a: NDArrayf, g_a: NDArrayf, b: NDArrayf, g_b: NDArrayf) -> NDArrayf:
    """Root of the line through ``(a, g_a)`` and ``(b, g_b)``, limited to 3 bracket widths away."""
    denom = g_b - g_a
    t = np.where(np.abs(denom) > 1e-12, -g_a / np.where(denom == 0, 1.0, denom), 0.5)
    return a + np.clip(t, -3.0, 4.0) * (b - a)


def form_image(radiance: NDArrayf, i: NDArrayf, j: NDArrayf, psf_sigma_px: float, dn_per_unit: float,
               dark_dn: float, electrons_per_dn: float, read_noise_dn: float,
               rng: np.random.Generator) -> NDArrayf:  # fmt: skip
    """Sample the radiance at the ray hits, blur by the PSF, add shot and read noise, quantise.

    :param radiance: world-grid radiance (:func:`radiance_map`).
    :param i: ``(H, W)`` fractional world-grid rows of the pixel rays' hits.
    :param j: ``(H, W)`` fractional world-grid columns.
    :returns: ``(H, W)`` uint16 DN in ``[0, 4095]``.
    """
    img = cv2.remap(radiance, j.astype(np.float32), i.astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    if psf_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), psf_sigma_px, borderType=cv2.BORDER_REFLECT)
    signal = img * np.float32(dn_per_unit)
    sigma = np.sqrt(np.maximum(signal, 0.0) / np.float32(electrons_per_dn) + np.float32(read_noise_dn) ** 2)
    dn = signal + np.float32(dark_dn) + sigma * rng.standard_normal(signal.shape, dtype=np.float32)
    return np.clip(np.rint(dn), 0, DN_MAX).astype(np.uint16)
