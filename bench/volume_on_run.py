"""The volume stage alone, with the code of the working tree, on a finished run's aligned DSMs.

Reads ``RUN/results/{aligned,qa,site}`` and the run's config (``results/provenance/config.yaml``),
runs :func:`stockvol.volume.series_from_config` and prints each date's volume, its error against the
simulator's truth (``SITE/truth/volumes.csv``, when there is one) and its flags.  Nothing is written:
the run's own outputs stay as they are.

    .venv/bin/python bench/volume_on_run.py /tmp/demo_small/small/run /tmp/demo_small/small/site
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from stockvol import io  # noqa: E402
from stockvol.align import AlignResult, apply_shift_xy  # noqa: E402
from stockvol.grid import Grid, aoi_cells  # noqa: E402
from stockvol.volume import DateQA, series_from_config  # noqa: E402


def load_run(run: Path, site: Path) -> dict[str, Any]:
    """What the volume rule reads from a finished run: aligned DSMs, dates, grid, QA, shifts, the run's config
    (``volume:``), the AOI cells and the pair std moved like the DSMs (keyword arguments of ``series_from_config``)."""
    res_dir = run / "results"
    cfg = yaml.safe_load((res_dir / "provenance" / "config.yaml").read_text())
    grid = Grid.from_dict(io.read_json(res_dir / "site" / "grid.json"))
    tifs = sorted((res_dir / "aligned").glob("*.tif"))
    dates = [p.stem for p in tifs]
    dsms = np.stack([io.read_raster(p)[0].astype(np.float32) for p in tifs])
    shifts = [AlignResult.from_dict(io.read_json(p.with_suffix(".json"))) for p in tifs]
    qa = [DateQA.from_dict(io.read_json(res_dir / "qa" / f"{d}.json")) for d in dates]
    aoi = aoi_cells(grid, io.read_aoi(site / "aoi.geojson"))
    pair_std = np.full(dsms.shape, np.nan, np.float32)  # as workflow/scripts/volume.py: moved like the DSM
    for t, (d, sh) in enumerate(zip(dates, shifts)):
        path = res_dir / "dsm_merged" / f"{d}_std.tif"
        if path.exists():
            pair_std[t] = apply_shift_xy(io.read_raster(path)[0], sh, grid.gsd_m)
    return {"dsms": dsms, "dates": dates, "grid": grid, "qa": qa, "shifts": shifts, "cfg": dict(cfg.get("volume", {})),
            "aoi": aoi, "pair_std_m": pair_std}  # fmt: skip


def run_series(r: dict[str, Any], dsms: np.ndarray | None = None) -> Any:
    """:func:`series_from_config` on what :func:`load_run` read, as the volume rule runs it (``dsms``: others in their
    place, e.g. perturbed)."""
    heights = r["dsms"] if dsms is None else dsms
    return series_from_config(heights, r["dates"], r["grid"], r["qa"], r["shifts"], r["cfg"], workers=2, aoi=r["aoi"],
                              pair_std_m=r["pair_std_m"])  # fmt: skip


def site_truth(site: Path) -> dict[str, float]:
    """``date -> true volume, m3`` from ``SITE/truth/volumes.csv`` (empty without one)."""
    tcsv = site / "truth" / "volumes.csv"
    if not tcsv.exists():
        return {}
    with open(tcsv) as f:
        return {r["date"]: float(r["volume_m3"]) for r in csv.DictReader(f)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the run folder (holds results/)")
    ap.add_argument("site", type=Path, help="the site folder (holds aoi.geojson, truth/)")
    args = ap.parse_args()
    res = run_series(load_run(args.run, args.site))
    truth = site_truth(args.site)
    for row in res.rows:
        t = truth.get(row.date)
        err = f"{100 * (row.volume_m3 - t) / t:+7.2f} %" if t else "      -"
        print(f"{row.date}  {row.volume_m3:10.0f} +- {row.uncertainty_m3:8.0f} m3  truth {t or float('nan'):10.0f}  {err}  "
              f"{';'.join(row.flags)}")  # fmt: skip


if __name__ == "__main__":
    main()
