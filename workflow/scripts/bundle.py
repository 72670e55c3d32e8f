"""Snakemake script: date-wise bundle adjustment; a refined .rpc per scene and the report (paper 3.1)."""

import logging
from pathlib import Path

from stockvol import io
from stockvol.bundle import adjust_date
from stockvol.scenes import Inventory

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.bundle")

tracks = io.read_tracks(snakemake.input.tracks)
rpc_of = {s.scene_id: s.rpc_path for s in Inventory.from_dict(io.read_json(snakemake.input.inventory)).scenes}
rpcs = [io.read_rpc(rpc_of[s]) for s in tracks.scene_ids]
b = snakemake.params.bundle
result = adjust_date(
    tracks, rpcs, list(tracks.image_shapes), list(tracks.scene_ids), date=snakemake.wildcards.date,
    reference=b.get("reference") or None, min_tracks=b.get("min_tracks", 30),
    f_scale_px=b.get("loss_scale_px", 1.0), outlier_px=b.get("outlier_px", 2.0),
)
out = Path(snakemake.output.rpc_dir)
for scene, rpc in zip(tracks.scene_ids, result.rpcs):
    io.write_rpc(out / f"{scene}.rpc", rpc)
io.write_json(snakemake.output.report, result.report.to_dict())
