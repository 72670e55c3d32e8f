"""Per-date quality summary: what each stage of one date reported, in one flat record.

This is what the volume table's QA columns (n_scenes, n_pairs, ba_rms_px, inter_pair_std_m, flags)
are read from; each flag is prefixed with the stage that raised it (``bundle:too_few_tracks``).
"""

from __future__ import annotations

import math
from typing import Any


def _num(value: Any) -> float:
    return float(value) if value is not None else math.nan


def _flags(stage: str, record: dict[str, Any]) -> list[str]:
    raw = record.get("flags") or []
    out = [raw] if isinstance(raw, str) else list(raw)
    if record.get("flag"):
        out.append(str(record["flag"]))
    return [f"{stage}:{f}" for f in out if f]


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

    >>> date_qa("2020-01-02", {"scenes": [{}, {}], "excluded": [{"path": "x.tif", "reason": "r"}]},
    ...         {"rms_after_px": 0.2, "rms_before_px": 3.0, "flags": []}, {"n_kept": 1},
    ...         {"used": [0], "inter_pair_std_m": 0.1, "flag": ""})["flags"]
    ['inventory:1 scene(s) excluded']
    """
    flags = _flags("inventory", inventory)
    if inventory.get("excluded"):
        flags.append(f"inventory:{len(inventory['excluded'])} scene(s) excluded")
    flags += _flags("bundle", bundle) + _flags("pairs", pairs) + _flags("merge", merge)
    fill = merge.get("fill") or {}
    return {
        "date": date,
        "n_scenes": len(inventory.get("scenes", [])),
        "n_excluded": len(inventory.get("excluded", [])),
        "n_pairs": len(merge.get("used", [])),
        "n_pairs_selected": int(pairs.get("n_kept", len(pairs.get("pairs", [])))),
        "ba_rms_before_px": _num(bundle.get("rms_before_px")),
        "ba_rms_px": _num(bundle.get("rms_after_px")),
        "inter_pair_std_m": _num(merge.get("inter_pair_std_m")),
        "inter_pair_std_noba_m": _num((merge_noba or {}).get("inter_pair_std_m")),
        "void_area_m2": _num(fill.get("void_area_m2")),
        "flags": flags,
    }
