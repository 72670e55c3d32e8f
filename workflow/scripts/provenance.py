"""Snakemake script: config, input checksums and package versions next to volumes.csv."""

import logging

import yaml

from stockvol import io, provenance

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.provenance")

checksums = provenance.file_checksums(list(snakemake.input.site))
record = {
    "volumes_csv_sha256": provenance.sha256(snakemake.input.table),
    "inputs_sha256": checksums,
    "versions": provenance.package_versions(),
    "code": provenance.code_state(),
    "config": dict(snakemake.config),
    "skipped": io.read_json(snakemake.input.listing)["skipped"],
}
io.write_json(snakemake.output.provenance, record)
io.ensure_parent(snakemake.output.config).write_text(yaml.safe_dump(dict(snakemake.config), sort_keys=True))
log.info("provenance of %d input files written", len(checksums))
