# Config validation, wildcard constraints and the named input functions of every rule.
import os
from pathlib import Path

from snakemake.utils import validate

from stockvol import io
from stockvol.scenes import list_candidates, valid_scene_id


if not config.get("site_dir"):
    raise io.InputError("config: site_dir is not set: give the site folder with --config site_dir=DIR "
                        "(or a --configfile that sets it); `stockvol demo` sets it for the demo sites")
validate(config, schema="../workflow/schemas/config.schema.yaml")

SITE = Path(config["site_dir"])
AOI = config["aoi"] or str(SITE / "aoi.geojson")
MEASUREMENTS = config["measurements"] or (
    str(SITE / "measurements.csv") if (SITE / "measurements.csv").exists() else ""
)
# the site-wide inputs are checked before anything runs: a bad row stops here, naming file and row
_AOI = io.read_aoi(AOI)
if MEASUREMENTS:
    io.read_measurements_csv(MEASUREMENTS)
LISTING = list_candidates(SITE)
DATES = sorted(LISTING.dates)
# scenes whose id cannot be a file-name wildcard are excluded by the inventory (with the reason)
SCENES = {d: {c.scene_id: c for c in LISTING.dates[d] if valid_scene_id(c.scene_id)} for d in DATES}


# the ground height above the WGS84 ellipsoid (the AOI's property, else the config's, else the tie
# points') is decided per date by the rule ground (results/ground/{date}.json), never a silent 0
REFERENCE_DATE = config["align"]["reference_date"]
if REFERENCE_DATE and REFERENCE_DATE not in DATES:
    raise io.InputError(f"align.reference_date {REFERENCE_DATE}: not a date of {SITE} ({', '.join(DATES)})")


wildcard_constraints:
    date=r"\d{4}-\d{2}-\d{2}",
    scene=r"[A-Za-z0-9][A-Za-z0-9_.\-]*?",
    pair=r"[A-Za-z0-9][A-Za-z0-9_.\-]*__[A-Za-z0-9][A-Za-z0-9_.\-]*",
    rpcset=r"dsm|dsm_noba",


def get_final_output():
    out = ["results/volumes.csv", "results/provenance/provenance.json", "results/plots/volume_series.png"]
    if MEASUREMENTS:
        out.append("results/validation/validation.json")
    return out


def get_site_dir(wildcards):
    return str(SITE)


def get_date_images(wildcards):
    return LISTING.images(wildcards.date)


def get_date_rpcs(wildcards):
    return [str(c.rpc or c.image) for c in SCENES[wildcards.date].values()]


def get_ground_scenes(wildcards):
    """The date's images and RPCs when its ground height is estimated from them; none when the AOI or the
    config gives it (a replaced scene then leaves the date's ground height alone)."""
    if _AOI.ground_alt_m is not None or config["ground_alt_m"] is not None:
        return []
    return get_date_images(wildcards) + get_date_rpcs(wildcards)


def get_listing_problems(wildcards):
    """Folders and files of the site that were skipped, and why (for results/site/listing.json)."""
    return [p.to_dict() for p in LISTING.problems]


def get_date_scene_files(wildcards):
    """``scene id -> [image file, RPC file]`` of the date's candidate scenes (the features read them)."""
    return {s: [str(c.image), str(c.rpc or c.image)] for s, c in SCENES[wildcards.date].items()}


def list_date_scenes(wildcards):
    """The date's candidate scene ids, in the listing's order (the tracks read their keypoints in it)."""
    return list(SCENES[wildcards.date])


def get_date_image_files(wildcards):
    """``scene id -> image file`` of the date's valid scenes (the stereo reads those of its pairs)."""
    return {s: str(c.image) for s, c in SCENES[wildcards.date].items()}


def get_date_rpc_files(wildcards):
    """``scene id -> RPC file`` of the date's stereo: refined (``rpcset`` dsm) or delivered (dsm_noba)."""
    if wildcards.rpcset == "dsm":
        return {s: f"results/bundle/{wildcards.date}/rpc/{s}.rpc" for s in SCENES[wildcards.date]}
    return {s: str(c.rpc or c.image) for s, c in SCENES[wildcards.date].items()}


def get_date_rpc_inputs(wildcards):
    """What the date's stereo RPCs come from: the bundle's RPC folder (dsm), or the delivered files (dsm_noba)."""
    if wildcards.rpcset == "dsm":
        return [f"results/bundle/{wildcards.date}/rpc"]
    return list(get_date_rpc_files(wildcards).values())


def _reference_candidates(date):
    """The dates the alignment reference of ``date`` is chosen from: the configured one, else every
    date up to ``date`` (its first usable one); a date added later leaves earlier alignments alone."""
    if REFERENCE_DATE:
        return sorted({REFERENCE_DATE, date})
    return [d for d in DATES if d <= date]


def get_reference_qa(wildcards):
    return [f"results/qa/{d}.json" for d in _reference_candidates(wildcards.date)]


def get_reference_dsms(wildcards):
    return [f"results/dsm_merged/{d}.tif" for d in _reference_candidates(wildcards.date)]


def get_all_aligned(wildcards):
    return [f"results/aligned/{d}.tif" for d in DATES]


def get_all_qa(wildcards):
    return [f"results/qa/{d}.json" for d in DATES]


def get_site_inputs(wildcards):
    """Every input file of the site (for the provenance checksums)."""
    files = [AOI] + ([MEASUREMENTS] if MEASUREMENTS else [])
    for d in DATES:
        files += LISTING.input_files(d)  # also the scenes the inventory excludes
    return files


def get_all_shifts(wildcards):
    return [f"results/aligned/{d}.json" for d in DATES]


def get_all_pair_std(wildcards):
    return [f"results/dsm_merged/{d}_std.tif" for d in DATES]


def get_noba_info(wildcards):
    """The no-bundle-adjustment merged DSM info (the paper's Fig. 2d), when configured."""
    if config["noba_std"]:
        return [f"results/dsm_noba_merged/{wildcards.date}.json"]
    return []
