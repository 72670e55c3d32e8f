# small: CI end-to-end and `make demo`. 3 dates x 4 scenes of 1400 x 600 px over a 500 x 320 m yard,
# piles 8-15 m high (a 1 m DSM measures them to ~1 %).
name: small
seed: 11
site:
  width_m: 500.0
  height_m: 320.0
  dsm_gsd_m: 0.5
  n_buildings: 5
  n_machines: 2
piles:
  height_m: [8.0, 15.0]
  length_m: [80.0, 180.0]
  top_width_m: [0.0, 6.0]
  cone_yard_fraction: 0.2
  absent_probability: 0.05
sensor:
  n_scenes: 4
  width_px: 1400
  height_px: 600
  cross_track_offset_m: 120000.0
  pass_duration_s: 40.0
  target_spread_m: 120.0
  target_jitter_m: 40.0
  min_pair_overlap_m: 200.0
schedule:
  n_dates: 3
  interval_days: 14.0
  jitter_days: 3.0
measurements:
  offset_t: 5000.0
  noise_t: 500.0
  interval_days: 7.0
