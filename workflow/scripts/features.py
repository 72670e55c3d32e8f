"""Snakemake script: SIFT keypoints of each scene of one date inside the AOI footprint (paper 3.1).

The scenes run on the job's threads (OpenCV's SIFT and GDAL's reads release the GIL), one keypoints
file each in the date's folder.  A scene whose image or RPC cannot be read does not fail the job: an
empty keypoints file recording the reason is written (the tracks stage leaves the scene out) and the
error logged; the date's other scenes keep their keypoints.
"""

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import cv2

from stockvol import features, io
from stockvol.ground import GroundHeight
from stockvol.params import FeaturesParams, from_config

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.features")

out = Path(snakemake.output.features)
out.mkdir(parents=True, exist_ok=True)
aoi = io.read_aoi(snakemake.input.aoi)
alt_m = GroundHeight.from_dict(io.read_json(snakemake.input.ground)).ground_alt_m
params = from_config(FeaturesParams, snakemake.params.features)
workers = max(1, int(snakemake.threads))
if workers > 1:
    cv2.setNumThreads(1)  # one scene a thread: OpenCV's own threads would only compete for the same cores


def one(scene: str, image_path: str, rpc_path: str) -> None:
    """Keypoints of one scene to ``out/{scene}.npz``; an unreadable scene gets its failure recorded."""
    try:
        image = io.read_image(image_path)
        rpc = io.read_rpc(rpc_path)
    except io.InputError as exc:
        reason = str(exc) if image_path in str(exc) else f"{image_path}: {exc}"
        log.error("%s: scene left out of the tracks and the bundle adjustment: %s", scene, reason)
        io.write_failed_keypoints(out / f"{scene}.npz", reason)
        return
    kp = features.detect_in_aoi(image, rpc, aoi, alt_m, **asdict(params))
    log.info("%s: %d keypoints", image_path, len(kp))
    io.write_keypoints(out / f"{scene}.npz", kp)


with ThreadPoolExecutor(workers) as pool:
    for job in [pool.submit(one, s, *files) for s, files in snakemake.params.scenes.items()]:
        job.result()  # (an unexpected error fails the job, as in a single thread)
