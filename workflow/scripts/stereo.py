"""Snakemake script: the DSM of one stereo pair on the site grid (+ a JSON summary)."""

import logging
from pathlib import Path

from stockvol import io
from stockvol.grid import Grid
from stockvol.pairs import Scene, pair_polygon, roi_in_image
from stockvol.stereo import SGBMParams, pair_dsm

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.stereo")

names = snakemake.wildcards.pair.split("__")
imgs = [io.read_image(p) for p in snakemake.input.images]
if "rpcs" in snakemake.input.keys():  # the no-BA variant: delivered RPCs
    rpcs = [io.read_rpc(p) for p in snakemake.input.rpcs]
else:
    rpcs = [io.read_rpc(Path(snakemake.input.rpc_dir) / f"{n}.rpc") for n in names]
grid = Grid.from_dict(io.read_json(snakemake.input.grid))
aoi = io.read_aoi(snakemake.input.aoi)
ground = float(aoi.ground_alt_m if aoi.ground_alt_m is not None else snakemake.params.ground_alt_m)
alts = (ground + snakemake.params.height_range_m[0], ground + snakemake.params.height_range_m[1])
sa, sb = (Scene(n, r, i.shape[1], i.shape[0]) for n, r, i in zip(names, rpcs, imgs))
roi = roi_in_image(rpcs[0], pair_polygon(sa, sb, aoi.lonlat, ground), alts, sa.width, sa.height)
cfg = snakemake.params.stereo
params = SGBMParams(block_size=cfg.get("block_size", 5), lr_max_diff_px=cfg.get("lr_max_diff_px", 1.0))
dsm, info = pair_dsm(imgs[0], imgs[1], rpcs[0], rpcs[1], roi, alts, grid, params,
                     tile_size_px=cfg.get("tile_size_px", 1200), min_valid_fraction=cfg.get("min_valid_share", 0.02))
io.write_raster(snakemake.output.dsm, dsm, grid)
io.write_json(snakemake.output.info, {"pair": snakemake.wildcards.pair, "roi_a": list(roi), **info.to_dict()})
