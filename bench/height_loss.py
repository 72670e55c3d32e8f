"""Where a simulated site's pile volume goes, stage by stage, against the simulator's truth.

For every date of a finished workflow run (``RUN``, on the simulated site ``SITE`` of preset ``PRESET``)
the heights above the **true** ground, summed over the true pile footprints (grown by 3 cells, away from
machinery and buildings), are compared with the truth's sum on the same cells, for:

* each pair DSM (``results/dsm/DATE/*.tif``), then their NaN-aware mean (the merge before its hole
  filling), the filled merge (``results/dsm_merged``), all registered on the truth by the 3-D
  translation of the filled merge (:func:`stockvol.align.align_dsm`, the bundle's frame is free);
* the aligned DSM (``results/aligned``, registered on the truth by its own translation);
* the volume stage's DTM (rerun on the aligned DSMs with the run's config), as the share of the
  true volume it lifts away: ``dsm - dtm = (dsm - ground) - (dtm - ground)``.

Each line: ``sum(dsm - ground) / sum(truth - ground) - 1`` on the cells where ``dsm`` has a
height (in %), its parts on the cells by true height above ground (``low`` < 1/3 of the pile's own
top, ``mid``, ``top`` > 2/3; shares of the whole true volume) and ``ring`` (the footprint's grown band,
the truth's height ~0 there), after the median offset of the DSM on the flat bare ground away from the
footprints is removed (a DTM absorbs it).  The truth is read only here, to measure.

    .venv/bin/python bench/height_loss.py RUN SITE PRESET

With ``--date DATE [--rpcs ideal|refined|delivered] [--stereo JSON]`` instead of a run: the date's stereo
and merge in memory (:func:`stockvol.dsm.stereo_date`, as ``bench/bench_stereo.py --site`` does), with
the truth's own RPCs (``ideal``: no registration), the bundle's (``refined``) or the delivered ones,
measured the same way::

    .venv/bin/python bench/height_loss.py --date 2020-04-13 --rpcs ideal SITE PRESET [--stereo '{...}']
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.ndimage as ndi  # noqa: E402
import yaml  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stereo import truth_on_grid  # noqa: E402

from stockvol import dsm as dsm_mod  # noqa: E402
from stockvol import io, stereo  # noqa: E402
from stockvol._typing import NDArrayb, NDArrayf  # noqa: E402
from stockvol.align import AlignResult, align_dsm, apply_shift  # noqa: E402
from stockvol.grid import Grid, aoi_cells  # noqa: E402
from stockvol.volume import DateQA, series_from_config  # noqa: E402


def pile_masks(preset: str, date: str, grid: Grid) -> tuple[NDArrayb, NDArrayf]:
    """The true pile footprints grown by 3 cells away from anything else, and each cell's true height as a
    share of its pile's top (0 off the piles), on ``grid`` (the simulator's world: measurement only)."""
    from stockvol.simulate import load_config, plan_site, static_ground_albedo
    from stockvol.simulate.world import build_world

    plan = plan_site(load_config(preset))
    k = [d.date.isoformat() for d in plan.dates].index(date)
    world = build_world(plan.layout, plan.dates[k].state, plan.world_grid, static_ground_albedo(plan),
                        np.random.default_rng(0))  # fmt: skip
    lab, n = ndi.label(world.pile_h > 0)
    top = np.asarray(ndi.maximum(world.pile_h, lab, np.arange(1, n + 1)))
    frac = np.where(lab > 0, world.pile_h / np.r_[1.0, top][lab], 0.0)
    others = (world.dsm - world.ground - world.pile_h) > 0.05
    xx, yy = world.grid.cell_centers()

    def on_grid(v: NDArrayf) -> NDArrayf:
        return np.nan_to_num(stereo.rasterize_points(xx.ravel(), yy.ravel(), v.ravel().astype(float), grid)[0])

    pile = on_grid(world.pile_h > 0) > 0
    foot = ndi.binary_dilation(pile, iterations=3) & ~ndi.binary_dilation(on_grid(others) > 0, iterations=4)
    return foot, on_grid(frac)


def shares(est: NDArrayf, truth: NDArrayf, ground: NDArrayf, foot: NDArrayb, frac: NDArrayf) -> str:
    """The volume error of ``est`` on the footprint, and its parts by true relative height, in % of the truth,
    after removing the median offset of ``est`` on the flat bare ground off the footprints."""
    flat = (np.abs(truth - ground) < 0.05) & ~foot & np.isfinite(est)
    off_m = float(np.median((est - truth)[flat]))
    est = est - off_m  # the flat ground's offset, which any DTM absorbs
    ok = foot & np.isfinite(est)
    v_true = float(np.sum((truth - ground)[ok]))
    err = (est - truth)[ok]
    f = frac[ok]
    parts = {"ring": f <= 0, "low": (f > 0) & (f < 1 / 3), "mid": (f >= 1 / 3) & (f <= 2 / 3), "top": f > 2 / 3}
    out = f"{100 * err.sum() / v_true:+6.2f} % (" + " ".join(
        f"{k} {100 * err[m].sum() / v_true:+5.2f}" for k, m in parts.items()) + f") flat {off_m:+.3f} m"  # fmt: skip
    return out


def _pair_label(name: str) -> str:
    """``"B/A"``: the last 4 characters of the pair's scene names (``A__B``)."""
    a, b = name.split("__")
    return f"{b[-4:]}/{a[-4:]}"


def report(pair_dsms: dict[str, NDArrayf], mean: NDArrayf, filled: NDArrayf, shift: AlignResult, truth: NDArrayf,
           ground: NDArrayf, foot: NDArrayb, frac: NDArrayf, gsd_m: float) -> None:  # fmt: skip
    """One line a pair DSM, then the merge's mean and its filled DSM, each registered by ``shift``."""
    for name, d in pair_dsms.items():
        print(f"  pair {_pair_label(name)}  {shares(apply_shift(d, shift, gsd_m), truth, ground, foot, frac)}")
    print(f"  merge mean      {shares(apply_shift(mean, shift, gsd_m), truth, ground, foot, frac)}")
    print(f"  merge filled    {shares(apply_shift(filled, shift, gsd_m), truth, ground, foot, frac)}")


def _truth(site: Path, date: str, preset: str, grid: Grid) -> tuple[NDArrayf, NDArrayf, NDArrayb, NDArrayf]:
    """The true DSM and ground on ``grid``, the true footprints and relative heights (:func:`pile_masks`)."""
    truth = truth_on_grid(site / "truth" / "dsm" / f"{date}.tif", grid)
    ground = truth_on_grid(site / "truth" / "ground" / f"{date}.tif", grid)
    return (truth, ground, *pile_masks(preset, date, grid))


def in_memory(site: Path, preset: str, date: str, rpcs: str, params: stereo.StereoParams) -> None:
    """One date's stereo and merge in memory, measured pair by pair (see the module docstring)."""
    from bench_stereo import bench_site_inputs

    images, scenes, aoi, ground_alt, alts, grid = bench_site_inputs(site, date, rpcs)
    site_cfg = Path(__file__).resolve().parents[1] / "config" / "sites" / f"{preset}.yaml"  # the workflow's overrides
    overrides = yaml.safe_load(site_cfg.read_text()) if site_cfg.exists() else {}
    c0 = time.process_time()
    res = dsm_mod.stereo_date(images, scenes, aoi.lonlat, ground_alt, alts, grid, params, n_workers=2,
                              refined_rpcs=rpcs != "delivered",
                              min_overlap_m=overrides.get("pairs", {}).get("min_overlap_m", 200.0))  # fmt: skip
    cpu = time.process_time() - c0
    truth, ground, foot, frac = _truth(site, date, preset, grid)
    if res.merged is None or res.filled is None:
        raise SystemExit(f"{date}: no merged DSM ({res.info.flag})")
    if rpcs == "ideal":  # the truth's own frame
        shift = AlignResult(0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0)
    else:
        shift = align_dsm(truth, res.filled, grid.gsd_m, max_shift_m=60.0)
    print(f"{date} ({rpcs} RPCs, stereo + merge {cpu:.1f} s CPU): true volume on the footprints "
          f"{np.sum((truth - ground)[foot]):.0f} m3; registered by {shift.dx_m:+.2f} {shift.dy_m:+.2f} "
          f"{shift.dz_m:+.3f} m")  # fmt: skip
    report(res.pair_dsms, res.merged.mean, res.filled, shift, truth, ground, foot, frac, grid.gsd_m)


def main(run: Path, site: Path, preset: str) -> None:
    """Every date of a workflow run, stage by stage (see the module docstring)."""
    res_dir = run / "results"
    grid = Grid.from_dict(io.read_json(res_dir / "site" / "grid.json"))
    dates = sorted(p.stem for p in (res_dir / "aligned").glob("????-??-??.tif"))
    cfg = yaml.safe_load((res_dir / "provenance" / "config.yaml").read_text())
    aligned = np.stack([io.read_raster(res_dir / "aligned" / f"{d}.tif")[0].astype(np.float32) for d in dates])
    shifts = [AlignResult.from_dict(io.read_json(res_dir / "aligned" / f"{d}.json")) for d in dates]
    qa = [DateQA.from_dict(io.read_json(res_dir / "qa" / f"{d}.json")) for d in dates]
    aoi = aoi_cells(grid, io.read_aoi(site / "aoi.geojson"))
    vol = series_from_config(aligned, dates, grid, qa, shifts, dict(cfg.get("volume", {})), workers=2, aoi=aoi)
    for t, date in enumerate(dates):
        truth, ground, foot, frac = _truth(site, date, preset, grid)
        filled = io.read_raster(res_dir / "dsm_merged" / f"{date}.tif")[0]
        s_m = align_dsm(truth, filled, grid.gsd_m, max_shift_m=60.0)
        print(f"{date}: true volume on the footprints {np.sum((truth - ground)[foot]):.0f} m3; "
              f"merge registered by {s_m.dx_m:+.2f} {s_m.dy_m:+.2f} {s_m.dz_m:+.3f} m")  # fmt: skip
        paths = sorted((res_dir / "dsm" / date).glob("*.tif"))
        pair_dsms = {p.stem: io.read_raster(p)[0] for p in paths}
        report(pair_dsms, dsm_mod.merge_pair_dsms(list(pair_dsms.values())).mean, filled, s_m, truth, ground, foot,
               frac, grid.gsd_m)  # fmt: skip
        s_a = align_dsm(truth, aligned[t], grid.gsd_m, max_shift_m=60.0)
        print(f"  aligned         {shares(apply_shift(aligned[t], s_a, grid.gsd_m), truth, ground, foot, frac)}")
        dtm = apply_shift(vol.volumes[t].dtm, s_a, grid.gsd_m)
        ok = foot & np.isfinite(dtm)
        lift = float(np.sum((dtm - ground)[ok]) / np.sum((truth - ground)[ok]))
        print(f"  volume-stage DTM above the true ground: {-100 * lift:+.2f} % of the true volume "
              f"(median {np.median((dtm - ground)[ok]):+.3f} m)")  # fmt: skip


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("where", nargs="+", help="RUN SITE PRESET, or SITE PRESET with --date")
    ap.add_argument("--date")
    ap.add_argument("--rpcs", choices=("delivered", "ideal", "refined"), default="ideal")
    ap.add_argument("--stereo", default="{}", help="JSON of stereo config keys overriding the defaults")
    a = ap.parse_args()
    if a.date:
        params = stereo.StereoParams.from_config(json.loads(a.stereo))
        in_memory(Path(a.where[0]), a.where[1], a.date, a.rpcs, params)
    else:
        main(Path(a.where[0]), Path(a.where[1]), a.where[2])
