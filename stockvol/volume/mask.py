"""The dynamic mask (paper §3.3): per-cell std of the aligned heights over time, machinery left out."""

from __future__ import annotations

import logging
import math
from concurrent.futures import Executor
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.ndimage as ndi

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.piles import (
    disk as _disk,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DynamicMask:
    """The dynamic-area mask of a series.

    :ivar mask: ``(H, W)`` bool, True where stockpiles may change.
    :ivar std_m: ``(H, W)`` float32 per-cell std of the heights over the used dates (NaN if < 2 values).
    :ivar threshold_m: std threshold used, metres (NaN for the whole-AOI fallback).
    :ivar used: ``(T,)`` bool, dates that entered the std.
    :ivar flags: ``"whole_aoi_fallback"`` when fewer than two dates were usable.
    """

    mask: NDArrayb
    std_m: NDArrayf
    threshold_m: float
    used: NDArrayb
    flags: tuple[str, ...] = ()


def otsu_threshold(values: NDArrayf, bins: int = 256) -> float:
    """Otsu's threshold of a 1-D sample (between-class variance maximum)."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan")
    hist, edges = np.histogram(v, bins=bins)
    centers = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(float)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centers)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu0 = m0 / w0
        mu1 = (m0[-1] - m0) / w1
        between = w0 * w1 * (mu0 - mu1) ** 2
    between[~np.isfinite(between)] = -1
    return float(edges[int(np.argmax(between)) + 1])


def _height_std_rows(dsms: NDArrayf, used: NDArrayb) -> NDArrayf:
    """:func:`height_std` of ``dsms`` (a band of rows)."""
    h, w = dsms.shape[1:]
    n = np.zeros((h, w), np.float32)
    s = np.zeros((h, w), np.float64)
    s2 = np.zeros((h, w), np.float64)
    ref = np.zeros((h, w), np.float64)  # shift for numerical stability: first finite value
    have = np.zeros((h, w), bool)
    for t in np.nonzero(used)[0]:
        z = dsms[t]
        ok = np.isfinite(z)
        new = ok & ~have
        ref[new] = z[new]
        have |= ok
        d = np.where(ok, z - ref, 0.0)
        n += ok
        s += d
        s2 += d * d
    with np.errstate(invalid="ignore", divide="ignore"):
        var = s2 / n - (s / n) ** 2
    std = np.sqrt(np.maximum(var, 0)).astype(np.float32)
    std[n < 2] = np.nan
    return std


def height_std(dsms: NDArrayf, used: NDArrayb, pool: Executor | None = None, rows_per_band: int = 32) -> NDArrayf:
    """Per-cell std (ddof 0) of the heights over the ``used`` dates; NaN where < 2 finite values.

    Computed by bands of ``rows_per_band`` rows (whose sums stay in the cache), on ``pool`` when given:
    every cell's arithmetic is the same.

    :param dsms: ``(T, H, W)`` aligned DSMs, metres. :param used: ``(T,)`` bool.
    :returns: ``(H, W)`` float32 std, metres.
    """
    bands = [dsms[:, r : r + rows_per_band] for r in range(0, dsms.shape[1], max(1, rows_per_band))]
    parts = list((pool.map if pool is not None else map)(lambda b: _height_std_rows(b, used), bands))
    return np.concatenate(parts, axis=0) if parts else np.zeros(dsms.shape[1:], np.float32)


def dynamic_mask(
    dsms: NDArrayf,
    coverage_pct: NDArrayf | None = None,
    gsd_m: float = 1.0,
    threshold_m: float | None = None,
    min_coverage_pct: float = 50.0,
    open_m: float = 3.0,
    close_m: float = 5.0,
    min_area_m2: float = 200.0,
    dilate_m: float = 5.0,
    min_threshold_m: float = 0.5,
    pool: Executor | None = None,
    pair_std_m: NDArrayf | None = None,
    min_pair_sigmas: float = 2.0,
) -> DynamicMask:
    """Mask of the dynamic parts of the site from the per-cell std of the aligned heights.

    :param dsms: ``(T, H, W)`` aligned DSMs, metres, NaN = void.
    :param coverage_pct: ``(T,)`` valid-cell share of each DSM, percent (computed when ``None``).
    :param gsd_m: cell size, metres.
    :param threshold_m: std threshold, metres; ``None`` = data-driven default (module docstring).
    :param min_coverage_pct: dates below this coverage are mostly void and excluded from the std.
    :param open_m: opening radius, metres: removes speckle and the thin rings of high std along the
        edges of static structures (walls, galleries), which the closing would otherwise close and fill.
    :param close_m: closing radius (bridges gaps), metres.
    :param min_area_m2: smaller components are dropped.
    :param dilate_m: final dilation radius, metres.
    :param min_threshold_m: floor of the data-driven threshold, metres (a stockpile operation moves
        metres of material; sub-metre std is stereo noise and edge effects).
    :param pool: threads for the std (:func:`height_std`); ``None``: this thread.
    :param pair_std_m: ``(H, W)`` the dates' mean inter-pair std of their merged heights, metres (NaN:
        unknown), or ``None``.  A cell's std over time is evidence of change only beyond ``min_pair_sigmas``
        times it: where a date's own pairs disagree by a metre (steep walls, textureless roofs, thin
        galleries), the heights differ from pass to pass with nothing moved.  On the rendered zoo's dev
        yards 1-5 (``bench/zoo_rendered.py``) stock cells read 0.25-0.29 m of pair std against 0.56-1.03 m
        of std over time; sheds 0.39-0.54 m against 0.20-0.37 m, domes 0.39-0.69 m against 0.31-0.85 m,
        galleries 0.60-1.57 m against 0.31-0.72 m.  With 2 (a 2-sigma change) 48-66 % of the stock cells
        stay above the threshold and 0-17 % of those structures' cells; with 3, 39-52 % and 0-6 %, but whole
        changed piles of dev yards 2 and 5 then read unchanged and were left out (-18..-28 %).
    :param min_pair_sigmas: see ``pair_std_m``.
    :returns: the :class:`DynamicMask`.
    """
    t, h, w = dsms.shape
    if coverage_pct is None:
        coverage_pct = np.array([100.0 * np.isfinite(d).mean() for d in dsms])
    used = np.asarray(coverage_pct) >= min_coverage_pct
    if used.sum() < 2:
        log.warning("%d usable date(s): no height std over time, the dynamic mask is the whole AOI", used.sum())
        return DynamicMask(np.ones((h, w), bool), np.full((h, w), np.nan, np.float32), float("nan"), used,
                           ("whole_aoi_fallback",))  # fmt: skip
    std = height_std(dsms, used, pool)
    if threshold_m is None:
        finite = std[np.isfinite(std)][:: max(1, int(np.isfinite(std).sum()) // 500_000)]
        otsu = otsu_threshold(np.clip(finite, 0, np.percentile(finite, 99)))
        static = finite[finite < otsu]
        threshold_m = max(3.0 * float(np.median(static)) if static.size else otsu, min_threshold_m)
    std0 = np.nan_to_num(std, nan=0.0)
    raw = std0 > threshold_m
    if pair_std_m is not None:
        raw &= std0 > min_pair_sigmas * np.nan_to_num(pair_std_m, nan=0.0)
    m = raw.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(round(open_m / gsd_m)))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(round(close_m / gsd_m)))
    filled = ndi.binary_fill_holes(m.astype(bool))
    lab, n = ndi.label(filled)
    if n:
        areas = np.bincount(lab.ravel()) * gsd_m**2
        keep = areas >= min_area_m2
        keep[0] = False
        filled = keep[lab]
    mask = cv2.dilate(filled.astype(np.uint8), _disk(round(dilate_m / gsd_m))).astype(bool)
    log.info("dynamic mask: std threshold %.2f m, %.1f%% of the AOI, %d/%d dates used", threshold_m,
             100 * mask.mean(), used.sum(), t)  # fmt: skip
    return DynamicMask(mask, std, float(threshold_m), used)


def without_machinery(dsm: NDArrayf, dtm: NDArrayf, gsd_m: float = 1.0, max_height_m: float = 30.0,
                      thin_width_m: float = 4.0, thin_excess_m: float = 3.0, buffer_m: float = 3.0) -> NDArrayf:  # fmt: skip
    """The DSM with machinery set to NaN: cells higher than ``max_height_m`` above the DTM, or thin
    objects (narrower than ``thin_width_m``) standing ``thin_excess_m`` above their surroundings
    (booms, jibs), each grown by ``buffer_m``.  Used for the std over time, which machinery moving
    between dates would otherwise light up (and with it the static structures it runs along).

    :returns: ``(H, W)`` float32 copy of ``dsm``, metres, NaN = void or machinery.
    """
    hgt = np.nan_to_num(np.asarray(dsm, np.float32) - np.asarray(dtm, np.float32), nan=0.0)
    opened = cv2.morphologyEx(hgt, cv2.MORPH_OPEN, _disk(max(1, int(math.ceil(thin_width_m / (2 * gsd_m))))))
    tall = (hgt > max_height_m) | (hgt - opened > thin_excess_m)
    tall = cv2.dilate(tall.astype(np.uint8), _disk(max(1, round(buffer_m / gsd_m)))).astype(bool)
    return np.where(tall, np.nan, dsm).astype(np.float32, copy=False)


def steeper_than(dsm: NDArrayf, gsd_m: float, max_slope_deg: float, smooth_m: float = 1.0) -> NDArrayb:
    """``(H, W)`` bool: the DSM, smoothed by ``smooth_m`` (1 sigma, normalised over its valid cells), is
    steeper than ``max_slope_deg`` there; False on voids."""
    z = np.asarray(dsm, np.float32)
    ok = np.isfinite(z)
    sigma = max(smooth_m / gsd_m, 0.5)
    num = cv2.GaussianBlur(np.where(ok, z, np.float32(0.0)), (0, 0), sigma)
    den = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), sigma)
    sm = num / np.maximum(den, np.float32(1e-3))
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / (8.0 * gsd_m))
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / (8.0 * gsd_m))
    return ok & (gx * gx + gy * gy > np.float32(math.tan(math.radians(max_slope_deg)) ** 2))


def static_walls(steep_or_void: NDArrayb, n_valid: NDArrayi, gsd_m: float, buffer_m: float) -> NDArrayb:
    """The cells steeper than any granular surface on every date that sees them (at least two), grown by
    ``buffer_m`` (the DSM's blur): the walls of what stands all series long (buildings, domes, towers).

    There a stereo DSM's height changes by metres from one pass to the next (each pass's occlusions and
    its matching across the wall) with nothing moved: on a dome of the rendered zoo yard 0
    (``bench/zoo_rendered.py``) the std over 6 dates is 0.25 / 0.33 m where the DSM is gentler than
    20 / 45 deg and 0.83 / 0.93 m at 45-60 / 60-90 deg, and that ring, filled, made the whole dome a
    changed component, counted.  A wall on every date is no stock operation: a reclaimer's cut face stands
    on some dates only, and noise steepens a cell on one date, not on all (on the drawn zoo's noisiest
    yards, 0.9 m of noise, a per-date test took the flanks of changed piles out of the std).

    :param steep_or_void: ``(H, W)`` bool, on every used date :func:`steeper_than` or a void there.
    :param n_valid: ``(H, W)`` the number of used dates with a height there.
    """
    always = (n_valid >= 2) & steep_or_void
    return cv2.dilate(always.astype(np.uint8), _disk(max(1, round(buffer_m / gsd_m)))).astype(bool)
