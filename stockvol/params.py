"""The parameters of the workflow's stages: one frozen dataclass per config section.

Each dataclass field is the config key of the same name (``config/config.yaml``, described in
``workflow/schemas/config.schema.yaml``) with the schema's default (tests/test_params.py checks
both ways, and that every key reaches the function that uses it).  A workflow script builds its
stage's dataclass once from the validated section with :func:`from_config` and hands it on; the
functions that take a single value name their default after the field (``band_px: float =
MatchingParams.epipolar_band_px``), so no default is written twice.

======================  ==========================  ===============================================
config section          dataclass                   used by
======================  ==========================  ===============================================
``features``            :class:`FeaturesParams`     :func:`stockvol.features.detect_in_aoi`
``matching``            :class:`MatchingParams`     :func:`stockvol.tracks.tracks_for_date`
``ground``              :class:`GroundParams`       :func:`stockvol.ground_pass.ground_from_scenes`
``bundle``              :class:`BundleParams`       :func:`stockvol.bundle.adjust_date_isolating`
``pairs``               :class:`PairsParams`        :func:`stockvol.pairs.select_pairs`
``grid``                :class:`GridParams`         :func:`stockvol.grid.grid_for_aoi`
``align``               :class:`AlignParams`        :func:`stockvol.align.align_to_reference`
``validate``            :class:`ValidateParams`     :func:`stockvol.validate.validate_series`
======================  ==========================  ===============================================

``stereo``/``merge`` (:mod:`stockvol.stereo`, :mod:`stockvol.dsm`) and ``volume``
(:func:`stockvol.volume.params_from_config`) keep their parameters beside their stages.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class FeaturesParams:
    """``features:`` SIFT keypoints of one scene (:func:`stockvol.features.detect_in_aoi`).

    :ivar max_keypoints: keypoints kept per scene (strongest), count.
    :ivar aoi_margin_px: keypoints are searched in the AOI footprint dilated by this, pixels.
    """

    max_keypoints: int = 8000
    aoi_margin_px: float = 50.0


@dataclass(frozen=True)
class MatchingParams:
    """``matching:`` pairwise matching of one date (:func:`stockvol.tracks.tracks_for_date`).

    :ivar ratio: Lowe ratio test threshold, dimensionless (paper 0.6).
    :ivar ransac_px: RANSAC fundamental-matrix inlier threshold, pixels.
    :ivar epipolar: search along the RPC-predicted epipolar band (``False``: exhaustive).
    :ivar epipolar_band_px: half-width of the fine epipolar band after the coarse offset, pixels.
    :ivar coarse_band_px: band of the coarse offset pass, pixels; 0 = no coarse pass.
    :ivar min_convergence_deg: pairs converging less than this are not matched, degrees.
    """

    ratio: float = 0.6
    ransac_px: float = 1.0
    epipolar: bool = True
    epipolar_band_px: float = 20.0
    coarse_band_px: float = 150.0
    min_convergence_deg: float = 0.0


@dataclass(frozen=True)
class BundleParams:
    """``bundle:`` date-wise bundle adjustment (:func:`stockvol.bundle.adjust_date_isolating`).

    :ivar reference: scene id of the fixed camera; ``""`` = the most vertical view (:func:`stockvol.bundle.choose_reference`).
    :ivar loss_scale_px: scale of the robust (soft-L1) loss, pixels.
    :ivar outlier_px: observations with a larger residual after the first solve are removed, pixels.
    :ivar min_tracks: fewer tracks and the date keeps its delivered RPCs (flagged), count.
    :ivar gauge_sigma_m: sigma of the prior pinning the tie points' mean depth along the reference rays, metres
        (a mode the reprojections do not observe, :func:`stockvol.bundle_solver.gauge_prior`).
    :ivar max_rms_before_px: reprojection RMS with the delivered RPCs beyond which the pointing is
        implausible (``rms_before_implausible``), pixels.
    """

    reference: str = ""
    loss_scale_px: float = 1.0
    outlier_px: float = 2.0
    min_tracks: int = 30
    gauge_sigma_m: float = 1.0
    max_rms_before_px: float = 100.0


@dataclass(frozen=True)
class GroundParams:
    """``ground:`` the ground height estimated from tie points when neither the AOI nor the config
    gives it (:func:`stockvol.ground_pass.ground_from_scenes`).

    :ivar max_pairs: the most convergent pairs of the date matched by the first pass, count.
    :ivar max_keypoints: SIFT keypoints per scene in the first pass (strongest), count.
    :ivar aoi_margin_px: the AOI swept over the RPCs' height range is dilated by this, pixels.
    :ivar slab_m: thickness of the height slab whose median is the ground, metres.
    :ivar min_tie_points: fewer tie points inside the AOI and the run stops (no estimate), count.
    """

    max_pairs: int = 10
    max_keypoints: int = 4000
    aoi_margin_px: float = 50.0
    slab_m: float = 4.0
    min_tie_points: int = 20


@dataclass(frozen=True)
class PairsParams:
    """``pairs:`` stereo pair selection (:func:`stockvol.pairs.select_pairs`, paper 3.2).

    :ivar min_convergence_deg: minimum convergence angle at the AOI centre, degrees (paper 5).
    :ivar max_convergence_deg: maximum convergence angle, degrees (paper 35).
    :ivar min_overlap_m: the bounding box (UTM) of footprint A ∩ footprint B ∩ AOI must be larger
        than this in both dimensions, metres (paper 200).
    :ivar max_pairs: at most this many of those pairs get a DSM, the ones carrying most information
        (:func:`stockvol.pairs.informative_order`), count; 0 = every pair (the paper).
    """

    min_convergence_deg: float = 5.0
    max_convergence_deg: float = 35.0
    min_overlap_m: float = 200.0
    max_pairs: int = 0


@dataclass(frozen=True)
class GridParams:
    """``grid:`` the site's output grid (:func:`stockvol.grid.grid_for_aoi`).

    :ivar gsd_m: cell size, metres (paper 1).
    :ivar margin_m: margin around the AOI's bounding box, metres.
    """

    gsd_m: float = 1.0
    margin_m: float = 60.0


@dataclass(frozen=True)
class AlignParams:
    """``align:`` multi-date alignment (:func:`stockvol.align.align_to_reference`).

    :ivar reference_date: ``YYYY-MM-DD`` every date is aligned to; ``""`` = the first usable date.
    :ivar max_shift_m: largest horizontal shift searched, metres (two dates' geolocation errors).
    """

    reference_date: str = ""
    max_shift_m: float = 60.0


@dataclass(frozen=True)
class ValidateParams:
    """``validate:`` the fit of the on-site weights on the volumes (:func:`stockvol.validate.validate_series`).

    :ivar train_share: share of the samples used to fit ``S = a V + b`` (paper 0.85).
    :ivar split: ``"chronological"`` or ``"random"`` (seeded) choice of the training samples.
    :ivar sampling: ``"measurements"`` (volumes interpolated at the measurement dates) or ``"grid"``.
    :ivar step_days: step of the common time grid (``sampling: grid``), days.
    """

    train_share: float = 0.85
    split: str = "chronological"
    sampling: str = "measurements"
    step_days: float = 1.0


#: config section -> its dataclass (the sections whose parameters live here)
SECTIONS: dict[str, type] = {
    "features": FeaturesParams, "matching": MatchingParams, "ground": GroundParams, "bundle": BundleParams,
    "pairs": PairsParams, "grid": GridParams, "align": AlignParams, "validate": ValidateParams,
}  # fmt: skip


def from_config(cls: type[T], section: Mapping[str, Any]) -> T:
    """The frozen params dataclass ``cls`` of one validated config section.

    Each key sets the field of the same name, converted to the field's type (YAML writes ``150``
    for a float); a missing key keeps the field's default, which is the schema's.

    :raises ValueError: on a key that is not a field (a renamed or misspelt key must not vanish).

    >>> from_config(MatchingParams, {"coarse_band_px": 100}).coarse_band_px
    100.0
    >>> from_config(PairsParams, {"min_overlap": 100})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: PairsParams: unknown config key(s) min_overlap (known: max_convergence_deg, ...)
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(section) - set(names))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config key(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(names))})")  # fmt: skip
    return cls(**{k: _convert(hints[k], v, k) for k, v in section.items()})


def _convert(kind: Any, value: Any, key: str) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config key {key}: {value!r} is not true or false")
        return value
    if kind in (int, float, str):
        return kind(value)
    return value
