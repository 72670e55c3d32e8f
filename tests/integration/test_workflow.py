"""The workflow as a user runs it: lint, incremental DAG, faults, determinism, bad input."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rasterio

from stockvol.demo import REPO, snakemake_command
from wf_utils import ENV, planned_jobs, read_volumes, snakemake

pytestmark = pytest.mark.slow
SERIES_RULES = {"volume", "validate", "plots", "provenance", "listing"}  # listing: the site's dates changed


def test_lint_is_clean(wf_site: Path, tmp_path: Path) -> None:
    proc = snakemake(wf_site, tmp_path, "tiny", "--lint", check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Congratulations" in proc.stdout + proc.stderr


def test_slurm_profile_builds_the_dag(wf_site: Path, tmp_path: Path) -> None:
    """The cluster profile (SLURM executor plugin, per-rule resources) is valid; no cluster needed for -n."""
    profile = REPO / "workflow" / "profiles" / "slurm"
    proc = snakemake(wf_site, tmp_path, "tiny", "-n", "--profile", str(profile), check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "features" in proc.stdout + proc.stderr


def test_bad_config_names_the_key(wf_site: Path, tmp_path: Path) -> None:
    proc = snakemake(wf_site, tmp_path, "tiny", "-n", config=["seed=-3"], check=False)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "seed" in out and "minimum" in out


def test_complete_run_has_every_output(tiny_run: Path, wf_site: Path) -> None:
    vols = read_volumes(tiny_run)
    assert sorted(vols) == sorted(p.name for p in wf_site.iterdir() if p.name[:2] == "20")
    for name in ("provenance/provenance.json", "series.nc", "mask/dynamic_mask.tif", "piles/piles.geojson",
                 "plots/volume_series.png", "validation/validation.json"):  # fmt: skip
        assert (tiny_run / "results" / name).exists(), name
    prov = json.loads((tiny_run / "results/provenance/provenance.json").read_text())
    assert any(p.endswith("_RPC.TXT") for p in prov["inputs_sha256"])
    assert prov["versions"]["numpy"]
    # intermediates a remote-sensing engineer opens in QGIS: georeferenced, tiled float32 with nodata
    pair_dsm = next((tiny_run / "results" / "dsm").rglob("*.tif"))
    with rasterio.open(pair_dsm) as ds:
        assert ds.crs.to_epsg() == 32736 and ds.dtypes[0] == "float32" and np.isnan(ds.nodata)
    assert next((tiny_run / "results" / "bundle").rglob("*.rpc")).read_text().startswith("LINE_OFF:")


def test_html_report_has_the_series_the_qa_table_and_the_plots(tiny_run: Path, wf_site: Path, tmp_path: Path) -> None:
    qa = (tiny_run / "results/plots/qa_table.html").read_text()
    for date in read_volumes(tiny_run):
        assert f"<td>{date}</td>" in qa
    report = tmp_path / "report.html"
    snakemake(wf_site, tiny_run, "tiny", "--report", str(report))
    html = report.read_text()
    for item in ("volume_series.png", "qa_table.html", "validation.png", f"{sorted(read_volumes(tiny_run))[0]}.png"):
        assert item in html, item


def test_nothing_to_do_after_a_complete_run(tiny_run: Path, wf_site: Path) -> None:
    assert planned_jobs(wf_site, tiny_run, "tiny") == {}


def _copy_date(site: Path, src: str, dst: str) -> None:
    """A new acquisition date made from an existing one (file names and metadata re-dated)."""
    d_src, d_dst = src.replace("-", ""), dst.replace("-", "")
    (site / dst).mkdir()
    for f in (site / src).iterdir():
        text_like = f.suffix in (".json", ".TXT")
        target = site / dst / f.name.replace(d_src, d_dst)
        if f.suffix == ".json":
            target.write_text(f.read_text().replace(src, dst))
        elif text_like:
            target.write_text(f.read_text())
        else:
            shutil.copy2(f, target)


def test_new_date_schedules_only_that_date(tiny_run: Path, wf_site: Path) -> None:
    dates = sorted(p.name for p in wf_site.iterdir() if p.name[:2] == "20")
    new = "2021-01-01"
    _copy_date(wf_site, dates[-1], new)
    try:
        jobs = planned_jobs(wf_site, tiny_run, "tiny")
    finally:
        shutil.rmtree(wf_site / new)
    per_date = {"ground": 1, "inventory": 1, "features": 1, "tracks": 1, "bundle": 1, "pairs": 1, "stereo": 1,
                "merge": 1, "qa": 1, "align": 1}  # fmt: skip
    for rule, n in per_date.items():
        assert jobs.pop(rule) == n, (rule, jobs)
    assert set(jobs) <= SERIES_RULES, jobs


def test_replaced_scene_reruns_only_its_date(tiny_run: Path, wf_site: Path) -> None:
    dates = sorted(p.name for p in wf_site.iterdir() if p.name[:2] == "20")
    scene = sorted((wf_site / dates[0]).glob("*.tif"))[0]
    backup = scene.read_bytes()
    with rasterio.open(scene, "r+") as ds:
        img = ds.read(1)
        img[:10, :10] += 1
        ds.write(img, 1)
    try:
        jobs = planned_jobs(wf_site, tiny_run, "tiny")
    finally:
        scene.write_bytes(backup)
    assert jobs["features"] == 1 and jobs["inventory"] == 1 and jobs["tracks"] == 1 and jobs["bundle"] == 1
    assert jobs.get("align", 0) <= len(dates)


def test_stage_parameter_reruns_that_stage_and_downstream(tiny_run: Path, wf_site: Path, tmp_path: Path) -> None:
    override = tmp_path / "volume.yaml"
    override.write_text("volume:\n  toe_tolerance_m: 0.5\n")
    jobs = planned_jobs(wf_site, tiny_run, "tiny", configfiles=[str(override)])
    assert "volume" in jobs and set(jobs) <= SERIES_RULES, jobs
    assert "stereo" not in jobs and "bundle" not in jobs and "features" not in jobs


def test_sigkill_during_stereo_then_resume_is_identical(tiny_run: Path, wf_site: Path, tmp_path: Path) -> None:
    """Kill the whole run with SIGKILL while pair DSMs are being computed, run again: same volumes.

    Also the determinism check: this second, independent run equals the first one cell for cell.
    """
    work = tmp_path / "killed"
    work.mkdir()
    cmd = snakemake_command(wf_site, work, 2, "tiny")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV, start_new_session=True)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if any((work / "logs" / "stereo").rglob("*.log")) if (work / "logs" / "stereo").exists() else False:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before the stereo stage started"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (work / "results" / "volumes.csv").exists()
    snakemake(wf_site, work, "tiny", "--unlock")  # what the user does after a crash (README)
    snakemake(wf_site, work, "tiny", "--rerun-incomplete")
    a, b = read_volumes(tiny_run), read_volumes(work)
    assert a == b
    for date in a:
        with rasterio.open(tiny_run / f"results/dsm_merged/{date}.tif") as x, rasterio.open(work / f"results/dsm_merged/{date}.tif") as y:
            np.testing.assert_array_equal(x.read(1), y.read(1))


def test_read_only_output_folder_gives_a_clear_error(wf_site: Path, tmp_path: Path) -> None:
    if os.geteuid() == 0:
        # root ignores permission bits: use a path under a regular file instead (ENOTDIR)
        work = tmp_path / "file"
        work.write_text("")
        proc = subprocess.run(snakemake_command(wf_site, work / "run", 2, "tiny"), capture_output=True, text=True, env=ENV)
    else:
        work = tmp_path / "ro"
        work.mkdir()
        work.chmod(0o500)
        proc = subprocess.run(snakemake_command(wf_site, work, 2, "tiny"), capture_output=True, text=True, env=ENV)
    assert proc.returncode != 0
    assert str(work) in proc.stdout + proc.stderr
