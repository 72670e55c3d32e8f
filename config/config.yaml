# stockvol workflow configuration.  Every key is described (with its unit) in
# workflow/schemas/config.schema.yaml, which also holds the defaults; Snakemake validates this
# file against it before building the DAG.

# Input site folder (one sub-folder per acquisition date, YYYY-MM-DD, of SkySat scenes): no default,
# give it with --config site_dir=DIR (`stockvol demo` does for the demo sites).
# AOI polygon (GeoJSON, lon/lat).  Empty: <site_dir>/aoi.geojson.
aoi: ""
# On-site stock measurements (CSV: date,tonnes).  Empty: <site_dir>/measurements.csv if it exists.
measurements: ""
# Ground height of the site above the WGS84 ellipsoid, metres (not above the geoid / sea level): it
# places the footprints, the AOI in the images and the stereo height range.  The AOI GeoJSON property
# "ground_alt_m" takes precedence; with neither, it is estimated per date from the tie points (section
# ground; results/ground/{date}.json says which value was used and where it came from; README, "Ground height").
ground_alt_m: null
# Height range of the scene above ground, metres (bounds disparity search and RPC fitting volumes).
height_range_m: [-20.0, 60.0]
# Stop the workflow on the first unusable date instead of flagging it in volumes.csv.
strict: false
# Seed of every random step (RANSAC, bootstrap): same inputs + same seed = same numbers.
seed: 0
# Also compute the pair DSMs with the delivered RPCs (the paper's Fig. 2d: inter-pair std without BA).
noba_std: false

features:
  max_keypoints: 8000
  aoi_margin_px: 50
matching:
  ratio: 0.6
  ransac_px: 1.0
  epipolar: true
  epipolar_band_px: 20.0
  coarse_band_px: 150.0
  min_convergence_deg: 0.0
ground:
  max_pairs: 10
  max_keypoints: 4000
  aoi_margin_px: 50.0
  slab_m: 4.0
  min_tie_points: 20
bundle:
  reference: ""
  loss_scale_px: 1.0
  outlier_px: 2.0
  min_tracks: 30
  gauge_sigma_m: 1.0
  max_rms_before_px: 100.0
pairs:
  min_convergence_deg: 5.0
  max_convergence_deg: 35.0
  min_overlap_m: 200.0
  max_pairs: 0          # 0 = every pair passing the thresholds (the paper); 6 = the fast choice (BENCHMARKS)
stereo:
  block_size: 5
  lr_max_diff_px: 1.0
  min_valid_share: 0.02
  tile_size_px: 1200
grid:
  gsd_m: 1.0
  margin_m: 60.0
merge:
  max_hole_area_m2: 400.0
align:
  reference_date: ""
  max_shift_m: 60.0
volume:
  dtm: plane
  dtm_percentile: 25.0
  min_height_m: 3.0
  max_height_m: 30.0
  toe_tolerance_m: 0.0
  std_threshold_m: 0.0
  max_void_share: 0.5
  toe_max_m: 10.0
  low_seed_m: 1.5
  min_pile_area_m2: 50.0
  mask_dilate_m: 5.0
  static_piles: true
  classify: true
  max_repose_deg: 45.0
  dsm_blur_m: 1.6
  min_dsm_blur_m: 1.0
  envelope_slope_deg: 55.0
  stereo_bias_pct: 1.0
  toe_ring: true
  max_void_fill_m2: 400.0
  band_ratio_tol: 0.05
  jump_share: 0.10
  uncertain_share: 0.01
  min_pair_sigmas: 2.0
  max_pair_std_ratio: 1.5
validate:
  train_share: 0.85
  split: chronological
  sampling: measurements
  step_days: 1
