"""Archives of a run: member names, manifest hashes, refusal when an input changed since the run."""

from __future__ import annotations

import hashlib
import tarfile
from pathlib import Path

import pytest

from stockvol import archive, io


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


def test_input_member_below_and_outside_the_site() -> None:
    assert archive.input_member("/s/2020-01-01/x.tif", "/s") == "inputs/2020-01-01/x.tif"
    assert archive.input_member("/t/aoi.geojson", "/s") == "inputs/_external/aoi.geojson"


def test_output_files_are_the_final_outputs_only(tmp_path: Path) -> None:
    _, run = _fake_run(tmp_path)
    assert archive.output_files(run) == ["results/volume/2020-04-13.json", "results/volumes.csv"]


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
