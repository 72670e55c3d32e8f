"""The volume stage's outputs: the NetCDF Dataset, the pile GeoJSON and the per-date JSON summaries."""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from stockvol._typing import NDArrayf, NDArrayi
from stockvol.grid import Grid
from stockvol.volume.records import Candidate
from stockvol.volume.series import VOLUME_COLUMNS, SeriesResult

log = logging.getLogger(__name__)


def series_dataset(result: SeriesResult, dsms: NDArrayf, grid: Grid) -> Any:
    """The series as an ``xarray.Dataset`` on ``(time, y, x)`` with its CRS (rioxarray).

    Variables: ``dsm`` (aligned DSMs, m), ``ndsm`` (pile heights above the DTM, m, 0 off piles),
    ``pile_label`` (per-date labels), ``dynamic_mask`` and ``height_std`` on ``(y, x)``, and the table's
    ``volume_m3``, ``volume_strict_m3``, ``uncertainty_m3`` on ``time``.  ``x``/``y`` are UTM cell centres.
    It is :func:`dsm_dataset` and :func:`results_dataset` in one.
    """
    variables = {"dsm": _dsm_variable(dsms), **_result_variables(result)}
    return _on_grid(variables, result.dates, grid, _result_attrs(result))


def dsm_dataset(dsms: NDArrayf, dates: tuple[str, ...] | list[str], grid: Grid) -> Any:
    """The ``dsm`` cube of :func:`series_dataset` alone, with its coordinates and CRS: known before the
    series is measured, so that its compression can run alongside (:func:`stockvol.io.start_netcdf`).

    :param dsms: ``(T, H, W)`` aligned DSMs, metres. :param dates: ``(T,)`` ISO dates.
    """
    return _on_grid({"dsm": _dsm_variable(dsms)}, dates, grid, {})


def results_dataset(result: SeriesResult, grid: Grid) -> Any:
    """Every variable and attribute of :func:`series_dataset` but the ``dsm`` cube (:func:`dsm_dataset`)."""
    return _on_grid(_result_variables(result), result.dates, grid, _result_attrs(result))


def _dsm_variable(dsms: NDArrayf) -> tuple[Any, ...]:
    return ("time", "y", "x"), np.asarray(dsms, np.float32), {"units": "m", "long_name": "aligned DSM"}


def _result_variables(result: SeriesResult) -> dict[str, tuple[Any, ...]]:
    """The measured cubes, the mask and the table's volumes, as ``xarray.Dataset`` variables."""
    return {
        "ndsm": (("time", "y", "x"), np.stack([v.ndsm for v in result.volumes]),
                 {"units": "m", "long_name": "pile height above the DTM"}),
        "pile_label": (("time", "y", "x"), np.stack([v.labels for v in result.volumes], casting="unsafe", dtype=(
            np.int16 if max(int(v.labels.max()) for v in result.volumes) < 32767 else np.int32))),
        "dynamic_mask": (("y", "x"), result.mask.mask.astype(np.uint8)),
        "height_std": (("y", "x"), result.mask.std_m, {"units": "m"}),
        "volume_m3": (("time",), np.array([r.volume_m3 for r in result.rows]), {"units": "m3"}),
        "volume_strict_m3": (("time",), np.array([r.volume_strict_m3 for r in result.rows]), {"units": "m3"}),
        "uncertainty_m3": (("time",), np.array([r.uncertainty_m3 for r in result.rows]), {"units": "m3"}),
    }  # fmt: skip


def _result_attrs(result: SeriesResult) -> dict[str, Any]:
    return {"dynamic_mask_threshold_m": result.mask.threshold_m, "flags": ";".join(result.mask.flags)}


def _on_grid(variables: dict[str, tuple[Any, ...]], dates: tuple[str, ...] | list[str], grid: Grid,
             attrs: dict[str, Any]) -> Any:  # fmt: skip
    """An ``xarray.Dataset`` of ``variables`` on the ``time`` of ``dates`` and the grid's cell centres, with its CRS."""
    import rioxarray  # noqa: F401  (registers the .rio accessor)
    import xarray as xr

    x, y = grid.cell_centers()
    time = np.array(dates, dtype="datetime64[ns]")
    ds = xr.Dataset(variables, coords={"time": time, "y": y[:, 0], "x": x[0, :]}, attrs=attrs)
    return ds.rio.write_crs(f"EPSG:{grid.epsg}", inplace=True)  # (a new Dataset: no copy of its cubes)


def _candidate_props(c: Candidate) -> dict[str, Any]:
    """JSON-able figures of a candidate (floats rounded; :func:`stockvol.io.write_json` writes NaN/inf as null)."""

    def r(x: float, nd: int = 2) -> float:
        return round(float(x), nd) if math.isfinite(x) else float(x)

    return {"class": c.cls, "counted": c.counted, "reason": c.reason, "volume_m3": r(c.volume_m3, 1),
            "area_m2": r(c.area_m2, 1), "top_m": r(c.top_m), "slope_deg": r(c.slope_deg, 1),
            "slope_sigma_deg": r(c.slope_sigma_deg, 1), "wall_slope_deg": r(c.wall_slope_deg, 1),
            "height_width_deg": r(c.ridge_deg, 1), "fullness": r(c.fullness, 3), "convexity": r(c.convexity, 3),
            "material": r(c.material, 3), "dynamic": c.dynamic, "centroid_x_m": r(c.centroid_x_m), "centroid_y_m": r(c.centroid_y_m)}  # fmt: skip


def piles_geojson(result: SeriesResult, grid: Grid) -> dict[str, Any]:
    """Every date's candidate outlines, kept or rejected, as a GeoJSON FeatureCollection (lon/lat, WGS84).

    Properties: ``date``, ``class`` (``pile``, ``uncertain``, ``wall``, ``narrow``, ``convex``),
    ``counted``, ``reason``, the measured shape (:class:`Candidate`), ``volume_m3``; counted ones also
    ``pile_id`` (stable track id), ``max_height_m``, ``centroid_lon``/``centroid_lat`` (volume-weighted)
    and ``dtm_bias_m``.  Outlines follow the cell edges.
    """
    from stockvol import geo  # (pyproj: imported where it is used)

    features: list[dict[str, Any]] = []
    for date, vol in zip(result.dates, result.volumes):
        if vol.candidate_labels is None or not vol.candidates:
            continue
        pile_of = {pl.candidate: pl for pl in vol.piles}
        by_label = {c.label: c for c in vol.candidates}
        for label, rings_ll in _outlines_lonlat(vol.candidate_labels, grid).items():
            c = by_label[label]
            geometry = ({"type": "Polygon", "coordinates": rings_ll[0]} if len(rings_ll) == 1
                        else {"type": "MultiPolygon", "coordinates": rings_ll})  # fmt: skip
            props: dict[str, Any] = {"date": date, **_candidate_props(c)}
            pl = pile_of.get(label)
            if pl is not None:
                clon, clat = geo.utm_to_lonlat(np.array([pl.centroid_x_m]), np.array([pl.centroid_y_m]), grid.epsg)
                props.update({"pile_id": pl.track_id, "volume_m3": round(pl.volume_m3, 2),
                              "max_height_m": round(pl.max_height_m, 3), "centroid_lon": float(clon[0]),
                              "centroid_lat": float(clat[0]),
                              "dtm_bias_m": round(pl.dtm_bias_m, 3)})  # fmt: skip
            features.append({"type": "Feature", "geometry": geometry, "properties": props})
    return {"type": "FeatureCollection", "features": features}


def _outlines_lonlat(labels: NDArrayi, grid: Grid) -> dict[int, list[list[list[list[float]]]]]:
    """The cell-edge outlines of every label ``> 0``: ``{label: [polygon: [ring: [[lon, lat], ...]]]}``, degrees
    rounded to 8 decimals.

    The polygons of GDAL (rasterio ``shapes``, 8-connected) on the window that holds the labels, in
    cells, then put on the grid as GDAL does (``x0 + col * gsd``, ``y0 - row * gsd``: the same numbers as
    on the whole grid) and to lon/lat in one transform.
    """
    from rasterio.features import shapes

    from stockvol import geo

    rows, cols = np.flatnonzero(labels.any(axis=1)), np.flatnonzero(labels.any(axis=0))
    if not rows.size:
        return {}
    r0, c0 = int(rows[0]), int(cols[0])
    win = np.ascontiguousarray(labels[r0 : rows[-1] + 1, c0 : cols[-1] + 1], np.int32)
    polys: dict[int, list[list[NDArrayf]]] = {}
    for geom, value in shapes(win, mask=win > 0, connectivity=8):  # (col, row) cell corners of the window
        polys.setdefault(int(value), []).append([np.asarray(ring, np.float64) for ring in geom["coordinates"]])
    t = grid.transform
    rings = [ring for poly_list in polys.values() for poly in poly_list for ring in poly]
    col_row = np.concatenate(rings) + (c0, r0)
    x = t.c + col_row[:, 0] * t.a + col_row[:, 1] * t.b
    y = t.f + col_row[:, 0] * t.d + col_row[:, 1] * t.e
    lon, lat = geo.utm_to_lonlat(x, y, grid.epsg)
    lonlat = np.c_[lon, lat].round(8)
    ends = np.cumsum([len(ring) for ring in rings])
    it = iter(np.split(lonlat, ends[:-1]))
    return {label: [[next(it).tolist() for _ in poly] for poly in poly_list] for label, poly_list in polys.items()}


def date_summary(result: SeriesResult, index: int) -> dict[str, Any]:
    """JSON-able summary of one date: its table row, its piles (UTM centroids) and every candidate with its class."""
    row = result.rows[index]
    out: dict[str, Any] = {k: v for k, v in zip(VOLUME_COLUMNS, row.values())}
    out["flags"] = list(row.flags)
    vol = result.volumes[index]
    out["piles"] = [{"pile_id": p.track_id, "volume_m3": p.volume_m3, "area_m2": p.area_m2,
                     "max_height_m": p.max_height_m, "centroid_x_m": p.centroid_x_m, "centroid_y_m": p.centroid_y_m,
                     "dtm_bias_m": p.dtm_bias_m, "dynamic": p.dynamic,
                     "class": p.cls, "reason": p.reason}
                    for p in vol.piles]  # fmt: skip
    out["candidates"] = [_candidate_props(c) for c in vol.candidates]
    out["band_outside_candidates_m3"] = dict(zip(("machinery", "other"), vol.band_outside_m3))
    out["mask_threshold_m"] = result.mask.threshold_m
    return out  # NaN and inf become null in stockvol.io.write_json
