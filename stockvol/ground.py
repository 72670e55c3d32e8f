"""The site's ground height: the AOI's property, else the config's, else estimated from tie points.

Every stage that places ground points in the images needs the height of the ground above the WGS84
ellipsoid (the scene footprints, the AOI mask of the features, the epipolar and stereo search
ranges ``ground_alt_m + height_range_m``).  When neither the AOI GeoJSON (property
``ground_alt_m``) nor the config (key ``ground_alt_m``) gives it, the data say it:

1. **First pass, no ground needed.**  The search range is the heights every delivered RPC of the
   date is valid for (``HEIGHT_OFF ± HEIGHT_SCALE``, intersected, and clipped to the heights of
   the Earth's surface, :data:`EARTH_SURFACE_ALT_M`).  The RPC height offset itself is *not*
   the ground: it is the middle of the fitting range (SkySat L1B: 3500 m for every scene, the
   simulator: the ground plus 20 m).  SIFT keypoints are detected in the AOI swept over that range
   (:func:`swept_aoi_mask`), matched exhaustively (ratio test, RANSAC fundamental matrix, no
   height needed) between the most convergent pairs, and triangulated with the delivered RPCs.
   (:mod:`stockvol.ground_pass`, which this module's light records leave out of every other stage's imports).
2. **Estimate.**  The tie points inside the AOI with a small ray distance are kept; the ground is
   the median of the densest height slab of ``slab_m`` (:func:`estimate_ground_alt_m`): piles,
   buildings and mismatches lie above or below it and do not pull it, as they would pull a mean
   or a plain median.  It is one height for the date (a tilted site's slab is its most populated
   level).
3. **Refine.**  The stages of the date then run with it: the inventory's footprints, the features'
   AOI mask, the tracks' epipolar range, the bundle's checks, the pair selection and the stereo.

:class:`GroundHeight` records which value was used and where it came from (``results/ground/{date}.json``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from stockvol._typing import NDArrayf
from stockvol.aoi import AOI, site_ground_alt_m
from stockvol.params import GroundParams
from stockvol.rpc import RPCModel
from stockvol.stats import robust_std

log = logging.getLogger(__name__)

#: heights of the Earth's solid surface above the WGS84 ellipsoid, metres (Dead Sea shore -430 m
#: above sea level with a geoid of about +20 m; Everest 8849 m with about -29 m), with a margin
EARTH_SURFACE_ALT_M = (-500.0, 9000.0)
#: where the ground height of a run comes from
SOURCES = ("aoi", "config", "tie_points")


@dataclass(frozen=True)
class GroundHeight:
    """The ground height a date's stages use, and where it came from.

    :ivar ground_alt_m: metres above the WGS84 ellipsoid.
    :ivar source: ``"aoi"`` (the AOI's property), ``"config"`` (config key ``ground_alt_m``) or
        ``"tie_points"`` (estimated, :func:`estimate_ground_alt_m`).
    :ivar n_tie_points: tie points inside the AOI the estimate used (0 when given).
    :ivar n_ground_points: of them, in the ground slab (0 when given).
    :ivar spread_m: robust std (1.4826 x MAD) of the heights in the ground slab, metres (NaN when given).
    :ivar search_alt_range_m: ``(min, max)`` heights of the first pass, metres (``None`` when given).
    :ivar pairs: the scene pairs matched by the first pass, ``"A__B"``.
    """

    ground_alt_m: float
    source: str
    n_tie_points: int = 0
    n_ground_points: int = 0
    spread_m: float = float("nan")
    search_alt_range_m: tuple[float, float] | None = None
    pairs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"ground height source {self.source!r} is not one of {SOURCES}")

    def to_dict(self) -> dict[str, Any]:
        rng = None if self.search_alt_range_m is None else [float(v) for v in self.search_alt_range_m]
        return {
            "ground_alt_m": self.ground_alt_m, "source": self.source, "n_tie_points": self.n_tie_points,
            "n_ground_points": self.n_ground_points, "spread_m": self.spread_m, "search_alt_range_m": rng,
            "pairs": list(self.pairs), "datum": "WGS84 ellipsoid",
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GroundHeight:
        rng = d.get("search_alt_range_m")
        spread = d.get("spread_m")
        return cls(
            float(d["ground_alt_m"]), str(d["source"]), int(d.get("n_tie_points", 0)), int(d.get("n_ground_points", 0)),
            float("nan") if spread is None else float(spread), None if rng is None else (float(rng[0]), float(rng[1])),
            tuple(d.get("pairs", ())),
        )  # fmt: skip


def given_ground(aoi: AOI, configured: float | None) -> GroundHeight | None:
    """The ground height the user gave: the AOI's property (it wins), else the config's
    (:func:`stockvol.aoi.site_ground_alt_m`); else ``None`` (to be estimated).

    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]], ground_alt_m=31.5), 12.0).source
    'aoi'
    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]]), 0.0).ground_alt_m  # a configured 0 is a value
    0.0
    >>> given_ground(AOI.from_ring([[0, 0], [1, 0], [1, 1]]), None) is None
    True
    """
    if aoi.ground_alt_m is None and configured is None:
        return None
    return GroundHeight(site_ground_alt_m(aoi, configured), "aoi" if aoi.ground_alt_m is not None else "config")


def rpc_valid_alt_range_m(rpcs: list[RPCModel]) -> tuple[float, float]:
    """The heights every RPC is valid for, ``HEIGHT_OFF ± HEIGHT_SCALE`` intersected, within the
    Earth's surface heights (:data:`EARTH_SURFACE_ALT_M`), metres above the ellipsoid.

    :raises ValueError: when the RPCs' ranges do not overlap there.
    """
    lo = max([EARTH_SURFACE_ALT_M[0]] + [r.alt_off - abs(r.alt_scale) for r in rpcs])
    hi = min([EARTH_SURFACE_ALT_M[1]] + [r.alt_off + abs(r.alt_scale) for r in rpcs])
    if not lo < hi:
        raise ValueError(f"the RPCs' valid height ranges have no common part on the Earth's surface ({lo:g} .. {hi:g} m)")
    return float(lo), float(hi)


def estimate_ground_alt_m(heights_m: NDArrayf, slab_m: float = GroundParams.slab_m) -> tuple[float, float, int]:
    """The ground height of a set of tie-point heights: the median of the densest slab ``slab_m`` thick.

    The slab holding the most points is the ground of a yard (the piles, buildings and mismatches
    spread above and below it); of equally full slabs, the lowest.  Its median, not the whole
    set's, is returned: a plain median or a low percentile moves with the share of the points on
    the piles.

    :param heights_m: ``(n,)`` heights, metres (non-finite ones are left out).
    :param slab_m: thickness of the slab, metres; a few times the tie points' height noise.
    :returns: ``(ground_alt_m, spread_m, n_slab)``: the median of the slab, the robust std of its
        heights (metres) and how many points it holds.
    :raises ValueError: when there is no finite height.

    >>> h = np.concatenate([30.0 + 0.1 * np.arange(-5, 6), [38.0, 41.5, 45.0, 52.0, -60.0, 2.0]])
    >>> ground, spread, n = estimate_ground_alt_m(h, slab_m=4.0)
    >>> round(ground, 2), n
    (30.0, 11)
    """
    h = np.sort(np.asarray(heights_m, dtype=np.float64).ravel())
    h = h[np.isfinite(h)]
    if h.size == 0:
        raise ValueError("no finite tie-point height to estimate the ground from")
    counts = np.searchsorted(h, h + slab_m, side="right") - np.arange(h.size)
    start = int(np.argmax(counts))  # the first of the fullest: the lowest
    slab = h[start : start + int(counts[start])]
    return float(np.median(slab)), robust_std(slab, empty=0.0), int(slab.size)
