"""The time series' tables and cubes: ``volumes.csv``, ``measurements.csv``, the NetCDF series."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from stockvol._typing import NDArrayf
from stockvol.errors import InputError
from stockvol.io.files import _atomic_replace, ensure_parent

log = logging.getLogger(__name__)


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


def _finite_subsample(values: NDArrayf, n: int) -> NDArrayf:
    """Every ``k``-th finite value of ``values`` in C order, ``k = max(1, n_finite // n)``:
    ``values[np.isfinite(values)][::k]``, taken slice by slice without the copy of every finite value.

    >>> _finite_subsample(np.array([[1.0, np.nan, 2.0], [3.0, 4.0, np.nan]]), 2).tolist()
    [1.0, 3.0]
    """
    slices = values.reshape(values.shape[0], -1) if values.ndim > 1 else values.reshape(1, -1)
    counts = [int(np.count_nonzero(np.isfinite(s))) for s in slices]
    k = max(1, sum(counts) // n)
    out, rank = [], 0
    for s, c in zip(slices, counts):
        out.append(s[np.isfinite(s)][(-rank) % k :: k])
        rank += c
    return np.concatenate(out) if out else np.zeros(0, values.dtype)


def write_netcdf(path: str | Path, dataset: Any) -> None:
    """Write an ``xarray.Dataset`` as compressed NetCDF4 atomically (CF grid mapping from rioxarray).

    Height cubes (3-D float variables in metres) are CF-packed as int16 centimetres about their median
    (``scale_factor`` 0.01, range +-327 m): half the size, and readers unpack them transparently.
    """
    tmp = _netcdf_tmp(ensure_parent(path))
    _write_netcdf_part(tmp, dataset, "w")
    _atomic_replace(tmp, Path(path))


def start_netcdf(path: str | Path, dataset: Any) -> None:
    """Write the first part of the NetCDF of :func:`write_netcdf` (its temporary file; nothing at ``path`` yet).

    The cubes known early (the aligned DSMs) are so compressed while the rest is computed;
    :func:`finish_netcdf` adds the rest and moves the file into place.  The two give the same file
    content as one :func:`write_netcdf` of the merged Dataset.
    """
    _write_netcdf_part(_netcdf_tmp(ensure_parent(path)), dataset, "w")


def finish_netcdf(path: str | Path, dataset: Any) -> None:
    """Add the variables and attributes of ``dataset`` to the NetCDF :func:`start_netcdf` began, and move it
    to ``path`` (atomically).  The coordinates shared with the first part are written again, unchanged."""
    tmp = _netcdf_tmp(path)
    if not tmp.exists():
        raise FileNotFoundError(f"{tmp}: no NetCDF begun by start_netcdf")
    _write_netcdf_part(tmp, dataset, "a")
    _atomic_replace(tmp, Path(path))


def discard_netcdf(path: str | Path) -> None:
    """Remove the temporary file of a NetCDF begun by :func:`start_netcdf` that will not be finished."""
    _netcdf_tmp(path).unlink(missing_ok=True)


def _netcdf_tmp(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(f".tmp_{path.name}")


def _write_netcdf_part(tmp: Path, dataset: Any, mode: str) -> None:
    """``dataset`` written to ``tmp`` (``mode`` ``"w"``: a new file, ``"a"``: added to it), encoded as by
    :func:`write_netcdf`."""
    dataset = dataset.copy()
    for var in dataset.data_vars.values():  # keep rioxarray's grid_mapping in the encoding
        if var.ndim >= 2:
            var.encoding.update(zlib=True, complevel=1, shuffle=True)
        if var.ndim == 3 and var.dtype.kind == "f" and var.attrs.get("units") == "m":
            # CF packing: int16 centimetres about the median (+-327 m), NaN -> _FillValue
            sub = _finite_subsample(var.values, 100_000)
            offset = float(np.round(np.median(sub), 2)) if sub.size else 0.0
            var.encoding.update(dtype="int16", scale_factor=0.01, add_offset=offset, _FillValue=np.int16(-32768))
    dataset.to_netcdf(tmp, mode=mode, engine="netcdf4")


def read_netcdf(path: str | Path) -> Any:
    """Open a NetCDF series fully into memory (``xarray.Dataset``, with the ``.rio`` accessor)."""
    import rioxarray  # noqa: F401
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    with xr.open_dataset(path, engine="netcdf4", decode_coords="all") as ds:
        return ds.load()
