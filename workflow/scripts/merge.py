"""Snakemake script: merged DSM of one date (mean, count, std rasters, hole filling, summary).

On the job's threads: the pair DSMs are read (GDAL's decoding releases the GIL), merged by bands of rows
(the same bits on any number of threads) and the three rasters written at once.
"""

import logging
from concurrent.futures import ThreadPoolExecutor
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
with ThreadPoolExecutor(max(1, int(snakemake.threads))) as pool:
    dsms = [dsm for dsm, _ in pool.map(io.read_raster, dsm_paths)]
    flags = [tuple(io.read_json(p).get("flags", ())) for p in info_paths]
    merged, filled, info = date_dsm(dsms, flags, grid.gsd_m, MergeParams.from_config(snakemake.params.merge),
                                    pool=pool)  # fmt: skip
    nan = np.full(grid.shape, np.nan)
    rasters = [(snakemake.output.dsm, nan if filled is None else filled, np.nan),
               (snakemake.output.counts, np.zeros(grid.shape, np.uint8) if merged is None else
                np.minimum(merged.count, 255).astype(np.uint8), None),
               (snakemake.output.std, nan if merged is None else merged.std, np.nan)]  # fmt: skip
    list(pool.map(lambda r: io.write_raster(r[0], r[1], grid, nodata=r[2]), rasters))
out = info.to_dict()
out["pairs"] = [Path(p).stem for p in dsm_paths]
if not dsms and sel.get("flag"):
    out["flag"] = f"no stereo pair: {sel['flag']}"
io.write_json(snakemake.output.info, out)
