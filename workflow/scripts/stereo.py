"""Snakemake script: the DSM of one stereo pair on the site grid (+ a JSON summary).

``rpcset`` ``dsm``: the date's refined RPCs; ``dsm_noba``: the delivered ones (the paper's Fig. 2d).
"""

import logging

from stockvol import io
from stockvol.grid import Grid
from stockvol.ground import GroundHeight
from stockvol.pairs import Scene, pair_polygon, roi_in_image
from stockvol.stereo import StereoParams, pair_dsm

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.stereo")

names = snakemake.wildcards.pair.split("__")
imgs = [io.read_image(p) for p in snakemake.input.images]
rpcs = [io.read_rpc(p) for p in snakemake.params.rpcs]
grid = Grid.from_dict(io.read_json(snakemake.input.grid))
aoi = io.read_aoi(snakemake.input.aoi)
ground = GroundHeight.from_dict(io.read_json(snakemake.input.ground)).ground_alt_m
alts = (ground + snakemake.params.height_range_m[0], ground + snakemake.params.height_range_m[1])
sa, sb = (Scene(n, r, i.shape[1], i.shape[0]) for n, r, i in zip(names, rpcs, imgs))
roi = roi_in_image(rpcs[0], pair_polygon(sa, sb, aoi.lonlat, ground), alts, sa.width, sa.height)
params = StereoParams.from_config(snakemake.params.stereo)
refined = snakemake.wildcards.rpcset == "dsm"
dsm, info = pair_dsm(imgs[0], imgs[1], rpcs[0], rpcs[1], roi, alts, grid, params, refined_rpcs=refined)
io.write_raster(snakemake.output.dsm, dsm, grid)
io.write_json(snakemake.output.info, {"pair": snakemake.wildcards.pair, "roi_a": list(roi), **info.to_dict()})
