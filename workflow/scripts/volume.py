"""Snakemake script: dynamic mask, DTMs, piles and volumes of the whole series; table, GeoJSON, NetCDF."""

import logging
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from stockvol import io, report
from stockvol.align import AlignResult, apply_shift_xy
from stockvol.grid import Grid, aoi_cells
from stockvol.qa import REVISION_COLUMNS, UNUSABLE, volume_revisions
from stockvol.volume import DateQA, date_summary, dsm_dataset, piles_geojson, results_dataset, series_from_config

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.volume")

grid = Grid.from_dict(io.read_json(snakemake.input.grid))
dates = [Path(p).stem for p in snakemake.input.aligned]
dsms = np.stack([io.read_raster(p)[0].astype(np.float32) for p in snakemake.input.aligned])
shifts = [AlignResult.from_dict(io.read_json(p)) for p in snakemake.input.shifts]
qa = [DateQA.from_dict(io.read_json(p)) for p in snakemake.input.qa]
aoi = aoi_cells(grid, io.read_aoi(snakemake.input.aoi))
# the NetCDF on a thread (its compression releases the GIL): the DSM cube while the series is measured,
# the measured cubes while the other outputs are written
writer = ThreadPoolExecutor(1)
dsm_nc = writer.submit(lambda: io.start_netcdf(snakemake.output.series, dsm_dataset(dsms, dates, grid)))
# each date's inter-pair std, moved like its DSM
pair_std = np.stack([apply_shift_xy(io.read_raster(p)[0], sh, grid.gsd_m)
                     for p, sh in zip(snakemake.input.pair_std, shifts)])
res = series_from_config(dsms, dates, grid, qa, shifts, dict(snakemake.params.volume), workers=snakemake.threads, aoi=aoi,
                         pair_std_m=pair_std)  # fmt: skip
bad = [r.date for r in res.rows if {"mostly_void", UNUSABLE} & set(r.flags)]
if snakemake.params.strict and bad:
    dsm_nc.result()
    io.discard_netcdf(snakemake.output.series)
    raise io.InputError(f"unusable date(s): {', '.join(bad)} (see results/qa/<date>.json)")
series_nc = writer.submit(lambda: (dsm_nc.result(),
                                   io.finish_netcdf(snakemake.output.series, results_dataset(res, grid))))
# revision log: the table of the previous run (kept outside Snakemake's outputs) against today's
previous = Path(snakemake.output.table).with_name(".volumes_previous.csv")
before = io.read_table_csv(previous, ("date", "volume_m3")) if previous.exists() else {"date": [], "volume_m3": []}
io.write_csv(snakemake.output.revisions, list(REVISION_COLUMNS),
             volume_revisions(dict(zip(before["date"], before["volume_m3"])), {r.date: r.volume_m3 for r in res.rows}))
io.write_volumes_csv(snakemake.output.table, res.rows)
io.write_volumes_csv(previous, res.rows)
for k, date in enumerate(dates):
    io.write_json(Path(snakemake.output.per_date) / f"{date}.json", date_summary(res, k))
io.write_raster(snakemake.output.mask, res.mask.mask.astype(np.uint8), grid, nodata=None)
io.write_figure(snakemake.output.mask_png, report.fig_mask(grid, res.mask.mask, res.mask.std_m, res.mask.threshold_m))
io.write_geojson(snakemake.output.piles, piles_geojson(res, grid))
series_nc.result()
writer.shutdown()
