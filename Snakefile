# stockvol: stockpile volumes from SkySat time series (Marí et al. 2021).
# Thin top level: config validation and helpers in rules/common.smk, one .smk per stage.
import os

from snakemake.utils import min_version

min_version("8.20")


configfile: os.path.join(workflow.basedir, "config", "config.yaml")


include: "rules/common.smk"
include: "rules/ground.smk"
include: "rules/scenes.smk"
include: "rules/tracks.smk"
include: "rules/bundle.smk"
include: "rules/stereo.smk"
include: "rules/merge.smk"
include: "rules/align.smk"
include: "rules/volume.smk"


rule all:
    input:
        get_final_output(),
