"""Per-date quality summary: what each stage of one date reported, in one flat record.

This is what the volume table's QA columns (n_scenes, n_pairs, ba_rms_px, inter_pair_std_m, flags)
are read from; each stage flag is prefixed with the stage that raised it (``bundle:too_few_tracks``).

The record also carries the date's verdict, unprefixed: ``unusable`` plus the reasons
(:data:`UNUSABLE_REASONS`) when the date cannot give a volume, and one flag per kind of excluded
scene (``bad_rpc``, ``bad_image``, ``bad_scene_name``, ``outside_aoi``).  An ``unusable`` date takes
no part in the series (alignment reference, dynamic mask, DTM, validation) and gets an empty row.
"""

from __future__ import annotations

import math
from typing import Any

UNUSABLE = "unusable"
#: why a date is unusable (each is a flag next to ``unusable``)
NO_SCENE, ONE_SCENE, FEATURELESS, BUNDLE_FAILED, NO_PAIR, ALL_VOID_DSM = (
    "no_scene", "one_scene", "featureless", "bundle_failed", "no_pair", "all_void_dsm")
UNUSABLE_REASONS = (NO_SCENE, ONE_SCENE, FEATURELESS, BUNDLE_FAILED, NO_PAIR, ALL_VOID_DSM)
#: bundle flags (stockvol.bundle) that leave a date without a usable adjustment
_BUNDLE_NO_TRACKS = ("too_few_tracks",)
_BUNDLE_FAILED = ("too_few_tracks_after_outlier_rejection", "solve_worse_than_start", "rms_before_implausible",
                  "height_shift_implausible")  # fmt: skip


def _num(value: Any) -> float:
    return float(value) if value is not None else math.nan


def _flags(stage: str, record: dict[str, Any]) -> list[str]:
    raw = record.get("flags") or []
    out = [raw] if isinstance(raw, str) else list(raw)
    if record.get("flag"):
        out.append(str(record["flag"]))
    return [f"{stage}:{f}" for f in out if f]


def bundle_failure(bundle: dict[str, Any]) -> str:
    """``"featureless"`` or ``"bundle_failed"`` when a date's adjustment failed, else ``""``.

    :param bundle: ``results/bundle/{date}/report.json``.

    >>> bundle_failure({"flags": ["too_few_tracks"]}), bundle_failure({"flags": ["solver_not_converged"]})
    ('featureless', '')
    """
    flags = set(bundle.get("flags") or ())
    if flags & set(_BUNDLE_NO_TRACKS):
        return FEATURELESS
    if flags & set(_BUNDLE_FAILED):
        return BUNDLE_FAILED
    return ""


def _n_scenes(inventory: dict[str, Any], bundle: dict[str, Any]) -> int:
    """Valid scenes of the inventory, less those the bundle stage excluded (a wrong RPC)."""
    return len(inventory.get("scenes", [])) - len(bundle.get("excluded") or [])


def unusable_reasons(inventory: dict[str, Any], bundle: dict[str, Any], pairs: dict[str, Any],
                     merge: dict[str, Any]) -> list[str]:  # fmt: skip
    """Why a date cannot give a volume (empty: it is usable); the first failing stage decides.

    >>> unusable_reasons({"scenes": [{}]}, {}, {}, {})
    ['one_scene']
    >>> unusable_reasons({"scenes": [{}, {}]}, {"flags": ["too_few_tracks"]}, {"n_kept": 1}, {"n_valid_cells": 9})
    ['featureless']
    """
    n_scenes = _n_scenes(inventory, bundle)
    if n_scenes < 2:
        return [NO_SCENE if n_scenes == 0 else ONE_SCENE]
    failure = bundle_failure(bundle)
    if failure:
        return [failure]
    if int(pairs.get("n_kept", len(pairs.get("pairs", [])))) == 0:
        return [NO_PAIR]
    if not merge.get("n_valid_cells"):
        return [ALL_VOID_DSM]
    return []


def date_qa(
    date: str,
    inventory: dict[str, Any],
    bundle: dict[str, Any],
    pairs: dict[str, Any],
    merge: dict[str, Any],
    merge_noba: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Flatten the per-date reports of the inventory, bundle, pairs and merge stages.

    :param inventory: ``results/inventory/{date}.json``.
    :param bundle: ``results/bundle/{date}/report.json``.
    :param pairs: ``results/pairs/{date}/pairs.json``.
    :param merge: ``results/dsm_merged/{date}.json``.
    :param merge_noba: the merge of the DSMs made with the delivered RPCs, when computed.
    :returns: a JSON-able dict (NaN for unknown numbers).

    >>> date_qa("2020-01-02", {"scenes": [{}, {}], "excluded": [{"path": "x.tif", "reason": "r", "kind": "bad_rpc"}]},
    ...         {"rms_after_px": 0.2, "rms_before_px": 3.0, "flags": []}, {"n_kept": 1},
    ...         {"used": [0], "inter_pair_std_m": 0.1, "flag": "", "n_valid_cells": 9})["flags"]
    ['inventory:1 scene(s) excluded', 'bad_rpc']
    """
    flags = _flags("inventory", inventory)
    if inventory.get("excluded"):
        flags.append(f"inventory:{len(inventory['excluded'])} scene(s) excluded")
    flags += _flags("bundle", bundle) + _flags("pairs", pairs) + _flags("merge", merge)
    if bundle.get("excluded"):
        flags.append(f"bundle:{len(bundle['excluded'])} scene(s) excluded")
    excluded = list(inventory.get("excluded", [])) + list(bundle.get("excluded") or [])
    flags += sorted({e["kind"] for e in excluded if e.get("kind")})
    reasons = unusable_reasons(inventory, bundle, pairs, merge)
    flags += [UNUSABLE, *reasons] if reasons else []
    fill = merge.get("fill") or {}
    return {
        "date": date,
        "n_scenes": _n_scenes(inventory, bundle),
        "n_excluded": len(excluded),
        "n_pairs": len(merge.get("used", [])),
        "n_pairs_selected": int(pairs.get("n_kept", len(pairs.get("pairs", [])))),
        "ba_rms_before_px": _num(bundle.get("rms_before_px")),
        "ba_rms_px": _num(bundle.get("rms_after_px")),
        "inter_pair_std_m": _num(merge.get("inter_pair_std_m")),
        "inter_pair_std_noba_m": _num((merge_noba or {}).get("inter_pair_std_m")),
        "void_area_m2": _num(fill.get("void_area_m2")),
        "flags": flags,
    }


REVISION_COLUMNS = ("date", "status", "previous_volume_m3", "volume_m3", "change_m3", "change_pct")


def volume_revisions(previous: dict[str, str], current: dict[str, float]) -> list[list[Any]]:
    """The revision log: per date, the volume reported by the previous run, today's, and the change.

    Adding a date changes the dynamic mask over the whole series, so earlier dates' volumes may move.

    :param previous: date -> ``volume_m3`` text of the previous ``volumes.csv`` (``""`` = unknown).
    :param current: date -> today's volume, m^3 (NaN = unknown).
    :returns: rows in :data:`REVISION_COLUMNS` order, sorted by date; ``status`` is ``new``,
        ``removed``, ``unchanged`` (within 0.5 m^3 or both unknown) or ``revised``.

    >>> volume_revisions({"2020-01-01": "100.0", "2020-01-02": "50"}, {"2020-01-01": 110.0, "2020-01-03": 7.0})
    ... # doctest: +NORMALIZE_WHITESPACE
    [['2020-01-01', 'revised', 100.0, 110.0, 10.0, 10.0], ['2020-01-02', 'removed', 50.0, nan, nan, nan],
     ['2020-01-03', 'new', nan, 7.0, nan, nan]]
    """
    rows = []
    for date in sorted(set(previous) | set(current)):
        before = _num(previous[date] or None) if date in previous else math.nan
        now = current.get(date, math.nan)
        change = now - before
        if date not in previous:
            status = "new"
        elif date not in current:
            status = "removed"
        elif (math.isnan(before) and math.isnan(now)) or abs(change) <= 0.5:
            status = "unchanged"
        else:
            status = "revised"
        pct = 100.0 * change / before if before else math.nan
        rows.append([date, status, before, now, change, pct])
    return rows
