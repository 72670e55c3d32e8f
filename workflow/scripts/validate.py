"""Snakemake script: fit the on-site stock weights on the volumes (S = a V + b) and plot the paper's Fig. 4.

Too few usable dates give a validation.json that says so (``status: insufficient_data``) and a
figure with the reason, not a failed run; ``strict: true`` stops instead.
"""

import logging
from dataclasses import asdict
from pathlib import Path

from stockvol import io, report
from stockvol.params import ValidateParams, from_config
from stockvol.validate import validate_series

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.validate")

v_dates, volumes, flags = io.read_volumes_csv(snakemake.input.table)
s_dates, tonnes = io.read_measurements_csv(snakemake.input.measurements)
params = from_config(ValidateParams, snakemake.params.validate)
record, res = validate_series(v_dates, volumes, flags, s_dates, tonnes, seed=int(snakemake.params.seed), **asdict(params))
if res is None and snakemake.params.strict:
    raise io.InputError(f"{snakemake.input.table}: no validation against {snakemake.input.measurements}: "
                        f"{record['reason']}")
io.write_json(snakemake.output.report, record)
fig = report.fig_validation(res) if res is not None else report.fig_message(f"no validation: {record['reason']}")
io.write_figure(Path(snakemake.output.plots) / "validation.png", fig)
