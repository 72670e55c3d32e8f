"""Snakemake script: merged DSM of one date (mean, count, std rasters, hole filling, summary)."""

import logging
from pathlib import Path

import numpy as np

from stockvol import io
from stockvol.dsm import MergeParams, date_dsm
from stockvol.grid import Grid

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.merge")

grid = Grid.from_dict(io.read_json(snakemake.input.grid))
sel = io.read_json(snakemake.input.pairs)
folder = Path(snakemake.input.dsms)  # the stereo job's: one {pair}.tif and {pair}.json per selected pair
dsm_paths = [folder / f"{p['name']}.tif" for p in sel["pairs"]]
info_paths = [folder / f"{p['name']}.json" for p in sel["pairs"]]
dsms = [io.read_raster(p)[0] for p in dsm_paths]
flags = [tuple(io.read_json(p).get("flags", ())) for p in info_paths]
merged, filled, info = date_dsm(dsms, flags, grid.gsd_m, MergeParams.from_config(snakemake.params.merge))
nan = np.full(grid.shape, np.nan)
io.write_raster(snakemake.output.dsm, nan if filled is None else filled, grid)
io.write_raster(snakemake.output.counts, np.zeros(grid.shape, np.uint8) if merged is None else
                np.minimum(merged.count, 255).astype(np.uint8), grid, nodata=None)
io.write_raster(snakemake.output.std, nan if merged is None else merged.std, grid)
out = info.to_dict()
out["pairs"] = [Path(p).stem for p in dsm_paths]
if not dsms and sel.get("flag"):
    out["flag"] = f"no stereo pair: {sel['flag']}"
io.write_json(snakemake.output.info, out)
