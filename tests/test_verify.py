"""verify's comparisons (tables, rasters, JSON) and where it reads the inputs from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_archive import _fake_run, _with_rasters

from stockvol import archive, io, verify


def test_tables_compare_numerically_nan_equals_nan() -> None:
    a = [{"date": "2020-01-01", "volume_m3": "100.0", "flags": ""}, {"date": "2020-02-01", "volume_m3": "nan", "flags": ""}]
    b = [{"date": "2020-01-01", "volume_m3": "100.00", "flags": ""}, {"date": "2020-02-01", "volume_m3": "nan", "flags": ""}]
    assert verify.compare_tables("v.csv", a, b) == []
    b[1] = {"date": "2020-02-01", "volume_m3": "7.5", "flags": "low_coverage"}
    diffs = verify.compare_tables("v.csv", a, b)
    assert [d.what.split(":")[0] for d in diffs] == ["volume_m3", "flags"]
    assert diffs[0].archived == "nan" and diffs[0].rerun == "7.5" and diffs[0].max_abs_diff is None
    assert verify.compare_tables("v.csv", a, a[:1])[0].what == "rows"


def test_table_difference_is_the_largest_one() -> None:
    a = [{"date": "d1", "v": "1.0"}, {"date": "d2", "v": "2.0"}]
    b = [{"date": "d1", "v": "1.5"}, {"date": "d2", "v": "4.0"}]
    (d,) = verify.compare_tables("v.csv", a, b)
    assert d.max_abs_diff == 2.0 and d.what == "v: 2 of 2 rows (first: d1)"


def test_rasters_max_abs_difference_and_voids() -> None:
    a = np.array([[1.0, np.nan], [3.0, 4.0]], dtype=np.float32)
    assert verify.compare_arrays("d.tif", a, a.copy()) == []
    b = a.copy()
    b[1, 1] = 4.25
    b[1, 0] = np.nan
    diffs = verify.compare_arrays("d.tif", a, b)
    assert diffs[0].what.startswith("voids: 1 cells")
    assert diffs[1].max_abs_diff == 0.25
    assert verify.compare_arrays("d.tif", a, a[:1])[0].what == "shape"


def test_json_compared_leaf_by_leaf() -> None:
    a = {"volume_m3": 10.0, "piles": [{"id": 1, "v": 2.0}], "flags": []}
    assert verify.compare_json("v.json", a, {"volume_m3": 10.0, "piles": [{"id": 1, "v": 2.0}], "flags": []}) == []
    (d,) = verify.compare_json("v.json", a, {"volume_m3": 12.0, "piles": [{"id": 1, "v": 2.0}], "flags": ["x"]})
    assert d.what == "2 of 4 values (first: volume_m3)" and d.max_abs_diff == 2.0


def test_table_format_has_one_line_per_difference() -> None:
    text = verify.format_table([verify.Difference("a.csv", "v", "1", "2", 1.0), verify.Difference("b.tif", "grid")])
    assert text.splitlines()[0].split() == ["file", "what", "archived", "re-run", "max", "|diff|"]
    assert len(text.splitlines()) == 3 and "b.tif" in text


def _manifest(included: bool) -> dict:
    return {
        "inputs_included": included, "site_dir": "/orig/site", "run_dir": "/orig/run",
        "inputs": [
            {"path": "2020-01-01/a.tif", "original": "/orig/site/2020-01-01/a.tif", "sha256": "0" * 64},
            {"path": "_external/aoi.geojson", "original": "/else/aoi.geojson", "sha256": "1" * 64},
        ],
    }  # fmt: skip


def test_inputs_come_from_the_archive_the_site_or_the_original_paths(tmp_path: Path) -> None:
    site, files = verify.locate_inputs(_manifest(True), None, tmp_path)
    assert site == tmp_path / "inputs" and files["2020-01-01/a.tif"] == tmp_path / "inputs/2020-01-01/a.tif"
    site, files = verify.locate_inputs(_manifest(False), None, tmp_path)
    assert site == Path("/orig/site") and files["_external/aoi.geojson"] == Path("/else/aoi.geojson")
    site, files = verify.locate_inputs(_manifest(False), tmp_path / "s", tmp_path)
    assert files["2020-01-01/a.tif"] == tmp_path / "s/2020-01-01/a.tif"
    assert files["_external/aoi.geojson"] == Path("/else/aoi.geojson")  # not in the site: the original path


def test_missing_and_changed_inputs_are_named(tmp_path: Path) -> None:
    (tmp_path / "s/2020-01-01").mkdir(parents=True)
    (tmp_path / "s/2020-01-01/a.tif").write_bytes(b"x")
    _, files = verify.locate_inputs(_manifest(False), tmp_path / "s", tmp_path)
    files["_external/aoi.geojson"] = tmp_path / "nowhere.geojson"
    problems = verify.input_problems(_manifest(False), files)
    assert [(Path(p.file).name, p.what) for p in problems] == [("a.tif", "input changed"), ("nowhere.geojson", "input missing")]


def test_rerun_config_moves_the_site_and_an_external_aoi(tmp_path: Path) -> None:
    manifest = _manifest(True)
    (tmp_path / "inputs/_external").mkdir(parents=True)
    (tmp_path / "inputs/_external/aoi.geojson").write_text("{}")
    _, files = verify.locate_inputs(manifest, None, tmp_path)
    config = {"site_dir": "/orig/site", "aoi": "/else/aoi.geojson", "measurements": "", "seed": 0}
    out = verify.rerun_config(config, manifest, tmp_path / "inputs", files)
    assert out["site_dir"] == str((tmp_path / "inputs").resolve())
    assert out["aoi"] == str((tmp_path / "inputs/_external/aoi.geojson").resolve())
    assert out["measurements"] == "" and out["seed"] == 0 and config["site_dir"] == "/orig/site"


def _archived_run(tmp_path: Path) -> tuple[Path, Path, dict]:
    """A run with a merged DSM and its std raster, its archive unpacked, and the manifest."""
    _, run = _fake_run(tmp_path)
    _with_rasters(run)
    manifest = archive.create_archive(run, tmp_path / "a.tar.gz", include_inputs=False)
    root = tmp_path / "unpacked"
    archive.extract_archive(tmp_path / "a.tar.gz", root)
    return run, root, manifest


@pytest.mark.allow_warnings  # the fake run records no lock file
def test_a_rerun_equal_to_the_run_is_identical_to_its_bounded_archive(tmp_path: Path) -> None:
    run, root, manifest = _archived_run(tmp_path)
    assert verify.compare_outputs(root, run, manifest) == []


@pytest.mark.allow_warnings
def test_a_dsm_changed_below_or_beyond_the_archive_bound_is_reported(tmp_path: Path) -> None:
    run, root, manifest = _archived_run(tmp_path)
    name = "results/dsm_merged/2020-04-13.tif"
    dsm, grid = io.read_raster(run / name)
    dsm[50, 60] += 1e-4  # below the archive's precision: the digest still sees it
    io.write_raster(run / name, dsm, grid)
    (d,) = verify.compare_outputs(root, run, manifest)
    assert d.file == name and d.what.startswith("content SHA-256: values differ, all within")
    dsm[50:52, 60] += 0.25
    io.write_raster(run / name, dsm, grid)
    (d,) = verify.compare_outputs(root, run, manifest)
    assert d.what == "values: 2 of 77400 cells beyond the archive's ±0.0005 m" and abs(d.max_abs_diff - 0.25) < 1e-3


@pytest.mark.allow_warnings
def test_a_std_raster_is_compared_by_digest_and_a_missing_one_named(tmp_path: Path) -> None:
    run, root, manifest = _archived_run(tmp_path)
    name = "results/dsm_merged/2020-04-13_std.tif"
    std, grid = io.read_raster(run / name)
    std[0, 0] = 5.0
    io.write_raster(run / name, std, grid)
    (d,) = verify.compare_outputs(root, run, manifest)
    assert d.file == name and d.what.startswith("content SHA-256 (not archived")
    (run / name).unlink()
    assert [(d.file, d.what) for d in verify.compare_outputs(root, run, manifest)] == [(name, "missing from the re-run")]
    io.write_raster(run / "results/dsm_merged/2020-05-01.tif", std, grid)
    assert ("results/dsm_merged/2020-05-01.tif", "only in the re-run") in [
        (d.file, d.what) for d in verify.compare_outputs(root, run, manifest)]
