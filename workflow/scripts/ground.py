"""Snakemake script: the ground height one date's stages use, and where it came from.

The AOI's property ``ground_alt_m`` wins, then the config's; with neither, it is estimated from the
date's delivered scenes (:func:`stockvol.ground_pass.ground_from_scenes`).  Unreadable scenes are left
out here (the inventory says why).  No tie point in the AOI: the job fails naming the date and the AOI.
"""

import logging
from dataclasses import asdict
from pathlib import Path

from stockvol import io
from stockvol.ground import given_ground
from stockvol.ground_pass import ground_from_scenes
from stockvol.params import BundleParams, GroundParams, MatchingParams, from_config
from stockvol.scenes import list_candidates

logging.basicConfig(filename=snakemake.log[0], level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
log = logging.getLogger("stockvol.workflow.ground")

aoi = io.read_aoi(snakemake.input.aoi)
date = snakemake.wildcards.date
ground = given_ground(aoi, snakemake.params.ground_alt_m)
if ground is None:
    images, rpcs, names = [], [], []
    listing = list_candidates(snakemake.params.site_dir)
    for c in listing.dates.get(date, ()):
        try:
            image, rpc = io.read_image(c.image), io.read_rpc(c.rpc or c.image)
        except io.InputError as exc:
            log.info("%s: left out of the ground estimate (%s)", c.image, exc)
            continue
        images.append(image)
        rpcs.append(rpc)
        names.append(c.scene_id)
    m = from_config(MatchingParams, snakemake.params.matching)
    ground = ground_from_scenes(
        images, rpcs, names, aoi, str(Path(snakemake.params.site_dir) / date),
        **asdict(from_config(GroundParams, snakemake.params.ground)), ratio=m.ratio, ransac_px=m.ransac_px,
        min_convergence_deg=m.min_convergence_deg, bundle=from_config(BundleParams, snakemake.params.bundle),
        seed=snakemake.params.seed,
    )  # fmt: skip
log.info("%s: ground height %.2f m above the WGS84 ellipsoid, from %s", date, ground.ground_alt_m, ground.source)
io.write_json(snakemake.output.ground, {"date": date, **ground.to_dict()})
