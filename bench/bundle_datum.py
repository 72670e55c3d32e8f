"""How far a date's datum moves when a few of its tracks change (issue #12: the bundle's gauge).

The bundle adjustment holds one camera fixed and pins the tie points' mean depth along its rays, so
the date's DSM sits where that camera's pointing error puts it.  This bench drops a small share of
the tracks of a simulated date at random, adjusts again, and measures the adjusted tie points of the
kept tracks against their triangulation with the simulator's true RPCs (east, north, up offsets, m):
the spread over the draws is how much the keypoints decide the datum.  It runs the workflow's rule
(``--rule data``) and the earlier one, the camera in most tracks (``--rule most_tracks``), for
comparison.  The truth only measures.

Usage (a simulated site and a workflow run on it, e.g. ``stockvol demo --site small --outdir D``)::

    python bench/bundle_datum.py D/small/site D/small/run 2020-04-13 --draws 6 --drop 0.004
    python bench/bundle_datum.py D/small/site D/small/run 2020-04-13 --drop 0.01 --scene 20200413_082133_ssc11d1_0003
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from stockvol import geo, io
from stockvol.bundle import adjust_date
from stockvol.params import BundleParams
from stockvol.rpc import RPCModel
from stockvol.scenes import Inventory
from stockvol.tracks import Tracks, initialise_points


def enu_offsets_m(xyz_ecef: np.ndarray, ref_ecef: np.ndarray) -> np.ndarray:
    """``(3,)`` median east, north, up offsets of ``xyz_ecef`` from ``ref_ecef`` (both ``(n, 3)``), metres."""
    lon, lat, _ = geo.ecef_to_lonlatalt(*ref_ecef.mean(axis=0))
    return np.median((xyz_ecef - ref_ecef) @ geo.enu_basis(float(lon), float(lat)).T, axis=0)


def datum_error(tracks: Tracks, rpcs: list[RPCModel], true_rpcs: list[RPCModel], ids: list[str],
                shapes: list[tuple[int, int]], alt_range: tuple[float, float], reference: str,
                sigma_m: float) -> tuple[np.ndarray, str, float]:  # fmt: skip
    """Adjust, then ``(east, north, up offsets against the truth, m; reference; RMS after, px)``."""
    res = adjust_date(tracks, rpcs, shapes, ids, reference=reference, gauge_sigma_m=sigma_m)
    xyz_true = initialise_points(res.tracks, true_rpcs, alt_range).xyz_ecef
    xyz_adj = initialise_points(res.tracks, res.rpcs, alt_range).xyz_ecef
    return enu_offsets_m(xyz_adj, xyz_true), res.report.reference, res.report.rms_after_px


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("date")
    ap.add_argument("--draws", type=int, default=6)
    ap.add_argument("--drop", type=float, default=0.004, help="share of the tracks dropped in each draw")
    ap.add_argument("--sigma", type=float, default=BundleParams.gauge_sigma_m, help="gauge_sigma_m, metres")
    ap.add_argument("--scene", default="", help="drop that share of this scene's observations only, not of the tracks")
    ap.add_argument("--rule", choices=("data", "most_tracks"), default="data")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    truth = json.loads((args.site / "truth" / "cameras" / f"{args.date}.json").read_text())
    true_of = {s["id"]: RPCModel.from_dict(s["rpc_true"]) for s in truth["scenes"]}
    inv = Inventory.from_dict(io.read_json(args.run / "results" / "inventory" / f"{args.date}.json"))
    rpc_of = {s.scene_id: s.rpc_path for s in inv.scenes}
    tracks = io.read_tracks(args.run / "results" / "tracks" / args.date / "tracks.npz")
    ids = list(tracks.scene_ids)
    rpcs, true_rpcs = [io.read_rpc(rpc_of[s]) for s in ids], [true_of[s] for s in ids]
    alt_range = (inv.ground_alt_m - 50.0, inv.ground_alt_m + 100.0)
    rng = np.random.default_rng(0)
    rows = []
    for k in range(args.draws + 1):
        if k == 0:
            sub = tracks
        elif args.scene:
            drop = (tracks.image_index == ids.index(args.scene)) & (rng.random(tracks.n_obs) < args.drop)
            sub = tracks.subset_observations(~drop)
        else:
            sub = tracks.subset_observations((rng.random(tracks.n_tracks) >= args.drop)[tracks.track_id])
        ref = "" if args.rule == "data" else ids[int(np.argmax(sub.tracks_per_image()))]
        enu, used, rms = datum_error(sub, rpcs, true_rpcs, ids, list(tracks.image_shapes), alt_range, ref, args.sigma)
        rows.append(enu)
        print(f"{'all' if k == 0 else f'draw {k}'}: {sub.n_tracks} tracks, reference {used}, RMS {rms:.4f} px, "
              f"datum - truth E {enu[0]:+.3f} N {enu[1]:+.3f} U {enu[2]:+.3f} m", flush=True)
    spread = np.ptp(np.array(rows), axis=0)
    print(f"{args.site.name} {args.date} rule {args.rule} sigma {args.sigma} m, {args.draws} draws dropping "
          f"{100 * args.drop:.1f} % of {'the tracks' if not args.scene else args.scene + ' observations'}: datum spread E {spread[0]:.3f} N {spread[1]:.3f} U {spread[2]:.3f} m")


if __name__ == "__main__":
    main()
