"""Snakemake script: what the site listing skipped or noted (non-date folders, empty date folders, ...)."""

import logging

from stockvol import io

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.listing")

problems = list(snakemake.params.problems)
for p in problems:
    log.warning("%s: %s", p["path"], p["reason"])
io.write_json(snakemake.output.listing, {"site_dir": snakemake.params.site_dir, "dates": list(snakemake.params.dates),
                                         "skipped": problems})
