"""Per-pile volumes of a workflow run against the simulator's truth: what the volume error is made of.

For every date of ``RUN`` (a finished workflow run on the simulated site ``SITE`` of preset
``PRESET``), the volume stage is rerun on the run's aligned DSMs with the default parameters, and
each pile found is matched to the simulator's piles through their true footprints (rasterised
from the simulator's plan, registered on the run's pile map by FFT cross-correlation). Printed per
date:

* the total error, then per pile ``NAME:estimated/true(error)``; ``-`` = a component holding no
  true pile (a false positive), ``MISSING`` = true piles no component holds;
* ``dsm_bias``: inside the true footprints (dilated 3 m, away from machinery and buildings), the
  sum of the DSM's heights above its DTM against the truth's -- the stereo's share of the error.

The truth is read only here, to measure.

    .venv/bin/python bench/piles_vs_truth.py RUN SITE PRESET
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import rasterio
import scipy.ndimage as ndi
from rasterio.warp import Resampling, reproject
from scipy.signal import fftconvolve

from stockvol import io
from stockvol import volume as V
from stockvol.grid import Grid, aoi_cells
from stockvol.simulate import load_config, plan_site
from stockvol.simulate.world import _paint


def main(run: str, site: str, preset: str) -> None:
    dates = sorted(p.stem for p in Path(run, "results/aligned").glob("????-??-??.tif"))
    grid = Grid.from_dict(io.read_json(f"{run}/results/site/grid.json"))
    aoi = aoi_cells(grid, io.read_aoi(f"{site}/aoi.geojson"))
    dsms = np.stack([io.read_raster(f"{run}/results/aligned/{d}.tif")[0] for d in dates])
    with rasterio.open(f"{run}/results/aligned/{dates[0]}.tif") as ds:
        transform, crs = ds.transform, ds.crs
    plan = plan_site(load_config(preset))
    by_date = {str(dp.date): dp for dp in plan.dates}
    res = V.volume_series(dsms, dates, grid.gsd_m, (grid.x0_m, grid.y0_m), aoi=aoi)
    for t, date in enumerate(dates):
        dp, g = by_date[date], plan.aoi_grid
        hmax = np.zeros(g.shape)
        owner = np.full(g.shape, -1, np.int32)
        _paint(g, list(enumerate(p for _, p in dp.state.piles)), hmax, owner, np.zeros(g.shape, np.int8))
        with rasterio.open(f"{site}/truth/dsm/{date}.tif") as tds:
            t_tr, t_dsm = tds.transform, tds.read(1)
        with rasterio.open(f"{site}/truth/ground/{date}.tif") as tds:
            t_ground = tds.read(1)

        def onto_run(a: np.ndarray, nodata: float, how: Resampling) -> np.ndarray:
            out = np.full(dsms[t].shape, nodata, a.dtype)
            reproject(a, out, src_transform=t_tr, src_crs=crs, dst_transform=transform, dst_crs=crs,
                      resampling=how, src_nodata=nodata, dst_nodata=nodata)  # fmt: skip
            return out

        own = onto_run((owner + 1).astype(np.int32), 0, Resampling.nearest)
        pile_h = onto_run(np.where(owner >= 0, hmax, 0.0).astype(np.float32), np.nan, Resampling.average)
        above = onto_run((t_dsm - t_ground).astype(np.float32), np.nan, Resampling.average)
        v = res.volumes[t]
        # the run's frame is the reference date's (shifted from the truth): register the footprints
        a, b = (own > 0).astype(np.float32), (v.labels > 0).astype(np.float32)
        cc = fftconvolve(b, a[::-1, ::-1], mode="full")
        iy, ix = np.unravel_index(int(np.argmax(cc)), cc.shape)
        shift = (iy - (a.shape[0] - 1), ix - (a.shape[1] - 1))
        own = ndi.shift(own, shift, order=0, cval=0)
        pile_h = ndi.shift(np.nan_to_num(pile_h), shift, order=0, cval=0.0)
        others = ndi.shift(np.nan_to_num(above), shift, order=0, cval=0.0) - pile_h > 0.05
        names = {i + 1: n for i, (n, _) in enumerate(dp.state.piles)}
        true_v = {i + 1: p.volume_m3() for i, (_, p) in enumerate(dp.state.piles)}
        parts, found = [], set()
        for pl in v.piles:
            m = v.labels == pl.label
            ids, cnt = np.unique(own[m], return_counts=True)
            main_ids = [int(i) for i, c in zip(ids, cnt) if i > 0 and c > 0.2 * m.sum()]
            found.update(names[i] for i in ids if i > 0)
            tv = sum(true_v[i] for i in main_ids)
            err = f"({100 * (pl.volume_m3 / tv - 1):+.1f}%)" if tv else ""
            parts.append(f"{'+'.join(names[i] for i in main_ids) or '-'}:{pl.volume_m3:.0f}/{tv:.0f}{err}")
        foot = ndi.binary_dilation(pile_h > 0.05, iterations=3) & ~ndi.binary_dilation(others, iterations=4)
        ok = foot & np.isfinite(dsms[t])
        dsm_bias = np.sum((dsms[t] - v.dtm)[ok]) / np.sum(pile_h[ok]) - 1
        total = sum(true_v.values())
        print(f"{date}: {100 * (v.volume_m3 / total - 1):+.2f} % | dsm_bias {100 * dsm_bias:+.2f} % | "
              + " ".join(parts) + f" | MISSING {sorted(set(names.values()) - found)}")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:4])
