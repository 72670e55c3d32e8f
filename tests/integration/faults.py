"""Faults made on copies of a simulated site (issue #14's table): each helper breaks one part."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import rasterio

SUFFIXES = ("_RPC.TXT", "_metadata.json", ".tif")


def site_dates(site: Path) -> list[str]:
    return sorted(p.name for p in site.iterdir() if re.fullmatch(r"\d{4}-\d{2}-\d{2}", p.name))


def scenes(site: Path, date: str) -> list[Path]:
    """The scene GeoTIFFs of a date, in file-name order."""
    return sorted((site / date).glob("*.tif"))


def scene_files(tif: Path) -> list[Path]:
    """A scene's GeoTIFF and its sidecars (RPC, metadata)."""
    stem = tif.stem
    return [p for p in tif.parent.iterdir() if p.name.startswith(stem)]


def copy_date(site: Path, src: str, dst: str) -> Path:
    """A new acquisition date made from an existing one (file names and metadata re-dated)."""
    d_src, d_dst = src.replace("-", ""), dst.replace("-", "")
    (site / dst).mkdir()
    for f in (site / src).iterdir():
        target = site / dst / f.name.replace(d_src, d_dst)
        if f.suffix == ".json":
            target.write_text(f.read_text().replace(src, dst))
        else:
            shutil.copy2(f, target)
    return site / dst


def remove_scene(tif: Path) -> None:
    for f in scene_files(tif):
        f.unlink()


def truncate(tif: Path) -> None:
    tif.write_bytes(tif.read_bytes()[: tif.stat().st_size // 2])


def rpc_of(tif: Path) -> Path:
    return tif.with_name(tif.stem + "_RPC.TXT")


def drop_rpc_line(tif: Path, key: str = "LINE_NUM_COEFF_7") -> None:
    rpc = rpc_of(tif)
    rpc.write_text("".join(line for line in rpc.read_text().splitlines(True) if not line.startswith(key + ":")))


def nan_rpc_coefficient(tif: Path, key: str = "SAMP_DEN_COEFF_3") -> None:
    rpc = rpc_of(tif)
    rpc.write_text(re.sub(rf"^{key}: .*$", f"{key}: nan", rpc.read_text(), flags=re.M))


def blacken(tif: Path) -> None:
    """The scene's pixels all 0 (uint16), same size and metadata."""
    with rasterio.open(tif, "r+") as ds:
        ds.write(np.zeros((ds.height, ds.width), np.uint16), 1)


def rename_scenes(site: Path, prefix: str = "yard", reverse: bool = True) -> dict[str, str]:
    """Rename every scene's files (GeoTIFF, RPC, metadata) ``<stem><suffix>`` -> ``<prefix>_<k><suffix>``.

    ``k`` counts the scenes of each date in file-name order (``reverse``: against it), so the new
    names carry no acquisition time and may sort the other way round.
    :returns: old stem -> new id.
    """
    mapping = {}
    for date in site_dates(site):
        tifs = scenes(site, date)
        for k, tif in enumerate(tifs):
            new = mapping[tif.stem] = f"{prefix}_{len(tifs) - k if reverse else k + 1}"
            for f in scene_files(tif):
                f.rename(f.with_name(new + f.name[len(tif.stem):]))
    return mapping


def strip_metadata(site: Path) -> None:
    """Delete every metadata JSON (the acquisition times then tie at the folder date)."""
    for f in site.glob("*/*_metadata.json"):
        f.unlink()


def move_aoi_away(site: Path, dlon_deg: float = 0.5) -> None:
    """Shift the AOI polygon ~50 km east: no scene covers it."""
    aoi = json.loads((site / "aoi.geojson").read_text())
    for feat in aoi["features"]:
        feat["geometry"]["coordinates"] = [[[x + dlon_deg, y] for x, y in ring]
                                           for ring in feat["geometry"]["coordinates"]]  # fmt: skip
    (site / "aoi.geojson").write_text(json.dumps(aoi))
