# Overrides for the simulator's `tiny` site (unit/integration tests): a 300 m yard, so the pair
# overlap threshold is scaled down with it.
pairs:
  min_overlap_m: 100.0
