"""The fault matrix of issue #14: one test per row, on copies of the tiny site.

The rule under test: a fault stays where it is.  The run exits 0 (unless ``strict: true``), the
fault is named with its file in the outputs, its scene or date is flagged, and every other date's
volume is within 1 % of the same site without the faulty part.

Runs are shared: faults that cannot interact (each on its own added date) are put on one copy of
the site (``faulty_run``); the scene-level faults of usable dates are compared with a copy where
those scenes are removed; names are compared with the same site under other names.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from faults import (
    blacken,
    copy_date,
    drop_rpc_line,
    move_aoi_away,
    nan_rpc_coefficient,
    remove_scene,
    rename_scenes,
    rpc_of,
    scene_files,
    scenes,
    site_dates,
    strip_metadata,
    truncate,
)
from wf_utils import read_volumes, snakemake

pytestmark = pytest.mark.slow
GOOD = ("2020-04-13", "2020-04-25")  # the tiny site's dates
EMPTY, BLACK, ONE, RPCS, SWAPPED = "2020-04-01", "2020-05-01", "2020-05-02", "2020-05-03", "2020-05-04"
CUT = "2021-01-01"  # every scene truncated, after the good dates


def _strict_json(path: Path) -> dict:
    """Parse JSON refusing NaN / Infinity (Python's json accepts them; JSON does not)."""

    def refuse(token: str) -> None:
        raise AssertionError(f"{path}: bare {token} is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def _qa_flags(work: Path, date: str) -> list[str]:
    return _strict_json(work / "results" / "qa" / f"{date}.json")["flags"]


def _assert_isolated(work: Path, reference: Path, dates: tuple[str, ...] | list[str], tol: float = 0.01) -> None:
    """Every date of ``dates`` has (within ``tol``) the volume the reference run gives it."""
    got, want = read_volumes(work), read_volumes(reference)
    for date in dates:
        a, b = float(got[date]["volume_m3"]), float(want[date]["volume_m3"])
        assert abs(a - b) <= tol * b, f"{date}: {a:.0f} m3 with the fault, {b:.0f} m3 without ({got[date]['flags']})"


def _unknown(row: dict[str, str]) -> bool:
    return row["volume_m3"] in ("", "nan")


@pytest.fixture(scope="module")
def faulty_run(wf_site: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One copy of the tiny site with one fault per added date, and two folders that are not dates.

    - ``2020-04-01``: an empty date folder, sorting before every real date;
    - ``2020-05-01``: three black (all-zero) uint16 scenes;
    - ``2020-05-02``: one scene left, plus one whose file name has a space;
    - ``2020-05-03``: an RPC without one coefficient line, one with a NaN coefficient, one missing;
    - ``2020-05-04``: a neighbour's RPC copied onto the first scene;
    - ``2021-01-01``: every scene truncated to 1000 bytes, after the good dates;
    - ``2020-13-45`` (with a scene inside) and ``latest``: folders that are not dates.
    """
    assert site_dates(wf_site) == list(GOOD)
    root = tmp_path_factory.mktemp("faulty")
    site = root / "site"
    shutil.copytree(wf_site, site)
    (site / EMPTY).mkdir()
    for tif in scenes(site, copy_date(site, GOOD[1], BLACK).name):
        blacken(tif)
    one = scenes(site, copy_date(site, GOOD[1], ONE).name)
    remove_scene(one[2])
    for f in scene_files(one[1]):
        f.rename(f.with_name("scene two" + f.name[len(one[1].stem):]))
    bad = scenes(site, copy_date(site, GOOD[1], RPCS).name)
    drop_rpc_line(bad[0])
    nan_rpc_coefficient(bad[1])
    rpc_of(bad[2]).unlink()
    swapped = scenes(site, copy_date(site, GOOD[1], SWAPPED).name)
    rpc_of(swapped[0]).write_text(rpc_of(swapped[1]).read_text())
    for tif in scenes(site, copy_date(site, GOOD[1], CUT).name):
        tif.write_bytes(tif.read_bytes()[:1000])
    (site / "2020-13-45").mkdir()
    shutil.copy2(scenes(site, GOOD[0])[0], site / "2020-13-45")
    (site / "latest").mkdir()
    work = root / "work"
    snakemake(site, work, "tiny")  # exits 0, or the test fails with the log
    return site, work


# --- row: an RPC with a missing coefficient line, a NaN coefficient, a missing _RPC.TXT ---
def test_rpc_faults_exclude_their_scenes(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    site, work = faulty_run
    inventory = _strict_json(work / f"results/inventory/{RPCS}.json")
    reasons = {Path(e["path"]).name: e["reason"] for e in inventory["excluded"]}
    tifs = scenes(site, RPCS)
    assert sorted(reasons) == [t.name for t in tifs]
    assert "LINE_NUM_COEFF" in reasons[tifs[0].name] and rpc_of(tifs[0]).name in reasons[tifs[0].name]
    assert "NaN" in reasons[tifs[1].name] and rpc_of(tifs[1]).name in reasons[tifs[1].name]
    assert "missing RPC" in reasons[tifs[2].name]
    log = (work / "logs" / "features" / f"{RPCS}.log").read_text()
    for tif in tifs:  # the features stage names the file instead of raising
        assert tif.stem in log
    flags = _qa_flags(work, RPCS)
    assert {"bad_rpc", "unusable", "no_scene"} <= set(flags)
    row = read_volumes(work)[RPCS]
    assert "bad_rpc" in row["flags"] and _unknown(row)
    _assert_isolated(work, tiny_run, GOOD)


# --- row: a date whose scenes are black uint16 images ---
def test_black_date_is_unusable_and_isolated(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    _, work = faulty_run
    assert {"unusable", "featureless"} <= set(_qa_flags(work, BLACK))
    row = read_volumes(work)[BLACK]
    assert "featureless" in row["flags"] and _unknown(row)  # not 0 m3
    _assert_isolated(work, tiny_run, GOOD)


# --- row: an empty date folder sorting before the others ---
def test_empty_first_folder_is_not_the_reference(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    site, work = faulty_run
    for date in GOOD:
        assert _strict_json(work / f"results/aligned/{date}.json")["reference_date"] == GOOD[0]
    vols, ref = read_volumes(work), read_volumes(tiny_run)
    assert {"unusable", "no_scene"} <= set(vols[EMPTY]["flags"].split(";")) and _unknown(vols[EMPTY])
    for date in GOOD:
        assert "align_" not in vols[date]["flags"]
        for k in ("shift_x_m", "shift_y_m", "shift_z_m"):
            assert float(vols[date][k]) == pytest.approx(float(ref[date][k]), abs=0.05)
    listing = _strict_json(work / "results/site/listing.json")
    assert any(p["path"] == str(site / EMPTY) for p in listing["skipped"])
    _assert_isolated(work, tiny_run, GOOD)


# --- rows: a date left with one scene; a space in a scene file name ---
def test_one_scene_date_and_a_name_with_a_space(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    site, work = faulty_run
    inventory = _strict_json(work / f"results/inventory/{ONE}.json")
    assert [Path(e["path"]).name for e in inventory["excluded"]] == ["scene two.tif"]
    assert "space" in inventory["excluded"][0]["reason"] and inventory["excluded"][0]["kind"] == "bad_scene_name"
    assert {"unusable", "one_scene", "bad_scene_name"} <= set(_qa_flags(work, ONE))
    assert _unknown(read_volumes(work)[ONE])
    _assert_isolated(work, tiny_run, GOOD)


# --- row: a neighbour's RPC swapped onto a scene ---
def test_swapped_rpc_flags_the_bundle(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    site, work = faulty_run
    report = _strict_json(work / f"results/bundle/{SWAPPED}/report.json")
    assert "rms_before_implausible" in report["flags"], report["flags"]
    assert {"unusable", "bundle_failed", "bundle:rms_before_implausible", "inventory:duplicate_rpc"} <= set(
        _qa_flags(work, SWAPPED))
    (note,) = _strict_json(work / f"results/inventory/{SWAPPED}.json")["notes"]  # which file: one of these two
    assert {note["path"], note["reason"].split()[3].rstrip(":")} == {str(rpc_of(t)) for t in scenes(site, SWAPPED)[:2]}
    assert _unknown(read_volumes(work)[SWAPPED])
    _assert_isolated(work, tiny_run, GOOD)


# --- row: a date whose every scene is corrupt: a flagged row with an unknown volume, not a failed run ---
def test_unusable_date_is_a_flagged_row(faulty_run: tuple[Path, Path], tiny_run: Path) -> None:
    site, work = faulty_run
    vols = read_volumes(work)
    assert set(vols) == {*GOOD, EMPTY, BLACK, ONE, RPCS, SWAPPED, CUT}
    assert _unknown(vols[CUT]) and "no_valid_scene" in vols[CUT]["flags"] and "no_dsm" in vols[CUT]["flags"]
    assert {"unusable", "no_scene", "bad_image"} <= set(_qa_flags(work, CUT))
    assert all(float(vols[d]["volume_m3"]) > 0 for d in GOOD)
    _assert_isolated(work, tiny_run, GOOD)


# --- row: a date folder named 2020-13-45 or latest ---
def test_skipped_folders_are_recorded(faulty_run: tuple[Path, Path]) -> None:
    site, work = faulty_run
    skipped = {p["path"]: p["reason"] for p in _strict_json(work / "results/provenance/provenance.json")["skipped"]}
    for name in ("2020-13-45", "latest"):
        assert "not a date" in skipped[str(site / name)]
        assert str(site / name) in (work / "results/plots/qa_table.html").read_text()
    assert "2020-13-45" not in read_volumes(work)


# --- row: alignment failed / JSON with bare NaN / the align_align_failed spelling ---
def test_no_bare_nan_no_zero_shift_for_unaligned_dates(faulty_run: tuple[Path, Path]) -> None:
    _, work = faulty_run
    for sub in ("qa", "aligned", "inventory", "dsm_merged"):
        for f in (work / "results" / sub).glob("*.json"):
            _strict_json(f)
    vols = read_volumes(work)
    for date in (EMPTY, BLACK, ONE, RPCS, SWAPPED, CUT):  # not aligned: shifts unknown, not 0.0
        assert all(vols[date][k] == "" for k in ("shift_x_m", "shift_y_m", "shift_z_m")), vols[date]
    assert "align_align" not in (work / "results/volumes.csv").read_text()


def test_strict_stops_on_the_unusable_dates(faulty_run: tuple[Path, Path], tmp_path: Path) -> None:
    site, work = faulty_run
    strict = tmp_path / "strict"
    shutil.copytree(work, strict, ignore=shutil.ignore_patterns("locks"))  # only the series jobs rerun
    proc = snakemake(site, strict, "tiny", config=["strict=True"], check=False)
    assert proc.returncode != 0 and BLACK in proc.stdout + proc.stderr and CUT in proc.stdout + proc.stderr


# --- rows: every date unusable; the AOI outside every scene (validation cannot sink the run) ---
def test_aoi_outside_every_scene(wf_site: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    shutil.copytree(wf_site, site)
    move_aoi_away(site)
    work = tmp_path / "work"
    snakemake(site, work, "tiny")
    vols = read_volumes(work)
    assert sorted(vols) == list(GOOD)
    for date in GOOD:
        assert {"unusable", "no_scene", "outside_aoi"} <= set(vols[date]["flags"].split(";")) and _unknown(vols[date])
    validation = _strict_json(work / "results/validation/validation.json")
    assert validation["status"] == "insufficient_data" and validation["n_usable_dates"] == 0
    assert (work / "results/provenance/provenance.json").exists()
    proc = snakemake(site, work, "tiny", config=["strict=True"], check=False)
    assert proc.returncode != 0


# --- row: one truncated scene on one date (and an RPC fault on a usable date) ---
def test_scene_faults_on_usable_dates_equal_the_site_without_those_scenes(wf_site: Path, tmp_path: Path) -> None:
    """Against the same site without the faulty scenes; the second run in the same folder also
    exercises the revision log (item 7): the previous run's volume and the change, per date."""
    clean, faulty = tmp_path / "clean", tmp_path / "faulty"
    shutil.copytree(wf_site, clean)
    shutil.copytree(wf_site, faulty)
    truncate(scenes(faulty, GOOD[0])[2])
    remove_scene(scenes(clean, GOOD[0])[2])
    nan_rpc_coefficient(scenes(faulty, GOOD[1])[0])
    remove_scene(scenes(clean, GOOD[1])[0])
    work = tmp_path / "work"
    snakemake(clean, work, "tiny")
    without = read_volumes(work)
    keep = tmp_path / "without"
    shutil.copytree(work / "results", keep / "results")
    snakemake(faulty, work, "tiny")
    vols = read_volumes(work)
    _assert_isolated(work, keep, GOOD)
    assert "bad_image" in vols[GOOD[0]]["flags"] and "bad_rpc" in vols[GOOD[1]]["flags"]
    assert all("unusable" not in vols[d]["flags"] for d in GOOD)
    inventory = _strict_json(work / f"results/inventory/{GOOD[0]}.json")
    assert [Path(e["path"]).name for e in inventory["excluded"]] == [scenes(faulty, GOOD[0])[2].name]
    assert "truncated" in inventory["excluded"][0]["reason"] and "excluded" in vols[GOOD[0]]["flags"]
    with open(work / "results/volumes_revisions.csv") as f:
        revisions = {r["date"]: r for r in csv.DictReader(f)}
    for date in GOOD:
        prev, now = float(revisions[date]["previous_volume_m3"]), float(revisions[date]["volume_m3"])
        assert prev == pytest.approx(float(without[date]["volume_m3"]), abs=1e-3)
        assert now == pytest.approx(float(vols[date]["volume_m3"]), abs=1e-3)
        assert float(revisions[date]["change_m3"]) == pytest.approx(now - prev, abs=1e-3)


# --- row: the same pixels and RPCs under other file names ---
def test_renaming_every_scene_leaves_volumes_byte_identical(wf_site: Path, tmp_path: Path) -> None:
    """Names without a time and no metadata: the acquisition times tie, only the data can order the scenes.

    On the first date only (the order is decided date by date; one date halves the two runs)."""
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(wf_site, a, ignore=lambda d, names: [GOOD[1]] if Path(d) == wf_site else [])
    assert site_dates(a) == [GOOD[0]]
    strip_metadata(a)
    shutil.copytree(a, b)
    rename_scenes(a, "scene", reverse=False)
    rename_scenes(b, "yard", reverse=True)
    assert sorted(p.stem for p in (a / GOOD[0]).glob("*.tif")) == ["scene_1", "scene_2", "scene_3"]
    for site in (a, b):
        snakemake(site, tmp_path / f"work_{site.name}", "tiny")
    table_a = (tmp_path / "work_a/results/volumes.csv").read_bytes()
    assert table_a == (tmp_path / "work_b/results/volumes.csv").read_bytes()
    assert not math.isnan(float(read_volumes(tmp_path / "work_a")[GOOD[0]]["volume_m3"]))


# --- row: measurements.csv with negative tonnes, or malformed: refused before anything runs ---
# (every message of the row checks is tested on io.read_measurements_csv in tests/test_validate.py;
# here, that a bad value and a bad date stop the DAG with it)
@pytest.mark.parametrize(("text", "message"), [
    ("date,tonnes\n2020-04-13,100\n2020-04-25,-5\n", "row 3: tonnes '-5'"),
    ("date,tonnes\n2020-04-13,1\n2020-04-31,2\n", "row 3: bad date '2020-04-31'"),
])  # fmt: skip
def test_bad_measurements_stop_the_dag(wf_site: Path, tmp_path: Path, text: str, message: str) -> None:
    bad = tmp_path / "measurements.csv"
    bad.write_text(text)
    proc = snakemake(wf_site, tmp_path / "work", "tiny", "-n", config=[f"measurements={bad}"], check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and str(bad) in out and message in out, out[-2000:]
    assert not (tmp_path / "work" / "results").exists()


def test_bad_aoi_stops_the_dag(wf_site: Path, tmp_path: Path) -> None:
    bad = tmp_path / "aoi.geojson"
    bad.write_text('{"type": "Point", "coordinates": [0, 0]}')
    proc = snakemake(wf_site, tmp_path / "work", "tiny", "-n", config=[f"aoi={bad}"], check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and str(bad) in out and "Polygon" in out, out[-2000:]



def test_without_a_ground_height_each_date_estimates_it_and_a_configured_one_wins(wf_site: Path, tmp_path: Path) -> None:
    aoi = json.loads((wf_site / "aoi.geojson").read_text())
    for feat in aoi["features"]:
        feat["properties"].pop("ground_alt_m")
    bare = tmp_path / "aoi.geojson"
    bare.write_text(json.dumps(aoi))
    date = sorted(p.name for p in wf_site.iterdir() if p.name[:2] == "20")[0]
    target = f"results/ground/{date}.json"
    snakemake(wf_site, tmp_path / "est", "tiny", "--", target, config=[f"aoi={bare}"])
    est = json.loads((tmp_path / "est" / target).read_text())
    # truth only measures: the simulator's ground is 30 m, its RPC height offsets 55 m
    assert est["source"] == "tie_points" and abs(est["ground_alt_m"] - 30.0) < 6.0 and est["n_tie_points"] > 300, est
    assert "ground height estimated from" in (tmp_path / "est" / "logs" / "ground" / f"{date}.log").read_text()
    snakemake(wf_site, tmp_path / "cfg", "tiny", "--", target, config=[f"aoi={bare}", "ground_alt_m=31.0"])
    cfg = json.loads((tmp_path / "cfg" / target).read_text())
    assert (cfg["source"], cfg["ground_alt_m"], cfg["n_tie_points"]) == ("config", 31.0, 0)
    snakemake(wf_site, tmp_path / "aoi", "tiny", "--", target, config=["ground_alt_m=31.0"])
    assert json.loads((tmp_path / "aoi" / target).read_text())["source"] == "aoi"  # the AOI's 30 m wins


def test_no_site_dir_stops_with_how_to_give_it(tmp_path: Path) -> None:
    from stockvol.demo import REPO

    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--snakefile", str(REPO / "Snakefile"),
                           "--directory", str(tmp_path), "--configfile", str(REPO / "config" / "config.yaml")],
                          capture_output=True, text=True)  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "site_dir is not set: give the site folder with --config site_dir=DIR" in out, out
