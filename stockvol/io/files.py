"""Files of every stage: JSON, GeoTIFF rasters and scene images, RPCs, text, CSV, YAML, GeoJSON, PNG.

GeoTIFFs are written float32 (or the array's dtype), deflate-compressed, internally tiled
(256 x 256, the cloud-optimised layout), with CRS and nodata, so QGIS opens them as they are.
Every write is atomic (a temporary file renamed).
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio.crs import CRS

from stockvol._typing import NDArrayf
from stockvol.errors import InputError
from stockvol.grid import Grid
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)


def ensure_parent(path: str | Path) -> Path:
    """Create the parent folder of ``path``; clear error when it is read-only or full."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{path.parent}: cannot create output folder ({exc.strerror})") from exc
    if not os.access(path.parent, os.W_OK):
        raise PermissionError(f"{path.parent}: output folder is not writable")
    return path


def _atomic_replace(tmp: Path, path: Path) -> None:
    os.replace(tmp, path)


def json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (also numpy scalars and arrays) replaced by ``None``.

    >>> json_safe({"a": float("nan"), "b": [1.0, np.float32("inf")], "c": (2,)})
    {'a': None, 'b': [1.0, None], 'c': [2]}
    """
    if type(obj) is float:  # the bulk of a GeoJSON's coordinates: first, and by math (not a numpy call per number)
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_json(path: str | Path, obj: Any) -> None:
    """Write JSON atomically (write to a temporary file, then rename), sorted keys, indented.

    NaN and infinities are written as ``null`` (bare ``NaN`` is not JSON).
    """
    path = ensure_parent(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(json_safe(obj), f, indent=2, sort_keys=True, default=_json_default, allow_nan=False)
            f.write("\n")
        _atomic_replace(Path(tmp), path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OSError(f"{path}: cannot write ({exc.strerror})") from exc


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def read_text(path: str | Path) -> str:
    """A text file's content; :class:`InputError` naming the file when it is missing."""
    try:
        return Path(path).read_text()
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc


def read_json(path: str | Path) -> Any:
    """Read JSON; :class:`InputError` naming the file when it is missing or malformed."""
    text = read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from exc


def write_raster(
    path: str | Path, array: NDArrayf, grid: Grid, nodata: float | None = np.nan, tags: dict[str, Any] | None = None
) -> None:
    """Write a single-band GeoTIFF on ``grid`` (tiled, deflate, CRS, nodata), atomically.

    DEFLATE, which every GIS reads, at zlib level 1: a skysat pair DSM (1721 x 1121 cells) is written in
    0.057 s instead of level 6's 0.113 s, 2 % larger (2.97 against 2.91 MB), the same values.
    """
    path = ensure_parent(path)
    array = np.asarray(array)
    if array.shape != grid.shape:
        raise ValueError(f"{path}: array shape {array.shape} does not match grid {grid.shape}")
    dtype = np.float32 if array.dtype.kind == "f" else array.dtype
    profile = {
        "driver": "GTiff", "dtype": dtype, "width": grid.width, "height": grid.height, "count": 1,
        "crs": CRS.from_epsg(grid.epsg), "transform": grid.transform, "nodata": nodata,
        "compress": "deflate", "zlevel": 1, "predictor": 3 if dtype == np.float32 else 2,
        "tiled": grid.width >= 256 and grid.height >= 256, "blockxsize": 256, "blockysize": 256,
    }  # fmt: skip
    if not profile["tiled"]:
        del profile["blockxsize"], profile["blockysize"]
    tmp = path.with_name(f".tmp_{path.name}")
    with rasterio.open(tmp, "w", **profile) as dst:
        dst.write(array.astype(dtype), 1)
        if tags:
            dst.update_tags(**{k: str(v) for k, v in tags.items()})
    _atomic_replace(tmp, path)


def read_raster(path: str | Path) -> tuple[NDArrayf, Grid]:
    """Read band 1 of a north-up UTM GeoTIFF as float64 with NaN for nodata, and its grid."""
    path = Path(path)
    try:
        with rasterio.open(path) as ds:
            arr = ds.read(1).astype(np.float64)
            if ds.nodata is not None and not np.isnan(ds.nodata):
                arr[arr == ds.nodata] = np.nan
            t = ds.transform
            epsg = ds.crs.to_epsg() if ds.crs is not None else 0
            grid = Grid(int(epsg or 0), float(t.c), float(t.f), float(t.a), ds.width, ds.height)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"{path}: cannot read raster ({exc})") from exc
    return arr, grid


def read_image(path: str | Path) -> NDArrayf:
    """Read a scene's band 1 (uint16 DN) fully; :class:`InputError` if unreadable or truncated.

    L1B scenes carry no geotransform (only RPCs); rasterio's NotGeoreferencedWarning is expected
    and silenced here, locally.
    """
    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                return ds.read(1)
    except (rasterio.errors.RasterioIOError, rasterio.errors.RasterioError) as exc:
        raise InputError(f"{path}: unreadable or truncated image ({exc})") from exc


def read_rpc(path: str | Path) -> RPCModel:
    """Read an RPC (GeoTIFF tags, ``.rpc``/``_RPC.TXT``, ``.RPB``)."""
    return RPCModel.from_file(path)


def write_rpc(path: str | Path, rpc: RPCModel) -> None:
    """Write an RPC as ``.rpc`` key: value text, atomically."""
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    rpc.to_file(tmp)
    _atomic_replace(tmp, path)


def write_image_uint16(path: str | Path, image: np.ndarray) -> None:
    """Write a scene image as a plain (non-georeferenced) uint16 GeoTIFF, deflate, atomically.

    Like a Planet ``basic`` product: no CRS, no transform, no RPC tags (the RPC is a sidecar).
    """
    path = ensure_parent(path)
    image = np.asarray(image)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise ValueError(f"{path}: expected a 2-D uint16 image, got {image.dtype} {image.shape}")
    tmp = path.with_name(f".tmp_{path.name}")
    profile = {"driver": "GTiff", "dtype": "uint16", "width": image.shape[1], "height": image.shape[0],
               "count": 1, "compress": "deflate", "predictor": 2}  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(tmp, "w", **profile) as dst:
            dst.write(image, 1)
    _atomic_replace(tmp, path)


def write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically."""
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_text(text)
    _atomic_replace(tmp, path)


def write_csv(path: str | Path, header: list[str], rows: list[list[Any]]) -> None:
    """Write a small CSV (comma-separated, ``repr``-precision floats) atomically."""

    def fmt(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return repr(round(float(v), 6))
        return str(v)

    lines = [",".join(header)] + [",".join(fmt(v) for v in row) for row in rows]
    write_text(path, "\n".join(lines) + "\n")


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file; :class:`InputError` naming the file when missing or malformed."""
    import yaml

    text = read_text(path)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: malformed YAML ({exc})") from exc


def write_geojson(path: str | Path, collection: dict[str, Any]) -> None:
    """Write a GeoJSON FeatureCollection atomically (RFC 7946: lon/lat WGS84, no ``crs`` member).

    NaN and infinities are written as ``null``, as by :func:`write_json`.
    """
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_text(json.dumps(json_safe(collection), default=_json_default, allow_nan=False) + "\n")
    _atomic_replace(tmp, path)


def write_figure(path: str | Path, fig: Any, dpi: int = 110) -> None:
    """Save a matplotlib Figure as PNG atomically."""
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    fig.savefig(tmp, dpi=dpi, format="png")
    _atomic_replace(tmp, path)
