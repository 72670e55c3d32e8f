"""Snakemake script: align one date's merged DSM onto the reference date's (3-D translation, max NCC).

The reference is ``align.reference_date``, else the first date up to this one whose QA is usable
(:func:`stockvol.align.choose_reference`): an empty or failed date is never the reference.
"""

import logging
from pathlib import Path

from stockvol import io
from stockvol.align import align_to_reference, choose_reference, is_usable
from stockvol.params import AlignParams, from_config

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.align")

date = snakemake.wildcards.date
params = from_config(AlignParams, snakemake.params.align)
qa = {Path(p).stem: io.read_json(p) for p in snakemake.input.qa}
ref_date = choose_reference(list(qa), list(qa.values()), params.reference_date)
dsm, grid = io.read_raster(snakemake.input.dsm)
ref = None
if ref_date is not None:
    ref_path = next(p for p in snakemake.input.candidates if Path(p).stem == ref_date)
    ref, ref_grid = io.read_raster(ref_path)
    if ref_grid != grid:
        raise io.InputError(f"{snakemake.input.dsm}: grid {grid} differs from the reference's {ref_grid}")
aligned, shift = align_to_reference(ref, dsm, grid.gsd_m, is_reference=ref_date == date, usable=is_usable(qa[date]),
                                    max_shift_m=params.max_shift_m)  # fmt: skip
log.info("%s: reference %s, shift %s", date, ref_date, shift)
io.write_raster(snakemake.output.dsm, aligned, grid)
out = shift.to_dict()
out.update(date=date, reference_date=ref_date, is_reference=ref_date == date,
           reference=None if ref_date is None else f"results/dsm_merged/{ref_date}.tif")
io.write_json(snakemake.output.shift, out)
