"""Archives of a run: member names, manifest hashes, refusal when an input changed since the run."""

from __future__ import annotations

import hashlib
import tarfile
from pathlib import Path

import numpy as np
import pytest

from stockvol import archive, io
from stockvol.grid import Grid

GRID = Grid(32736, 400000.0, 6800000.0, 1.0, 300, 260)


def _fake_run(tmp_path: Path) -> tuple[Path, Path]:
    """A finished run's files (provenance, two outputs) on a site of one scene and an AOI."""
    site, run = tmp_path / "site", tmp_path / "run"
    scene = site / "2020-04-13" / "a.tif"
    scene.parent.mkdir(parents=True)
    scene.write_bytes(b"scene")
    (site / "aoi.geojson").write_text("{}")
    inputs = {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in (scene, site / "aoi.geojson")}
    io.write_json(run / "results/provenance/provenance.json", {"inputs_sha256": inputs, "config": {"site_dir": str(site)}})
    io.write_text(run / "results/provenance/config.yaml", f"site_dir: {site}\nseed: 0\n")
    io.write_text(run / "results/volumes.csv", "date,volume_m3\n2020-04-13,1.0\n")
    io.write_json(run / "results/volume/2020-04-13.json", {"volume_m3": 1.0})
    io.write_text(run / "results/validation/plots/.snakemake_timestamp", "")
    io.write_text(run / "results/series.nc", "not an archived output")
    return site, run


def _dsm(seed: int = 0) -> np.ndarray:
    """Heights of a noisy 300 x 260 m yard (30 m above the ellipsoid, piles to 20 m), a void corner."""
    rng = np.random.default_rng(seed)
    dsm = 30.0 + 20.0 * np.exp(-((np.arange(300) - 150.0) ** 2) / 3000.0)[None, :] + rng.normal(0, 0.1, (260, 300))
    dsm[:20, :30] = np.nan
    return dsm.astype(np.float32)


def _with_rasters(run: Path) -> Path:
    io.write_raster(run / "results/dsm_merged/2020-04-13.tif", _dsm(), GRID)
    io.write_raster(run / "results/dsm_merged/2020-04-13_std.tif", np.abs(_dsm(1) - _dsm(2)), GRID)
    io.write_raster(run / "results/dsm_merged/2020-04-13_count.tif", np.full(GRID.shape, 3, np.uint8), GRID, nodata=None)
    return run


def test_input_member_below_and_outside_the_site() -> None:
    assert archive.input_member("/s/2020-01-01/x.tif", "/s") == "inputs/2020-01-01/x.tif"
    assert archive.input_member("/t/aoi.geojson", "/s") == "inputs/_external/aoi.geojson"


def test_output_files_are_the_final_outputs_only(tmp_path: Path) -> None:
    _, run = _fake_run(tmp_path)
    assert archive.output_files(run) == ["results/volume/2020-04-13.json", "results/volumes.csv"]


def test_raster_digest_is_the_grid_and_values_not_the_encoding(tmp_path: Path) -> None:
    io.write_raster(tmp_path / "a.tif", _dsm(), GRID)
    archive.write_bounded(tmp_path / "a.tif", tmp_path / "lossless.tif", max_error_m=0.0)
    assert archive.raster_digest(tmp_path / "lossless.tif") == archive.raster_digest(tmp_path / "a.tif")
    changed = _dsm()
    changed[100, 100] += 1e-4  # below any bound the archive uses: still another raster
    io.write_raster(tmp_path / "b.tif", changed, GRID)
    assert archive.raster_digest(tmp_path / "b.tif") != archive.raster_digest(tmp_path / "a.tif")
    io.write_raster(tmp_path / "c.tif", _dsm(), Grid(32736, 400001.0, 6800000.0, 1.0, 300, 260))
    assert archive.raster_digest(tmp_path / "c.tif") != archive.raster_digest(tmp_path / "a.tif")


@pytest.mark.allow_warnings  # the fake run records no lock file
def test_merged_dsm_archived_within_the_bound_std_by_digest_only(tmp_path: Path) -> None:
    _, run = _fake_run(tmp_path)
    _with_rasters(run)
    manifest = archive.create_archive(run, tmp_path / "a.tar.gz", include_inputs=False)
    members = {m["name"]: m for m in manifest["members"]}
    dsm = members["results/dsm_merged/2020-04-13.tif"]
    assert dsm["content_sha256"] == archive.raster_digest(run / dsm["name"])
    assert dsm["max_abs_error_m"] == archive.RASTER_MAX_ERROR_M and dsm["size"] < dsm["run_size"]
    assert "content_sha256" not in members["results/dsm_merged/2020-04-13_count.tif"]  # archived as it is
    assert "results/dsm_merged/2020-04-13_std.tif" not in members
    assert manifest["digests"] == [{
        "name": "results/dsm_merged/2020-04-13_std.tif", "size": (run / "results/dsm_merged/2020-04-13_std.tif").stat().st_size,
        "content_sha256": archive.raster_digest(run / "results/dsm_merged/2020-04-13_std.tif"),
    }]  # fmt: skip
    root = tmp_path / "x"
    archive.extract_archive(tmp_path / "a.tar.gz", root)
    assert archive.edited_members(manifest, root) == []
    (archived, grid), (original, _) = io.read_raster(root / dsm["name"]), io.read_raster(run / dsm["name"])
    assert grid == GRID and np.array_equal(np.isnan(archived), np.isnan(original))
    error = np.nanmax(np.abs(archived - original))
    assert 0 < error <= archive.RASTER_MAX_ERROR_M  # lossy, within the bound
    count, _ = io.read_raster(root / "results/dsm_merged/2020-04-13_count.tif")
    assert np.all(count == 3)


@pytest.mark.allow_warnings  # the fake run records no lock file
def test_archive_manifest_lists_every_member_with_its_hash(tmp_path: Path) -> None:
    _, run = _fake_run(tmp_path)
    out = tmp_path / "a.tar.gz"
    manifest = archive.create_archive(run, out)
    with tarfile.open(out) as tar:
        names = tar.getnames()
    assert names[0] == archive.MANIFEST
    assert sorted(m["name"] for m in manifest["members"]) == sorted(names[1:])
    assert {"config.yaml", "inputs/2020-04-13/a.tif", "inputs/aoi.geojson", "results/volumes.csv"} <= set(names)
    root = tmp_path / "x"
    assert archive.extract_archive(out, root) == manifest
    assert archive.edited_members(manifest, root) == []
    (root / "results/volumes.csv").write_text("date,volume_m3\n2020-04-13,2.0\n")
    assert archive.edited_members(manifest, root) == [("results/volumes.csv", "differs from the manifest (edited after archiving)")]


@pytest.mark.allow_warnings
def test_no_inputs_lists_them_only(tmp_path: Path) -> None:
    site, run = _fake_run(tmp_path)
    manifest = archive.create_archive(run, tmp_path / "a.tar.gz", include_inputs=False)
    assert not any(m["name"].startswith("inputs/") for m in manifest["members"])
    assert [r["path"] for r in manifest["inputs"]] == ["2020-04-13/a.tif", "aoi.geojson"]
    assert manifest["inputs"][0]["sha256"] == hashlib.sha256(b"scene").hexdigest()


def test_an_input_changed_since_the_run_stops_the_archive(tmp_path: Path) -> None:
    site, run = _fake_run(tmp_path)
    (site / "2020-04-13" / "a.tif").write_bytes(b"scenf")
    with pytest.raises(archive.ArchiveError, match=r"a\.tif: changed since the run"):
        archive.create_archive(run, tmp_path / "a.tar.gz")


def test_not_a_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(archive.ArchiveError, match="finished run"):
        archive.create_archive(tmp_path, tmp_path / "a.tar.gz")
