"""Snakemake script: the site-wide UTM output grid from the AOI."""

import logging

from stockvol import io
from stockvol.grid import grid_for_aoi
from stockvol.params import GridParams, from_config

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.grid")

aoi = io.read_aoi(snakemake.input.aoi)
params = from_config(GridParams, snakemake.params.grid)
grid = grid_for_aoi(aoi.lonlat, params.gsd_m, params.margin_m)
log.info("site grid: EPSG:%d, %d x %d cells of %.2f m", grid.epsg, grid.width, grid.height, grid.gsd_m)
io.write_json(snakemake.output.grid, grid.to_dict())
