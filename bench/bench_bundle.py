"""Benchmark and acceptance check of keypoints + matching + tracks + bundle adjustment on a simulated date.

Usage::

    .venv/bin/python bench/bench_bundle.py SITE_DIR [DATE] [--json OUT.json]

``SITE_DIR`` is a ``stockvol simulate`` output (e.g. of ``config/sim/skysat.yaml``).  The
pipeline part (timed, peak memory) uses only the delivered images, RPCs and AOI.  The truth
(``truth/cameras/<date>.json``, ``truth/dsm/<date>.tif``) is read afterwards, only to measure:

* reprojection RMS before / after (from the report);
* recovered rotations relative to the reference camera vs the injected ones.  The simulator's
  delivered RPC is ``true_cam(R_pert (X - C) + C)``, so the correction restoring camera ``m``
  is ``R_pert_m^T``.  With the reference held fixed the adjusted world is the true one rotated
  about ``C_ref``: ``X' = R_pert_ref^T (X - C_ref) + C_ref``, and camera ``m`` needs
  ``R_m (X' - C_m) = R_pert_m^T (X - C_m)``, i.e. ``R_m = R_pert_m^T R_pert_ref`` *plus* the
  small rotation absorbing the translation ``(I - R_pert_ref^T)(C_ref - C_m)`` (metres for a
  100 km baseline: tens of microradians).  Two references are reported: ``naive`` =
  ``R_pert_m^T R_pert_ref``, and ``exact`` = the rotation about ``C_m`` that best maps true
  DSM points (through ``X'``) onto their true pixels with the delivered RPC (3-parameter fit);
* height agreement of stereo pairs: true DSM points are projected with the true cameras and
  triangulated with each pair of RPCs (input, then refined); the spread across pairs per
  point is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import logging
import resource
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from stockvol import bundle, camera, features, geo, io
from stockvol.camera import PinholeCamera
from stockvol.tracks import initialise_points, tracks_for_date

log = logging.getLogger("bench_bundle")


def run_pipeline(date_dir: Path, aoi_path: Path, height_range_m: tuple[float, float] = (-20.0, 60.0),
                 max_keypoints: int = 8000, threads: int = 2, gauge_sigma_m: float | None = 30.0,
                 aoi_margin_px: float = 50.0, mask_method: str = "dilate") -> dict:
    aoi = io.read_aoi(aoi_path)
    ground = aoi.ground_alt_m or 0.0
    tifs = sorted(date_dir.glob("*.tif"))
    ids = [t.name.replace("_basic_panchromatic_dn.tif", "") for t in tifs]
    rpcs = [io.read_rpc(t.with_name(t.stem + "_RPC.TXT")) for t in tifs]
    t0, c0 = time.perf_counter(), time.process_time()

    def detect(k: int) -> features.Keypoints:
        image = io.read_image(tifs[k])
        if mask_method == "dilate":  # the package's way: cv2.dilate with a (2r+1)^2 ellipse, O(r^2) per pixel
            return features.detect_in_aoi(image, rpcs[k], aoi.lonlat, ground, max_keypoints=max_keypoints,
                                          aoi_margin_px=aoi_margin_px)
        # the same mask (to ~1e-3 of its boundary pixels) in O(1) per pixel: Euclidean distance to the footprint
        mask = features.aoi_mask(rpcs[k], image.shape, aoi.lonlat, ground, 0.0)
        mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= aoi_margin_px
        return features.detect_sift(image, mask=mask, max_keypoints=max_keypoints)

    # two scenes at a time, as Snakemake runs the per-scene rule on 2 cores
    with ThreadPoolExecutor(threads) as pool:
        kps = list(pool.map(detect, range(len(tifs))))
    t_kp, c_kp = time.perf_counter() - t0, time.process_time() - c0
    alt_range = (ground + height_range_m[0], ground + height_range_m[1])
    tracks, stats = tracks_for_date(kps, rpcs, ids, alt_range, aoi.lonlat, ground)
    t_tr, c_tr = time.perf_counter() - t0 - t_kp, time.process_time() - c0 - c_kp
    res = bundle.adjust_date(tracks, rpcs, [k.image_shape for k in kps], ids, date=date_dir.name,
                             gauge_sigma_m=gauge_sigma_m)
    t_ba, c_ba = time.perf_counter() - t0 - t_kp - t_tr, time.process_time() - c0 - c_kp - c_tr
    return {"ids": ids, "rpcs": rpcs, "result": res, "stats": stats, "alt_range": alt_range,
            "gauge_sigma_m": gauge_sigma_m, "aoi_margin_px": aoi_margin_px, "max_keypoints": max_keypoints,
            "mask_method": mask_method,
            "time_s": {"keypoints": t_kp, "matching_tracks": t_tr, "bundle": t_ba, "total": t_kp + t_tr + t_ba},
            "cpu_s": {"keypoints": c_kp, "matching_tracks": c_tr, "bundle": c_ba, "total": c_kp + c_tr + c_ba}}


def rotation_angle_urad(r: np.ndarray) -> float:
    """Angle of a rotation matrix, microradians (stable for tiny angles)."""
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    return float(np.arcsin(min(np.linalg.norm(skew), 1.0)) * 1e6)


def evaluate(site: Path, date: str, out: dict, n_points: int = 3000) -> dict:
    truth = io.read_json(site / "truth" / "cameras" / f"{date}.json")
    by_id = {s["id"]: s for s in truth["scenes"]}
    res = out["result"]
    scenes = [by_id[i] for i in out["ids"]]
    cams = [PinholeCamera(np.array(s["K"]), np.array(s["R"]), np.array(s["center_ecef"])) for s in scenes]
    ref = out["ids"].index(res.report.reference) if res.report.reference else 0
    corr_true = [np.array(s["R_pert"]).T for s in scenes]
    # True DSM points.
    dsm, grid = io.read_raster(site / "truth" / "dsm" / f"{date}.tif")
    rng = np.random.default_rng(0)
    rr, cc = rng.integers(0, grid.height, n_points), rng.integers(0, grid.width, n_points)
    z = dsm[rr, cc]
    ok = np.isfinite(z)
    x = grid.x0_m + (cc[ok] + 0.5) * grid.gsd_m
    y = grid.y0_m - (rr[ok] + 0.5) * grid.gsd_m
    lon, lat = geo.utm_to_lonlat(x, y, grid.epsg)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, z[ok]), axis=1)
    pix = [c.project_ecef(xyz) for c in cams]
    inside = [(p[0] > 0) & (p[0] < s["width"]) & (p[1] > 0) & (p[1] < s["height"]) for p, s in zip(pix, scenes)]
    pairs = [(p["i"], p["j"]) for p in truth["pairs"] if p.get("good", True)]
    c_ref = np.array(scenes[ref]["center_ecef"])
    xyz_ref_gauge = (xyz - c_ref) @ np.array(scenes[ref]["R_pert"]) + c_ref  # R_pert_ref^T (X - C_ref) + C_ref
    ray_dsm = (xyz_ref_gauge - c_ref) / np.linalg.norm(xyz_ref_gauge - c_ref, axis=1, keepdims=True)

    def exact_rotation(m: int, world: np.ndarray) -> np.ndarray:
        """Rotation about C_m mapping the ``world`` points onto their true pixels with the delivered RPC."""
        sel = inside[m]
        target = np.stack([pix[m][0][sel], pix[m][1][sel]], axis=1)
        c_m = res.centers_ecef[m]

        def resid(a: np.ndarray) -> np.ndarray:
            y = (world[sel] - c_m) @ camera.euler_to_matrix(*a).T + c_m
            return (np.stack(bundle.project_ecef(out["rpcs"][m], y), axis=1) - target).ravel()

        naive = corr_true[m] @ corr_true[ref].T
        return camera.euler_to_matrix(*least_squares(resid, np.array(camera.matrix_to_euler(naive)),
                                                     x_scale=1e-5, xtol=1e-14).x)

    rot_err, rot_err_naive, exact = [], [], {}
    for m in range(len(scenes)):
        if m == ref:
            continue
        naive = corr_true[m] @ corr_true[ref].T
        exact[m] = exact_rotation(m, xyz_ref_gauge)
        got = camera.euler_to_matrix(*res.angles_rad[m])
        rot_err.append(rotation_angle_urad(got.T @ exact[m]))
        rot_err_naive.append(rotation_angle_urad(got.T @ naive))

    def heights(rpcs: list) -> np.ndarray:
        h = np.full((len(pairs), len(xyz)), np.nan)
        for k, (i, j) in enumerate(pairs):
            sel = inside[i] & inside[j]
            if not np.any(sel):
                continue
            pts, _ = camera.triangulate_rpc([rpcs[i], rpcs[j]], np.stack([pix[i][0][sel], pix[j][0][sel]], 1),
                                            np.stack([pix[i][1][sel], pix[j][1][sel]], 1), out["alt_range"])
            h[k, sel] = geo.ecef_to_lonlatalt(*pts.T)[2]
        return h

    def spread(h: np.ndarray) -> dict:
        n = np.sum(np.isfinite(h), axis=0)
        s = (np.nanmax(h[:, n >= 2], axis=0) - np.nanmin(h[:, n >= 2], axis=0))
        return {"median_m": float(np.median(s)), "p95_m": float(np.percentile(s, 95)), "max_m": float(s.max()),
                "n_points": int(s.size)}

    # The same tracks with exact observations (true projections of each track's true point):
    # the minimum a perfect matcher would give; the gap to it is due to keypoint noise.
    tr = res.tracks
    a_mat, b_vec = np.zeros((tr.n_tracks, 3, 3)), np.zeros((tr.n_tracks, 3))
    for m, cam in enumerate(cams):
        sel = tr.image_index == m
        d = cam.ray_directions(tr.col[sel], tr.row[sel])
        proj = np.eye(3) - d[:, :, None] * d[:, None, :]
        np.add.at(a_mat, tr.track_id[sel], proj)
        np.add.at(b_vec, tr.track_id[sel], proj @ cam.center_ecef)
    x_true = np.linalg.solve(a_mat, b_vec[..., None])[..., 0]
    col, row = tr.col.copy(), tr.row.copy()
    for m, cam in enumerate(cams):
        sel = tr.image_index == m
        col[sel], row[sel] = cam.project_ecef(x_true[tr.track_id[sel]])
    exact_tracks = initialise_points(replace(tr, col=col, row=row), out["rpcs"], out["alt_range"])
    res0 = bundle.adjust_date(exact_tracks, out["rpcs"], list(tr.image_shapes), out["ids"], reference=ref,
                              gauge_sigma_m=out["gauge_sigma_m"])
    rot_err_noiseless = [rotation_angle_urad(camera.euler_to_matrix(*res.angles_rad[m]).T
                                             @ camera.euler_to_matrix(*res0.angles_rad[m]))
                         for m in range(len(scenes)) if m != ref]  # fmt: skip
    # slide of the adjusted tie points along the reference rays w.r.t. the rigidly rotated truth
    x_gauge = (x_true - c_ref) @ np.array(scenes[ref]["R_pert"]) + c_ref
    ray = (x_gauge - c_ref) / np.linalg.norm(x_gauge - c_ref, axis=1, keepdims=True)

    def slide(points: np.ndarray) -> float:
        return float(np.mean(np.einsum("ni,ni->n", points - x_gauge, ray)))

    # the exact rotations for the world slid as the solution's tie points are: what is left is noise
    init = initialise_points(tr, out["rpcs"], out["alt_range"]).xyz_ecef  # delivered-RPC triangulation
    s_sol, s_init = slide(res.tracks.xyz_ecef), slide(init)
    rot_err_slid, rot_err_noiseless_exact, rot_gauge, roll_los, perp_los, roll_px = [], [], [], [], [], []
    for m in exact:
        world = xyz_ref_gauge + s_sol * ray_dsm
        slid = exact_rotation(m, world)
        got = camera.euler_to_matrix(*res.angles_rad[m])
        rot_err_slid.append(rotation_angle_urad(got.T @ slid))
        # split that error into the roll about the line of sight to the AOI and the rest, and give
        # the roll's largest effect on the camera's pixels of the AOI points
        r = got.T @ slid
        w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
        c_m = res.centers_ecef[m]
        los = world[inside[m]].mean(axis=0) - c_m
        los /= np.linalg.norm(los)
        roll_los.append(float(abs(w @ los) * 1e6))
        perp_los.append(float(np.linalg.norm(w - (w @ los) * los) * 1e6))
        pts = world[inside[m]] - c_m
        d_px = np.hypot(*(np.stack(bundle.project_ecef(out["rpcs"][m], pts @ got.T + c_m))
                          - np.stack(bundle.project_ecef(out["rpcs"][m], pts @ slid.T + c_m))))
        roll_px.append(float(d_px.max()))
        rot_err_noiseless_exact.append(rotation_angle_urad(camera.euler_to_matrix(*res0.angles_rad[m]).T @ exact[m]))
        rot_gauge.append(rotation_angle_urad(slid.T @ exact[m]))
    # Gauge removed more generally: the tie points may slide along the reference rays by a depth
    # that varies smoothly over the AOI (not only by a constant).  Fit the per-track slides of a
    # solution with a polynomial of the position across the reference line of sight (degree 0:
    # the constant slide above, 1: affine, 2: quadratic), move the true DSM points by that field,
    # and take the exact rotations for that world; the rest is the rotation error proper.
    los_ref = ray.mean(axis=0)
    los_ref /= np.linalg.norm(los_ref)
    e1 = np.cross(los_ref, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(los_ref, e1)
    x0 = x_gauge.mean(axis=0)

    def design(points: np.ndarray, degree: int) -> np.ndarray:
        p1, p2 = (points - x0) @ e1 / 1000.0, (points - x0) @ e2 / 1000.0
        cols = [np.ones(len(points))]
        if degree >= 1:
            cols += [p1, p2]
        if degree >= 2:
            cols += [p1 * p1, p1 * p2, p2 * p2]
        return np.stack(cols, axis=1)

    def field_errors(angles: list, points: np.ndarray, degree: int) -> dict:
        s_i = np.einsum("ni,ni->n", points - x_gauge, ray)
        coef = np.linalg.lstsq(design(x_gauge, degree), s_i, rcond=None)[0]
        world = xyz_ref_gauge + (design(xyz_ref_gauge, degree) @ coef)[:, None] * ray_dsm
        err, roll, perp = [], [], []
        for m in exact:
            ex = exact_rotation(m, world)
            r = camera.euler_to_matrix(*angles[m]).T @ ex
            w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
            los = world[inside[m]].mean(axis=0) - res.centers_ecef[m]
            los /= np.linalg.norm(los)
            err.append(rotation_angle_urad(r))
            roll.append(float(abs(w @ los) * 1e6))
            perp.append(float(np.linalg.norm(w - (w @ los) * los) * 1e6))
        return {"coef_m_per_km": [float(c) for c in coef],
                "residual_slide_rms_m": float(np.sqrt(np.mean((s_i - design(x_gauge, degree) @ coef) ** 2))),
                "rotation_error_urad": err, "about_los_urad": roll, "perpendicular_to_los_urad": perp}

    gauge_fields = {f"{name}_deg{d}": field_errors(ang, pts, d)
                    for name, ang, pts in (("solution", res.angles_rad, res.tracks.xyz_ecef),
                                           ("noiseless", res0.angles_rad, res0.tracks.xyz_ecef))
                    for d in (0, 1, 2)}  # fmt: skip
    h_adj = geo.ecef_to_lonlatalt(*res.tracks.xyz_ecef.T)[2]
    h_tru = geo.ecef_to_lonlatalt(*x_true.T)[2]
    h_ini = geo.ecef_to_lonlatalt(*init.T)[2]
    hb, ha = heights(out["rpcs"]), heights(res.rpcs)
    return {"rotation_error_urad": rot_err, "rotation_error_vs_naive_urad": rot_err_naive,
            "rotation_error_vs_noiseless_optimum_urad": rot_err_noiseless,
            "rms_after_noiseless_px": res0.report.rms_after_px,
            "rotation_error_vs_exact_at_solution_slide_urad": rot_err_slid,
            "rotation_of_exact_reference_per_slide_urad": rot_gauge,
            "rotation_error_at_solution_slide_about_los_urad": roll_los,
            "rotation_error_at_solution_slide_perpendicular_to_los_urad": perp_los,
            "rotation_error_at_solution_slide_max_image_effect_px": roll_px,
            "rotation_error_noiseless_vs_exact_urad": rot_err_noiseless_exact,
            "slide_along_ref_rays_m": s_sol, "slide_noiseless_m": slide(res0.tracks.xyz_ecef),
            "slide_initial_triangulation_m": s_init,
            "tie_height_minus_truth_median_m": float(np.median(h_adj - h_tru)),
            "tie_height_initial_minus_truth_median_m": float(np.median(h_ini - h_tru)),
            "height_off_change_m": [float(a.alt_off - b.alt_off) for a, b in zip(res.rpcs, out["rpcs"])],
            "report_slide_m": res.report.slide_m,
            "height_spread_before": spread(hb), "height_spread_after": spread(ha),
            "height_error_after_median_m": float(np.nanmedian(np.abs(ha - z[ok][None, :]))),
            "n_pairs_checked": len(pairs), "gauge_fields": gauge_fields}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("site", type=Path)
    p.add_argument("date", nargs="?")
    p.add_argument("--json", type=Path)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--gauge-sigma-m", default="30", help="bundle gauge prior sigma, metres, or 'none'")
    p.add_argument("--aoi-margin-px", type=float, default=50.0,
                   help="keypoints in the AOI footprint dilated by this many pixels (features.aoi_margin_px)")
    p.add_argument("--max-keypoints", type=int, default=8000, help="SIFT keypoints kept per scene")
    p.add_argument("--mask-method", choices=("dilate", "distance"), default="dilate",
                   help="AOI-mask margin by cv2.dilate (as features.aoi_mask) or by a distance transform (fast)")
    args = p.parse_args(argv)
    sigma = None if args.gauge_sigma_m.lower() == "none" else float(args.gauge_sigma_m)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cv2.setNumThreads(args.threads)
    date = args.date or sorted(d.name for d in args.site.iterdir() if d.is_dir() and d.name[:2] == "20")[0]
    out = run_pipeline(args.site / date, args.site / "aoi.geojson", threads=args.threads, gauge_sigma_m=sigma,
                       aoi_margin_px=args.aoi_margin_px, max_keypoints=args.max_keypoints,
                       mask_method=args.mask_method)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    acc = evaluate(args.site, date, out)
    rep = out["result"].report
    summary = {"site": str(args.site), "date": date, "gauge_sigma_m": sigma,
               "aoi_margin_px": args.aoi_margin_px, "max_keypoints": args.max_keypoints,
               "mask_method": args.mask_method,
               "time_s": out["time_s"], "cpu_s": out["cpu_s"],
               "load_avg_1min": os.getloadavg()[0], "peak_rss_mb": peak_mb,
               "n_scenes": rep.n_scenes, "n_tracks": rep.n_tracks, "n_obs": rep.n_obs, "n_outliers": rep.n_outliers,
               "rms_before_px": rep.rms_before_px, "rms_after_px": rep.rms_after_px, "flags": list(rep.flags),
               "n_keypoints": list(out["stats"].n_keypoints),
               "pairs": [(q["scenes"], q["n_matches"]) for q in out["stats"].pairs], **acc}
    text = json.dumps(summary, indent=1, default=float)
    log.info("summary:\n%s", text)
    if args.json:
        args.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
