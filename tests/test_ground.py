"""The ground height's record and estimator (stockvol/ground.py): the densest slab on synthetic tie points
with piles, a roof and mismatches; the first pass's search range; the precedence of a given height."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stockvol import io
from stockvol.aoi import AOI
from stockvol.ground import EARTH_SURFACE_ALT_M, GroundHeight, estimate_ground_alt_m, given_ground, rpc_valid_alt_range_m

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
