"""The first pass of the ground estimate (stockvol/ground_pass.py) on the simulated tiny site, whose known
30 m ground only measures the estimate, and the message when no tie point falls in the AOI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sim_truth import ideal_rpc

from stockvol import io
from stockvol.aoi import AOI
from stockvol.ground_pass import ground_from_scenes
from stockvol.scenes import list_candidates


def _date(site: Path, date: str) -> tuple[list, list, list[str]]:
    cands = list_candidates(site).dates[date]
    return [io.read_image(c.image) for c in cands], [io.read_rpc(c.rpc or c.image) for c in cands], \
        [c.scene_id for c in cands]  # fmt: skip


def test_the_estimate_on_a_simulated_date_is_within_the_delivered_rpcs_error_of_the_true_ground(tiny_site) -> None:
    """Truth only measures: the simulator's ground is 30 m.  With the delivered RPCs the adjusted tie points
    lie where the bundle stage's refined RPCs put them (the tiny site's merged DSMs: ground at 34.4 and
    33.0 m, BENCHMARKS.md), a few metres from the truth; with the true cameras the estimator's own error."""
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
