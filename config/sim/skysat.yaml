# skysat: full size, for benchmarks. 5 dates x 8 scenes of 3199 x 1349 px over a 1600 x 1000 m yard.
name: skysat
seed: 1
site:
  width_m: 1600.0
  height_m: 1000.0
  dsm_gsd_m: 0.5
  n_buildings: 8
  n_machines: 4
piles:
  height_m: [5.0, 20.0]
  length_m: [100.0, 500.0]
sensor:
  n_scenes: 8
  width_px: 3199
  height_px: 1349
  target_spread_m: 600.0
  target_jitter_m: 150.0
schedule:
  n_dates: 5
