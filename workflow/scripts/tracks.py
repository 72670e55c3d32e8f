"""Snakemake script: pairwise matches, union-find tracks and initial tie points of one date (paper 3.1).

Only the scenes listed as valid in the date's inventory and whose keypoints could be computed
take part; with fewer than two, the tracks are empty (the bundle stage flags the date).
"""

import logging
from dataclasses import asdict
from pathlib import Path

from stockvol import io
from stockvol.params import MatchingParams, from_config
from stockvol.scenes import Inventory
from stockvol.tracks import tracks_for_date

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.tracks")

inventory = Inventory.from_dict(io.read_json(snakemake.input.inventory))
rpc_of = {s.scene_id: s.rpc_path for s in inventory.scenes}
for problem in inventory.excluded:
    log.info("%s: excluded by the inventory (%s)", problem.path, problem.reason)
items = []
for scene in snakemake.params.scenes:
    f = Path(snakemake.input.features) / f"{scene}.npz"
    if scene not in rpc_of:
        log.info("%s: not a valid scene of the inventory, left out", scene)
        continue
    failure = io.keypoints_failure(f)
    if failure:
        log.error("%s: no keypoints (%s), left out", scene, failure)
        continue
    items.append((scene, io.read_keypoints(f), io.read_rpc(rpc_of[scene])))
log.info("%d scenes take part in the tracks: %s", len(items), [s for s, _, _ in items])
params = from_config(MatchingParams, snakemake.params.matching)
ground = inventory.ground_alt_m  # the date's (results/ground/{date}.json), as the pairs stage takes it
low_m, high_m = snakemake.params.height_range_m
tracks, stats = tracks_for_date(
    [k for _, k, _ in items], [r for _, _, r in items], [s for s, _, _ in items], (ground + low_m, ground + high_m),
    io.read_aoi(snakemake.input.aoi), ground, **asdict(params), seed=snakemake.params.seed,
    workers=int(snakemake.threads),
)  # fmt: skip
io.write_tracks(snakemake.output.tracks, tracks)
io.write_json(snakemake.output.stats, stats.to_dict())
