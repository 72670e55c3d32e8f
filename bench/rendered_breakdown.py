"""Where a rendered zoo yard's volume error comes from: the stereo's heights, the DTM, the classification.

Measurement only.  For each date of each yard that ``bench/zoo_rendered.py`` ran (``OUTDIR/zooN/{run,site}``), the
volume stage runs again on the run's aligned DSMs (``bench/volume_on_run.py``, as the volume rule does); the zoo's
drawing of the date (:func:`yard_zoo.yard_objects`: its stock and its other objects) is rasterised on the site grid
and moved onto the aligned DSM by the translation that registers the simulator's true DSM on it (the run's frame
differs from the truth's by the bundle adjustment's and the series alignment's shift); the error, in % of the
truth, is split into
- ``stereo``: the aligned DSM minus the true DSM, over the counted candidates that are stock (what the
  stereo makes of the piles' heights: compression, rounded crests, flank losses; a boom over a pile is in both);
- ``dtm``: minus the DTM's error (DTM minus the true ground) under them;
- ``false``: the measured volume of the counted candidates that are mostly not stock, minus their stock;
- ``missed``: the stock in the candidates that were not counted;
- ``rest``: the error minus these four (the stock outside every candidate, the toes beyond them, the other
  objects' heights that the pipeline left in the counted piles, the fill of their voids).

The truth DSM and ground are the simulator's (``SITE/truth/dsm``, ``SITE/truth/ground``); the vertical offset
between the run's frame and the truth's is the median of the DSM minus the truth over the cells away from every
drawn object.

    .venv/bin/python bench/rendered_breakdown.py --seeds 0-5 --outdir /tmp/zoo_rendered
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.ndimage as ndi  # noqa: E402

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH.parent / "tests"))
sys.path.append(str(BENCH))  # after tests/: bench/yard_zoo.py is the runner of tests/yard_zoo.py
import volume_on_run  # noqa: E402
from bench_stereo import truth_on_grid  # noqa: E402
from yard_zoo import TurnedThing, seeds_of, yard_objects  # noqa: E402
from zoo_rendered import zoo_config  # noqa: E402

from stockvol.align import align_dsm, apply_shift_xy  # noqa: E402
from stockvol.simulate import plan_site  # noqa: E402
from stockvol.simulate.world import COAL  # noqa: E402

KEYS = ("err", "stereo", "dtm", "false", "missed", "rest")


def layout_center(seed: int, n_dates: int, preset: str = "small") -> tuple[float, float]:
    """The centre about which ``zoo_rendered.rendered_site`` turned the yard (the preset's layout, resized)."""
    return plan_site(zoo_config(seed, n_dates, preset)).layout.center


def breakdown(seed: int, outdir: Path) -> list[dict[str, float | str]]:
    run, site = outdir / f"zoo{seed}" / "run", outdir / f"zoo{seed}" / "site"
    r = volume_on_run.load_run(run, site)
    res = volume_on_run.run_series(r)
    truth = volume_on_run.site_truth(site)
    grid = r["grid"]
    _, az, per_date, _ = yard_objects(seed)
    cx, cy = layout_center(seed, len(per_date))
    xx, yy = grid.cell_centers()
    cell = grid.gsd_m * grid.gsd_m
    out = []
    for t, date in enumerate(r["dates"]):
        stock, other = np.zeros(xx.shape), np.zeros(xx.shape)
        for th in per_date[t]:
            h = TurnedThing(th, cx, cy, az, COAL).height(xx, yy)
            if th.stock:
                stock = np.maximum(stock, h)
            else:
                other = np.maximum(other, h)
        true_dsm = truth_on_grid(site / "truth" / "dsm" / f"{date}.tif", grid)
        ground = truth_on_grid(site / "truth" / "ground" / f"{date}.tif", grid)
        dsm = r["dsms"][t]
        shift = align_dsm(dsm.astype(np.float64), true_dsm, grid.gsd_m, max_shift_m=60.0)

        def moved(a: np.ndarray, shift: object = shift) -> np.ndarray:
            return apply_shift_xy(np.asarray(a, np.float32), shift, grid.gsd_m)

        st, ot = np.nan_to_num(moved(stock)), np.nan_to_num(moved(other))
        true_dsm, ground = moved(true_dsm), moved(ground)
        bare = (st < 0.01) & (ot < 0.01) & np.isfinite(dsm) & np.isfinite(true_dsm)
        bare &= ~ndi.binary_dilation(~((st < 0.01) & (ot < 0.01)), iterations=10)
        dz = float(np.median((dsm - true_dsm)[bare]))
        v = res.volumes[t]
        lab, n = v.candidate_labels, len(v.candidates)
        stock_c = np.bincount(lab.ravel(), st.ravel(), n + 1) * cell
        total = truth[date]
        stereo = dtm = false = missed = 0.0
        for c in v.candidates:
            is_stock = stock_c[c.label] >= 0.5 * max(c.volume_m3, 1e-9)
            cells = lab == c.label
            if c.counted and is_stock:
                ok = cells & np.isfinite(dsm) & np.isfinite(true_dsm)
                stereo += float(np.sum((dsm - dz - true_dsm)[ok], dtype=np.float64)) * cell
                ok = cells & np.isfinite(ground)
                dtm -= float(np.sum((v.dtm - dz - ground)[ok], dtype=np.float64)) * cell
            elif c.counted:
                false += c.volume_m3 - stock_c[c.label]
            elif is_stock:
                missed -= stock_c[c.label]
        err = res.rows[t].volume_m3 - total
        row = {"seed": seed, "date": date, "err": err, "stereo": stereo, "dtm": dtm, "false": false, "missed": missed,
               "rest": err - stereo - dtm - false - missed, "dz_m": dz}  # fmt: skip
        out.append({k: (100.0 * val / total if k in KEYS else val) for k, val in row.items()})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", required=True, help="a list like 0-5,12 (the yards zoo_rendered.py ran)")
    ap.add_argument("--outdir", type=Path, required=True, help="zoo_rendered.py's --outdir")
    ap.add_argument("--json", type=Path, help="also write every date's terms here")
    args = ap.parse_args()
    rows = []
    print("yard date       " + " ".join(f"{k:>8s}" for k in KEYS) + "   (% of the truth)")
    for seed in seeds_of(args.seeds, 0):
        if not (args.outdir / f"zoo{seed}" / "run").is_dir():
            print(f"{seed}: no run in {args.outdir}", file=sys.stderr)
            continue
        for r in breakdown(seed, args.outdir):
            rows.append(r)
            print(f"{seed:4d} {r['date']} " + " ".join(f"{r[k]:+8.2f}" for k in KEYS), flush=True)
    if not rows:
        return
    print(f"\n{len(rows)} dates; median |.| / mean of each term (% of the truth):")
    for k in KEYS:
        a = np.array([r[k] for r in rows], float)
        print(f"  {k:7s} median |.| {np.median(np.abs(a)):6.2f}  mean {a.mean():+7.2f}  worst {a[np.argmax(np.abs(a))]:+7.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
