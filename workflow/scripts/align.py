"""Snakemake script: align one date's merged DSM onto the reference date's (3-D translation, max NCC)."""

import logging
from pathlib import Path

from stockvol import io
from stockvol.align import align_to_reference

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.align")

dsm, grid = io.read_raster(snakemake.input.dsm)
ref, ref_grid = io.read_raster(snakemake.input.reference)
if ref_grid != grid:
    raise io.InputError(f"{snakemake.input.dsm}: grid {grid} differs from the reference's {ref_grid}")
cfg = {k: v for k, v in snakemake.params.align.items() if k != "reference_date"}
is_ref = Path(snakemake.input.dsm).resolve() == Path(snakemake.input.reference).resolve()
aligned, shift = align_to_reference(ref, dsm, grid.gsd_m, is_reference=is_ref, **cfg)
io.write_raster(snakemake.output.dsm, aligned, grid)
out = shift.to_dict()
out.update(date=snakemake.wildcards.date, reference=str(snakemake.input.reference), is_reference=is_ref)
io.write_json(snakemake.output.shift, out)
