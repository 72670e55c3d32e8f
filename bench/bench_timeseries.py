"""Benchmark: the time-series stage for the paper's series, 43 dates of a 1.6 km^2 site at 1 m.

Synthetic yard, 1600 x 1000 cells: 18 windrows / cones that grow, shrink, appear and vanish, static
boxes, a crane, noise 0.25 m (correlated over ~1 m), one random 3-D shift per date (up to 3 m / 1 m).
Timed: alignment of the 42 dates onto the first (fit + apply; two dates at a time, as two Snakemake
jobs on 2 cores), then the series (dynamic mask, 43 DTMs, piles, volumes, tracks) while a thread
writes the NetCDF's DSM cube, then the pile GeoJSON while that thread adds the measured cubes to the
NetCDF, in a temporary folder (as in workflow/scripts/volume.py).  Also prints the accuracy against
the truth.

    .venv/bin/python bench/bench_timeseries.py [--dates 43] [--dtm plane] [--keep DIR]

With ``--keep DIR`` the outputs stay in DIR (and every date's JSON summary, the shifts): a speed change
must leave ``diff -r`` of two such folders empty.  Run from another checkout with ``PYTHONPATH`` set to
it: only ``tests/`` is put on the path here, so ``stockvol`` is otherwise the venv's install.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the parallelism is over dates, as in the workflow
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from yard_fixtures import Box, Crane, X0, Y0, noisy, render  # noqa: E402

from stockvol import io, shapes  # noqa: E402
from stockvol.align import align_to_reference  # noqa: E402
from stockvol.grid import Grid  # noqa: E402
from stockvol.volume import (SeriesParams, date_summary, dsm_dataset, piles_geojson, results_dataset,  # noqa: E402
                             volume_series)

log = logging.getLogger("bench_timeseries")


def site_boxes() -> tuple[Box, ...]:
    """The site's static buildings, silos and bunkers."""
    return tuple(Box(X0 + 100 + 300 * i, Y0 - 60, 12, 8, 9.0) for i in range(5)) + tuple(
        Box(X0 + 60 + 290 * i, Y0 - 950, 8 + i, 5, 6.0 + i) for i in range(6)) + tuple(
        Box(X0 + 1560, Y0 - 150 - 160 * i, 6, 10 + i, 11.0) for i in range(5))


def site(n_dates: int, seed: int = 0):
    """Per-date DSMs (shifted, noisy), their truth volumes and the injected shifts."""
    rng = np.random.default_rng(seed)
    g = Grid(32631, X0, Y0, 1.0, 1600, 1000)
    boxes = site_boxes()
    slots = [(X0 + 150 + 260 * (k % 6), Y0 - 250 - 280 * (k // 6)) for k in range(18)]
    dsms, truths, shifts, counts = [], [], [], []
    for t in range(n_dates):
        piles: list[shapes.Pile] = []
        for k, (cx, cy) in enumerate(slots):
            phase = np.sin(2 * np.pi * (t / 17.0 + k / 7.0))
            if phase < -0.8:  # the pile is gone on this date
                continue
            if k % 3 == 2:
                piles.append(shapes.Cone(cx, cy, 14 + 6 * phase, top_height_m=None))
            else:
                piles.append(shapes.Windrow(cx, cy, 150 + 40 * phase, 38 + 6 * phase, 9 + 3 * phase,
                                            azimuth_deg=10 * (k % 4)))  # fmt: skip
        crane = Crane(X0 + 200 + 20 * t, Y0 - 200, X0 + 320 + 20 * t, Y0 - 260)
        dx, dy, dz = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1)
        if t == 0:
            dx = dy = dz = 0.0
        dsm, _ = render(g, piles, boxes=boxes, cranes=(crane,), offset_m=(dx, dy), supersample=2)
        dsms.append(noisy(dsm + dz, 0.25, rng, corr_px=1.0).astype(np.float32))
        truths.append(sum(p.volume_m3 for p in piles))
        shifts.append((dx, dy, dz))
        counts.append(len(piles))
    return g, dsms, np.array(truths), np.array(shifts), counts


def pair_std_cube(g: Grid, n_dates: int, seed: int = 1) -> np.ndarray:
    """``(T, H, W)`` inter-pair std on the aligned grid: 0.25 m with a 20 % log-normal scatter per cell and
    date, 0.7 m on the site's buildings (the static boxes of :func:`site`)."""
    rng = np.random.default_rng(seed)
    roofs = render(g, [], boxes=site_boxes(), supersample=1)[0] > 1.0
    base = np.where(roofs, 0.7, 0.25).astype(np.float32)
    return np.stack([base * rng.lognormal(0.0, 0.2, base.shape).astype(np.float32) for _ in range(n_dates)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dates", type=int, default=43)
    ap.add_argument("--dtm", default="plane")
    ap.add_argument("--workers", type=int, default=2, help="dates aligned concurrently (Snakemake jobs)")
    ap.add_argument("--pair-std", action="store_true",
                    help="also give the series a per-date inter-pair std, as the workflow does (0.25 m x a 20 %% "
                         "log-normal scatter, 0.7 m on the buildings: textureless roofs and walls' occlusions)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="write the outputs to this folder (GeoJSON, NetCDF, one JSON per date, the shifts) "
                         "instead of a temporary one: two runs compare with diff -r")  # fmt: skip
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    t0 = time.perf_counter()
    g, dsms, truths, injected, n_true = site(args.dates)
    pair_std = pair_std_cube(g, len(dsms)) if args.pair_std else None
    sys.stderr.write(f"site built in {time.perf_counter() - t0:.1f} s (not timed)\n")

    load0 = os.getloadavg()[0]
    c0 = time.process_time()
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.workers) as pool:
        out = list(pool.map(lambda k: align_to_reference(dsms[0], dsms[k], g.gsd_m, is_reference=k == 0,
                                                         max_shift_m=10.0), range(len(dsms))))  # fmt: skip
    t_align = time.perf_counter() - t0
    c_align = time.process_time() - c0
    c0 = time.process_time()
    aligned = np.stack([a for a, _ in out])
    res_shift = [r for _, r in out]
    dates = [str(np.datetime64("2020-01-02") + 8 * k) for k in range(len(dsms))]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(1) as writer:
        nc_path = (args.keep if args.keep is not None else Path(tmp)) / "series.nc"
        # the NetCDF's DSM cube is compressed while the series is measured, as in workflow/scripts/volume.py
        dsm_nc = writer.submit(lambda: io.start_netcdf(nc_path, dsm_dataset(aligned, dates, g)))
        res = volume_series(aligned, dates, g.gsd_m, (g.x0_m, g.y0_m), shifts=res_shift,
                            params=SeriesParams(dtm_method=args.dtm), workers=args.workers,
                            pair_std_m=pair_std)  # fmt: skip
        t_volume = time.perf_counter() - t0
        c_volume = time.process_time() - c0
        c0 = time.process_time()
        t0 = time.perf_counter()
        series_nc = writer.submit(lambda: (dsm_nc.result(), io.finish_netcdf(nc_path, results_dataset(res, g))))
        io.write_geojson(nc_path.with_name("piles.geojson"), piles_geojson(res, g))
        series_nc.result()
        nc_mb = os.path.getsize(nc_path) / 1e6
        t_out = time.perf_counter() - t0
        c_out = time.process_time() - c0
    if args.keep is not None:  # not timed: every figure of every date, to compare two runs to the digit
        for k, date in enumerate(res.dates):
            io.write_json(args.keep / "volume" / f"{date}.json", date_summary(res, k))
        io.write_json(args.keep / "shifts.json", [r.to_dict() for r in res_shift])

    err_xy = np.hypot([r.dx_m for r in res_shift] + injected[:, 0], [r.dy_m for r in res_shift] + injected[:, 1])
    err_z = np.abs(np.array([r.dz_m for r in res_shift]) + injected[:, 2])
    vol = np.array([r.volume_m3 for r in res.rows])
    strict = np.array([r.volume_strict_m3 for r in res.rows])
    rel = np.abs(vol / truths - 1) * 100
    unc = np.array([r.uncertainty_m3 for r in res.rows])
    lines = [
        f"dates {len(dsms)}, grid {g.width} x {g.height} at {g.gsd_m} m, dtm {args.dtm}, workers {args.workers}",
        f"align (fit+apply, {len(dsms) - 1} dates): {t_align:.1f} s wall, {c_align:.1f} s CPU",
        f"series (mask, DTMs, piles, volumes, tracks; {args.workers} threads; the NetCDF's DSM cube alongside): "
        f"{t_volume:.1f} s wall, "
        f"{c_volume:.1f} s CPU",
        f"GeoJSON + the rest of the NetCDF ({nc_mb:.0f} MB): {t_out:.1f} s wall, {c_out:.1f} s CPU",
        f"TOTAL: {t_align + t_volume + t_out:.1f} s wall, {c_align + c_volume + c_out:.1f} s CPU "
        f"(1-min load average of the machine: {load0:.1f} before, {os.getloadavg()[0]:.1f} after)",
        f"shift error: horizontal median {np.median(err_xy):.3f} m / max {err_xy.max():.3f} m, "
        f"vertical median {np.median(err_z):.3f} m / max {err_z.max():.3f} m",
        f"volume error vs truth: median {np.median(rel):.2f} %, max {rel.max():.2f} %; "
        f"strict 3-30 m clipping: median {np.median(np.abs(strict / truths - 1) * 100):.1f} % low",
        f"uncertainty: median {np.median(unc / vol) * 100:.2f} % of V; |error| <= 2 sigma on "
        f"{np.mean(np.abs(vol - truths) <= 2 * unc) * 100:.0f} % of the dates",
        f"dynamic mask: threshold {res.mask.threshold_m:.2f} m, {res.mask.mask.mean() * 100:.0f} % of the AOI",
    ]
    for k in np.argsort(-rel)[:3]:
        lines.append(f"  worst: {res.rows[k].date} V {vol[k]:.0f} vs {truths[k]:.0f} m3 ({rel[k]:.2f} %), "
                     f"{res.rows[k].n_piles} piles vs {n_true[k]} true")  # fmt: skip
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
