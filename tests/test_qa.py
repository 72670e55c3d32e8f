"""Per-date QA records: the unusable verdict and its reasons, excluded-scene flags, the revision log."""

from __future__ import annotations

import math

import pytest

from stockvol import qa

GOOD_BUNDLE = {"flags": [], "rms_before_px": 2.6, "rms_after_px": 0.12}
GOOD_PAIRS = {"n_kept": 3}
GOOD_MERGE = {"used": [0, 1, 2], "n_valid_cells": 45000, "inter_pair_std_m": 0.12, "flag": ""}


def _scenes(n: int) -> dict:
    return {"scenes": [{}] * n, "excluded": []}


@pytest.mark.parametrize(("inventory", "bundle", "pairs", "merge", "reason"), [
    (_scenes(0), {"flags": ["no_scene"]}, {"n_kept": 0}, {}, "no_scene"),
    (_scenes(1), {"flags": ["single_scene"]}, {"n_kept": 0}, {}, "one_scene"),
    (_scenes(3), {"flags": ["too_few_tracks"]}, GOOD_PAIRS, GOOD_MERGE, "featureless"),
    (_scenes(3), {"flags": ["rms_before_implausible"]}, GOOD_PAIRS, GOOD_MERGE, "bundle_failed"),
    (_scenes(3), {"flags": ["solve_worse_than_start"]}, GOOD_PAIRS, GOOD_MERGE, "bundle_failed"),
    (_scenes(3), GOOD_BUNDLE, {"n_kept": 0}, {}, "no_pair"),
    (_scenes(3), GOOD_BUNDLE, GOOD_PAIRS, {"used": [], "n_valid_cells": 0}, "all_void_dsm"),
])  # fmt: skip
def test_unusable_dates_say_why(inventory, bundle, pairs, merge, reason) -> None:
    record = qa.date_qa("2020-04-13", inventory, bundle, pairs, merge)
    assert record["flags"][-2:] == ["unusable", reason]
    assert reason in qa.UNUSABLE_REASONS


def test_usable_date_with_an_excluded_scene() -> None:
    inventory = {"scenes": [{}, {}], "excluded": [
        {"path": "/site/2020-04-13/a.tif", "reason": "a_RPC.TXT: NaN", "kind": "bad_rpc"},
        {"path": "/site/2020-04-13/b.tif", "reason": "truncated", "kind": "bad_image"}]}  # fmt: skip
    record = qa.date_qa("2020-04-13", inventory, GOOD_BUNDLE, GOOD_PAIRS, GOOD_MERGE)
    assert record["flags"] == ["inventory:2 scene(s) excluded", "bad_image", "bad_rpc"]
    assert record["n_excluded"] == 2 and math.isnan(record["inter_pair_std_noba_m"])


def test_revision_log() -> None:
    previous = {"2020-04-13": "8141.9452", "2020-04-25": "8900.9027", "2020-05-01": ""}
    current = {"2020-04-13": 8141.9, "2020-04-25": 8801.0, "2020-05-01": math.nan, "2020-06-01": 9000.0}
    rows = {r[0]: r for r in qa.volume_revisions(previous, current)}
    assert list(rows) == sorted(current)
    assert rows["2020-04-13"][1] == "unchanged" and rows["2020-05-01"][1] == "unchanged"
    date, status, before, now, change, pct = rows["2020-04-25"]
    assert status == "revised" and before == 8900.9027 and now == 8801.0
    assert change == pytest.approx(-99.9027) and pct == pytest.approx(-1.1224, abs=1e-4)
    assert rows["2020-06-01"][1] == "new" and math.isnan(rows["2020-06-01"][2])
    assert [r[1] for r in qa.volume_revisions({"2020-01-01": "5"}, {})] == ["removed"]
