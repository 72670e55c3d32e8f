# tiny: unit tests of every stage. 2 dates x 3 scenes of 500 x 300 px, a 200 x 140 m yard.
name: tiny
seed: 7
site:
  width_m: 200.0
  height_m: 140.0
  dsm_gsd_m: 0.5
  n_buildings: 3
  n_machines: 1
piles:
  height_m: [4.0, 8.0]
  length_m: [40.0, 70.0]
  top_width_m: [0.0, 3.0]
  cone_yard_fraction: 0.25
  lane_m: 8.0
  gap_m: 8.0
  absent_probability: 0.0
sensor:
  n_scenes: 3
  width_px: 500
  height_px: 300
  cross_track_offset_m: 100000.0
  pass_duration_s: 30.0
  target_spread_m: 30.0
  target_jitter_m: 10.0
  min_pair_overlap_m: 100.0
schedule:
  n_dates: 2
  interval_days: 10.0
  jitter_days: 2.0
measurements:
  offset_t: 500.0
  noise_t: 50.0
  interval_days: 4.0
