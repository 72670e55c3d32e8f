"""What the volume stage measures on one date: piles, candidates and the date's volume."""

from __future__ import annotations

import math

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from stockvol._typing import NDArrayb, NDArrayf, NDArrayi
from stockvol.piles import (
    PILE,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Pile:
    """One counted stockpile of one date (a connected component of the grown pile region).

    :ivar label: component label in :attr:`DateVolume.labels` (1..n).
    :ivar volume_m3: full-height volume above the DTM. :ivar area_m2: footprint.
    :ivar max_height_m: highest cell above the DTM. :ivar centroid_x_m, centroid_y_m: volume-weighted
        centroid, UTM metres (cell centres). :ivar dtm_bias_m: median height above the DTM of the ground
        ring around the pile (its local DTM error). :ivar track_id: id stable across dates (0 = untracked).
    :ivar dynamic: found through the dynamic mask (``False``: a static, pile-shaped component).
    :ivar cls: :data:`stockvol.piles.PILE` or :data:`~stockvol.piles.UNCERTAIN` (counted, in doubt).
    :ivar reason: why it was counted, with its measured shape.
    """

    label: int
    volume_m3: float
    area_m2: float
    max_height_m: float
    centroid_x_m: float
    centroid_y_m: float
    dtm_bias_m: float
    ring_std_m: float
    ring_n: int
    track_id: int = 0
    dynamic: bool = True
    cls: str = PILE
    reason: str = ""
    candidate: int = 0  #: label of its :class:`Candidate` in :attr:`DateVolume.candidate_labels`


@dataclass(frozen=True)
class Candidate:
    """A component of the height band, kept or not, with its measured shape (JSON, GeoJSON, log).

    :ivar cls: ``pile``, ``uncertain``, ``wall``, ``narrow`` (see :mod:`stockvol.piles`).
    :ivar counted: in the date's volume. :ivar reason: the decision, with the measured features.
    :ivar volume_m3: its full-height volume above the DTM (counted or not), m^3.
    :ivar label: its label in :attr:`DateVolume.candidate_labels`.
    """

    label: int
    cls: str
    counted: bool
    reason: str
    volume_m3: float
    area_m2: float
    top_m: float
    slope_deg: float
    slope_sigma_deg: float
    wall_slope_deg: float
    ridge_deg: float
    fullness: float
    convexity: float
    dynamic: bool
    centroid_x_m: float
    centroid_y_m: float
    material: float = math.inf  #: cross-section over the least a heap of its top holds (>= 1 for a heap)


class UncertaintyTerms(NamedTuple):
    """The 1-sigma terms of a date's volume uncertainty, m^3 (:func:`uncertainty_terms`)."""

    rand_m3: float
    dtm_m3: float
    stereo_m3: float
    class_m3: float

    @property
    def total_m3(self) -> float:
        """The terms summed in quadrature (independent errors)."""
        return float(math.sqrt(self.rand_m3**2 + self.dtm_m3**2 + self.stereo_m3**2 + self.class_m3**2))


@dataclass(frozen=True)
class DateVolume:
    """Volume of one date.

    :ivar volume_m3: full-height volume of the counted piles grown to their toes.
    :ivar volume_strict_m3: the paper's strict volume (mask x nDSM cells within the band only).
    :ivar area_m2: total pile footprint. :ivar uncertainty_m3: 1-sigma volume uncertainty.
    :ivar noise_m: per-cell height noise used for the uncertainty, metres.
    :ivar ndsm: ``(H, W)`` float32 heights above the DTM inside the piles, 0 elsewhere, NaN on voids.
    :ivar labels: ``(H, W)`` int32 pile labels (0 = no pile). :ivar dtm: ``(H, W)`` float32 DTM.
    :ivar piles: per-pile figures.
    :ivar candidates: every component of the band, kept or rejected, and why.
    :ivar candidate_labels: ``(H, W)`` int32 labels of the candidates (0 = none).
    :ivar uncertain_m3: volume of the components whose class is uncertain (counted or not), m^3.
    :ivar heights_m: ``(H, W)`` float32 heights above the DTM, voids and machinery inside candidates filled.
    :ivar sigma_terms: the terms of ``uncertainty_m3`` (:func:`stockvol.volume.uncertainty_terms`).
    :ivar band_outside_m3: ``(machinery, other)``: the band's heights (inside the AOI) that no candidate holds
        and that touch a counted pile, m^3: cut out as machinery or structures (and whatever stock they stand
        on), and in pieces too small or too thin to seed a pile.
    """

    volume_m3: float
    volume_strict_m3: float
    area_m2: float
    uncertainty_m3: float
    noise_m: float
    ndsm: NDArrayf
    labels: NDArrayi
    dtm: NDArrayf
    piles: tuple[Pile, ...]
    candidates: tuple[Candidate, ...] = ()
    candidate_labels: NDArrayi | None = None
    uncertain_m3: float = 0.0
    heights_m: NDArrayf | None = None
    sigma_terms: UncertaintyTerms | None = None
    band_outside_m3: tuple[float, float] = (0.0, 0.0)

    @property
    def confident(self) -> NDArrayb:
        """``(H, W)`` bool, the cells of the candidates counted as ``pile`` (not in doubt)."""
        if self.candidate_labels is None:
            return self.labels > 0
        ok = np.zeros(len(self.candidates) + 1, bool)
        for c in self.candidates:
            ok[c.label] = c.cls == PILE
        return ok[self.candidate_labels]
