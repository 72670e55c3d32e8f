"""Where the yard zoo's volume error comes from: classification or measurement (measurement only).

For each date of each yard, the error of :func:`stockvol.volume.volume_series` against the truth is
split, with the zoo's truth (``stock_m``: true stock heights), into
- ``missed``: true stock inside candidates that were not counted,
- ``outside``: true stock in no candidate (too low for the band, or lost to the DTM),
- ``false``: counted volume of candidates that are mostly not stock (truth < half their volume),
- ``measure``: counted volume minus true stock on the candidates that are stock (blur, compression,
  DTM, toe).
``dtm`` is the part of ``measure`` that the DTM's error under those piles makes (the zoo's true ground).
``s_rand``, ``s_dtm``, ``s_stereo``, ``s_class`` are the stated 1-sigma's terms
(:func:`stockvol.volume.uncertainty_terms`); ``--sigma`` compares each with the error it stands for:
``dtm`` for ``s_dtm``, ``measure - dtm`` for ``s_rand`` and ``s_stereo`` together, and the classification
error of the candidates of class uncertain (``class_unc``) for ``s_class``.
Two parts of ``measure`` are named (the zoo's drawing: ``noise_m``, ``ground_m`` and the stock blurred as the
DSM is): ``noise``, the drawn noise summed over those piles' cells, and ``objects``, the heights of other objects
(a boom over a pile, a rail in its lane, a machine's blurred skirt) left in them by the pipeline (its heights
there, DTM added back, so what it cut out as machinery and interpolated is not counted), each attributed to the
nearest object within 12 m in the per-kind summary (``objects:boom`` ...).
``oracle`` is the error had exactly the stock candidates been counted, with the same measurement:
the floor that a better classification alone can reach; ``oracle_nc`` is that floor without the height
compression the zoo draws for the stereo (0-1.5 %), which the volume stage cannot know.

    .venv/bin/python bench/zoo_breakdown.py --seeds heldout --n 30
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy.ndimage as ndi  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from yard_zoo import GSD_M, KINDS, SIZE_PX, make_yard, seeds_of  # noqa: E402

from stockvol.volume import SeriesParams, volume_series  # noqa: E402
from stockvol.piles import UNCERTAIN  # noqa: E402


def breakdown(seed: int, params: SeriesParams) -> list[dict[str, float]]:
    yard = make_yard(seed)
    res = volume_series(yard.dsms, yard.dates, GSD_M, (0.0, SIZE_PX * GSD_M), aoi=yard.aoi, workers=2, params=params)
    cell = GSD_M * GSD_M
    out = []
    for t, v in enumerate(res.volumes):
        truth = float(yard.truth_m3[t])
        stock = np.where(yard.aoi, yard.stock_m[t], 0.0).astype(np.float64)
        clab = v.candidate_labels
        n_c = len(v.candidates)
        truth_c = np.bincount(clab.ravel(), stock.ravel(), n_c + 1)
        # a counted pile's cells (toe ring included) belong to its candidate
        pile_cand = np.zeros(int(v.labels.max()) + 1, np.int64)
        for pl in v.piles:
            pile_cand[pl.label] = pl.candidate
        owner = np.where(v.labels > 0, pile_cand[v.labels], clab)
        truth_o = np.bincount(owner.ravel(), stock.ravel(), n_c + 1)
        meas_o = np.bincount(owner.ravel(), np.where(v.labels > 0, v.ndsm, 0.0).ravel().astype(np.float64), n_c + 1) * cell
        missed = false = measure = oracle = class_unc = 0.0
        stock_pile = np.zeros(n_c + 1, bool)
        kind = yard.kind_m[t]
        by: dict[str, float] = {}
        uncertain = []
        for c in v.candidates:
            k = c.label
            is_stock = truth_c[k] * cell >= 0.5 * max(c.volume_m3, 1e-9)
            if c.cls == UNCERTAIN:
                uncertain.append({"volume_m3": c.volume_m3, "stock_m3": float(truth_c[k] * cell), "counted": c.counted,
                                  "reason": c.reason.split(":")[0].split("(")[0].strip()})  # fmt: skip
            if c.counted:
                if is_stock:
                    measure += meas_o[k] - truth_o[k] * cell
                    oracle += meas_o[k]
                    stock_pile[k] = True
                else:
                    false += meas_o[k] - truth_o[k] * cell
                    class_unc += (meas_o[k] - truth_o[k] * cell) if c.cls == UNCERTAIN else 0.0
                    ks = np.bincount(kind[clab == k].astype(np.int64) + 1, minlength=len(KINDS) + 1)[1:]
                    key = "false:" + (KINDS[int(np.argmax(ks))] if ks.any() else "ground") + f"/{c.cls}"
                    by[key] = by.get(key, 0.0) + 100 * (meas_o[k] - truth_o[k] * cell) / truth
            elif is_stock:
                missed += truth_c[k] * cell
                class_unc -= truth_c[k] * cell if c.cls == UNCERTAIN else 0.0
                key = f"missed:{c.cls}"
                by[key] = by.get(key, 0.0) - 100 * truth_c[k] * cell / truth
                oracle += c.volume_m3
        inside = float(truth_o[1:].sum()) * cell
        on = stock_pile[owner] & (v.labels > 0)
        dtm = -float(np.sum(np.where(on, v.dtm - yard.ground_m[t], 0.0), dtype=np.float64)) * cell
        # the counted stock piles' heights that are neither the blurred stock nor the noise: other objects,
        # as the pipeline left them (its heights, DTM added back: machinery it cut out and interpolated is not here)
        blur_px = float(yard.meta["blur_m"]) / GSD_M
        c = float(yard.meta["compress_pct"]) / 100.0
        blurred = cv2.GaussianBlur((yard.stock_m[t] * (1.0 + c)).astype(np.float32), (0, 0), blur_px)
        valid = np.isfinite(yard.dsms[t])
        on_v = on & valid
        noise = float(np.sum(yard.noise_m[t][on_v], dtype=np.float64)) * cell
        objects_h = np.where(on_v, v.ndsm + v.dtm - yard.noise_m[t] - yard.ground_m[t] - blurred, 0.0)
        dist, (ir, ic) = ndi.distance_transform_edt(kind < 0, return_indices=True)
        nearest = np.where(dist <= 12.0 / GSD_M, kind[ir, ic], -1)
        for k_i, name in enumerate(KINDS):
            val = float(np.sum(objects_h[on_v & (nearest == k_i)], dtype=np.float64)) * cell
            if val != 0.0:
                by["objects:" + name] = by.get("objects:" + name, 0.0) + 100 * val / truth
        outside = truth - inside
        terms = v.sigma_terms
        out.append({"seed": seed, "t": t, "err": 100 * (v.volume_m3 - truth) / truth,
                    "missed": -100 * missed / truth, "outside": -100 * outside / truth,
                    "false": 100 * false / truth, "measure": 100 * measure / truth, "dtm": 100 * dtm / truth,
                    "noise": 100 * noise / truth, "objects": 100 * float(np.sum(objects_h, dtype=np.float64)) * cell / truth,
                    "oracle": 100 * (oracle - truth) / truth, "oracle_nc": 100 * (oracle / float(yard.compressed_truth_m3[t]) - 1),
                    "class_unc": 100 * class_unc / truth, "sigma": 100 * terms.total_m3 / truth,
                    **{"s_" + k[:-3]: 100 * val / truth for k, val in terms._asdict().items()}, "truth": truth,
                    "uncertain": uncertain, "flags": ";".join(res.rows[t].flags), "by": by})  # fmt: skip
    return out


def sigma_summary(rows: list[dict[str, float]]) -> None:
    """Each stated 1-sigma term beside the error it stands for: how often it covers it, and their medians."""
    col = {k: np.array([r[k] for r in rows], float) for k in ("err", "sigma", "s_rand", "s_dtm", "s_stereo",
                                                             "s_class", "dtm", "measure", "class_unc")}  # fmt: skip
    pairs = {"total": (col["err"], col["sigma"]), "dtm": (col["dtm"], col["s_dtm"]),
             "measure - dtm": (col["measure"] - col["dtm"], np.hypot(col["s_rand"], col["s_stereo"])),
             "class (uncertain)": (col["class_unc"], col["s_class"])}  # fmt: skip
    print("stated 1 sigma against the error it stands for (% of the truth):")
    for name, (e, s) in pairs.items():
        c1, c2 = 100 * np.mean(np.abs(e) <= s), 100 * np.mean(np.abs(e) <= 2 * s)
        print(f"  {name:18s} median |error| {np.median(np.abs(e)):6.2f}  median sigma {np.median(s):6.2f}  "
              f"|error| <= 1 sigma {c1:3.0f} %, <= 2 sigma {c2:3.0f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="heldout")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--dtm", default="plane", help="volume.dtm method")
    ap.add_argument("--sigma", action="store_true", help="compare each 1-sigma term with the error it stands for")
    ap.add_argument("--json", type=Path, help="also write every date's terms and its uncertain candidates here")
    args = ap.parse_args()
    rows = []
    keys = ("err", "missed", "outside", "false", "measure", "dtm", "noise", "objects", "oracle", "oracle_nc")
    print("yard date " + " ".join(f"{k:>8s}" for k in keys) + "  flags")
    for seed in seeds_of(args.seeds, args.n):
        for r in breakdown(seed, SeriesParams(dtm_method=args.dtm)):
            rows.append(r)
            print(f"{seed:4d} {r['t']:4d} " + " ".join(f"{r[k]:+8.2f}" for k in keys) + f"  {r['flags']}", flush=True)
    print(f"\n{len(rows)} dates; median |.| / mean of each term (% of the truth):")
    for k in keys:
        a = np.array([r[k] for r in rows])
        print(f"  {k:8s} median |.| {np.median(np.abs(a)):6.2f}  mean {a.mean():+7.2f}  worst {a[np.argmax(np.abs(a))]:+7.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    if args.sigma:
        sigma_summary(rows)
    tot: dict[str, list[float]] = {}
    for r in rows:
        for key, val in r["by"].items():
            tot.setdefault(key, []).append(val)
    print("classification errors by kind / class, and other objects' heights in the counted stock piles by the "
          "nearest object (dates, sum over dates / number of dates, % of the truth):")
    for key, vals in sorted(tot.items(), key=lambda kv: -abs(sum(kv[1]))):
        print(f"  {key:28s} {len(vals):4d} dates  {sum(vals) / len(rows):+7.2f}")


if __name__ == "__main__":
    main()
