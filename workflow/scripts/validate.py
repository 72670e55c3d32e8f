"""Snakemake script: fit the on-site stock weights on the volumes (S = a V + b) and plot the paper's Fig. 4."""

import logging
from pathlib import Path

from stockvol import io, report
from stockvol.validate import fit_density

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.validate")

v_dates, volumes, _ = io.read_volumes_csv(snakemake.input.table)
s_dates, tonnes = io.read_measurements_csv(snakemake.input.measurements)
cfg = snakemake.params.validate
res = fit_density(v_dates, volumes, s_dates, tonnes, train_share=float(cfg.get("train_share", 0.85)),
                  split=cfg.get("split", "chronological"), seed=int(snakemake.params.seed),
                  step_days=float(cfg.get("step_days", 1.0)), sampling=cfg.get("sampling", "measurements"))
io.write_json(snakemake.output.report, res.to_dict())
plots = Path(snakemake.output.plots)
io.write_figure(plots / "validation.png", report.fig_validation(res))
