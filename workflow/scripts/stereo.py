"""Snakemake script: the DSM of every selected stereo pair of one date, on the site grid.

Writes ``{pair}.tif`` and ``{pair}.json`` (its summary) per pair of ``results/pairs/{date}/pairs.json``
into the output folder; the pairs run on the job's threads (OpenCV and numpy release the GIL; OpenCV
itself on one thread each).  ``rpcset`` ``dsm``: the date's refined RPCs; ``dsm_noba``: the delivered
ones (the paper's Fig. 2d).
"""

import concurrent.futures
import logging
from pathlib import Path

import cv2
import numpy as np

from stockvol import io
from stockvol.grid import Grid
from stockvol.ground import GroundHeight
from stockvol.pairs import Scene, pair_polygon, roi_in_image
from stockvol.stereo import StereoParams, pair_dsm

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.stereo")

names = [p["name"] for p in io.read_json(snakemake.input.pairs)["pairs"]]
used = sorted({s for n in names for s in n.split("__")})
threads = max(int(snakemake.threads), 1)
with concurrent.futures.ThreadPoolExecutor(threads) as pool:  # GDAL decodes without the GIL
    # as float32 once per scene: every warp of its pairs would convert it again
    imgs = dict(zip(used, pool.map(lambda s: io.read_image(snakemake.params.images[s]).astype(np.float32), used)))
rpcs = {s: io.read_rpc(snakemake.params.rpcs[s]) for s in used}
grid = Grid.from_dict(io.read_json(snakemake.input.grid))
aoi = io.read_aoi(snakemake.input.aoi)
ground = GroundHeight.from_dict(io.read_json(snakemake.input.ground)).ground_alt_m
alts = (ground + snakemake.params.height_range_m[0], ground + snakemake.params.height_range_m[1])
params = StereoParams.from_config(snakemake.params.stereo)
refined = snakemake.wildcards.rpcset == "dsm"
out = Path(snakemake.output.dsms)
out.mkdir(parents=True, exist_ok=True)


def scenes_and_roi(name: str) -> tuple[Scene, Scene, tuple[float, float, float, float]]:
    sa, sb = (Scene(s, rpcs[s], imgs[s].shape[1], imgs[s].shape[0]) for s in name.split("__"))
    return sa, sb, roi_in_image(sa.rpc, pair_polygon(sa, sb, aoi.lonlat, ground), alts, sa.width, sa.height)


pairs = {name: scenes_and_roi(name) for name in names}


def one(name: str) -> None:
    sa, sb, roi = pairs[name]
    dsm, info = pair_dsm(imgs[sa.name], imgs[sb.name], sa.rpc, sb.rpc, roi, alts, grid, params, refined_rpcs=refined)
    io.write_raster(out / f"{name}.tif", dsm, grid)
    io.write_json(out / f"{name}.json", {"pair": name, "roi_a": list(roi), **info.to_dict()})
    log.info("%s: %d valid cells, %.1f s", name, info.n_valid_cells, info.seconds)


cv2.setNumThreads(1)  # the pairs are the parallelism: OpenCV's own threads would only compete with them
log.info("%d pairs on %d threads", len(names), threads)
# the largest regions of interest first: the last pairs to finish are short ones, and no thread idles long
by_size = sorted(names, key=lambda name: pairs[name][2][2] * pairs[name][2][3], reverse=True)
with concurrent.futures.ThreadPoolExecutor(threads) as pool:
    list(pool.map(one, by_size))
