"""Snakemake script: pairwise matches, union-find tracks and initial tie points of one date (paper 3.1)."""

import logging
from pathlib import Path

from stockvol import io
from stockvol.scenes import Inventory
from stockvol.tracks import tracks_for_date

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.tracks")

valid = {s.scene_id for s in Inventory.from_dict(io.read_json(snakemake.input.inventory)).scenes}
items = [(Path(f).stem, f, r) for f, r in zip(snakemake.input.features, snakemake.input.rpcs) if Path(f).stem in valid]
m = snakemake.params.matching
ground = snakemake.params.ground_alt_m
tracks, stats = tracks_for_date(
    [io.read_keypoints(f) for _, f, _ in items], [io.read_rpc(r) for _, _, r in items], [s for s, _, _ in items],
    alt_range=(ground + snakemake.params.height_range_m[0], ground + snakemake.params.height_range_m[1]),
    epipolar=m.get("epipolar", True), ratio=m.get("ratio", 0.6), band_px=m.get("epipolar_band_px", 20.0),
    coarse_band_px=m.get("coarse_band_px", 150.0), ransac_px=m.get("ransac_px", 1.0),
    min_convergence_deg=m.get("min_convergence_deg", 0.0), seed=snakemake.params.seed,
)
io.write_tracks(snakemake.output.tracks, tracks)
io.write_json(snakemake.output.stats, stats.to_dict())
