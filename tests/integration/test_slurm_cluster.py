"""The tiny site through the SLURM profile on a real cluster (issue #7); skipped when no cluster answers.

A one-node cluster for it: `sudo bench/slurm_one_node.sh start` (Debian's slurm-wlm). Without one,
`test_workflow.py::test_slurm_profile_builds_the_dag` still checks the profile with `snakemake -n`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from wf_utils import ENV, read_volumes

from stockvol.demo import REPO, snakemake_command

pytestmark = pytest.mark.slow
PROFILE = REPO / "workflow" / "profiles" / "slurm"
PARTITION = "normal"  # the profile's slurm_partition


def _run(*cmd: str) -> subprocess.CompletedProcess[str] | None:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None


def _no_cluster() -> str:
    """Why the test cannot run here ("" when a controller answers and has the profile's partition)."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        return "no SLURM client (sinfo) on PATH"
    proc = _run("sinfo", "-h", "-o", "%R")
    if proc is None or proc.returncode:
        why = proc.stderr.strip().splitlines()[-1:] if proc else ["timed out"]
        return f"sinfo reaches no SLURM controller ({' '.join(why)})"
    if PARTITION not in {p.strip() for p in proc.stdout.split()}:
        return f"the cluster has no partition {PARTITION!r} (the profile's slurm_partition)"
    return ""


NO_CLUSTER = _no_cluster()


@pytest.mark.skipif(bool(NO_CLUSTER), reason=NO_CLUSTER)
def test_tiny_site_through_the_slurm_profile(wf_site: Path, tiny_run: Path, tmp_path: Path) -> None:
    """Every job is an sbatch job; the volumes are those of the local run."""
    extra = ["--profile", str(PROFILE), "--jobs", "4", "--slurm-init-seconds-before-status-checks", "5"]
    sacct = _run("sacct", "-n", "-X", "-S", "now")
    if sacct is None or sacct.returncode:  # no accounting (slurmdbd): job states from squeue instead
        extra += ["--slurm-status-command", "squeue"]
    cmd = snakemake_command(wf_site, tmp_path, 2, "tiny", extra)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=1800)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    assert "submitted with SLURM jobid" in out
    assert read_volumes(tmp_path) == read_volumes(tiny_run)
