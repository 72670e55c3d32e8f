"""The volume stage on the yard zoo (``tests/yard_zoo.py``): per-date errors, flags, uncertainty coverage.

Each yard is drawn as a stack of DSMs (no rendering, no stereo) and run through
:func:`stockvol.volume.volume_series` with the workflow's defaults.  Printed per date: the error
against the truth, the stated 1-sigma, the flags; then the worst cases, the median |error|, the share
of dates with |error| <= 2 sigma, and whether every date beyond 3 % is flagged.

The zoo's DSMs carry a drawn stereo compression of the heights (0-1.5 %, ``compress_pct``), which no
volume stage can know: ``err_nc`` is the error against the truth as that compression leaves it,
``V / ((1 + c) truth) - 1``, the part of the error that the volume stage owns.  ``floor`` is what a
measurement that knew the ground, every object and each pile's footprint would still read: the
compression and the drawn noise summed over the blurred stock's footprint (``Yard.floor_m3``);
``noise floor`` the noise's part alone, the least ``err_nc`` can be.

    .venv/bin/python bench/yard_zoo.py --seeds heldout [--n 30]
    .venv/bin/python bench/yard_zoo.py --seeds 0-9 -v
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from yard_zoo import GSD_M, SIZE_PX, make_yard, seeds_of  # noqa: E402

from stockvol.volume import volume_series  # noqa: E402

log = logging.getLogger("yard_zoo")


def run_yard(seed: int) -> list[dict[str, object]]:
    yard = make_yard(seed)
    res = volume_series(yard.dsms, yard.dates, GSD_M, (0.0, SIZE_PX * GSD_M), aoi=yard.aoi, workers=2)
    out = []
    floor_m3, compressed_m3 = yard.floor_m3, yard.compressed_truth_m3  # each a pass over the whole stack
    for t, row in enumerate(res.rows):
        truth = float(yard.truth_m3[t])
        err = 100.0 * (row.volume_m3 - truth) / truth
        err_nc = 100.0 * (row.volume_m3 / float(compressed_m3[t]) - 1.0)
        floor = 100.0 * (float(floor_m3[t]) / truth - 1.0)
        noise_floor = 100.0 * (float(floor_m3[t]) / float(compressed_m3[t]) - 1.0)
        out.append({"seed": seed, "date": row.date, "truth": truth, "vol": row.volume_m3, "err_pct": err,
                    "err_nc_pct": err_nc,
                    "floor_pct": floor, "noise_floor_pct": noise_floor,
                    "sigma_pct": 100.0 * row.uncertainty_m3 / truth, "flags": row.flags,
                    "strict_pct": 100.0 * (row.volume_strict_m3 - truth) / truth,
                    "uncertain_pct": 100.0 * row.uncertain_m3 / truth, "left_out_pct": 100.0 * row.left_out_m3 / truth,
                    "meta": yard.meta})  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="heldout", help="dev, heldout, or a list like 0-9,12")
    ap.add_argument("--n", type=int, default=30, help="number of yards for dev/heldout")
    ap.add_argument("-v", action="store_true", help="log the volume stage (INFO)")
    ap.add_argument("--json", type=Path, help="also write every date's row (errors, sigma, flags) to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.v else logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    rows: list[dict[str, object]] = []
    t0 = time.perf_counter()
    for seed in seeds_of(args.seeds, args.n):
        yard_rows = run_yard(seed)
        m = yard_rows[0]["meta"]
        print(f"yard {seed}: az {m['azimuth_deg']:.0f} deg, blur {m['blur_m']:.2f} m, noise {m['noise_m']:.2f} m "
              f"/ {m['corr_m']:.1f} m, compression {m['compress_pct']:.2f} %")  # fmt: skip
        for r in yard_rows:
            flags = ";".join(r["flags"])  # type: ignore[arg-type]
            print(f"   {r['date']}  truth {r['truth']:9.0f}  err {r['err_pct']:+6.2f} %  "
                  f"(nc {r['err_nc_pct']:+6.2f} %, strict {r['strict_pct']:+6.1f} %)  1sigma {r['sigma_pct']:4.2f} %  {flags}")  # fmt: skip
        rows += yard_rows
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    err = np.array([r["err_pct"] for r in rows], float)
    err_nc = np.array([r["err_nc_pct"] for r in rows], float)
    floor = np.array([r["floor_pct"] for r in rows], float)
    noise_floor = np.array([r["noise_floor_pct"] for r in rows], float)
    sig = np.array([r["sigma_pct"] for r in rows], float)
    flagged = np.array([bool(r["flags"]) for r in rows])
    big = np.abs(err) > 3.0
    print(f"\n{len(set(r['seed'] for r in rows))} yards, {len(rows)} dates, {time.perf_counter() - t0:.0f} s")
    print(f"median |error| {np.median(np.abs(err)):.2f} %, 90th pct {np.percentile(np.abs(err), 90):.2f} %, "
          f"worst {np.abs(err).max():.2f} %")  # fmt: skip
    print(f"against the compressed truth (err_nc): median |error| {np.median(np.abs(err_nc)):.2f} %, 90th pct "
          f"{np.percentile(np.abs(err_nc), 90):.2f} %")  # fmt: skip
    print(f"floor (a measurement that knew the ground, every object and each footprint): median |floor| "
          f"{np.median(np.abs(floor)):.2f} %, its noise alone (the least |err_nc|): "
          f"{np.median(np.abs(noise_floor)):.2f} %")  # fmt: skip
    print(f"unflagged dates: {int((~flagged).sum())}, worst unflagged |error| "
          f"{np.abs(err[~flagged]).max() if (~flagged).any() else 0:.2f} %")  # fmt: skip
    print(f"dates beyond 3 %: {int(big.sum())}, of which flagged {int((big & flagged).sum())}")
    for kind in sorted({f for r in rows for f in r["flags"]}):  # type: ignore[attr-defined]
        has = np.array([kind in r["flags"] for r in rows])  # type: ignore[operator]
        print(f"   {kind}: on {int(has.sum())} of {len(rows)} dates, {int((has & big).sum())} of those beyond 3 %")
    print(f"|error| <= 2 sigma on {100 * np.mean(np.abs(err) <= 2 * sig):.0f} % of dates "
          f"(<= 1 sigma: {100 * np.mean(np.abs(err) <= sig):.0f} %)")  # fmt: skip
    worst = sorted(rows, key=lambda r: -abs(float(r["err_pct"])))[:8]  # type: ignore[arg-type]
    print("worst dates:")
    for r in worst:
        print(f"   yard {r['seed']} {r['date']}: {r['err_pct']:+.2f} % (1sigma {r['sigma_pct']:.2f} %) {';'.join(r['flags'])}")


if __name__ == "__main__":
    main()
