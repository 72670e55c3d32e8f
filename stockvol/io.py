"""All file I/O of stockvol: rasters, JSON, RPCs.  Stage modules never touch files.

GeoTIFFs are written float32 (or the array's dtype), deflate-compressed, internally tiled
(256 x 256, the cloud-optimised layout), with CRS and nodata, so QGIS opens them as they are.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio.crs import CRS

from stockvol._typing import NDArrayf
from stockvol.errors import InputError
from stockvol.grid import Grid
from stockvol.aoi import AOI
from stockvol.rpc import RPCModel

log = logging.getLogger(__name__)


# InputError (stockvol.errors) is re-exported here: ``io.InputError`` is the one error class for bad inputs.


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
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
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


def read_json(path: str | Path) -> Any:
    """Read JSON; :class:`InputError` naming the file when it is missing or malformed."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from exc


def write_raster(
    path: str | Path, array: NDArrayf, grid: Grid, nodata: float | None = np.nan, tags: dict[str, Any] | None = None
) -> None:
    """Write a single-band GeoTIFF on ``grid`` (tiled, deflate, CRS, nodata), atomically."""
    path = ensure_parent(path)
    array = np.asarray(array)
    if array.shape != grid.shape:
        raise ValueError(f"{path}: array shape {array.shape} does not match grid {grid.shape}")
    dtype = np.float32 if array.dtype.kind == "f" else array.dtype
    profile = {
        "driver": "GTiff", "dtype": dtype, "width": grid.width, "height": grid.height, "count": 1,
        "crs": CRS.from_epsg(grid.epsg), "transform": grid.transform, "nodata": nodata,
        "compress": "deflate", "predictor": 3 if dtype == np.float32 else 2,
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


# --- scene ingestion ---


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
                raise InputError(f"{path}: unreadable or truncated TIFF: its pixel data cannot be decoded ({exc})") from exc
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


# --- features, tracks and bundle adjustment ---


def _write_npz(path: str | Path, arrays: dict[str, Any]) -> None:
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        _atomic_replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OSError(f"{path}: cannot write ({exc.strerror})") from exc


def _read_npz(path: str | Path, keys: tuple[str, ...]) -> dict[str, NDArrayf]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise InputError(f"{path}: missing arrays {', '.join(missing)}")
            return {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from exc


def write_keypoints(path: str | Path, kp: Any) -> None:
    """Write :class:`stockvol.features.Keypoints` as ``.npz`` (descriptors as uint8 when lossless)."""
    desc = np.asarray(kp.descriptors)
    if desc.size and np.all(desc == np.round(desc)) and desc.min() >= 0 and desc.max() <= 255:
        desc = desc.astype(np.uint8)
    _write_npz(path, {
        "xy_colrow": kp.xy_colrow, "descriptors": desc, "response": kp.response, "size_px": kp.size_px,
        "angle_deg": kp.angle_deg, "image_shape": np.asarray(kp.image_shape, dtype=np.int64),
    })  # fmt: skip


def read_keypoints(path: str | Path) -> Any:
    """Read :class:`stockvol.features.Keypoints` written by :func:`write_keypoints`."""
    from stockvol.features import Keypoints

    z = _read_npz(path, ("xy_colrow", "descriptors", "response", "size_px", "angle_deg", "image_shape"))
    xy = np.asarray(z["xy_colrow"], dtype=np.float64).reshape(-1, 2)
    desc = np.asarray(z["descriptors"], dtype=np.float32).reshape(-1, 128)
    if len(xy) != len(desc):
        raise InputError(f"{path}: {len(xy)} keypoints but {len(desc)} descriptors")
    shape = tuple(int(v) for v in z["image_shape"])
    return Keypoints(xy, desc, z["response"], z["size_px"], z["angle_deg"], shape)  # type: ignore[arg-type]


_TRACK_KEYS = ("track_id", "image_index", "keypoint_index", "col", "row", "xyz_ecef", "n_images")


def write_tracks(path: str | Path, tracks: Any) -> None:
    """Write :class:`stockvol.tracks.Tracks` as ``.npz``."""
    _write_npz(path, {
        "track_id": tracks.track_id, "image_index": tracks.image_index, "keypoint_index": tracks.keypoint_index,
        "col": tracks.col, "row": tracks.row, "xyz_ecef": tracks.xyz_ecef, "n_images": np.int64(tracks.n_images),
        "scene_ids": np.asarray(tracks.scene_ids, dtype=str),
        "image_shapes": np.asarray(tracks.image_shapes, dtype=np.int64).reshape(-1, 2),
    })  # fmt: skip


def read_tracks(path: str | Path) -> Any:
    """Read :class:`stockvol.tracks.Tracks` written by :func:`write_tracks`."""
    from stockvol.tracks import Tracks

    z = _read_npz(path, _TRACK_KEYS)
    n_obs = z["track_id"].size
    if any(z[k].size != n_obs for k in ("image_index", "keypoint_index", "col", "row")):
        raise InputError(f"{path}: observation arrays have different lengths")
    xyz = np.asarray(z["xyz_ecef"], dtype=np.float64).reshape(-1, 3)
    if n_obs and int(z["track_id"].max()) >= len(xyz):
        raise InputError(f"{path}: track ids exceed the {len(xyz)} tie points")
    ids = tuple(str(s) for s in z.get("scene_ids", np.zeros(0, dtype=str)))
    shapes = tuple((int(a), int(b)) for a, b in z.get("image_shapes", np.zeros((0, 2), dtype=np.int64)))
    return Tracks(
        z["track_id"].astype(np.int64), z["image_index"].astype(np.int64), z["keypoint_index"].astype(np.int64),
        z["col"].astype(np.float64), z["row"].astype(np.float64), xyz, int(z["n_images"]), ids, shapes,
    )  # fmt: skip


def write_failed_keypoints(path: str | Path, reason: str) -> None:
    """Write an empty keypoints file for a scene that could not be read, recording ``reason``.

    :func:`read_keypoints` reads it as zero keypoints of shape ``(0, 0)``;
    :func:`keypoints_failure` returns the reason.
    """
    _write_npz(path, {
        "xy_colrow": np.zeros((0, 2)), "descriptors": np.zeros((0, 128), np.uint8), "response": np.zeros(0),
        "size_px": np.zeros(0), "angle_deg": np.zeros(0), "image_shape": np.zeros(2, dtype=np.int64),
        "failure": np.asarray(str(reason)),
    })  # fmt: skip


def keypoints_failure(path: str | Path) -> str:
    """The reason recorded by :func:`write_failed_keypoints`, ``""`` for a regular keypoints file."""
    z = _read_npz(path, ("xy_colrow",))
    return str(z["failure"]) if "failure" in z else ""


# --- simulate ---
def write_image_uint16(path: str | Path, image: np.ndarray) -> None:
    """Write a scene image as a plain (non-georeferenced) uint16 GeoTIFF, deflate, atomically.

    Like a Planet ``basic`` product: no CRS, no transform, no RPC tags (the RPC is a sidecar).
    """
    import warnings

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

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: malformed YAML ({exc})") from exc


# --- time series: align, volume, validate, plots ---


def write_volumes_csv(path: str | Path, rows: Any) -> None:
    """Write ``volumes.csv`` from :class:`stockvol.volume.VolumeRow` rows (``VOLUME_COLUMNS`` order)."""
    import csv
    import io as _io

    from stockvol.volume import VOLUME_COLUMNS

    def fmt(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else repr(round(float(v), 4))
        return str(v)

    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(VOLUME_COLUMNS)
    writer.writerows([fmt(v) for v in r.values()] for r in rows)
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_text(buf.getvalue())
    _atomic_replace(tmp, path)


def read_table_csv(path: str | Path, required: tuple[str, ...]) -> dict[str, list[str]]:
    """Read a small CSV as ``{column: [str values]}``; :class:`InputError` naming the file when it is
    missing, empty or lacks a ``required`` column."""
    import csv

    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None:
                raise InputError(f"{path}: empty CSV")
            names = [n.strip() for n in reader.fieldnames]
            missing = [c for c in required if c not in names]
            if missing:
                raise InputError(f"{path}: missing column(s) {', '.join(missing)} (has {', '.join(names)})")
            cols: dict[str, list[str]] = {n: [] for n in names}
            for row in reader:
                for k, v in row.items():
                    if k is not None:
                        cols[k.strip()].append((v or "").strip())
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc
    return cols


def _floats(path: Path, name: str, values: list[str]) -> NDArrayf:
    try:
        return np.array([float(v) if v not in ("", "nan", "NaN", "None") else np.nan for v in values])
    except ValueError as exc:
        raise InputError(f"{path}: column {name} is not numeric ({exc})") from exc


def _iso_dates(path: Path, values: list[str]) -> list[str]:
    out = []
    for k, v in enumerate(values):
        try:
            out.append(str(np.datetime64(v[:10], "D")))
        except ValueError as exc:
            raise InputError(f"{path}: row {k + 2}: bad date {v!r} (expected YYYY-MM-DD)") from exc
    return out


def read_volumes_csv(path: str | Path) -> tuple[list[str], NDArrayf, list[str]]:
    """Read ``volumes.csv``: ``(dates, volume_m3, flags)``."""
    path = Path(path)
    cols = read_table_csv(path, ("date", "volume_m3"))
    return _iso_dates(path, cols["date"]), _floats(path, "volume_m3", cols["volume_m3"]), cols.get("flags", [])


def read_measurements_csv(path: str | Path) -> tuple[list[str], NDArrayf]:
    """Read the on-site stock weights (``date,tonnes``): ``(dates, tonnes)``, checked row by row.

    :raises InputError: naming the file and the row (the header is row 1) of a bad date, a missing,
        non-numeric, non-finite or negative tonnage, or a date given twice.
    """
    path = Path(path)
    cols = read_table_csv(path, ("date", "tonnes"))
    if not cols["date"]:
        raise InputError(f"{path}: no measurements")
    dates = _iso_dates(path, cols["date"])
    tonnes, first_row = [], {}
    for k, (date, text) in enumerate(zip(dates, cols["tonnes"])):
        row = k + 2
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"{path}: row {row}: tonnes {text!r} is not a number") from None
        if not np.isfinite(value) or value < 0:
            raise InputError(f"{path}: row {row}: tonnes {text!r} must be a finite number >= 0")
        if date in first_row:
            raise InputError(f"{path}: row {row}: date {date} already given on row {first_row[date]}")
        first_row[date] = row
        tonnes.append(value)
    return dates, np.asarray(tonnes, dtype=np.float64)


def write_geojson(path: str | Path, collection: dict[str, Any]) -> None:
    """Write a GeoJSON FeatureCollection atomically (RFC 7946: lon/lat WGS84, no ``crs`` member)."""
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_text(json.dumps(collection, default=_json_default, allow_nan=False) + "\n")
    _atomic_replace(tmp, path)


def write_netcdf(path: str | Path, dataset: Any) -> None:
    """Write an ``xarray.Dataset`` as compressed NetCDF4 atomically (CF grid mapping from rioxarray).

    Height cubes (3-D float variables in metres) are CF-packed as int16 centimetres about their median
    (``scale_factor`` 0.01, range +-327 m): half the size, and readers unpack them transparently.
    """
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    dataset = dataset.copy()
    for var in dataset.data_vars.values():  # keep rioxarray's grid_mapping in the encoding
        if var.ndim >= 2:
            var.encoding.update(zlib=True, complevel=1, shuffle=True)
        if var.ndim == 3 and var.dtype.kind == "f" and var.attrs.get("units") == "m":
            # CF packing: int16 centimetres about the median (+-327 m), NaN -> _FillValue
            finite = var.values[np.isfinite(var.values)]
            offset = float(np.round(np.median(finite[:: max(1, finite.size // 100_000)]), 2)) if finite.size else 0.0
            var.encoding.update(dtype="int16", scale_factor=0.01, add_offset=offset, _FillValue=np.int16(-32768))
    dataset.to_netcdf(tmp, engine="netcdf4")
    _atomic_replace(tmp, path)


def read_netcdf(path: str | Path) -> Any:
    """Open a NetCDF series fully into memory (``xarray.Dataset``, with the ``.rio`` accessor)."""
    import rioxarray  # noqa: F401
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    with xr.open_dataset(path, engine="netcdf4", decode_coords="all") as ds:
        return ds.load()


def write_figure(path: str | Path, fig: Any, dpi: int = 110) -> None:
    """Save a matplotlib Figure as PNG atomically."""
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    fig.savefig(tmp, dpi=dpi, format="png")
    _atomic_replace(tmp, path)
