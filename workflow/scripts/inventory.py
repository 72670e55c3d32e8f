"""Snakemake script: the inventory of one acquisition date (valid scenes, exclusions, flags)."""

import logging

from stockvol import io
from stockvol.ground import GroundHeight
from stockvol.scenes import build_inventory, list_candidates

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.inventory")

date = snakemake.wildcards.date
aoi = io.read_aoi(snakemake.input.aoi)
listing = list_candidates(snakemake.params.site_dir)
candidates = listing.dates.get(date, ())
expected = sorted(str(p) for p in snakemake.input.images)
if sorted(str(c.image) for c in candidates) != expected:
    log.warning("%s: the site's scenes changed since the DAG was built; inventorying the current ones", date)
for problem in listing.problems:
    log.info("site listing: %s: %s", problem.path, problem.reason)
ground = GroundHeight.from_dict(io.read_json(snakemake.input.ground))
inv = build_inventory(date, candidates, aoi, ground.ground_alt_m)
log.info("%s: %d valid scenes, %d excluded, flags %s", date, len(inv.scenes), len(inv.excluded), list(inv.flags))
io.write_json(snakemake.output.inventory, inv.to_dict())
