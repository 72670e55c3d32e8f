"""Snakemake script: date-wise bundle adjustment; a refined .rpc per scene and the report (paper 3.1).

Valid scenes of the inventory that took no part in the tracks (their keypoints could not be
computed) get their delivered RPC copied, and are listed under ``left_out`` in the report.
A date with no or one scene gives a flagged report and an empty or copied ``rpc_dir``.
When the delivered pointing is implausible and one scene's RPC is to blame (leave-one-out,
:func:`stockvol.bundle.adjust_date_isolating`), that scene is listed under ``excluded`` (the pairs
stage leaves it out) and the others are adjusted without it.
"""

import logging
from dataclasses import asdict
from pathlib import Path

from stockvol import io
from stockvol.bundle import adjust_date_isolating
from stockvol.params import BundleParams, from_config
from stockvol.scenes import Inventory

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.bundle")

tracks = io.read_tracks(snakemake.input.tracks)
inventory = Inventory.from_dict(io.read_json(snakemake.input.inventory))
rpc_of = {s.scene_id: s.rpc_path for s in inventory.scenes}
acquired_of = {s.scene_id: s.acquired for s in inventory.scenes}
missing = [s for s in tracks.scene_ids if s not in rpc_of]
if missing:
    raise io.InputError(
        f"{snakemake.input.tracks}: scenes {missing} are not valid scenes of {snakemake.input.inventory}"
    )
rpcs = [io.read_rpc(rpc_of[s]) for s in tracks.scene_ids]
params = from_config(BundleParams, snakemake.params.bundle)
ground, (low_m, high_m) = inventory.ground_alt_m, snakemake.params.height_range_m
result, bad, rms_px = adjust_date_isolating(
    tracks, rpcs, list(tracks.image_shapes), list(tracks.scene_ids), (ground + low_m, ground + high_m),
    date=snakemake.wildcards.date, acquired=[acquired_of[s] for s in tracks.scene_ids],
    max_height_shift_m=high_m - low_m, **asdict(params),
)  # fmt: skip
excluded = []
if bad is not None:
    scene = tracks.scene_ids[bad]
    reason = f"{rpc_of[scene]}: RPC inconsistent with the date's other scenes ({rms_px:.2f} px RMS without it)"
    log.error("scene left out of the adjustment and the pairs: %s", reason)
    excluded.append({"scene": scene, "path": str(rpc_of[scene]), "reason": reason, "kind": "bad_rpc"})
out = Path(snakemake.output.rpc_dir)
out.mkdir(parents=True, exist_ok=True)
for scene, rpc in zip(tracks.scene_ids, result.rpcs):
    io.write_rpc(out / f"{scene}.rpc", rpc)
left_out = []
for scene in sorted(set(rpc_of) - set(tracks.scene_ids)):
    log.warning("%s: valid scene without keypoints, delivered RPC copied unadjusted", scene)
    io.write_rpc(out / f"{scene}.rpc", io.read_rpc(rpc_of[scene]))
    left_out.append({"scene": scene, "reason": "no keypoints (see logs/features)"})
report = result.report.to_dict()
report["left_out"] = left_out
report["excluded"] = excluded
io.write_json(snakemake.output.report, report)
