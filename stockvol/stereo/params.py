"""The stereo stage's parameters: one frozen dataclass, the config's ``stereo:`` section.

The defaults are the schema's (``workflow/schemas/config.schema.yaml``, ``stereo``); a test checks
that every schema key is a field here, with the same default, and that each one changes the params.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


SIFT_CORRECTION = ("always", "delivered", "never")
MATCHERS = ("sgbm", "census_sgm")
SMOOTH_FITS = ("mean_correction", "quadratic")
REFINE_WEIGHTINGS = ("gradient", "normalised")
REFINE_MODELS = ("field", "centre")
INTERPOLATIONS = ("cubic", "lanczos4")
LR_CHECKS = ("two_pass", "opencv")
_CHOICES = {"matcher": MATCHERS, "lr_check": LR_CHECKS, "refine_smooth_fit": SMOOTH_FITS, "refine_weighting": REFINE_WEIGHTINGS,
            "refine_model": REFINE_MODELS, "refine_interpolation": INTERPOLATIONS, "sift_correction": SIFT_CORRECTION}


class StereoError(ValueError):
    """The pair cannot be processed (no overlap, degenerate geometry); the message says why."""


@dataclass(frozen=True)
class StereoParams:
    """Parameters of :func:`stockvol.stereo.pair_dsm` (config ``stereo:``; units in the names).

    Matching (semi-global matching, :func:`stockvol.stereo.matching.match_rectified`):

    :ivar matcher: ``"sgbm"`` (OpenCV's, Birchfield-Tomasi cost over ``block_size`` blocks) or
        ``"census_sgm"`` (:func:`stockvol.stereo.census.census_sgm`: 5 x 5 census cost, 8 paths,
        ``p1``/``p2`` in census bits).
    :ivar block_size: matching window, pixels (odd).
    :ivar p1: SGM penalty of a 1 px disparity change, per window pixel (scaled by ``block_size**2``);
        census bits with ``census_sgm``.
    :ivar p2: SGM penalty of a larger disparity change, per window pixel; census bits with ``census_sgm``.
    :ivar sgm_p2_edge_steps: ``census_sgm`` only; > 0: ``p2`` adapts to the left image's intensity step
        ``dI`` along each path, ``max(p1, p2 / (1 + dI / sigma))`` with ``sigma`` this many times the
        tile's median step between neighbouring pixels (a depth jump costs less across an image edge); 0:
        constant ``p2``.
    :ivar census_median_px: ``census_sgm`` only; > 1: window of the median filter of its disparities
        (over the valid ones, before the refinement), pixels; 0 or 1: none.
    :ivar sgm_8_paths: aggregate over 8 paths (OpenCV ``MODE_HH``) instead of 3 (``MODE_SGBM_3WAY``).
    :ivar uniqueness_pct: percent margin of the best cost over the second best.
    :ivar speckle_window_px: max size of a disparity blob regarded as speckle, pixels (0 = off).
    :ivar speckle_range_px: max disparity variation inside a blob, pixels.
    :ivar lr_max_diff_px: left-right consistency tolerance, pixels.
    :ivar lr_check: ``sgbm`` only; ``"two_pass"``: the right view matched again by a second SGBM over the
        flipped images; ``"opencv"``: SGBM's own check (``disp12MaxDiff``, the right view's winners taken from
        the same aggregated costs, whole pixels): one pass instead of two.
    :ivar refine_iters: Gauss-Newton iterations of the sub-pixel refinement (0 = SGBM's 1/16 px values).
    :ivar refine_window_px: window of the refinement, pixels.
    :ivar refine_smooth_px: the refined disparities are denoised over this window, pixels (0 = not).
    :ivar refine_smooth_fit: ``"mean_correction"`` (the window's mean correction added to SGBM's
        disparities, or the guided filter) or ``"quadratic"`` (a local quadratic fit of the refined
        disparities, :func:`~stockvol.stereo.matching.quadratic_smoothing`).
    :ivar refine_weighting: ``"gradient"`` (each window pixel's equation weighs by its squared
        gradient: one strong edge outweighs the window's texture) or ``"normalised"`` (each equation
        divided by ``sqrt(g^2 + s^2)``, ``s`` the gradient's noise: every textured pixel counts about
        equally; :func:`~stockvol.stereo.matching.refine_disparity`).
    :ivar refine_model: ``"field"`` (each window pixel sampled at its own current disparity, the window's
        step added to the centre's: coupled, not converged, it keeps part of SGBM's pixel locking) or
        ``"centre"`` (the classic Lucas-Kanade: the window shifted by the centre's disparity, solved at every
        step; :func:`~stockvol.stereo.matching.refine_disparity`).
    :ivar refine_interpolation: ``"cubic"`` or ``"lanczos4"``: the refinement's resampling of image B.
    :ivar refine_guided_eps_px: > 0: the denoising is a guided filter on SGBM's disparities with this
        regularisation (restores the relief SGM compressed, keeps its edges); 0: the window's mean
        correction is added to SGBM's disparities (:func:`~stockvol.stereo.matching.smooth_refinement`).

    Geometry and tiling (:mod:`stockvol.stereo.pair`):

    :ivar tile_size_px: image A is processed in tiles of at most this size (affine model validity).
    :ivar margin_px: context added around each tile for matching, rectified pixels.
    :ivar disp_margin_px: margin on both sides of the RPC-derived disparity range, pixels.
    :ivar alt_margin_m: the height range is widened by this on both sides, metres.
    :ivar sift_correction: ``"always"``, ``"delivered"`` (only for RPCs that no bundle adjustment
        refined) or ``"never"``: per tile, measure and remove the residual row offset with SIFT
        matches and move the disparity range when the matches fall outside the RPC-derived one.
    :ivar max_offset_px: largest relative pointing error the SIFT search window allows, pixels.
    :ivar ray_step_px: spacing of the exact-ray grid interpolated bilinearly, pixels.
    :ivar max_ray_miss_m: points whose ray miss differs from the tile's median by more are rejected, metres.
    :ivar fill_empty_cells: a cell that no point falls in takes the mean of its 3 x 3 neighbours' points
        when at least this many of its 8 neighbours hold points (0 = never).
    :ivar min_valid_share: a pair DSM covering less than this share of its ROI's footprint is flagged
        ``few_matches`` (the merge drops it).
    """

    matcher: str = "sgbm"
    block_size: int = 5
    p1: int = 8
    p2: int = 32
    sgm_p2_edge_steps: float = 0.0
    census_median_px: int = 3
    sgm_8_paths: bool = False
    uniqueness_pct: int = 5
    speckle_window_px: int = 100
    speckle_range_px: int = 2
    lr_max_diff_px: float = 1.0
    lr_check: str = "two_pass"
    refine_iters: int = 3
    refine_window_px: int = 5
    refine_smooth_px: int = 15
    refine_smooth_fit: str = "quadratic"
    refine_weighting: str = "normalised"
    refine_model: str = "centre"
    refine_interpolation: str = "lanczos4"
    refine_guided_eps_px: float = 0.0
    tile_size_px: int = 1200
    margin_px: int = 16
    disp_margin_px: float = 4.0
    alt_margin_m: float = 10.0
    sift_correction: str = "delivered"
    max_offset_px: int = 100
    ray_step_px: float = 32.0
    max_ray_miss_m: float = 2.0
    fill_empty_cells: int = 4
    min_valid_share: float = 0.02

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name} {value!r}: one of {', '.join(allowed)}")

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> StereoParams:
        """The params of the validated ``stereo:`` config section (keys missing take the defaults).

        :raises ValueError: on a key that is not a field (the schema forbids them).
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f"unknown stereo config keys: {', '.join(sorted(unknown))}")
        return cls(**dict(cfg))
