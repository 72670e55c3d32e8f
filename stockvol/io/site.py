"""The site's inputs: the date folders, the scene images' headers, the AOI and the scenes' metadata."""

from __future__ import annotations

import logging
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio

from stockvol._typing import NDArrayf
from stockvol.aoi import AOI
from stockvol.errors import InputError
from stockvol.io.files import read_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImageInfo:
    """What :func:`probe_scene_image` learnt from a scene GeoTIFF.

    :ivar width: columns, pixels.
    :ivar height: rows, pixels.
    :ivar count: number of bands.
    :ivar dtype: numpy dtype name of band 1.
    :ivar has_rpc_tags: whether the GeoTIFF carries RPC metadata.
    """

    width: int
    height: int
    count: int
    dtype: str
    has_rpc_tags: bool


def probe_scene_image(path: str | Path) -> ImageInfo:
    """Open a scene GeoTIFF and decode **all** pixels of band 1 (detects truncated files).

    :raises InputError: naming the file when it cannot be opened or its pixels cannot be read.
    """
    path = Path(path)
    errors = (rasterio.errors.RasterioIOError, rasterio.errors.RasterioError)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        try:
            ds = rasterio.open(path)
        except errors as exc:
            raise InputError(f"{path}: unreadable or truncated TIFF: cannot open it ({exc})") from exc
        with ds:
            info = ImageInfo(int(ds.width), int(ds.height), int(ds.count), str(ds.dtypes[0]), bool(ds.tags(ns="RPC")))
            try:
                ds.read(1)
            except errors as exc:
                raise InputError(f"{path}: unreadable or truncated TIFF: its pixel data cannot be decoded "
                                 f"({exc})") from exc
    return info


def _aoi_polygons(geom: Any, path: Path) -> list[tuple[NDArrayf, ...]]:
    if not isinstance(geom, dict) or "type" not in geom:
        raise InputError(f"{path}: not a GeoJSON geometry")
    kind = geom["type"]
    coords = geom.get("coordinates")
    try:
        if kind == "Polygon":
            return [tuple(np.asarray(r, dtype=np.float64)[:, :2] for r in coords)]
        if kind == "MultiPolygon":
            return [tuple(np.asarray(r, dtype=np.float64)[:, :2] for r in poly) for poly in coords]
    except (TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: malformed {kind} coordinates ({exc})") from exc
    if kind == "GeometryCollection":
        return [p for g in geom.get("geometries", []) for p in _aoi_polygons(g, path)]
    raise InputError(f"{path}: AOI geometry must be a Polygon or MultiPolygon, got {kind}")


def read_aoi(path: str | Path) -> AOI:
    """Read an AOI GeoJSON (Feature, FeatureCollection or bare Polygon/MultiPolygon) in lon/lat.

    A ``ground_alt_m`` property (metres above the WGS84 ellipsoid) on the (first) feature that
    has one is kept as :attr:`AOI.ground_alt_m`.

    :raises InputError: naming the file and the reason (missing, malformed, no polygon).
    """
    path = Path(path)
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise InputError(f"{path}: not a GeoJSON object")
    features = doc.get("features") if doc.get("type") == "FeatureCollection" else [doc]
    polygons: list[tuple[NDArrayf, ...]] = []
    ground_alt_m: float | None = None
    for feat in features or []:
        geom = feat.get("geometry") if isinstance(feat, dict) and feat.get("type") == "Feature" else feat
        polygons.extend(_aoi_polygons(geom, path))
        props = (feat.get("properties") or {}) if isinstance(feat, dict) else {}
        if ground_alt_m is None and isinstance(props, dict) and props.get("ground_alt_m") is not None:
            try:
                ground_alt_m = float(props["ground_alt_m"])
            except (TypeError, ValueError) as exc:
                raise InputError(f"{path}: property ground_alt_m is not a number") from exc
    if not polygons:
        raise InputError(f"{path}: no Polygon or MultiPolygon in the AOI")
    try:
        return AOI(tuple(polygons), ground_alt_m, source=str(path))
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def list_site_dir(site_dir: str | Path) -> dict[str, tuple[str, ...]]:
    """Sub-folders of a site folder and the file names in each (sorted; no TIFF is opened).

    :returns: folder name -> sorted names of the regular files directly inside it.
    :raises InputError: when ``site_dir`` is not a readable folder.
    """
    site_dir = Path(site_dir)
    try:
        folders = sorted(e.name for e in os.scandir(site_dir) if e.is_dir())
        return {name: tuple(sorted(e.name for e in os.scandir(site_dir / name) if e.is_file())) for name in folders}
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise InputError(f"{site_dir}: site folder not found") from exc
    except PermissionError as exc:
        raise InputError(f"{site_dir}: site folder not readable ({exc.strerror})") from exc


def read_acquired(path: str | Path) -> str:
    """The ``acquired`` time (ISO-8601 string) of a Planet metadata JSON (top level or ``properties``).

    :raises InputError: naming the file when it is malformed or has no ``acquired`` key.
    """
    doc = read_json(path)
    if isinstance(doc, dict):
        for where in (doc, doc.get("properties")):
            if isinstance(where, dict) and isinstance(where.get("acquired"), str):
                return str(where["acquired"])
    raise InputError(f"{path}: no 'acquired' time in the metadata JSON")
