"""The align / volume / validate / plots Snakemake scripts, run on a tiny synthetic series."""

from __future__ import annotations

import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from yard_fixtures import X0, Y0, grid, noisy, render

from stockvol import geo, io, shapes

SCRIPTS = Path(__file__).resolve().parents[1] / "workflow" / "scripts"


class _Files(SimpleNamespace):
    def get(self, key, default=None):
        return getattr(self, key, default)


def _run(name: str, tmp: Path, **kw) -> None:
    smk = SimpleNamespace(log=[str(tmp / f"{name}.log")], **{k: _Files(**v) if isinstance(v, dict) and k != "params"
                                                              else v for k, v in kw.items()})  # fmt: skip
    smk.params = SimpleNamespace(**kw.get("params", {}))
    smk.threads = 2
    runpy.run_path(str(SCRIPTS / f"{name}.py"), init_globals={"snakemake": smk})


def test_scripts_end_to_end(tmp_path: Path) -> None:
    g = grid(240, 200)
    rng = np.random.default_rng(0)
    dates = ["2020-01-01", "2020-02-01", "2020-03-01"]
    io.write_json(tmp_path / "grid.json", g.to_dict())
    xmin, ymin, xmax, ymax = g.bounds
    lon, lat = geo.utm_to_lonlat(np.array([xmin, xmax, xmax, xmin]), np.array([ymin, ymin, ymax, ymax]), g.epsg)
    ring = [[float(a), float(b)] for a, b in zip(lon, lat)]
    io.write_json(tmp_path / "aoi.geojson", {"type": "Polygon", "coordinates": [ring + [ring[0]]]})
    truths = []
    for k, date in enumerate(dates):
        piles = [shapes.Windrow(X0 + 110, Y0 - 80, 120 - 20 * k, 30, 10.0 - k), shapes.Cone(X0 + 190, Y0 - 150, 15 + k)]
        dsm, _ = render(g, piles, offset_m=(0.7 * k, -0.5 * k))
        io.write_raster(tmp_path / "merged" / f"{date}.tif", noisy(dsm + 0.3 * k, 0.2, rng), g)
        io.write_raster(tmp_path / "merged" / f"{date}_std.tif", np.full(g.shape, 0.25, np.float32), g)
        io.write_json(tmp_path / "qa" / f"{date}.json", {"n_scenes": 4, "n_pairs": 3, "ba_rms_px": 0.2,
                                                         "inter_pair_std_m": 0.35})  # fmt: skip
        truths.append(sum(p.volume_m3 for p in piles))
    for k, date in enumerate(dates):
        _run("align", tmp_path, input={"dsm": str(tmp_path / "merged" / f"{date}.tif"),
                                       "qa": [str(tmp_path / "qa" / f"{d}.json") for d in dates[: k + 1]],
                                       "candidates": [str(tmp_path / "merged" / f"{d}.tif") for d in dates[: k + 1]]},
             output={"dsm": str(tmp_path / "aligned" / f"{date}.tif"),
                     "shift": str(tmp_path / "aligned" / f"{date}.json")},
             params={"align": {"reference_date": "", "max_shift_m": 10.0}},
             wildcards=SimpleNamespace(date=date))  # fmt: skip
    assert io.read_json(tmp_path / "aligned" / f"{dates[2]}.json")["reference_date"] == dates[0]
    sh = io.read_json(tmp_path / "aligned" / f"{dates[2]}.json")
    assert sh["dx_m"] == pytest.approx(-1.4, abs=0.1) and sh["dz_m"] == pytest.approx(-0.6, abs=0.05)
    res = tmp_path / "results"
    _run("volume", tmp_path,
         input={"aligned": [str(tmp_path / "aligned" / f"{d}.tif") for d in dates],
                "shifts": [str(tmp_path / "aligned" / f"{d}.json") for d in dates],
                "pair_std": [str(tmp_path / "merged" / f"{d}_std.tif") for d in dates],
                "qa": [str(tmp_path / "qa" / f"{d}.json") for d in dates], "grid": str(tmp_path / "grid.json"),
                "aoi": str(tmp_path / "aoi.geojson")},
         output={"table": str(res / "volumes.csv"), "revisions": str(res / "volumes_revisions.csv"),
                 "per_date": str(res / "volume"),
                 "mask": str(res / "mask.tif"), "mask_png": str(res / "mask.png"),
                 "piles": str(res / "piles.geojson"), "series": str(res / "series.nc")},
         params={"volume": {"dtm": "plane", "dtm_percentile": 25.0, "min_height_m": 3.0, "max_height_m": 30.0,
                            "toe_tolerance_m": 0.3, "std_threshold_m": 0.0, "max_void_share": 0.5},
                 "strict": False})  # fmt: skip
    d, v, flags = io.read_volumes_csv(res / "volumes.csv")
    assert d == dates and flags == ["", "", ""]
    assert np.allclose(v, truths, rtol=0.02)
    header = (res / "volumes.csv").read_text().splitlines()[0].split(",")
    assert header[:13] == ["date", "volume_m3", "uncertainty_m3", "area_m2", "n_scenes", "n_pairs", "coverage_pct",
                           "ba_rms_px", "inter_pair_std_m", "shift_x_m", "shift_y_m", "shift_z_m", "flags"]  # fmt: skip
    assert io.read_json(res / "volume" / f"{dates[1]}.json")["n_pairs"] == 3
    meas = tmp_path / "measurements.csv"
    meas.write_text("date,tonnes\n" + "".join(f"{dd},{0.9 * vv + 100}\n" for dd, vv in zip(d, truths)))
    _run("validate", tmp_path, input={"table": str(res / "volumes.csv"), "measurements": str(meas)},
         output={"report": str(res / "validation.json"), "plots": str(res / "plots")},
         params={"validate": {"train_share": 0.85, "split": "chronological"}, "seed": 0, "strict": False})  # fmt: skip
    assert io.read_json(res / "validation.json")["a_t_per_m3"] == pytest.approx(0.9, rel=0.05)
    io.write_json(res / "listing.json", {"skipped": [{"path": "site/latest", "reason": "not a date"}]})
    _run("plots", tmp_path, input={"table": str(res / "volumes.csv"), "series": str(res / "series.nc"),
                                   "listing": str(res / "listing.json")},
         output={"series_png": str(res / "v.png"), "qa_html": str(res / "qa.html"), "maps": str(res / "maps")})
    assert (res / "v.png").stat().st_size > 5000 and len(list((res / "maps").glob("*.png"))) == 3
    assert (res / "qa.html").read_text().count("<tr") == 1 + 3  # header + one row per date
    assert "site/latest: not a date" in (res / "qa.html").read_text()
    revisions = io.read_table_csv(res / "volumes_revisions.csv", ("date", "status"))
    assert revisions["date"] == dates and revisions["status"] == ["new"] * 3
