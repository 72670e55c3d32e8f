"""Snakemake script: V(t) and, per date, the DSM / height-std / nDSM maps."""

import logging
from pathlib import Path

from stockvol import io, report
from stockvol.grid import Grid

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.plots")

ds = io.read_netcdf(snakemake.input.series)
dates, _, flags = io.read_volumes_csv(snakemake.input.table)
fig = report.fig_volume_series(dates, ds["volume_m3"].values, ds["uncertainty_m3"].values,
                               ds["volume_strict_m3"].values, flags or None)
io.write_figure(snakemake.output.series_png, fig)
skipped = [f"{p['path']}: {p['reason']}" for p in io.read_json(snakemake.input.listing)["skipped"]]
io.write_text(snakemake.output.qa_html, report.qa_table_html(io.read_table_csv(snakemake.input.table, ("date",)),
                                                             notes=skipped))
x, y = ds["x"].values, ds["y"].values
gsd = float(x[1] - x[0]) if x.size > 1 else 1.0
grid = Grid(int(ds.rio.crs.to_epsg()), float(x[0] - gsd / 2), float(y[0] + gsd / 2), gsd, x.size, y.size)
for k, date in enumerate(dates):
    fig = report.fig_maps(grid, ds["dsm"].values[k], ds["height_std"].values, ds["ndsm"].values[k], date)
    io.write_figure(Path(snakemake.output.maps) / f"{date}.png", fig)
