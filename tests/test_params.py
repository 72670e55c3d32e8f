"""One source of truth for the parameters: schema <-> params dataclasses <-> the functions that use them."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np
import pytest
import yaml

from stockvol import align, bundle, features, grid, ground_pass, pairs, tracks, validate
from stockvol.errors import InputError
from stockvol.params import (SECTIONS, AlignParams, BundleParams, FeaturesParams, GridParams, GroundParams,
                             MatchingParams, PairsParams, ValidateParams, from_config)  # fmt: skip

REPO = Path(__file__).resolve().parents[1]
SCHEMA = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())["properties"]
#: the workflow scripts of the stages whose parameters live in stockvol/params.py
SCRIPTS = ("ground", "inventory", "features", "tracks", "bundle", "pairs", "grid", "align", "qa", "validate")


def _other(spec: dict[str, Any]) -> Any:
    """A valid value of a schema entry that differs from its default."""
    if "enum" in spec:
        return next(v for v in spec["enum"] if v != spec["default"])
    if spec["type"] == "boolean":
        return not spec["default"]
    if spec["type"] == "string":
        return "2020-01-02" if "pattern" in spec else "scene_x"
    if spec["type"] == "integer":
        return spec["default"] + 3
    return spec["default"] + 0.25 if spec["default"] < 1 else spec["default"] * 1.5


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_schema_and_dataclass_have_the_same_keys_and_defaults(section: str) -> None:
    cls = SECTIONS[section]
    props = SCHEMA[section]["properties"]
    assert set(props) == {f.name for f in dataclasses.fields(cls)}
    defaults = {k: v["default"] for k, v in props.items()}
    assert from_config(cls, defaults) == cls() == from_config(cls, {})
    for key, spec in props.items():
        changed = from_config(cls, {key: _other(spec)})
        assert getattr(changed, key) == _other(spec) and changed != cls(), key
    # a reader finds the module from the schema entry
    assert re.search(r"stockvol/\w+\.py", SCHEMA[section]["description"]), section


@pytest.mark.parametrize("key", sorted(k for k, v in SCHEMA.items() if v["type"] != "object"))
def test_top_level_key_descriptions_name_their_users(key: str) -> None:
    """A reader finds where a top-level key is used from its schema entry."""
    assert re.search(r"(stockvol|rules|workflow)/[\w/]+\.(py|smk)", SCHEMA[key]["description"]), key


def test_unknown_key_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown config key.*loss_scale"):
        from_config(BundleParams, {"loss_scale": 1.0})
    with pytest.raises(ValueError, match="not true or false"):
        from_config(MatchingParams, {"epipolar": "yes"})


#: (function, parameter) that takes each key; its default, when it has one, is the dataclass's
USERS: dict[tuple[str, str], tuple[Callable[..., Any], str]] = {
    ("features", "max_keypoints"): (features.detect_in_aoi, "max_keypoints"),
    ("features", "aoi_margin_px"): (features.detect_in_aoi, "aoi_margin_px"),
    **{("matching", f.name): (tracks.tracks_for_date, f.name) for f in dataclasses.fields(MatchingParams)},
    **{("ground", f.name): (ground_pass.ground_from_scenes, f.name) for f in dataclasses.fields(GroundParams)},
    **{("bundle", f.name): (bundle.adjust_date, f.name) for f in dataclasses.fields(BundleParams)},
    **{("pairs", f.name): (pairs.select_pairs, f.name) for f in dataclasses.fields(PairsParams)},
    **{("grid", f.name): (grid.grid_for_aoi, f.name) for f in dataclasses.fields(GridParams)},
    ("align", "reference_date"): (align.choose_reference, "reference_date"),
    ("align", "max_shift_m"): (align.align_dsm, "max_shift_m"),
    **{("validate", f.name): (validate.fit_density, f.name) for f in dataclasses.fields(ValidateParams)},
}


@pytest.mark.parametrize("section, key", sorted((s, k) for s in SECTIONS for k in SCHEMA[s]["properties"]))
def test_no_signature_default_differs_from_the_schema(section: str, key: str) -> None:
    fn, arg = USERS[(section, key)]
    param = inspect.signature(fn).parameters[arg]
    if param.default is not inspect.Parameter.empty:
        assert param.default == SCHEMA[section]["properties"][key]["default"], f"{fn.__name__}({arg}=...)"


def test_rules_pass_whole_sections_and_scripts_use_no_get_defaults() -> None:
    rules = "".join(p.read_text() for p in (REPO / "rules").glob("*.smk") if p.name != "common.smk")
    for section in SECTIONS:
        assert f'=config["{section}"],' in rules, section  # a key missed on the way cannot vanish
        assert f'config["{section}"][' not in rules, section
    for name in SCRIPTS:
        text = (REPO / "workflow" / "scripts" / f"{name}.py").read_text()
        assert not re.search(r"(params|cfg)\S*\.get\(", text), name


# --- every key reaches the function that uses it: the stage's call with a spy on the consumer ---
def _features(p: FeaturesParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    mp.setattr(features, "aoi_mask", lambda rpc, shape, aoi, alt, margin_px: seen.update(aoi_margin_px=margin_px)
               or np.ones(shape, bool))  # fmt: skip
    mp.setattr(features, "detect_sift", lambda image, mask, max_keypoints: seen.update(max_keypoints=max_keypoints))
    features.detect_in_aoi(np.zeros((8, 8), np.uint16), None, np.zeros((3, 2)), 0.0, **dataclasses.asdict(p))
    return seen


def _matching(p: MatchingParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}

    def select(scenes, aoi, alt, min_convergence_deg, max_convergence_deg, min_overlap_m, max_pairs):
        seen.update(min_convergence_deg=min_convergence_deg)
        cand = pairs.PairCandidate("0", "1", 20.0, 300.0, 300.0, True, "", ())
        return pairs.PairSelection((cand,), "")

    def match(kp1, kp2, rpc1, rpc2, alt_range, mode, ratio, band_px, ransac_px, coarse_band_px, **kw):
        seen.update(epipolar=mode == "epipolar", ratio=ratio, epipolar_band_px=band_px, ransac_px=ransac_px,
                    coarse_band_px=coarse_band_px)  # fmt: skip
        return features.PairMatches(kw["i"], kw["j"], np.zeros((0, 2), np.int64), 0)

    mp.setattr(tracks, "select_pairs", select)
    mp.setattr(features, "match_pair", match)
    mp.setattr(features, "ray_ends_lonlat", lambda *a: None)
    kp = features.Keypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32), *(np.zeros(0),) * 3, (10, 10))
    tracks.tracks_for_date([kp, kp], [None, None], ["a", "b"], (0.0, 50.0), np.zeros((3, 2)), 0.0,
                           **dataclasses.asdict(p))  # fmt: skip
    return seen


def _ground(p: GroundParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    kp = features.Keypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32), *(np.zeros(0),) * 3, (8, 8))
    mp.setattr(ground_pass, "convergent_pairs", lambda rpcs, aoi, alt, min_deg, max_pairs: seen.update(max_pairs=max_pairs)
               or [(0, 1, 20.0)])  # fmt: skip
    mp.setattr(ground_pass, "swept_aoi_mask", lambda rpc, shape, aoi, alt_range, margin_px: seen.update(
        aoi_margin_px=margin_px) or np.ones(shape, bool))  # fmt: skip
    mp.setattr(features, "detect_sift", lambda image, mask, max_keypoints: seen.update(max_keypoints=max_keypoints)
               or kp)  # fmt: skip
    mp.setattr(ground_pass, "adjusted_tie_points", lambda *a: (np.zeros((21, 3)), SimpleNamespace(flags=())))
    mp.setattr(ground_pass, "heights_in_aoi", lambda xyz, aoi, alt_range: np.full(len(xyz), 30.0))  # 21 tie points
    mp.setattr(ground_pass, "estimate_ground_alt_m", lambda h, slab_m: seen.update(slab_m=slab_m) or (30.0, 0.0, len(h)))
    rpc = SimpleNamespace(alt_off=50.0, alt_scale=75.0)
    aoi = ground_pass.AOI.from_ring(np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01]]))
    try:
        ground_pass.ground_from_scenes([np.zeros((8, 8))] * 2, [rpc, rpc], ["a", "b"], aoi, "date", **dataclasses.asdict(p))
        seen["min_tie_points"] = None
    except InputError as exc:  # more than the 21 tie points asked for: the threshold is in the message
        seen["min_tie_points"] = int(re.search(r"ground.min_tie_points (\d+)", str(exc)).group(1))
    if p.min_tie_points <= 21:
        seen["min_tie_points"] = p.min_tie_points if seen["min_tie_points"] is None else -1
    return seen


def _bundle(p: BundleParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    mp.setattr(bundle, "adjust_date", lambda *a, **kw: seen.update(kw) or SimpleNamespace(report=SimpleNamespace(
        flags=())))  # fmt: skip
    bundle.adjust_date_isolating(None, [], [], [], (0.0, 1.0), date="2020-01-01", **dataclasses.asdict(p))
    return seen


def _pairs(p: PairsParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    mp.setattr(pairs, "viewing_direction_ecef", lambda *a: np.array([0.0, 0.0, 1.0]))
    mp.setattr(pairs, "angle_between_deg", lambda *a: seen.setdefault("angle", 20.0))
    mp.setattr(pairs, "footprint", lambda *a: np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]]))
    scenes = [pairs.Scene(n, None, 10, 10) for n in "abcdefghijkl"]  # 66 pairs: more than max_pairs
    sel = pairs.select_pairs(scenes, np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]]), 0.0,
                             **dataclasses.asdict(p))  # fmt: skip
    # the thresholds are seen in the rejection reason when the pair fails them
    reason = sel.pairs[0].reason
    return {"min_convergence_deg": p.min_convergence_deg if f"[{p.min_convergence_deg:g}," in reason else None,
            "max_convergence_deg": p.max_convergence_deg if f", {p.max_convergence_deg:g}]" in reason else None,
            "min_overlap_m": p.min_overlap_m if f"than {p.min_overlap_m:g} m" in reason else None,
            "max_pairs": len(sel.kept)}  # fmt: skip


def _grid(p: GridParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    aoi = np.array([[32.0, -28.8], [32.01, -28.8], [32.01, -28.79], [32.0, -28.79]])
    g, bare = grid.grid_for_aoi(aoi, **dataclasses.asdict(p)), grid.grid_for_aoi(aoi, p.gsd_m, 0.0)
    return {"gsd_m": g.gsd_m, "margin_m": round((g.width - bare.width) * g.gsd_m / 2 / 10) * 10}


def _align(p: AlignParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    mp.setattr(align, "align_dsm", lambda ref, tba, gsd, max_shift_m: seen.update(max_shift_m=max_shift_m)
               or align.AlignResult.identity())  # fmt: skip
    dates = ["2020-01-01", "2020-01-02"]
    seen["reference_date"] = align.choose_reference(dates, [{}, {}], p.reference_date) if p.reference_date else ""
    align.align_to_reference(np.ones((4, 4)), np.ones((4, 4)), 1.0, max_shift_m=p.max_shift_m)
    return seen


def _validate(p: ValidateParams, mp: pytest.MonkeyPatch) -> dict[str, Any]:
    seen: dict[str, Any] = {}

    def fit(v_dates, volumes, s_dates, tonnes, **kw):
        seen.update(kw)
        raise ValueError("spy")

    mp.setattr(validate, "fit_density", fit)
    validate.validate_series(["2020-01-01"], np.ones(1), [""], ["2020-01-01"], np.ones(1), seed=0,
                             **dataclasses.asdict(p))  # fmt: skip
    return seen


RUN = {"features": _features, "matching": _matching, "ground": _ground, "bundle": _bundle, "pairs": _pairs, "grid": _grid,
       "align": _align, "validate": _validate}  # fmt: skip


@pytest.mark.allow_warnings
@pytest.mark.parametrize("section, key", sorted((s, k) for s in SECTIONS for k in SCHEMA[s]["properties"]))
def test_every_schema_key_reaches_the_function_that_uses_it(section: str, key: str,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    spec = SCHEMA[section]["properties"][key]
    value = {("pairs", "min_convergence_deg"): 25.0, ("pairs", "max_convergence_deg"): 15.0,
             ("pairs", "min_overlap_m"): 5000.0, ("bundle", "reference"): "b"}.get((section, key), _other(spec))
    seen = RUN[section](from_config(SECTIONS[section], {key: value}), monkeypatch)
    if (section, key) == ("bundle", "reference"):
        assert seen["reference"] == "b"
    else:
        assert seen[key] == pytest.approx(value) if isinstance(value, float) else seen[key] == value


def test_nan_is_written_as_null_by_the_json_writers(tmp_path: Path) -> None:
    """NaN -> null is done once, in stockvol.io, for JSON and GeoJSON (the stages keep NaN)."""
    import json

    from stockvol import io

    io.write_json(tmp_path / "a.json", {"a": float("nan"), "b": [1.0, np.float32("inf")], "c": np.nan})
    assert json.loads((tmp_path / "a.json").read_text()) == {"a": None, "b": [1.0, None], "c": None}
    feature = {"type": "Feature", "geometry": None, "properties": {"dtm_bias_m": float("nan")}}
    io.write_geojson(tmp_path / "a.geojson", {"type": "FeatureCollection", "features": [feature]})
    assert json.loads((tmp_path / "a.geojson").read_text())["features"][0]["properties"] == {"dtm_bias_m": None}
    report = bundle.BundleReport("d", 0, 0, 0, 0, "", float("nan"), float("nan"), 0.0, ())
    io.write_json(tmp_path / "r.json", report.to_dict())
    assert json.loads((tmp_path / "r.json").read_text())["rms_after_px"] is None


def test_top_level_defaults_are_the_schemas_in_the_signatures() -> None:
    """ground_alt_m has no silent default (null): the scene functions take None and ask the AOI."""
    from stockvol import scenes

    for fn in (scenes.inspect_scene, scenes.build_inventory):
        assert inspect.signature(fn).parameters["ground_alt_m"].default == SCHEMA["ground_alt_m"]["default"]
