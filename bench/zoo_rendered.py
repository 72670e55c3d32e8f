"""Yards of the zoo rendered by the simulator and run through the whole workflow (issue #11, item 4).

``bench/yard_zoo.py`` draws each yard's DSMs directly, so it tests the volume stage alone.  Here the
same yard (:func:`yard_zoo.yard_objects`: its windrows, cones, machines, galleries, sheds, domes, towers
and trucks, turned by the yard's orientation) replaces the simulator's own piles and structures.  The
simulator renders the dates' scenes (the ``small`` preset's pass: 4 scenes, delivered RPCs with pointing
errors; the AOI a 500 m square, which holds the turned 400 x 300 m yard), and the workflow runs on them
end to end: SIFT, bundle adjustment, stereo, merge, alignment, volume.  The truth of a date is the
simulator's raster of the union of its stock heights over the AOI (merging piles counted once).  Machines
and structures are not stock.  Only this script reads the truth, to measure.

    .venv/bin/python bench/zoo_rendered.py --seeds 0-1 --outdir /tmp/zoo_rendered [--jobs 2] [--json F]

It prints each yard's per-date errors, its flags, and the worst case over the yards.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from yard_zoo import TurnedThing, seeds_of, yard_objects  # noqa: E402

from stockvol import io  # noqa: E402
from stockvol.demo import snakemake_command  # noqa: E402
from stockvol.simulate import load_config, plan_site, run_simulation  # noqa: E402
from stockvol.simulate.config import SimConfig, config_from_dict  # noqa: E402
from stockvol.simulate.world import BALLAST, COAL, CONCRETE, MACHINE, ROOF, DateState  # noqa: E402

log = logging.getLogger("zoo_rendered")

MATERIAL = {"building": ROOF, "shed": ROOF, "dome": ROOF, "tower": ROOF, "gallery": CONCRETE,
            "ground_conveyor": CONCRETE, "rail": BALLAST, "machine": MACHINE, "boom": MACHINE, "truck": MACHINE}
AOI_SIDE_M = 500.0  # holds the zoo's 400 x 300 m yard at any orientation (its diagonal is 500 m)


def zoo_config(seed: int, n_dates: int, preset: str = "small") -> SimConfig:
    """The simulator config of zoo yard ``seed``: the ``preset``'s pass over a square AOI that holds the yard."""
    cfg_d = load_config(preset).to_dict()
    cfg_d["name"] = f"zoo{seed}"
    cfg_d["site"].update(width_m=AOI_SIDE_M, height_m=AOI_SIDE_M)
    cfg_d["sensor"].update(height_px=1000)  # the preset's 600 px rows cover 430 m: too short for a 500 m AOI
    cfg_d["schedule"].update(n_dates=n_dates)
    return config_from_dict(cfg_d, source=f"zoo yard {seed}")


def rendered_site(seed: int, site_dir: Path, preset: str = "small") -> list[tuple[str, float]]:
    """Simulate yard ``seed`` into ``site_dir``; ``[(date, true volume m3), ...]``."""
    _, az, per_date, _ = yard_objects(seed)
    cfg = zoo_config(seed, len(per_date), preset)
    plan = plan_site(cfg)
    cx, cy = plan.layout.center
    states = []
    for things in per_date:
        turned = [TurnedThing(th, cx, cy, az, COAL if th.stock else MATERIAL[th.kind]) for th in things]
        states.append(DateState(tuple((f"{th.thing.kind}{k}", th) for k, th in enumerate(turned) if th.thing.stock),
                                tuple(th for th in turned if not th.thing.stock)))  # fmt: skip
    layout = replace(plan.layout, structures=(), roads=(), lanes=(), slots=())
    plan = replace(plan, layout=layout, dates=tuple(replace(dp, state=st) for dp, st in zip(plan.dates, states)))
    run_simulation(cfg, site_dir, plan)
    info = json.loads((site_dir / "truth" / "site.json").read_text())
    truth = [(d["date"], float(d["volume_raster_m3"])) for d in info["dates"]]
    # the simulator's volumes.csv sums each pile's own volume; the zoo's merging piles overlap: the union
    io.write_csv(site_dir / "truth" / "volumes.csv", ["date", "volume_m3"], [[d, v] for d, v in truth])
    return truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-1", help="zoo seeds: dev, heldout (with --n) or a list like 0-2,5")
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--outdir", type=Path, required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write every date's row here")
    ap.add_argument("--forcerun", nargs="*", default=["volume"],
                    help="rules Snakemake runs again on a kept run folder (a change of stockvol's code does not "
                         "trigger them); default the volume stage; --fresh to run everything again")
    ap.add_argument("--fresh", action="store_true", help="delete each yard's run folder first")
    ap.add_argument("--configfile", type=Path, action="append", default=[],
                    help="a YAML override layered on config/config.yaml (repeatable), e.g. a stereo variant; a "
                         "kept run folder then runs again what the changed parameters touch")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    rows = []
    for seed in seeds_of(args.seeds, args.n):
        out = args.outdir / f"zoo{seed}"
        site = out / "site"
        if not (site / "truth" / "site.json").exists():
            truth = rendered_site(seed, site)
        else:
            info = json.loads((site / "truth" / "site.json").read_text())
            truth = [(d["date"], float(d["volume_raster_m3"])) for d in info["dates"]]
        if args.fresh and (out / "run").exists():
            shutil.rmtree(out / "run")
        extra = ["--forcerun", *args.forcerun] if args.forcerun and (out / "run" / "results").exists() else []
        cmd = snakemake_command(site, out / "run", args.jobs, extra=extra,
                                configfiles=[str(c.resolve()) for c in args.configfile])
        rc = subprocess.call(cmd, cwd=REPO)
        if rc:
            log.error("zoo yard %d: the workflow failed (exit %d), see %s", seed, rc, out / "run" / "logs")
            continue
        with open(out / "run" / "results" / "volumes.csv") as f:
            got = {r["date"]: r for r in csv.DictReader(f)}
        for date, true_m3 in truth:
            r = got.get(date, {})
            vol = float(r["volume_m3"]) if r.get("volume_m3") not in (None, "", "nan") else math.nan
            unc = float(r["uncertainty_m3"]) if r.get("uncertainty_m3") not in (None, "", "nan") else math.nan
            err = 100.0 * (vol - true_m3) / true_m3
            rows.append((seed, date, true_m3, vol, err, 100.0 * unc / true_m3, r.get("flags", "")))
            print(f"zoo {seed:4d} {date}  truth {true_m3:9.0f}  volume {vol:9.0f}  error {err:+6.2f} %  "
                  f"1 sigma {100.0 * unc / true_m3:5.1f} %  {r.get('flags', '')}", flush=True)
    if args.json:
        keys = ("seed", "date", "truth_m3", "volume_m3", "err_pct", "sigma_pct", "flags")
        args.json.write_text(json.dumps([dict(zip(keys, r)) for r in rows], indent=1))
    if not rows:
        return
    err = np.array([r[4] for r in rows])
    sig = np.array([r[5] for r in rows])
    worst = rows[int(np.nanargmax(np.abs(err)))]
    n_yards = len({r[0] for r in rows})
    print(f"\n{len(rows)} dates of {n_yards} yards: median |error| {np.nanmedian(np.abs(err)):.2f} %, "
          f"worst {worst[4]:+.2f} % (yard {worst[0]}, {worst[1]}, flags '{worst[6]}'); |error| <= 2 sigma on "
          f"{100 * np.mean(np.abs(err) <= 2 * sig):.0f} % of the dates; "
          f"{sum(1 for r in rows if abs(r[4]) > 3 and not r[6])} dates beyond 3 % without a flag")


if __name__ == "__main__":
    main()
