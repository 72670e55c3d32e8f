"""Snakemake script: SIFT keypoints of one scene inside the AOI footprint (paper 3.1).

A scene whose image or RPC cannot be read does not fail the job: an empty keypoints file
recording the reason is written (the tracks stage leaves the scene out) and the error logged.
"""

import logging

from dataclasses import asdict

from stockvol import features, io
from stockvol.ground import GroundHeight
from stockvol.params import FeaturesParams, from_config

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.features")

try:
    image = io.read_image(snakemake.input.image)
    rpc = io.read_rpc(snakemake.input.rpc)
except io.InputError as exc:
    reason = str(exc) if str(snakemake.input.image) in str(exc) else f"{snakemake.input.image}: {exc}"
    log.error("scene left out of the tracks and the bundle adjustment: %s", reason)
    io.write_failed_keypoints(snakemake.output.features, reason)
else:
    aoi = io.read_aoi(snakemake.input.aoi)
    alt_m = GroundHeight.from_dict(io.read_json(snakemake.input.ground)).ground_alt_m
    params = from_config(FeaturesParams, snakemake.params.features)
    kp = features.detect_in_aoi(image, rpc, aoi, alt_m, **asdict(params))
    log.info("%s: %d keypoints", snakemake.input.image, len(kp))
    io.write_keypoints(snakemake.output.features, kp)
