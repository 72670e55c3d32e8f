"""Issue #15 acceptance on the tiny site: archive a run, verify it; a changed scene; a changed config."""

from __future__ import annotations

import contextlib
import io
import shutil
import tarfile
from collections.abc import Callable
from pathlib import Path

import pytest

from stockvol import archive, cli, verify


@pytest.fixture(scope="module")
def archives(tiny_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The tiny run archived with its inputs and with ``--no-inputs``."""
    out = tmp_path_factory.mktemp("archives")
    full, bare = out / "run.tar.gz", out / "run_no_inputs.tar.gz"
    assert cli.main(["archive", str(tiny_run), str(full)]) == 0
    assert cli.main(["archive", "--no-inputs", str(tiny_run), str(bare)]) == 0
    return full, bare


def _repack(src: Path, dst: Path, tmp: Path, edit: Callable[[Path], None]) -> Path:
    """A copy of the archive ``src`` with ``edit`` applied to its unpacked files (manifest left as it was)."""
    root = tmp / "unpacked"
    with tarfile.open(src) as tar:
        names = tar.getnames()
        tar.extractall(root, filter="data")
    edit(root)
    with tarfile.open(dst, "w:gz") as tar:
        for name in names:
            tar.add(root / name, arcname=name, recursive=False)
    return dst


def test_archive_holds_the_run(archives: tuple[Path, Path], tiny_run: Path, tmp_path: Path) -> None:
    full, bare = archives
    manifest = archive.extract_archive(full, tmp_path / "full")
    names = {m["name"] for m in manifest["members"]}
    assert {"config.yaml", "requirements.lock", "results/provenance/provenance.json", "results/volumes.csv",
            "results/piles/piles.geojson", "results/validation/validation.json"} <= names  # fmt: skip
    digests = {d["name"]: d["content_sha256"] for d in manifest["digests"]}
    for name in archive.output_files(tiny_run):
        assert name in names or name in digests, name
    assert digests and all(n.endswith("_std.tif") and archive.raster_digest(tiny_run / n) == d for n, d in digests.items())
    dsms = [m for m in manifest["members"] if "content_sha256" in m]
    assert dsms and all(m["content_sha256"] == archive.raster_digest(tiny_run / m["name"]) for m in dsms)
    assert any(n.startswith("results/volume/") for n in names)
    scenes = [r for r in manifest["inputs"] if r["path"].endswith(".tif")]
    assert scenes and all(f"inputs/{r['path']}" in names for r in manifest["inputs"])
    assert manifest["code"]["commit"] and manifest["lock_matches_run"]
    assert archive.edited_members(manifest, tmp_path / "full") == []
    bare_manifest = archive.extract_archive(bare, tmp_path / "bare")
    assert bare_manifest["inputs"] == manifest["inputs"]
    assert not any(m["name"].startswith("inputs/") for m in bare_manifest["members"])
    inputs_and_outputs = sum(m["size"] for m in manifest["members"] if m["name"].startswith(("inputs/", "results/")))
    assert full.stat().st_size <= 1.1 * inputs_and_outputs
    assert bare.stat().st_size <= 20e6


@pytest.fixture(scope="module")
def untouched_rerun(archives: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[int, str, Path]:
    """``stockvol verify`` of the untouched archive, re-run from scratch in a kept folder: exit code, output, folder."""
    full, _ = archives
    keep = tmp_path_factory.mktemp("verify") / "rerun"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):  # the CLI prints its verdict on stdout
        code = cli.main(["verify", str(full), "--keep", str(keep)])
    return code, out.getvalue(), keep


@pytest.mark.allow_warnings  # the working tree of a test run may be dirty
def test_verify_of_an_untouched_archive_is_identical(untouched_rerun: tuple[int, str, Path]) -> None:
    code, out, keep = untouched_rerun
    assert (code, out) == (0, "identical\n")
    assert (keep / "run" / "results" / "volumes.csv").is_file()


def test_verify_names_a_changed_scene_and_stops(archives: tuple[Path, Path], wf_site: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    full, bare = archives
    site = tmp_path / "site"
    shutil.copytree(wf_site, site)
    scene = sorted(site.glob("20*/*.tif"))[-1]
    data = bytearray(scene.read_bytes())
    data[len(data) // 2] ^= 0x01
    scene.write_bytes(bytes(data))
    assert cli.main(["verify", str(bare), "--site", str(site), "--keep", str(tmp_path / "v1")]) == 1
    out = capsys.readouterr().out
    assert str(scene) in out and "input changed" in out and out.count("input ") == 1
    assert not (tmp_path / "v1" / "run").exists()  # no re-run on other inputs

    def flip(root: Path) -> None:
        member = root / "inputs" / scene.relative_to(site)
        member.write_bytes(bytes(data))

    edited = _repack(full, tmp_path / "edited.tar.gz", tmp_path, flip)
    same, diffs = verify.verify(edited, None, tmp_path / "v2")
    assert not same
    assert [(Path(d.file).name, d.what) for d in diffs if d.what == "input changed"] == [(scene.name, "input changed")]
    assert f"inputs/{scene.relative_to(site)}" in {d.file for d in diffs}


@pytest.mark.allow_warnings
def test_verify_reports_the_outputs_a_changed_config_changes(archives: tuple[Path, Path], tmp_path: Path,
                                                             untouched_rerun: tuple[int, str, Path]) -> None:  # fmt: skip
    """The edited archive is verified in the untouched archive's re-run folder, from-scratch identical above:
    Snakemake re-runs only the jobs the changed value feeds (as for a user who edits the config), the
    comparison is against the archive as always."""
    full, _ = archives
    _, _, keep = untouched_rerun
    dsms = sorted((keep / "run" / "results" / "dsm_merged").glob("*.tif"))
    stamps = [p.stat().st_mtime_ns for p in dsms]

    def lower_min_height(root: Path) -> None:
        config = root / archive.CONFIG
        text = config.read_text()
        assert "min_height_m: 3.0" in text
        config.write_text(text.replace("min_height_m: 3.0", "min_height_m: 2.0"))

    edited = _repack(full, tmp_path / "edited.tar.gz", tmp_path, lower_min_height)
    same, diffs = verify.verify(edited, None, keep)
    assert not same
    assert dsms and [p.stat().st_mtime_ns for p in dsms] == stamps  # the stereo was not re-run
    table = verify.format_table(diffs)
    assert "config.yaml" in table and "edited after archiving" in table
    strict = [d for d in diffs if d.file == "results/volumes.csv" and d.what.startswith("volume_strict_m3")]
    assert strict and strict[0].max_abs_diff and strict[0].max_abs_diff > 0, table
    assert not [d for d in diffs if d.file.startswith("results/dsm_merged/")], table  # the DSMs do not depend on it
