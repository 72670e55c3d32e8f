"""Stereo DSM of one RPC pair (paper section 3.2), in modules along the stage's seams:

- :mod:`stockvol.stereo.rectify`: affine epipolar rectification of a tile from the RPCs, resampling,
  the disparity search range;
- :mod:`stockvol.stereo.matching`: semi-global matching, left-right check, sub-pixel refinement, and
  the SIFT matches that measure a tile's residual row offset;
- :mod:`stockvol.stereo.census`: the optional census-cost semi-global matcher (``matcher: census_sgm``),
  whose loops are compiled in :mod:`stockvol.stereo.sgm_kernels` (numba, imported only by that matcher);
- :mod:`stockvol.stereo.triangulate`: RPC triangulation on a coarse lattice of the rectified frame
  and disparity, rasterisation on the site grid;
- :mod:`stockvol.stereo.match_kernels`, :mod:`~stockvol.stereo.raster_kernels` (numba, imported by the stereo
  jobs only): the left-right check, the tile's core and the binning of the points, one pass each;
- :mod:`stockvol.stereo.pair`: the tiling of image A and :func:`pair_dsm`, which runs the three above.

:class:`StereoParams` (:mod:`stockvol.stereo.params`) holds every parameter, built from the validated
``stereo:`` config.  Pixel convention everywhere: ``(col, row)`` floats, ``(0, 0)`` = top-left corner
of the top-left pixel (the centre of ``img[r, c]`` is ``(c + 0.5, r + 0.5)``).  Heights are metres
above the WGS84 ellipsoid.
"""

from stockvol.stereo.matching import match_rectified, rectified_sift, refine_disparity, sift_matches
from stockvol.stereo.pair import PairDSMInfo, TileInfo, alt_range_from_sift, pair_dsm, split_roi
from stockvol.stereo.params import StereoError, StereoParams
from stockvol.stereo.rectify import Rectification, rectify_affine, rpc_correspondences, search_range, to_uint8, warp
from stockvol.stereo.triangulate import RectifiedLattice, ecef_to_utm, rasterize_points

__all__ = [
    "PairDSMInfo", "Rectification", "RectifiedLattice", "StereoError", "StereoParams", "TileInfo", "alt_range_from_sift",
    "ecef_to_utm", "match_rectified", "pair_dsm", "rasterize_points", "rectified_sift", "rectify_affine",
    "refine_disparity", "rpc_correspondences", "search_range", "sift_matches", "split_roi", "to_uint8",
    "warp",
]  # fmt: skip
