"""The ground height estimated from tie points (stockvol/ground.py): the estimator, the first pass on
the simulated tiny site (its known 30 m ground measures the estimate) and the message without tie points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sim_truth import ideal_rpc

from stockvol import io
from stockvol.aoi import AOI
from stockvol.ground import (EARTH_SURFACE_ALT_M, GroundHeight, estimate_ground_alt_m, ground_from_scenes,
                             given_ground, rpc_valid_alt_range_m)  # fmt: skip
from stockvol.scenes import list_candidates

DATA = Path(__file__).resolve().parent / "data"


def test_the_ground_is_the_densest_slab_not_the_median_of_piles_and_outliers() -> None:
    rng = np.random.default_rng(4)
    ground = rng.normal(30.0, 0.3, 500)
    piles = rng.uniform(31.0, 50.0, 550)  # flanks and crests: textured, more points than the ground
    roof = rng.normal(38.0, 0.2, 120)  # a flat roof: a denser slab than any pile, thinner than the ground
    gross = rng.uniform(-300.0, 400.0, 80)  # mismatches
    h = rng.permutation(np.concatenate([ground, piles, roof, gross, [np.nan, np.inf]]))
    est, spread, n = estimate_ground_alt_m(h, slab_m=4.0)
    assert abs(est - 30.0) < 0.1 and 0.2 < spread < 0.4 and 480 <= n <= 600, (est, spread, n)
    # what the estimator is for: the median and the mean move with the piles and the outliers
    finite = h[np.isfinite(h)]
    assert abs(np.median(finite) - 30.0) > 1.0 and abs(np.mean(finite) - 30.0) > 1.0


def test_an_estimate_needs_a_finite_height() -> None:
    with pytest.raises(ValueError, match="no finite tie-point height"):
        estimate_ground_alt_m(np.array([np.nan, np.inf]))


def test_the_first_pass_searches_where_every_rpc_is_valid_on_the_earths_surface() -> None:
    rpcs = [io.read_rpc(p) for p in sorted((DATA / "skysat_rpc").glob("*.rpc"))]
    assert {r.alt_off for r in rpcs} == {3500.0}  # SkySat L1B: the middle of the fit, not the ground
    assert rpc_valid_alt_range_m(rpcs) == EARTH_SURFACE_ALT_M  # 3500 +- 8000 m, clipped
    narrow = rpcs[0].__class__(**{**rpcs[0].__dict__, "alt_off": 55.0, "alt_scale": 75.0})
    assert rpc_valid_alt_range_m([rpcs[0], narrow]) == (-20.0, 130.0)


def test_a_given_ground_wins_and_records_its_source(tmp_path: Path) -> None:
    ring = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert given_ground(AOI.from_ring(ring, ground_alt_m=31.5), 12.0) == GroundHeight(31.5, "aoi")
    assert given_ground(AOI.from_ring(ring), 12.0) == GroundHeight(12.0, "config")
    est = GroundHeight(29.1, "tie_points", 600, 550, 0.3, (-20.0, 130.0), ("a__b",))
    io.write_json(tmp_path / "g.json", est.to_dict())
    assert GroundHeight.from_dict(io.read_json(tmp_path / "g.json")) == est
    with pytest.raises(ValueError, match="source"):
        GroundHeight(0.0, "rpc")


def _date(site: Path, date: str) -> tuple[list, list, list[str]]:
    cands = list_candidates(site).dates[date]
    return [io.read_image(c.image) for c in cands], [io.read_rpc(c.rpc or c.image) for c in cands], \
        [c.scene_id for c in cands]  # fmt: skip


def test_the_estimate_on_a_simulated_date_is_within_the_delivered_rpcs_error_of_the_true_ground(tiny_site) -> None:
    """Truth only measures: the simulator's ground is 30 m.  With the delivered RPCs the adjusted tie points
    lie where the bundle stage's refined RPCs put them (the tiny site's merged DSMs: ground at 34.4 and
    32.9 m, BENCHMARKS.md), a few metres from the truth; with the true cameras the estimator's own error."""
    site, plan = tiny_site
    aoi = io.read_aoi(site / "aoi.geojson")
    aoi = AOI(aoi.polygons, None, source=aoi.source)  # as a user without the property
    date = sorted(list_candidates(site).dates)[0]
    images, rpcs, names = _date(site, date)
    est = ground_from_scenes(images, rpcs, names, aoi, str(site / date))
    assert est.source == "tie_points" and est.n_tie_points > 300 and est.spread_m < 1.0, est
    assert abs(est.ground_alt_m - 30.0) < 6.0, est  # measured +4.38 m (the delivered RPCs' relative error)
    assert {r.alt_off for r in rpcs} == {55.0}  # the RPC offset would be 25 m off
    truth = {c["id"]: c for c in io.read_json(site / "truth" / "cameras" / f"{date}.json")["scenes"]}
    ideal = [ideal_rpc(truth[n], r, im.shape[1], im.shape[0], (r.alt_off - r.alt_scale, r.alt_off + r.alt_scale))
             for n, r, im in zip(names, rpcs, images)]  # fmt: skip
    exact = ground_from_scenes(images, ideal, names, aoi, str(site / date))
    assert abs(exact.ground_alt_m - 30.0) < 0.5, exact


@pytest.mark.allow_warnings  # the bundle's too_few_tracks
def test_no_tie_point_in_the_aoi_stops_naming_the_date_and_the_aoi(tiny_site, tmp_path: Path) -> None:
    site, _ = tiny_site
    feat = json.loads((site / "aoi.geojson").read_text())
    for f in feat["features"]:
        f["properties"].pop("ground_alt_m")
        f["geometry"]["coordinates"] = [[[x + 0.05, y] for x, y in ring] for ring in f["geometry"]["coordinates"]]
    moved = tmp_path / "aoi.geojson"  # 5 km east: in no scene
    moved.write_text(json.dumps(feat))
    date = sorted(list_candidates(site).dates)[0]
    images, rpcs, names = _date(site, date)
    with pytest.raises(io.InputError, match=rf"{site / date}: no ground height: 0 tie points inside the AOI of "
                                            rf"{moved}.*\"ground_alt_m\""):  # fmt: skip
        ground_from_scenes(images, rpcs, names, io.read_aoi(moved), str(site / date))
    with pytest.raises(io.InputError, match=r"1 readable scene\(s\)"):
        ground_from_scenes(images[:1], rpcs[:1], names[:1], io.read_aoi(moved), str(site / date))
