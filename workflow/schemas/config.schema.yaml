$schema: "https://json-schema.org/draft/2020-12/schema"
description: stockvol workflow configuration (config/config.yaml)
type: object
additionalProperties: false
properties:
  site_dir:
    type: string
    minLength: 1
    description: input site folder holding one sub-folder per acquisition date (YYYY-MM-DD); listed by stockvol/scenes.py list_candidates (rules/common.smk)
  aoi:
    type: string
    default: ""
    description: AOI polygon GeoJSON in lon/lat; empty means <site_dir>/aoi.geojson; read by stockvol/io/site.py read_aoi (rules/common.smk AOI), an input of the inventory, features, tracks, pairs, stereo and volume rules
  measurements:
    type: string
    default: ""
    description: on-site tonnage CSV (date,tonnes); empty means <site_dir>/measurements.csv when present; read by stockvol/io/tables.py read_measurements_csv, fitted by stockvol/validate.py (rule validate)
  ground_alt_m:
    type: [number, "null"]
    default: null
    description: ground height of the site above the WGS84 ellipsoid, metres; the AOI's property ground_alt_m wins; null (the default) with no AOI property = estimated per date from the tie points (section ground, stockvol/ground.py and stockvol/ground_pass.py ground_from_scenes; rule ground, rules/ground.smk, writes results/ground/{date}.json with its source); used through that file by the rules inventory, features, tracks, bundle, pairs and stereo (stockvol/scenes.py, features.py, tracks.py, bundle.py, pairs.py)
  height_range_m:
    type: array
    items: {type: number}
    minItems: 2
    maxItems: 2
    default: [-20.0, 60.0]
    description: scene heights relative to ground_alt_m, metres [min, max]; bounds the epipolar segments (stockvol/tracks.py), the bundle's sanity check and leave-one-out (stockvol/bundle.py), the stereo search and RPC fits
  strict:
    type: boolean
    default: false
    description: fail the workflow on an unusable date instead of writing a flagged row (workflow/scripts/volume.py and validate.py)
  noba_std:
    type: boolean
    default: false
    description: also compute the pair DSMs with the delivered RPCs, for the no-BA inter-pair std (paper Fig. 2d) in the QA (rules/common.smk get_noba_info, stockvol/qa.py)
  seed:
    type: integer
    minimum: 0
    default: 0
    description: seed of every random step (RANSAC in stockvol/features.py, train/test split in stockvol/validate.py)
  features:
    type: object
    description: SIFT keypoints per scene; stockvol/params.py FeaturesParams, used by stockvol/features.py detect_in_aoi (rule features, rules/tracks.smk)
    additionalProperties: false
    default: {}
    properties:
      max_keypoints:
        type: integer
        minimum: 100
        default: 8000
        description: SIFT keypoints kept per scene (strongest), count
      aoi_margin_px:
        type: number
        minimum: 0
        default: 50
        description: keypoints are searched within the AOI footprint dilated by this, pixels
  matching:
    type: object
    description: pairwise matching of a date; stockvol/params.py MatchingParams, used by stockvol/tracks.py tracks_for_date (rule tracks, rules/tracks.smk)
    additionalProperties: false
    default: {}
    properties:
      ratio:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.6
        description: Lowe ratio test threshold (paper 0.6), dimensionless
      ransac_px:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: RANSAC fundamental-matrix inlier threshold, pixels
      epipolar:
        type: boolean
        default: true
        description: restrict matching to the RPC-predicted epipolar band (false = exhaustive)
      epipolar_band_px:
        type: number
        exclusiveMinimum: 0
        default: 20.0
        description: half-width of the fine epipolar search band after the coarse offset, pixels
      coarse_band_px:
        type: number
        minimum: 0
        default: 150
        description: band of the coarse pass that estimates the relative RPC offset first, pixels; 0 = no coarse pass
      min_convergence_deg:
        type: number
        minimum: 0
        default: 0.0
        description: minimum convergence angle for a pair to be matched, degrees
  ground:
    type: object
    description: the ground height estimated per date from tie points when neither the AOI nor ground_alt_m gives it; stockvol/params.py GroundParams, used by stockvol/ground_pass.py ground_from_scenes (rule ground, rules/ground.smk); it also takes the matching section's ratio, ransac_px and min_convergence_deg and the bundle section
    additionalProperties: false
    default: {}
    properties:
      max_pairs:
        type: integer
        minimum: 1
        default: 10
        description: the most convergent pairs of the date matched by the first pass, count
      max_keypoints:
        type: integer
        minimum: 10
        default: 4000
        description: SIFT keypoints per scene in the first pass (strongest), count
      aoi_margin_px:
        type: number
        minimum: 0
        default: 50.0
        description: the AOI swept over the RPCs' valid height range (HEIGHT_OFF +- HEIGHT_SCALE) is dilated by this, pixels
      slab_m:
        type: number
        exclusiveMinimum: 0
        default: 4.0
        description: thickness of the height slab holding the most tie points, whose median is the ground, metres
      min_tie_points:
        type: integer
        minimum: 1
        default: 20
        description: fewer adjusted tie points inside the AOI and the run stops naming the date and the AOI file, count
  bundle:
    type: object
    description: date-wise bundle adjustment; stockvol/params.py BundleParams, used by stockvol/bundle.py adjust_date (rule bundle, rules/bundle.smk)
    additionalProperties: false
    default: {}
    properties:
      reference:
        type: string
        default: ""
        description: scene id of the fixed reference camera; empty = the linked scene that views the site most vertically (its pointing error is the date's geolocation error)
      loss_scale_px:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: robust loss scale, pixels
      outlier_px:
        type: number
        exclusiveMinimum: 0
        default: 2.0
        description: observations with a residual above this are removed before the second solve, pixels
      min_tracks:
        type: integer
        minimum: 1
        default: 30
        description: fewer tracks than this and the date keeps its delivered RPCs (flagged), count
      gauge_sigma_m:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: sigma of the prior pinning the tie points' mean depth along the reference camera's rays at their triangulation with the delivered RPCs, metres; the reprojections do not observe that depth (SkySat 2020-04-13, 8 scenes -- RMS 0.1839 px whether it slides by 6.3 m or 0.008 m), so it must be pinned well under a metre
      max_rms_before_px:
        type: number
        exclusiveMinimum: 0
        default: 100.0
        description: reprojection RMS with the delivered RPCs beyond which the date is flagged rms_before_implausible and unusable (a wrong or swapped RPC; SkySat pointing is good to ~40 px), pixels
  pairs:
    type: object
    description: stereo pair selection; stockvol/params.py PairsParams, used by stockvol/pairs.py select_pairs (rule pairs, rules/stereo.smk)
    additionalProperties: false
    default: {}
    properties:
      min_convergence_deg:
        type: number
        minimum: 0
        default: 5.0
        description: minimum stereo convergence angle, degrees (paper 5)
      max_convergence_deg:
        type: number
        minimum: 0
        default: 35.0
        description: maximum stereo convergence angle, degrees (paper 35)
      min_overlap_m:
        type: number
        minimum: 0
        default: 200.0
        description: footprint A ∩ B ∩ AOI bounding box must exceed this in both UTM dimensions, metres
      max_pairs:
        type: integer
        minimum: 0
        default: 0
        description: at most this many of the pairs passing the thresholds get a DSM, count (0, the default, is every pair, the paper's behaviour; 6 halves a skysat date's CPU but on the skysat site gives a volume median error of 1.36 % against 0.95 % with every pair, BENCHMARKS.md); chosen greedily by the AOI coverage they add (in 1 % steps), then the fewest uses of their scenes by the pairs chosen, then the largest convergence (stockvol/pairs.py informative_order); the paper's rule keeps 21 of the 28 pairs of an 8-scene skysat date (BENCHMARKS.md says what each extra pair buys)
  stereo:
    type: object
    additionalProperties: false
    default: {}
    description: stereo DSM of one pair; stockvol/stereo/params.py StereoParams, used by stockvol/stereo/pair.py pair_dsm (rule stereo, rules/stereo.smk)
    properties:
      matcher:
        type: string
        enum: [sgbm, census_sgm]
        default: sgbm
        description: "dense matcher (stockvol/stereo/pair.py): sgbm = OpenCV's semi-global matching on a Birchfield-Tomasi block cost; census_sgm = stockvol/stereo/census.py census_sgm, a 5x5 census cost with 8-path SGM (p1, p2 in census bits; compiled, stockvol/stereo/sgm_kernels.py) and a median of its disparities (census_median_px), as CARS and s2p (measured: Pleiades pair 0.308 -> 0.207 m from s2p's DSM at 97.4 -> 99.2 % of its cells; on a skysat date with ideal RPCs cones -1.75 -> -0.93 % and flat NMAD 0.117 -> 0.104 m but heights compressed more, k -0.54 -> -1.00 %; about 2x the CPU; off by default; BENCHMARKS.md, session 6)"
      block_size:
        type: integer
        minimum: 1
        default: 5
        description: SGBM matching block size, pixels (odd)
      p1:
        type: integer
        minimum: 0
        default: 8
        description: SGM penalty of a 1 px disparity change between neighbours, per block pixel (OpenCV P1 / block_size^2); with matcher census_sgm in census bits (stockvol/stereo/census.py)
      p2:
        type: integer
        minimum: 0
        default: 32
        description: SGM penalty of a larger disparity change, per block pixel (OpenCV P2 / block_size^2), > p1; with matcher census_sgm in census bits
      sgm_p2_edge_steps:
        type: number
        minimum: 0
        default: 0.0
        description: matcher census_sgm only (stockvol/stereo/sgm_kernels.py); > 0 makes p2 adapt to the left image, max(p1, p2 / (1 + dI / sigma)) with dI the intensity step along the SGM path and sigma this many times the tile's median step between neighbouring pixels, in median steps (a depth jump costs less across an image edge, as in Hirschmueller 2008); 0 = a constant p2 (measured with 4 - skysat date k -0.96 -> -0.84 %, Pleiades pair 0.207 -> 0.208 m at 98.7 instead of 99.2 % of s2p's cells)
      census_median_px:
        type: integer
        minimum: 0
        default: 3
        description: matcher census_sgm only (stockvol/stereo/census.py census_sgm); window of a median filter of its disparities over the valid ones before the refinement, as CARS and pandora filter theirs after SGM, pixels; 0 or 1 = none (measured with 3 - Pleiades pair 0.233 -> 0.207 m from s2p's DSM at 99.2 % of its cells, skysat date flat NMAD 0.120 -> 0.104 m, k and cones unchanged)
      sgm_8_paths:
        type: boolean
        default: false
        description: aggregate the SGM costs over 8 paths (OpenCV MODE_HH, about 1.5x the time) instead of 3 (MODE_SGBM_3WAY)
      uniqueness_pct:
        type: integer
        minimum: 0
        default: 5
        description: the best matching cost must beat the second best by this margin, percent
      speckle_window_px:
        type: integer
        minimum: 0
        default: 100
        description: disparity blobs up to this size that differ from their surroundings are removed, pixels (0 = off)
      speckle_range_px:
        type: integer
        minimum: 0
        default: 2
        description: largest disparity variation inside one blob of the speckle filter, pixels
      lr_max_diff_px:
        type: number
        minimum: 0
        default: 1.0
        description: left-right consistency tolerance, pixels
      lr_check:
        type: string
        enum: [two_pass, opencv]
        default: two_pass
        description: "sgbm only: two_pass matches the right view again with a second SGBM over the flipped images; opencv uses SGBM's own check (disp12MaxDiff, the right view's winners from the same aggregated costs, whole pixels), one pass: a skysat date's stereo 21 % less CPU, but heights compressed more (k -0.90 % against -0.54 %, BENCHMARKS #12 session 10)"
      refine_iters:
        type: integer
        minimum: 0
        default: 3
        description: Gauss-Newton iterations of the sub-pixel refinement that removes SGBM's pixel locking (0 = off)
      refine_window_px:
        type: integer
        minimum: 1
        default: 5
        description: window of the sub-pixel refinement, pixels
      refine_smooth_px:
        type: integer
        minimum: 0
        default: 15
        description: the refined disparities are denoised over this window, pixels (0 or 1 = not denoised)
      refine_smooth_fit:
        type: string
        enum: [mean_correction, quadratic]
        default: quadratic
        description: "how the refined disparities are denoised over refine_smooth_px (stockvol/stereo/matching.py refine_disparity): mean_correction = the window's mean correction added to SGBM's disparities (or the guided filter, refine_guided_eps_px); quadratic = a local quadratic (Savitzky-Golay) fit of the refined disparities themselves (quadratic_smoothing)"
      refine_weighting:
        type: string
        enum: [gradient, normalised]
        default: normalised
        description: "weights of the sub-pixel refinement's window pixels (stockvol/stereo/matching.py refine_disparity): gradient = each pixel's equation by its squared gradient (least squares; one strong edge, e.g. a dark pile's toe on bright ground, outweighs the window's texture and gives the lower flank the ground's disparity); normalised = each equation divided by sqrt(g^2 + s^2), s the gradient's noise measured on the image, so every textured pixel counts about equally (BENCHMARKS, issue #12 sessions 7, 8 and 11: the simulator's small piles and cones gain, the real Pleiades pair moves 0.016 m further from s2p's DSM; the default since session 11, with refine_model centre, refine_interpolation lanczos4 and refine_smooth_fit quadratic)"
      refine_model:
        type: string
        enum: [field, centre]
        default: centre
        description: "model of the sub-pixel refinement's window (stockvol/stereo/matching.py refine_disparity): field = each window pixel sampled at its own current disparity and the window's step added to the centre's (coupled: it does not converge and keeps part of SGBM's pixel locking, so a small pile's volume depends on the pair's sampling phase); centre = the classic Lucas-Kanade, the window shifted by the centre's disparity and solved at every step (with refine_interpolation lanczos4 and refine_smooth_fit quadratic the disparities no longer depend on the sampling phase; BENCHMARKS, issue #12 session 8)"
      refine_interpolation:
        type: string
        enum: [cubic, lanczos4]
        default: lanczos4
        description: "resampling of image B in the sub-pixel refinement: cubic (its phase response biases a sub-pixel shift by up to 0.025 px) or lanczos4 (0.003 px)"
      refine_guided_eps_px:
        type: number
        minimum: 0
        default: 0.0
        description: "> 0: the denoising is a guided filter on SGBM's disparities with this regularisation, pixels (keeps edges; measured at 0.1: flat NMAD 0.108 -> 0.081 m on a skysat date, but crests rounder, cones -3.1 -> -3.8 %, so off by default); 0: the window's mean correction is added to SGBM's disparities"
      tile_size_px:
        type: integer
        minimum: 200
        default: 1200
        description: stereo tiles of image A are at most this many pixels on a side (local affine epipolar rectification)
      margin_px:
        type: integer
        minimum: 0
        default: 16
        description: context added around each tile for matching, rectified pixels
      disp_margin_px:
        type: number
        minimum: 0
        default: 4.0
        description: margin added on both sides of the RPC-derived disparity range, pixels
      alt_margin_m:
        type: number
        minimum: 0
        default: 10.0
        description: the scene's height range (ground_alt_m + height_range_m) is widened by this on both sides, metres
      sift_correction:
        type: string
        enum: [always, delivered, never]
        default: delivered
        description: per tile, SIFT matches measure and remove the residual row offset (relative pointing error) and move the disparity range when it misses them; "delivered" = only with the delivered RPCs (rpcset dsm_noba; after the bundle adjustment the offsets are below 0.01 px)
      max_offset_px:
        type: integer
        minimum: 0
        default: 100
        description: largest relative pointing error (rows and disparity) the SIFT search window allows, pixels
      ray_step_px:
        type: number
        exclusiveMinimum: 0
        default: 32.0
        description: the RPC rays are computed exactly on a grid of this step and interpolated bilinearly, pixels
      max_ray_miss_m:
        type: number
        exclusiveMinimum: 0
        default: 2.0
        description: points whose two rays miss each other by more than the tile's median miss plus this are dropped, metres
      fill_empty_cells:
        type: integer
        minimum: 0
        maximum: 8
        default: 4
        description: a DSM cell no point falls in takes the mean of its 3x3 neighbourhood's points when at least this many of its 8 neighbours hold points (a sampling gap on a grid as fine as the pixels; the border cells of a real void have at most 3 along a straight edge), 0 = never
      min_valid_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.02
        description: a pair DSM covering less than this share of its overlap is dropped from the merge (flagged few_matches)
  grid:
    type: object
    description: the site's output grid; stockvol/params.py GridParams, used by stockvol/grid.py grid_for_aoi (rule grid, rules/scenes.smk)
    additionalProperties: false
    default: {}
    properties:
      gsd_m:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: DSM cell size, metres (paper 1 m)
      margin_m:
        type: number
        minimum: 0
        default: 60.0
        description: margin added around the AOI bounding box, metres; lets a date whose absolute geolocation is off (SkySat ~30 m) keep its whole AOI after alignment
  merge:
    type: object
    additionalProperties: false
    default: {}
    description: merged DSM of a date; stockvol/dsm.py MergeParams, used by stockvol/dsm.py date_dsm (rule merge, rules/merge.smk)
    properties:
      max_hole_area_m2:
        type: number
        minimum: 0
        default: 400.0
        description: holes up to this area are filled (5x5 median + cubic); larger voids stay NaN, square metres
  align:
    type: object
    description: multi-date alignment; stockvol/params.py AlignParams, used by stockvol/align.py choose_reference and align_dsm (rule align, rules/align.smk)
    additionalProperties: false
    default: {}
    properties:
      reference_date:
        type: string
        default: ""
        pattern: "^(\\d{4}-\\d{2}-\\d{2})?$"
        description: date whose DSM the others are aligned to; empty = the first date
      max_shift_m:
        type: number
        exclusiveMinimum: 0
        default: 60.0
        description: largest horizontal shift searched, metres (two dates' absolute geolocation errors, ~30 m each)
  volume:
    type: object
    additionalProperties: false
    default: {}
    properties:
      dtm:
        type: string
        enum: [plane, csf]
        default: plane
        description: ground model (stockvol/volume/dtm.py); plane = a plane through the bare ground away from every object and its blurred toe (flat sites; started from the floors of 80 m blocks; a fit from the paper's 25th percentile climbs the piles' flanks on a packed yard, and the blurred toes lift a window about it by 0.01-0.07 m), csf = cloth simulation (its ground tolerances start at 3 height noises measured on the DSM, 0.5 m at least)
      dtm_percentile:
        type: number
        minimum: 0
        maximum: 100
        default: 25.0
        description: percentile of the DSM heights giving the paper's DTM plane, percent (paper 25); with dtm plane it only starts the fit on a grid too small for 3 blocks of 80 m (stockvol/volume/dtm.py dtm_plane)
      min_height_m:
        type: number
        minimum: 0
        default: 3.0
        description: lower bound of the nDSM band that finds piles, metres (paper 3)
      max_height_m:
        type: number
        exclusiveMinimum: 0
        default: 30.0
        description: upper bound of the nDSM band (above = machinery), metres (paper 30)
      toe_tolerance_m:
        type: number
        minimum: 0
        default: 0.0
        description: piles are grown to their toe while the height above the DTM exceeds this, metres; 0 = data-driven (twice the ground noise, at least 0.1 m)
      std_threshold_m:
        type: number
        minimum: 0
        default: 0.0
        description: dynamic-mask threshold on the per-pixel std over time, metres; 0 = data-driven
      max_void_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.5
        description: a date whose DSM void share exceeds this is flagged and left out of the std
      toe_max_m:
        type: number
        minimum: 0
        default: 10.0
        description: farthest a pile is grown from its 3-30 m core towards its toe, metres
      low_seed_m:
        type: number
        minimum: 0
        default: 1.5
        description: "components lower than min_height_m are candidates too from this height above the DTM (and 4 ground noises) up: a remnant, a low heap whose blurred top barely reaches the band; they are classified like the others (stockvol.volume.measure_volume); 0 = the paper's band only, metres"
      min_pile_area_m2:
        type: number
        minimum: 0
        default: 50.0
        description: smaller components of the height band are not piles, square metres
      mask_dilate_m:
        type: number
        minimum: 0
        default: 5.0
        description: dilation of the dynamic mask, metres
      static_piles:
        type: boolean
        default: true
        description: also count pile-shaped objects that never changed over the series (false = the paper's mask only)
      classify:
        type: boolean
        default: true
        description: decide pile or not by shape and evidence over time (stockvol/piles.py); false = every band component is stock (the paper)
      max_repose_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 45.0
        description: steepest angle of repose of the stock, degrees (physics - coal, ores and aggregates stand at 30-45 deg); a flank steeper than this beyond its measurement error is not granular (stockvol/piles.py classify)
      dsm_blur_m:
        type: number
        minimum: 0
        default: 1.6
        description: blur of the merged DSM, 1-sigma Gaussian, metres (bench/dsm_blur.py measures 1.5-2.0 m at walls and 1.25-1.75 m on pile flanks on the simulated tiny and small sites); sets how steep a blurred wall of a given height looks (stockvol/piles.py blurred_wall_slope_deg) and how far the blurred toes of objects reach, which the plane DTM leaves out of its ground (stockvol/volume/dtm.py dtm_plane)
      min_dsm_blur_m:
        type: number
        minimum: 0
        default: 1.0
        description: the least blur of the merged DSM, 1-sigma Gaussian, metres (below the 1.25-1.75 m bench/dsm_blur.py measures on pile flanks); a heap's crest loses at least 0.8 tan(max_repose_deg) x this, which bounds the least material a heap of a given top holds (stockvol/piles.py least_heap_share; an unchanged component holding less is narrow)
      envelope_slope_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 55.0
        description: machinery is what stands more than 1 m above the opening of the heights by a cone of this slope, degrees (above any repose angle plus the DSM's rounding; stockvol/piles.py granular_envelope), in connected parts that somewhere stand above it by more than the date's noise reaches on its flat ground tilted to max_repose_deg (stockvol/volume/measure.py noise_excess_m); 90 = off
      stereo_bias_pct:
        type: number
        minimum: 0
        default: 1.0
        description: 1-sigma systematic height error of the merged DSM, percent of the volume, in the stated uncertainty (merged DSMs measure -0.3 to -2.0 % on the simulator's true footprints, bench/piles_vs_truth.py)
      toe_ring:
        type: boolean
        default: true
        description: integrate the heights as they are (noise averages out) over a ring beyond the grown region, as wide as the rest of the toe below the growth tolerance at 30 deg plus twice the DSM's blur (stockvol/volume/measure.py measure_volume); false = stop at the tolerance
      max_void_fill_m2:
        type: number
        minimum: 0
        default: 400.0
        description: a void of up to this area, m2, on a pile's edge (open to the ground) is interpolated from the valid cells around it and its part above the growth tolerance joins the pile (stockvol/volume/measure.py _edge_voids); the merge fills holes up to dsm max_hole_area_m2 (400 m2) the same way, so on a workflow's DSMs only larger voids remain, and they are left void; 0 = off
      band_ratio_tol:
        type: number
        minimum: 0
        default: 0.05
        description: flag kept_vs_band when a date's counted volume over the band volume of the footprints counted on any date departs from the series' median ratio by more than this share (or 3 robust std)
      jump_share:
        type: number
        minimum: 0
        default: 0.10
        description: flag volume_jump when a date's volume moves by more than this share against both neighbours without its band volume moving with it
      uncertain_share:
        type: number
        minimum: 0
        default: 0.01
        description: flag uncertain_classes when components of uncertain class hold this share of the date's volume or more
      min_pair_sigmas:
        type: number
        minimum: 0
        default: 2.0
        description: a cell's height std over time is evidence of change (the dynamic mask) only beyond this many times the dates' mean inter-pair std there (results/dsm_merged/{date}_std.tif); where a date's own pairs disagree (walls, textureless roofs, galleries) heights differ from pass to pass with nothing moved; 0 = off
      max_pair_std_ratio:
        type: number
        minimum: 0
        default: 1.5
        description: an unchanged component counted on its shape alone (a pile, or in doubt) is left out, in doubt, when its median inter-pair std exceeds this many times that of the date's changing piles, and that by more than the DSM's height noise (textureless roofs, domes and the occlusions beside walls give each pair its own heights; a textured heap does not); measured on the rendered zoo's dev yards (unchanged stock 0.74-1.46, structures counted in doubt 1.41-5.94); 0 = off
  validate:
    type: object
    description: fit of the on-site weights; stockvol/params.py ValidateParams, used by stockvol/validate.py validate_series (rule validate, rules/volume.smk)
    additionalProperties: false
    default: {}
    properties:
      train_share:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.85
        description: share of the interpolated samples used to fit S = aV + b (paper 85 %)
      split:
        type: string
        enum: [chronological, random]
        default: chronological
        description: how the training samples are chosen (random is seeded)
      sampling:
        type: string
        enum: [measurements, grid]
        default: measurements
        description: pair the series at the measurement dates (volumes interpolated) or on a common grid of step_days (the paper, both interpolated)
      step_days:
        type: number
        exclusiveMinimum: 0
        default: 1
        description: step of the common time grid on which both series are interpolated (sampling grid), days
required: [site_dir]
