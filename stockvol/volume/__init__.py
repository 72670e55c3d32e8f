"""Dynamic mask, DTM, nDSM, pile segmentation and volumes of a series of aligned DSMs (paper §3.3).

Heights are metres on the site grid (NaN = void); volumes are m^3, areas m^2.

* **Dynamic mask** (:func:`dynamic_mask`): per-cell std of the aligned heights over the dates that are
  not mostly void.  Default threshold (data-driven): 3 x the static noise floor, the median std of the
  cells below Otsu's threshold of the std histogram (Otsu separates the static cells from the changing
  ones; the noise floor of the static ones sets the threshold, so moderate changes are kept and a
  series without change does not split its own noise).  Clean-up: opening, closing, hole filling, removal of small
  components, then a dilation (``dilate_m``) so the unchanged toes of changing piles stay inside.
  With fewer than two usable dates there is no std: the mask is the whole AOI, flagged.
* **DTM** (:func:`estimate_dtm`): ``"percentile"`` = the paper's plane at the 25th percentile of the
  heights; ``"plane"`` (default) = a robust least-squares plane on the ground cells (iterated from
  the percentile plane; unbiased by noise, handles a tilted planar site); ``"morph"`` = progressive
  morphological ground filter (Zhang et al. 2003) and ``"csf"`` = cloth simulation filter (Zhang et
  al. 2016, PyPI ``cloth-simulation-filter``), both for non-planar sites: their ground cells are
  interpolated under the piles by a harmonic (Laplace) fill on a coarse grid, exact for planes.
* **Piles and volume** (:func:`measure_volume`): the paper's 3-30 m band *finds* the piles: its
  connected components (small ones removed) with at least ``min_mask_share`` of their cells in the
  dynamic mask are piles, whole -- a pile whose middle did not change over the series is not cut to
  its changing ends; so are (``static_piles``) the components outside the mask, since a pile left
  untouched all series long is still stock.  Every pile must be granular: its mean flank slope from
  the toe to half its height (:func:`flank_slope`) no steeper than ``max_flank_slope_deg``, where
  buildings, bunkers and machine parts have vertical walls.  Machinery is what stands above 30 m or
  above the :func:`granular_envelope` (the surface no steeper than that slope) by more than
  ``steep_excess_m`` (in parts that somewhere stand above it by more than the noise reaches,
  :func:`noise_excess_m`): booms, jibs, counterweights, galleries; inside a pile, their blurred skirt
  (above the envelope down to the noise) is interpolated like them.  Each pile is grown to its toe through
  the cells whose height above the DTM exceeds ``toe_tol_m`` (default: twice the ground noise; at most
  ``toe_max_m`` away), never
  into machinery or next to it; holes enclosed by a pile (voids, machinery) and machinery crossing a
  pile (a boom or a machine body up to ``bridge_m`` wide, closed over) are filled by interpolating
  the pile's heights.  ``volume_m3``
  integrates the full height above the DTM over the grown piles; ``volume_strict_m3`` is the
  paper's strict clipping (sum of the nDSM cells within 3-30 m inside the mask), which drops the toes.
* **Below the band** (``low_seed_m``): components from ``low_seed_m`` (and 4 ground noises) up that
  hold no band core are candidates too (a low heap whose blurred top barely reaches 3 m); an unchanged
  one is only counted on a neighbour's evidence.  **Unchanged components** are measured on the series'
  per-cell median heights (:func:`_median_heights`), which carry less noise than any one date.
* **Uncertainty** (documented in :func:`uncertainty_terms`): random height noise over the piles' area
  with a correlation length, the DTM's error from each pile's ground ring (summed with signs), the
  stereo's bias, and the decisions in doubt (half the volume of each uncertain component).
"""

from stockvol.piles import granular_envelope
from stockvol.volume.dtm import (
    DTM_METHODS,
    dtm_percentile,
    dtm_plane,
    estimate_dtm,
    ground_csf,
    ground_morph,
    harmonic_fill,
    surface_from_ground,
)
from stockvol.volume.export import date_summary, dsm_dataset, piles_geojson, results_dataset, series_dataset
from stockvol.volume.mask import DynamicMask, dynamic_mask, height_std, otsu_threshold, without_machinery
from stockvol.volume.measure import (
    Neighbour,
    PileParams,
    fill_holes,
    measure_volume,
    uncertainty_terms,
    volume_uncertainty,
)
from stockvol.volume.records import Candidate, DateVolume, Pile, UncertaintyTerms
from stockvol.volume.series import (
    VOLUME_COLUMNS,
    VOLUME_KEYS,
    DateQA,
    SeriesParams,
    SeriesResult,
    VolumeRow,
    params_from_config,
    series_flags,
    series_from_config,
    track_piles,
    volume_series,
)

__all__ = [
    "DTM_METHODS", "VOLUME_COLUMNS", "VOLUME_KEYS", "Candidate", "DateQA", "DateVolume", "DynamicMask", "Neighbour",
    "Pile", "PileParams", "SeriesParams", "SeriesResult", "VolumeRow", "date_summary", "dsm_dataset",
    "dtm_percentile", "dtm_plane", "dynamic_mask", "estimate_dtm", "fill_holes", "granular_envelope", "ground_csf",
    "ground_morph", "harmonic_fill", "height_std", "measure_volume", "otsu_threshold", "params_from_config",
    "piles_geojson", "results_dataset", "series_dataset", "series_flags", "series_from_config", "surface_from_ground",
    "track_piles", "uncertainty_terms", "UncertaintyTerms", "volume_series", "volume_uncertainty", "without_machinery",
]  # fmt: skip
