"""Snakemake script: select the stereo pairs of one date (results/pairs/{date}/pairs.json, read by the stereo job).

A date whose bundle adjustment failed gets no pair (it is unusable, its stereo would be wasted).
"""

import logging
from dataclasses import asdict
from pathlib import Path

from stockvol import io
from stockvol.pairs import PairSelection, Scene, select_pairs
from stockvol.params import PairsParams, from_config
from stockvol.qa import bundle_failure

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.pairs")

inv = io.read_json(snakemake.input.inventory)
aoi = io.read_aoi(snakemake.input.aoi)
ground = float(inv["ground_alt_m"])  # the date's (results/ground/{date}.json)
rpc_dir = Path(snakemake.input.rpc_dir)
report = io.read_json(snakemake.input.report)
left_out = {e["scene"] for e in report.get("excluded", [])}  # a wrong RPC
scenes = []
for s in (s for s in inv["scenes"] if s["scene_id"] not in left_out):
    refined = rpc_dir / f"{s['scene_id']}.rpc"
    rpc = io.read_rpc(refined if refined.exists() else s["rpc_path"])
    scenes.append(Scene(s["scene_id"], rpc, int(s["width"]), int(s["height"])))
params = from_config(PairsParams, snakemake.params.pairs)
failure = bundle_failure(report)  # the date is unusable: no stereo on it
sel = (PairSelection((), f"bundle {failure}: no stereo pair") if failure
       else select_pairs(scenes, aoi, ground, **asdict(params)))  # fmt: skip
out = sel.to_dict()
out.update(date=inv["date"], ground_alt_m=ground)
io.write_json(snakemake.output.pairs, out)
