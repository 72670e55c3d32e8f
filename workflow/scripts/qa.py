"""Snakemake script: one flat QA record per date from the inventory, bundle, pairs and merge reports."""

import logging

from stockvol import io
from stockvol.qa import date_qa

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.qa")

noba = io.read_json(snakemake.input.noba[0]) if snakemake.input.noba else None
record = date_qa(
    snakemake.wildcards.date,
    io.read_json(snakemake.input.inventory),
    io.read_json(snakemake.input.bundle),
    io.read_json(snakemake.input.pairs),
    io.read_json(snakemake.input.merge),
    noba,
)
log.info("%s: %s", snakemake.wildcards.date, record)
io.write_json(snakemake.output.qa, record)
