"""Piles and volume of one date (:func:`measure_volume`; see :mod:`stockvol.volume` and :mod:`stockvol.piles`)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.ndimage as ndi

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.piles import (
    MACHINERY,
    PILE,
    UNCERTAIN,
    ShapeParams,
    classify,
    flank_slopes,
    footprint_overlap,
    granular_envelope,
    label_quantile,
    merge_shapes,
    same_heap,
    support_windows,
)
from stockvol.piles import disk as _disk
from stockvol.stats import robust_std
from stockvol.volume.records import Candidate, DateVolume, Pile, UncertaintyTerms

log = logging.getLogger(__name__)

#: heights closer than this are the same (a merged DSM's heights are packed within 0.5 mm), metres
HEIGHT_PRECISION_M = 0.01


def fill_holes(region: NDArrayb) -> NDArrayb:
    """``region`` plus the background components (4-connected) that do not touch the border.

    (``scipy.ndimage.binary_fill_holes``'s cells, by OpenCV's labelling: 20 times faster, without the GIL.)"""
    n, lab = cv2.connectedComponents((~np.asarray(region, bool)).astype(np.uint8), connectivity=4)
    hole = np.ones(n, bool)
    hole[0] = False
    hole[np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = False  # they touch the border
    return region | hole[lab]


def _geodesic_grow(seed: NDArrayb, allowed: NDArrayb, n_steps: int) -> NDArrayb:
    """Dilate ``seed`` (8-connected) at most ``n_steps`` times, staying inside ``allowed``."""
    grown = seed.astype(np.uint8)
    ok = (allowed | seed).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(max(0, n_steps)):
        nxt = cv2.dilate(grown, kernel) & ok
        if np.array_equal(nxt, grown):
            break
        grown = nxt
    return grown.astype(bool)


def _fill_by_interpolation(h: NDArrayf, known: NDArrayb, todo: NDArrayb) -> NDArrayf:
    """Fill ``todo`` cells of ``h`` from the ``known`` ones by normalised convolution of growing sigma."""
    out = np.array(h, np.float32)
    remaining = todo & ~known
    val = np.where(known, h, 0).astype(np.float32, copy=False)
    wt = known.astype(np.float32)
    sigma = 1.5
    while remaining.any() and sigma < 4096:
        num = cv2.GaussianBlur(val, (0, 0), sigma)
        den = cv2.GaussianBlur(wt, (0, 0), sigma)
        ok = remaining & (den > 1e-3)
        out[ok] = num[ok] / den[ok]
        remaining &= ~ok
        sigma *= 2
    out[remaining] = 0.0
    return out


@dataclass(frozen=True)
class PileParams:
    """Parameters of the pile measurement of one date (config ``volume:`` keys; see the schema).

    Heights and distances in metres, areas in m^2, angles in degrees.
    """

    min_height_m: float = 3.0
    max_height_m: float = 30.0
    toe_tol_m: float | None = None
    toe_max_m: float = 10.0
    low_seed_m: float | None = 1.5
    seed_open_m: float = 1.0
    min_pile_area_m2: float = 50.0
    min_mask_share: float = 0.2
    static_piles: bool = True
    classify: bool = True
    envelope_slope_deg: float = 55.0
    machinery_buffer_m: float = 1.0
    steep_excess_m: float = 1.0
    steep_radius_m: float = 8.0
    bridge_m: float = 14.0
    ring_m: float = 5.0
    noise_m: float | None = None
    corr_length_m: float = 3.0
    stereo_bias_pct: float = 1.0
    toe_ring: bool = True
    max_void_fill_m2: float = 400.0
    max_pair_std_ratio: float = 1.5
    shape: ShapeParams = ShapeParams()


@dataclass(frozen=True)
class Neighbour:
    """A neighbouring date's evidence for :func:`measure_volume`: its confident pile cells and heights."""

    date: str
    confident: NDArrayb
    heights_m: NDArrayf
    counted: NDArrayb | None = None  #: all its counted cells, confident or in doubt (``None``: ``confident``)


def noise_excess_m(h0: NDArrayf, quiet: NDArrayb, gsd_m: float, p: PileParams, q: float = 0.999) -> float:
    """How far the DSM's noise alone stands above the granular envelope on a flank at the repose limit.

    A noisy flank at ``max_repose_deg`` looks locally steeper than ``envelope_slope_deg`` wherever the
    noise adds the difference; counted as machinery, its peaks would be cut out of the piles and
    interpolated from their neighbours, lowering every pile by a share of its noise.  Measured on the
    data: the flat ``quiet`` ground (valid cells away from every object), tilted to the repose limit,
    and the ``q``-quantile there of its height above its own envelope (0.999: 1 cell in 1000).
    Metres; 0 with fewer than 1000 quiet cells."""
    if np.count_nonzero(quiet) < 1000:
        return 0.0
    ramp = math.tan(math.radians(p.shape.max_repose_deg)) * gsd_m * np.arange(h0.shape[1], dtype=np.float32)
    tilted = np.where(quiet, h0, 0.0).astype(np.float32, copy=False) + ramp[None, :]
    excess = tilted - granular_envelope(tilted, gsd_m, p.envelope_slope_deg, p.steep_radius_m)
    return float(np.quantile(excess[quiet], q))


def _hysteresis(weak: NDArrayb, strong: NDArrayb) -> NDArrayb:
    """The 8-connected components of ``weak`` that hold a ``strong`` cell."""
    n, lab = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
    hit = np.zeros(n, bool)
    hit[lab[strong & weak]] = True
    hit[0] = False
    return hit[lab]


def _machinery(h0: NDArrayf, valid: NDArrayb, gsd_m: float, p: PileParams,
               quiet: NDArrayb | None = None) -> tuple[NDArrayb, NDArrayb]:  # fmt: skip
    """``(machinery, skirt)``: the cells above ``max_height_m`` or above the granular envelope by
    ``steep_excess_m``, buffered; and the blurred skirt of those parts, the cells that stand above the
    envelope by more than the noise alone reaches and are connected to them.

    Only the connected parts above the envelope that somewhere stand above it by ``steep_excess_m``
    plus what the noise alone reaches on a flank at the repose limit (:func:`noise_excess_m` on the
    ``quiet`` ground) are machinery (a hysteresis): a boom keeps its whole outline, a noise peak is not
    cut out of a pile.  The skirt is not machinery (a pile grows through it, so a pile beside a
    building keeps its toe) but its heights are not the pile's: a thin boom blurred over a pile stands
    above the pile's envelope down to its foot, and the half of it below ``steep_excess_m`` was counted
    as stock.  Inside a pile, the skirt's heights are interpolated like the machinery's."""
    high = valid & (h0 > p.max_height_m)
    skirt = np.zeros_like(high)
    if p.classify and p.steep_excess_m > 0:
        # voids count as high (a void's rim must not look like a peak standing above a pit)
        top = np.where(valid, np.clip(h0, 0.0, p.max_height_m), p.max_height_m)
        excess = np.minimum(h0, p.max_height_m) - granular_envelope(top, gsd_m, p.envelope_slope_deg, p.steep_radius_m)
        noise = 0.0 if quiet is None else noise_excess_m(h0, quiet, gsd_m, p)
        log.debug("noise stands up to %.2f m above the granular envelope", noise)
        weak = valid & (excess > p.steep_excess_m)
        strong = excess > p.steep_excess_m + noise
        high |= _hysteresis(weak, strong) if noise > 0 else weak
        skirt = _hysteresis(valid & (excess > min(max(noise, HEIGHT_PRECISION_M), p.steep_excess_m)), strong)
    buf = int(round(p.machinery_buffer_m / gsd_m))
    machinery = cv2.dilate(high.astype(np.uint8), _disk(buf)).astype(bool) if buf > 0 else high
    return machinery, skirt & ~machinery


def _grow_region(seeds: NDArrayb, hgt: NDArrayf, valid: NDArrayb, machinery: NDArrayb, toe_tol_m: float,
                 gsd_m: float, p: PileParams) -> tuple[NDArrayb, NDArrayb]:  # fmt: skip
    """Seeds grown to their toes, then bridged over machinery crossing them and hole-filled: ``(grown, region)``.

    The growth and the closing run on the :func:`~stockvol.piles.support_windows` of the seeds, with a
    margin of the growth's steps and twice the closing's radius: what they make of a window's seeds stays
    inside it, the closing's erosion never reaches its edge, and beyond every window both are empty, as on
    the whole grid (binary operations: the same cells)."""
    n_steps = int(math.ceil(p.toe_max_m / gsd_m))
    # machinery crossing a pile (a boom) cuts it: bridge the cut where the pile closes over it
    bridge_px = int(round(p.machinery_buffer_m / gsd_m)) + int(math.ceil(p.bridge_m / (2 * gsd_m)))
    grown, closed = np.zeros(seeds.shape, bool), np.zeros(seeds.shape, bool)
    for win in support_windows(seeds, max(n_steps, 0) + 2 * bridge_px + 1, 1):
        allowed = valid[win] & (hgt[win] > toe_tol_m) & ~machinery[win]
        grown[win] = _geodesic_grow(seeds[win], allowed, n_steps)
        closed[win] = cv2.morphologyEx(grown[win].astype(np.uint8), cv2.MORPH_CLOSE, _disk(bridge_px)).astype(bool)
    return grown, fill_holes(grown | (closed & machinery))


def _territories(seed_labels: NDArrayi, region: NDArrayb) -> tuple[NDArrayi, int]:
    """Split ``region`` among the seed components it holds: each cell takes the label of the nearest
    seed by geodesic (8-connected) distance inside the region; labels renumbered ``1..n``.
    Parts of the region without a seed keep a label of their own."""
    ids = np.unique(seed_labels[seed_labels > 0])
    lut = np.zeros(int(seed_labels.max()) + 1 if seed_labels.size else 1, np.int32)
    lut[ids] = np.arange(1, ids.size + 1, dtype=np.int32)
    from stockvol.piles_kernels import geodesic_territories  # (numba: imported where it is used)

    out = np.zeros(region.shape, np.int32)
    out[region] = lut[seed_labels[region]]  # (the look-up on the region's cells only)
    todo = region & (out == 0)
    geodesic_territories(out, todo)  # the repeated 3 x 3 dilation of the labels over todo, by its frontiers
    n = int(ids.size)
    if todo.any():  # seedless pieces (cannot happen for grown seeds; kept for safety)
        extra, k = ndi.label(todo, structure=np.ones((3, 3)))
        out = np.where(todo, extra + n, out).astype(np.int32, copy=False)
        n += k
    return out, n


def _vouched(region: NDArrayb, heights: NDArrayf, neighbours: tuple[Neighbour, ...], noise_m: float,
             confident: bool = True, window: tuple[slice, ...] | None = None) -> list[str]:  # fmt: skip
    """The neighbours that counted this footprint (as a ``pile`` when ``confident``, else in any class)
    with the same heights: ``"date (median |dh|)"`` each.  ``region`` and ``heights`` are cut to ``window``
    (the slice of the grid that holds the component), the neighbours' full grids are cut here."""
    w = window if window is not None else (slice(None),) * region.ndim
    reg, h = region, heights
    out = []
    for nb in neighbours:
        cells = (nb.confident if confident or nb.counted is None else nb.counted)[w]
        if footprint_overlap(reg, cells) >= 0.5:
            same, med = same_heap(h, nb.heights_m[w], reg & cells, noise_m)
            if same:
                out.append(f"{nb.date} (median |dh| {med:.2f} m)")
    return out


def _disagreeing(lab: NDArrayi, n: int, surface: NDArrayb, pair_std: NDArrayf | None, cls: list[str],
                 counted: NDArrayb, dynamic: NDArrayb, max_ratio: float, min_cells: int, noise_m: float,
                 reason: list[str]) -> NDArrayb:  # fmt: skip
    """Unchanged components counted on their shape whose pair DSMs disagree like a structure's: left out (in place).

    The inter-pair std measures how well the date's pairs agree on a surface.  A rough, textured heap
    gives every pair the same heights; a textureless roof, a dome or the occlusions beside a wall give each
    pair its own.  The reference is the date's own changing piles (``pile`` class and changed): the same
    sensor, date and material.  An unchanged component counted on its shape alone (``pile`` or in doubt),
    whose median pair std exceeds ``max_ratio`` times that reference, and the reference by more than the
    DSM's own height noise ``noise_m`` (less is no evidence: the tiny site's one changing pile reads 0.14 m
    and a heap beside it 0.23 m, 1.6 x, with 0.22 m of noise), is left out (``uncertain``, its volume in the
    uncertainty).  Measured on the rendered zoo's development yards 0-5 (35 dates): the
    unchanged stock components read 0.74-1.46 of the reference, the structures counted in doubt (sheds,
    domes, galleries, buildings) 1.41-5.94, 63 of 65 of them above 1.5.  With the session-11 refinement
    (normalised weights) a structure's walls soften and some read as clear piles: dev yard 3's dome (42 deg,
    1.75-2.06 x, on all 6 dates) is one; 2 of the 90 unchanged stock piles (crossed by a rail and a boom) read
    1.55-1.70 x, with 0.15-0.16 m of excess.  No reference (no changing pile
    on the date, or no pair std) or fewer than ``min_cells`` cells with a pair std: nothing is decided.
    :returns: ``(n + 1,)`` bool, the components left out here.
    """
    out = np.zeros(n + 1, bool)
    if pair_std is None or max_ratio <= 0 or not n:
        return out
    has = surface & (lab > 0) & np.isfinite(pair_std)
    comp_std = label_quantile(pair_std[has], lab[has], n, 0.5)
    n_cells = np.bincount(lab[has], minlength=n + 1)
    ref_k = np.array([False] + [cls[k] == PILE and bool(dynamic[k]) for k in range(1, n + 1)])
    ref_cells = has & ref_k[lab]
    if ref_cells.sum() < min_cells:
        return out
    ref = float(np.median(pair_std[ref_cells]))
    for k in range(1, n + 1):
        if not (cls[k] in (UNCERTAIN, PILE) and counted[k] and not dynamic[k]) or n_cells[k] < min_cells:
            continue
        if comp_std[k] > max_ratio * ref and comp_std[k] - ref > noise_m:
            cls[k], counted[k], out[k] = UNCERTAIN, False, True
            reason[k] = (f"unchanged, and its pairs disagree {comp_std[k] / ref:.1f} x as much as on this date's "
                         f"changing piles ({comp_std[k]:.2f} against {ref:.2f} m): a textureless roof or a wall's "
                         f"occlusions, not stock as this yard's shows; {reason[k]}")  # fmt: skip
    return out


def _candidates(lab: NDArrayi, n: int, shape_h: NDArrayf, heights: NDArrayf, surface: NDArrayb, ground: NDArrayb,
                machinery: NDArrayb, dynamic: NDArrayb,
                gsd_m: float, origin_xy_m: tuple[float, float], p: PileParams, neighbours: tuple[Neighbour, ...],
                noise_m: float, static: tuple[NDArrayf, NDArrayb, NDArrayb] | None = None,
                low: NDArrayb | None = None, pair_std: NDArrayf | None = None) -> tuple[Candidate, ...]:  # fmt: skip
    """Shape, class and reason of every component ``1..n`` of ``lab`` (:mod:`stockvol.piles`).

    ``static``: ``(heights, surface, ground)`` of the series' median heights, on which the unchanged
    components are measured.  ``low``: ``(n + 1,)`` bool, components below the height band.
    ``pair_std``: ``(H, W)`` the date's inter-pair std, metres (NaN = none), or ``None``
    (:func:`_disagreeing`)."""
    if not n:
        return ()
    shape = flank_slopes(shape_h, lab, n, surface, ground, gsd_m, p.shape, noise_m)
    if static is not None and not dynamic[1:].all():
        # an unchanged component looks the same on every date: its shape is measured on the series'
        # median heights, whose noise is the dates' noise over about sqrt(T)
        # (only where this date has the same heights: machinery left out of the change mask, or a pile
        # standing there on most dates, is not this component)
        pooled = flank_slopes(static[0], lab, n, static[1], static[2], gsd_m, p.shape, noise_m)
        both = surface & static[1] & (lab > 0)
        dh = label_quantile(np.abs(static[0] - shape_h)[both], lab[both], n, 0.5)
        same = np.nan_to_num(dh, nan=np.inf) <= max(3.0 * math.sqrt(2.0) * noise_m, 0.5)
        shape = merge_shapes(shape, pooled, ~dynamic & same)
    if p.classify:
        verdict = classify(shape, dynamic, p.shape)
        cls, counted, reason = list(verdict.cls), verdict.counted.copy(), list(verdict.reason)
        # a component most of which stands above the granular envelope is the machine or structure itself,
        # with a skirt of blurred heights around it, not a pile that machinery crosses
        share = np.bincount(lab[machinery], minlength=n + 1) / np.maximum(np.bincount(lab.ravel(), minlength=n + 1), 1)
        for k in np.nonzero(share > 0.5)[0]:
            if k:
                cls[k], counted[k] = MACHINERY, False
                reason[k] = f"{100 * share[k]:.0f} % of it stands above the granular envelope: machinery or a structure"
        # below the paper's band only change says stock: an unchanged low mound (a berm, an embankment,
        # rail ballast) looks like a blurred low heap, and is left out in doubt
        for k in np.nonzero(low & ~dynamic & counted)[0] if low is not None else ():
            cls[k], counted[k] = UNCERTAIN, False
            reason[k] = f"below the {p.min_height_m:g} m band and unchanged: nothing says it is stock; {reason[k]}"
        vetoed = _disagreeing(lab, n, surface, pair_std, cls, counted, dynamic, p.max_pair_std_ratio,
                              max(1, round(p.min_pile_area_m2 / (gsd_m * gsd_m))), noise_m, reason)  # fmt: skip
    else:  # the paper: every band component is stock
        cls, counted, reason = (
            [PILE] * (n + 1),
            np.ones(n + 1, bool),
            ["not classified (volume.classify: false)"] * (n + 1),
        )
        vetoed = np.zeros(n + 1, bool)
    cell = gsd_m * gsd_m
    at = np.flatnonzero(lab)  # the components' cells (each label's sums as over the grid, in the same order)
    lab_at, h_at = lab.reshape(-1)[at], heights.reshape(-1)[at]
    rr, cc = np.divmod(at, lab.shape[1])
    vol = np.bincount(lab_at, weights=h_at.astype(np.float64), minlength=n + 1) * cell
    area = np.bincount(lab_at, minlength=n + 1) * cell
    w = np.maximum(vol / cell, 1e-9)
    cx = origin_xy_m[0] + np.bincount(lab_at, h_at * (cc + 0.5), n + 1) / w * gsd_m
    cy = origin_xy_m[1] - np.bincount(lab_at, h_at * (rr + 0.5), n + 1) / w * gsd_m
    out = []
    boxes = ndi.find_objects(lab, max_label=n) if neighbours else []
    for k in range(1, n + 1):
        if cls[k] != PILE and neighbours:
            win = boxes[k - 1]
            by = _vouched(lab[win] == k, heights[win], neighbours, noise_m, window=win) if win else []
            if by and cls[k] == UNCERTAIN:  # the neighbour's clear verdict settles this date's doubt
                cls[k], counted[k] = PILE, True
                reason[k] = f"counted as a pile on {', '.join(by)} over the same footprint; here: {reason[k]}"
            elif by:  # the same heights, a clear pile there and a clear rejection here: in doubt, not dropped
                cls[k], counted[k] = UNCERTAIN, True
                reason[k] = f"a pile on {', '.join(by)} with the same heights, but here: {reason[k]}"
            elif cls[k] != MACHINERY and not counted[k]:
                by = _vouched(lab[win] == k, heights[win], neighbours, noise_m, confident=False, window=win)
                # counted there, in doubt, with the same heights: not dropped here on a doubt; a clear rejection,
                # or this date's pairs' disagreement, only when every neighbour counted it (the odd one out)
                if by and ((cls[k] == UNCERTAIN and not vetoed[k]) or len(by) == len(neighbours)):
                    cls[k], counted[k] = UNCERTAIN, True
                    reason[k] = f"counted on {', '.join(by)} with the same heights; here: {reason[k]}"
        out.append(Candidate(k, cls[k], bool(counted[k]), reason[k], float(vol[k]), float(area[k]),
                             float(shape.top_m[k]), float(shape.slope_deg[k]), float(shape.slope_sigma_deg[k]),
                             float(shape.wall_slope_deg[k]), float(shape.ridge_deg[k]), float(shape.fullness[k]),
                             float(shape.convexity[k]),
                             bool(dynamic[k]), float(cx[k]), float(cy[k]), float(shape.material[k])))  # fmt: skip
    return tuple(out)


def _band_seeds(core: NDArrayb, mask: NDArrayb, aoi: NDArrayb, gsd_m: float,
                p: PileParams) -> tuple[NDArrayi, int, NDArrayb, NDArrayb]:  # fmt: skip
    """Components of the band's ``core`` (opened by ``seed_open_m``) large enough and mostly in the AOI:
    ``(labels, n, dynamic (n + 1,), seeds)``; the seeds are the dynamic ones, or all (``static_piles``)."""
    seeds = cv2.morphologyEx(core.astype(np.uint8), cv2.MORPH_OPEN, _disk(round(p.seed_open_m / gsd_m))).astype(bool)
    lab, n = ndi.label(seeds, structure=np.ones((3, 3)))
    dynamic = np.zeros(n + 1, bool)
    if n:
        at = np.flatnonzero(lab)  # the components' cells
        lab_at = lab.reshape(-1)[at]
        size = np.bincount(lab_at, minlength=n + 1)
        inside = np.bincount(lab_at[mask.reshape(-1)[at]], minlength=n + 1)
        in_aoi = np.bincount(lab_at[aoi.reshape(-1)[at]], minlength=n + 1)
        big = (size * gsd_m * gsd_m >= p.min_pile_area_m2) & (in_aoi >= 0.5 * size)
        dynamic = big & (inside >= p.min_mask_share * np.maximum(size, 1))
        big[0] = dynamic[0] = False
        seeds = (big if p.static_piles else dynamic)[lab]
    return lab, n, dynamic, seeds


def _low_seeds(low: NDArrayb, seeds: NDArrayb, lab: NDArrayi, n: int, dynamic: NDArrayb, mask: NDArrayb,
               gsd_m: float, p: PileParams) -> tuple[NDArrayi, int, NDArrayb, NDArrayb]:  # fmt: skip
    """Add the components of ``low`` (cells from ``low_seed_m`` up) that hold no band seed.

    A heap lower than the band (a remnant, a new heap, a low pile whose blurred top barely reaches the
    band) is stock too; ``low`` starts at 4 ground noises at least, so that no noise blob gets there.
    :returns: ``(labels, n, dynamic, seeds)`` with the new components numbered after the band's."""
    low = cv2.morphologyEx(low.astype(np.uint8), cv2.MORPH_OPEN, _disk(round(p.seed_open_m / gsd_m))).astype(bool)
    llab, ln = ndi.label(low | seeds, structure=np.ones((3, 3)))
    if not ln:
        return lab, n, dynamic, seeds
    lsize = np.bincount(llab.ravel(), minlength=ln + 1)
    touches = np.zeros(ln + 1, bool)
    touches[np.unique(llab[seeds])] = True  # the skirt of a band seed grows with it anyway
    new_low = (lsize * gsd_m * gsd_m >= p.min_pile_area_m2) & ~touches
    new_low[0] = False
    add = new_low[llab] & low
    if not add.any():
        return lab, n, dynamic, seeds
    alab, an = ndi.label(add, structure=np.ones((3, 3)))
    log.debug("%d low component(s)", an)
    share = np.bincount(alab.ravel(), mask.ravel().astype(np.float64), an + 1)[1:]
    size = np.bincount(alab.ravel(), minlength=an + 1)[1:]
    dyn = np.r_[dynamic, share >= p.min_mask_share * np.maximum(size, 1)]
    return np.where(add, alab + n, lab).astype(lab.dtype), n + an, dyn, seeds | add


def _static_field(static_h: NDArrayf, shape_h: NDArrayf, own: NDArrayb, inside: NDArrayb, ground: NDArrayb,
                  noise_m: float) -> tuple[NDArrayf, NDArrayb, NDArrayb]:  # fmt: skip
    """``(heights, surface, ground)`` of the series' median heights for the shape measurement.

    A cell whose median differs from this date's heights by more than the noise of two dates allows
    (machinery kept out of the change mask, something standing there on most dates) keeps this date's
    height.  ``inside``: the candidates' cells that are not machinery."""
    s_ok = np.isfinite(static_h)
    s_own = own | (inside & s_ok)
    med = np.nan_to_num(static_h)
    s_ok &= np.abs(med - shape_h) <= max(3.0 * math.sqrt(2.0) * float(noise_m), 0.5)
    s_h = np.where(s_own & s_ok, med, shape_h).astype(np.float32, copy=False)
    return s_h, s_own, ground & s_ok & (np.abs(med) < 1.0)


def _edge_voids(region: NDArrayb, heights: NDArrayf, h0: NDArrayf, valid: NDArrayb, machinery: NDArrayb,
                toe_tol_m: float, gsd_m: float, max_fill_m2: float) -> tuple[NDArrayb, NDArrayf]:  # fmt: skip
    """A small void on a pile's edge (open to the ground, so not one of its enclosed holes) hides part of
    the pile: its heights are interpolated from the valid cells around it, pile and ground alike, and
    the part above ``toe_tol_m`` joins the pile.  Voids of up to ``max_fill_m2`` (4-connected, not on
    the grid's border) only: the merge fills the same holes of a workflow's DSMs (``dsm.max_hole_area_m2``),
    and leaves the larger ones void, which are not guessed here either.  :returns: ``(region, heights)``."""
    if max_fill_m2 <= 0 or valid.all():
        return region, heights
    n, lab, stats, _ = cv2.connectedComponentsWithStats((~valid).astype(np.uint8), connectivity=4)
    x, y, w, h, area = (stats[:, i] for i in range(5))
    small = (area * gsd_m * gsd_m <= max_fill_m2) & (x > 0) & (y > 0) & (x + w < lab.shape[1]) & (y + h < lab.shape[0])
    near = cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~region & ~valid
    touch = np.zeros(n, bool)
    touch[lab[near]] = True
    keep = small & touch
    keep[0] = False
    cells = keep[lab] & ~region
    if not cells.any():
        return region, heights
    est = _fill_by_interpolation(h0, valid & ~machinery, cells)
    edge = cells & (est > toe_tol_m)
    log.debug("%d void cells on the piles' edges interpolated", int(edge.sum()))
    return region | edge, np.where(edge, est, heights).astype(np.float32, copy=False)


def _spread_labels(labels: NDArrayi, radius_px: int) -> NDArrayi:
    """``(H, W)`` int32: the largest label within a disc of ``radius_px`` of each cell (0: none), the
    dilation of the label raster, computed on the :func:`~stockvol.piles.support_windows` of the labels only
    (a dilation is exact; beyond ``radius_px`` of every label it is 0, as on the whole grid)."""
    out = np.zeros(labels.shape, np.int32)
    for win in support_windows(labels > 0, 2 * radius_px + 2, 1):
        out[win] = cv2.dilate(labels[win].astype(np.float32), _disk(radius_px)).astype(np.int32)
    return out


def _toe_ring(labels: NDArrayi, heights: NDArrayf, region: NDArrayb, free: NDArrayb, h0: NDArrayf, toe_tol_m: float,
              gsd_m: float, blur_m: float) -> tuple[NDArrayi, NDArrayf, NDArrayb]:  # fmt: skip
    """Below the growth tolerance lies the rest of the toe, spread by the DSM's blur: the heights as they
    are (noise averages out) join each pile over a ring as wide as that foot (the tolerance over tan 30
    deg plus twice the blur), on the ``free`` cells (valid, no machinery, no other candidate, low)."""
    ring_m = toe_tol_m / math.tan(math.radians(30.0)) + 2.0 * blur_m
    near = _spread_labels(labels, max(1, round(ring_m / gsd_m)))
    ring = (near > 0) & ~region & free
    return (np.where(ring, near, labels).astype(np.int32, copy=False),
            np.where(ring, h0, heights).astype(np.float32, copy=False), region | ring)  # fmt: skip


def _territory_components(seeds: NDArrayb, lab: NDArrayi, dynamic: NDArrayb, n_band: int,
                          region: NDArrayb) -> tuple[NDArrayi, int, NDArrayb, NDArrayb]:  # fmt: skip
    """One candidate per seed component: each grows its own territory in the region, so that objects
    whose toes touch (a dome beside a gallery, two neighbouring heaps) are measured and decided one by
    one.  :returns: ``(labels, n, dynamic, low)``, the last two ``(n + 1,)`` (low: no band core)."""
    clab, cn = _territories(np.where(seeds, lab, 0), region)
    c_dyn, c_low = np.zeros(cn + 1, bool), np.zeros(cn + 1, bool)
    np.logical_or.at(c_dyn, clab[seeds], dynamic[lab[seeds]])
    np.logical_or.at(c_low, clab[seeds], lab[seeds] > n_band)
    return clab, cn, c_dyn, c_low


def _filled_heights(h0: NDArrayf, region: NDArrayb, bad: NDArrayb) -> NDArrayf:
    """Heights of the ``region`` (0 elsewhere, none below 0), its ``bad`` cells (voids, machinery)
    interpolated from the rest of it."""
    heights = np.where(region, h0, 0.0).astype(np.float32, copy=False)
    if bad.any():
        heights = _fill_by_interpolation(heights, region & ~bad, bad)
        heights[~region] = 0.0
    return np.clip(heights, 0.0, None)


def _band_beside_piles(loose: NDArrayb, machinery: NDArrayb, piles: NDArrayb, hgt: NDArrayf,
                       cell_m2: float) -> tuple[float, float]:  # fmt: skip
    """``(machinery, other)`` m^3: the heights of the ``loose`` band cells (in no candidate) whose connected
    piece touches a counted pile, on machinery cells and on the others."""
    if not loose.any() or not piles.any():
        return 0.0, 0.0
    near = _hysteresis(loose, cv2.dilate(piles.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
    return (float(np.sum(hgt[near & machinery], dtype=np.float64) * cell_m2),
            float(np.sum(hgt[near & ~machinery], dtype=np.float64) * cell_m2))


def _log_decisions(cands: tuple[Candidate, ...], volume_m3: float) -> None:
    """INFO: every rejected candidate holding >= 1 % of the date's volume, and every one counted in doubt."""
    for c in cands:
        if not c.counted and c.volume_m3 >= 0.01 * max(volume_m3, 1.0):
            log.info("left out: %s at (%.0f, %.0f) holding %.0f m3 (%.1f %% of the date): %s", c.cls, c.centroid_x_m,
                     c.centroid_y_m, c.volume_m3, 100 * c.volume_m3 / max(volume_m3, 1.0), c.reason)  # fmt: skip
        elif c.cls == UNCERTAIN:
            log.info(
                "counted in doubt: %.0f m3 at (%.0f, %.0f): %s", c.volume_m3, c.centroid_x_m, c.centroid_y_m, c.reason
            )


def measure_volume(dsm: NDArrayf, dtm: NDArrayf, mask: NDArrayb, gsd_m: float = 1.0,
                   origin_xy_m: tuple[float, float] = (0.0, 0.0), params: PileParams = PileParams(),
                   aoi: NDArrayb | None = None, neighbours: tuple[Neighbour, ...] = (),
                   static_h: NDArrayf | None = None, pair_std_m: NDArrayf | None = None) -> DateVolume:  # fmt: skip
    """Piles and volumes of one date (see the module docstring and :mod:`stockvol.piles`).

    Steps: seeds (:func:`_band_seeds`, :func:`_low_seeds`) without machinery (:func:`_machinery`);
    growth to the toes, bridged and hole-filled (:func:`_grow_region`); voids and machinery inside
    interpolated (:func:`_filled_heights`); one territory per seed (:func:`_territories`); shapes,
    classes and the neighbours' evidence (:func:`_candidates`); the counted ones are the piles, with
    their toe ring (:func:`_toe_ring`).
    :param dsm: ``(H, W)`` aligned DSM, metres, NaN = void. :param dtm: ``(H, W)`` DTM, metres.
    :param mask: ``(H, W)`` bool dynamic mask. :param gsd_m: cell size, metres.
    :param origin_xy_m: UTM ``(x, y)`` of the grid's top-left corner (for the centroids).
    :param params: the :class:`PileParams`. :param neighbours: the neighbouring dates' :class:`Neighbour`.
    :param aoi: ``(H, W)`` bool, the AOI's cells (``None`` = all): a candidate is counted when most of
        its band lies inside; the grid's margin beyond the AOI only gives shifted dates room.
    :param static_h: ``(H, W)`` the series' per-cell median of the heights above each date's DTM
        (NaN where never valid): the shape of a component that did not change is measured on it.
    :param pair_std_m: ``(H, W)`` the date's inter-pair std on the aligned grid, metres (NaN = none), or
        ``None``: an unchanged component counted on its shape whose pairs disagree like a structure's is
        left out (``max_pair_std_ratio``, :func:`_disagreeing`).
    :returns: the :class:`DateVolume`.
    """
    p = params
    valid = np.isfinite(dsm)
    aoi = np.ones(dsm.shape, bool) if aoi is None else np.asarray(aoi, bool)
    hgt = np.where(valid, dsm - dtm, np.nan).astype(np.float32, copy=False)
    cell = gsd_m * gsd_m
    in_band = valid & (hgt >= p.min_height_m) & (hgt <= p.max_height_m)
    volume_strict = float(np.sum(hgt[in_band & mask & aoi], dtype=np.float64) * cell)
    h0 = np.nan_to_num(hgt, nan=0.0).astype(np.float32, copy=False)
    near_band = cv2.dilate(in_band.astype(np.uint8), _disk(max(1, round(p.toe_max_m / gsd_m)))).astype(bool)
    flat = valid & ~near_band & (np.abs(h0) < 1.0)  # the ground away from the band
    machinery, skirt = _machinery(h0, valid, gsd_m, p, flat)
    lab, n, dynamic, seeds = _band_seeds(in_band & ~machinery, mask, aoi, gsd_m, p)
    n_band = n
    sigma = robust_std(h0[flat & ~machinery], 0.15)
    toe_tol_m = max(0.1, 2.0 * sigma) if p.toe_tol_m is None else p.toe_tol_m
    log.debug("toe tolerance %.2f m (ground noise %.3f m)", toe_tol_m, sigma)
    if p.low_seed_m is not None and p.low_seed_m < p.min_height_m:
        low = valid & (hgt >= max(p.low_seed_m, 4.0 * sigma)) & (hgt <= p.max_height_m) & aoi & ~machinery
        lab, n, dynamic, seeds = _low_seeds(low & (mask | p.static_piles), seeds, lab, n, dynamic, mask, gsd_m, p)
    grown, region = _grow_region(seeds, hgt, valid, machinery, toe_tol_m, gsd_m, p)
    bad = region & (~valid | machinery | skirt)  # enclosed voids, machinery and its skirt: interpolated
    heights = _filled_heights(h0, region, bad)
    region, heights = _edge_voids(region, heights, h0, valid, machinery, toe_tol_m, gsd_m, p.max_void_fill_m2)
    ground = valid & ~region & ~machinery & (np.abs(hgt) < 2.0)
    noise_m = robust_std(hgt[ground]) if p.noise_m is None else p.noise_m
    clab, cn, c_dyn, c_low = _territory_components(seeds, lab, dynamic, n_band, region)
    quiet = ground & (np.abs(hgt) < 1.0)
    # the shape is measured on the DSM's own heights: walls cut as machinery belong to their object,
    # only what stands above the component's top (a boom, a mast over a pile) is left out
    own_top = label_quantile(h0[region & ~bad], clab[region & ~bad], cn, 0.95) if cn else np.zeros(1)
    own = region & valid
    over = np.flatnonzero(own & machinery)  # (the test, on the only cells where it can change ``own``)
    own.reshape(-1)[over] = ~(h0.reshape(-1)[over] > np.nan_to_num(own_top)[clab.reshape(-1)[over]] + 0.5)
    shape_h = np.where(own, h0, heights).astype(np.float32, copy=False)
    static = None if static_h is None else _static_field(static_h, shape_h, own, region & ~machinery, ground, noise_m)
    cands = _candidates(clab, cn, shape_h, heights, own, quiet, machinery & region, c_dyn, gsd_m, origin_xy_m, p,
                        neighbours, noise_m, static, c_low, pair_std_m)  # fmt: skip
    filled = np.where(clab > 0, heights, h0).astype(np.float32, copy=False)
    keep = np.array([False] + [c.counted for c in cands], bool)  # the candidates are labels 1..cn, in order
    region &= keep[clab]
    labels, n = ndi.label(region, structure=np.ones((3, 3)))
    labels, heights = labels.astype(np.int32, copy=False), np.where(region, heights, 0.0).astype(np.float32, copy=False)
    if n and p.toe_ring:
        free = valid & ~machinery & (clab == 0) & (h0 <= toe_tol_m)
        labels, heights, region = _toe_ring(labels, heights, region, free, h0, toe_tol_m, gsd_m, p.shape.dsm_blur_m)
    cand_of_pile = np.zeros(n + 1, np.int64)
    np.maximum.at(cand_of_pile, labels[region], clab[region])
    by_label = {c.label: c for c in cands}
    piles = _pile_records(labels, n, heights, hgt, ground, gsd_m, origin_xy_m, p.ring_m,
                          [by_label[int(k)] for k in cand_of_pile[1:]])  # fmt: skip
    volume = float(np.sum(heights, dtype=np.float64) * cell)
    area_total = float(region.sum() * cell)
    # what of the band next to the counted piles no candidate holds: nothing of it is dropped without a word
    outside = _band_beside_piles(in_band & aoi & (clab == 0) & ~region, machinery, region, hgt, cell)
    if sum(outside) >= 0.01 * max(volume, 1.0):
        log.info("%.0f m3 of band heights (%g-%g m above the DTM) touching the counted piles are in no candidate: %.0f m3 "
                 "cut out as machinery or structures (with whatever stock they stand on: a machine on a pile's edge "
                 "stops the pile there), %.0f m3 in pieces too small or too thin to be a pile", sum(outside),
                 p.min_height_m, p.max_height_m, *outside)  # fmt: skip
    doubt_in = float(sum(c.volume_m3 for c in cands if c.cls == UNCERTAIN and c.counted))
    doubt_out = float(sum(c.volume_m3 for c in cands if c.cls == UNCERTAIN and not c.counted))
    uncertain_m3 = doubt_in + doubt_out
    terms = uncertainty_terms(piles, area_total, float(noise_m), gsd_m, p.corr_length_m, volume_m3=volume,
                              stereo_bias_pct=p.stereo_bias_pct, doubt_in_m3=doubt_in, doubt_out_m3=doubt_out)
    unc = terms.total_m3
    _log_decisions(cands, volume)
    log.info("volume %.0f m3 (strict %.0f m3) +- %.0f m3 in %d piles, %.0f m2; %d candidates, %.0f m3 uncertain",
             volume, volume_strict, unc, n, area_total, len(cands), uncertain_m3)  # fmt: skip
    return DateVolume(volume, volume_strict, area_total, unc, float(noise_m),
                      np.where(region, heights, np.where(valid, 0.0, np.nan)).astype(np.float32, copy=False), labels,
                      np.asarray(dtm, np.float32), piles, cands, clab, uncertain_m3, filled, terms,
                      outside)  # fmt: skip


def _pile_records(labels: NDArrayi, n: int, heights: NDArrayf, hgt: NDArrayf, ground: NDArrayb, gsd_m: float,
                  origin_xy_m: tuple[float, float], ring_m: float, cands: list[Candidate]) -> tuple[Pile, ...]:  # fmt: skip
    """Per-pile volume, area, height, centroid and the DTM error measured on a ground ring around it."""
    if not n:
        return ()
    cell = gsd_m * gsd_m
    idx = np.arange(1, n + 1)
    r_idx, c_idx = np.nonzero(labels > 0)
    lab_r = labels[r_idx, c_idx]
    h_r = heights[r_idx, c_idx].astype(np.float64)
    w_sum = np.bincount(lab_r, h_r, n + 1)[1:]
    vol = w_sum * cell
    area = np.bincount(lab_r, minlength=n + 1)[1:] * cell
    hmax = np.zeros(n + 1, np.float64)
    np.maximum.at(hmax, lab_r, h_r)
    w_sum = np.maximum(w_sum, 1e-9)
    cx = origin_xy_m[0] + (np.bincount(lab_r, h_r * (c_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
    cy = origin_xy_m[1] - (np.bincount(lab_r, h_r * (r_idx + 0.5), n + 1)[1:] / w_sum) * gsd_m
    # ground ring of each pile: the ground cells within ring_m of it (label spread by a dilation) that no
    # pile holds: the toe ring's cells are the pile's own skirt, counted in its volume, not ground
    near = _spread_labels(labels, max(1, round(ring_m / gsd_m)))
    ring = ground & (near > 0) & (labels == 0)
    ring_lab, ring_h = near[ring].astype(np.int64), hgt[ring].astype(np.float64)
    order = np.argsort(ring_lab, kind="stable")
    ring_lab, ring_h = ring_lab[order], ring_h[order]
    starts, ends = np.searchsorted(ring_lab, idx, "left"), np.searchsorted(ring_lab, idx, "right")
    piles = []
    for k, lbl in enumerate(idx):
        vals = ring_h[starts[k] : ends[k]]
        med = float(np.median(vals)) if vals.size else float("nan")
        rstd = robust_std(vals)
        c = cands[k]
        piles.append(Pile(int(lbl), float(vol[k]), float(area[k]), float(hmax[k + 1]), float(cx[k]), float(cy[k]),
                          med, rstd, int(vals.size), dynamic=c.dynamic, cls=c.cls, reason=c.reason,
                          candidate=c.label))  # fmt: skip
    return tuple(piles)


def uncertainty_terms(piles: list[Pile] | tuple[Pile, ...], area_m2: float, noise_m: float, gsd_m: float = 1.0,
                      corr_length_m: float = 3.0, volume_m3: float = 0.0, stereo_bias_pct: float = 0.0,
                      doubt_in_m3: float = 0.0, doubt_out_m3: float = 0.0) -> UncertaintyTerms:  # fmt: skip
    """The 1-sigma terms of a date's volume uncertainty, m^3.

    ``sigma_V**2 = sigma_rand**2 + sigma_dtm**2 + (b V)**2 + sigma_class**2`` where

    * ``sigma_rand = noise_m * sqrt(area_m2 * L**2)`` (``L = max(corr_length_m, gsd_m)``): the cell
      heights' random noise, averaging over independent patches of ``L x L``;
    * ``sigma_dtm**2 = (sum_i A_i b_i)**2 + sum_i (A_i s_i / sqrt(n_i / L**2))**2``: the DTM's error under
      the piles, with ``b_i`` the median and ``s_i`` the robust std of the heights above the DTM on pile
      ``i``'s ground ring (``n_i`` cells).  The medians are summed with their signs: an offset that the DTM
      shares under every pile adds up linearly, while the rings' own noise, which ``b_i`` also holds
      (``s_i / sqrt(n_i / L**2)``, the second sum), averages out over independent rings.  A pile without a
      ground ring adds ``A_i * noise_m`` to the first sum, an offset as large as the noise, of either sign;
    * ``b = stereo_bias_pct / 100``: the stereo's systematic height error, shared by every pair of a
      date (the merged DSMs' heights on the true pile footprints are 0.3-2.0 % low on the simulator);
    * ``sigma_class = sqrt(U_in**2 + U_out**2) / 2``, with ``U_in`` (``doubt_in_m3``) the volume of the
      components of uncertain class that are counted and ``U_out`` (``doubt_out_m3``) of those left out.
      Each is a decision, in or out, whose error is its whole volume; with no probability known for it,
      its std is a fair coin's, half its volume.  The decisions of one side err the same way (a counted
      one can only add volume that is not stock, a left-out one only lose stock) and a rule that errs on
      one object errs on its like, so each side's volumes add linearly; the two sides, of opposite signs,
      in quadrature.  Measured on the yard zoo's development seeds (BENCHMARKS, #11 session 9): the
      uncertain components' RMS error is 0.43 of their RMS volume (a fair coin: 0.5), and the
      classification error of those components is within this 2 sigma on 96 % of the dates.

    >>> round(uncertainty_terms([], 0.0, 0.0, volume_m3=1000.0, stereo_bias_pct=1.0).total_m3, 6)
    10.0
    >>> uncertainty_terms([], 0.0, 0.0, doubt_in_m3=300.0, doubt_out_m3=400.0).class_m3  # coins of 150 and 200
    250.0
    """
    length = max(corr_length_m, gsd_m)
    noise = noise_m if np.isfinite(noise_m) else 0.0
    rand = noise * math.sqrt(max(area_m2, 0.0) * length**2)
    offset = unmeasured = ring_var = 0.0
    for p in piles:
        if p.ring_n == 0 or not np.isfinite(p.dtm_bias_m):
            unmeasured += p.area_m2 * noise
        else:
            n_eff = max(p.ring_n * gsd_m**2 / length**2, 1.0)
            offset += p.area_m2 * p.dtm_bias_m
            ring_var += (p.area_m2 * (p.ring_std_m if np.isfinite(p.ring_std_m) else noise)) ** 2 / n_eff
    dtm = math.sqrt((abs(offset) + unmeasured) ** 2 + ring_var)
    bias = stereo_bias_pct / 100.0 * volume_m3
    doubt = 0.5 * math.hypot(doubt_in_m3, doubt_out_m3)
    return UncertaintyTerms(float(rand), float(dtm), float(bias), doubt)


def volume_uncertainty(piles: list[Pile] | tuple[Pile, ...], area_m2: float, noise_m: float, gsd_m: float = 1.0,
                       corr_length_m: float = 3.0, volume_m3: float = 0.0, stereo_bias_pct: float = 0.0,
                       doubt_in_m3: float = 0.0, doubt_out_m3: float = 0.0) -> float:  # fmt: skip
    """1-sigma volume uncertainty of a date, m^3: :func:`uncertainty_terms` summed in quadrature."""
    return uncertainty_terms(piles, area_m2, noise_m, gsd_m, corr_length_m, volume_m3, stereo_bias_pct,
                             doubt_in_m3, doubt_out_m3).total_m3  # fmt: skip
