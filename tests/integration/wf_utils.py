"""Helpers of the workflow tests: run Snakemake on a site, count planned jobs, read the tables."""

from __future__ import annotations

import csv
import os
import re
import subprocess
from collections import Counter
from pathlib import Path

from stockvol.demo import snakemake_command

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")


def snakemake(
    site_dir: Path,
    workdir: Path,
    site: str,
    *extra: str,
    check: bool = True,
    configfiles: list[str] | None = None,
    config: list[str] | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run the workflow (``extra`` are more snakemake arguments, ``config`` more ``key=value``); output captured."""
    workdir.mkdir(parents=True, exist_ok=True)
    cmd = snakemake_command(site_dir, workdir, 2, site, list(extra), configfiles, config)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV)
    if check and proc.returncode:
        raise AssertionError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}")
    return proc


def planned_jobs(site_dir: Path, workdir: Path, site: str, *extra: str, configfiles: list[str] | None = None) -> Counter[str]:
    """Jobs a dry run (``-n``) would execute, counted by rule (``all`` left out)."""
    proc = snakemake(site_dir, workdir, site, "-n", *extra, configfiles=configfiles)
    jobs: Counter[str] = Counter()
    text = proc.stdout + proc.stderr
    if "Nothing to be done" in text:
        return jobs
    table = text.split("Job stats:")[-1]
    for line in table.splitlines():
        m = re.match(r"^(\w+)\s+(\d+)\s*$", line.strip())
        if m and m.group(1) not in ("total", "all", "count"):
            jobs[m.group(1)] = int(m.group(2))
    return jobs


def read_volumes(workdir: Path) -> dict[str, dict[str, str]]:
    with open(workdir / "results" / "volumes.csv") as f:
        return {r["date"]: r for r in csv.DictReader(f)}


def read_truth(site_dir: Path) -> dict[str, float]:
    with open(site_dir / "truth" / "volumes.csv") as f:
        return {r["date"]: float(r["volume_m3"]) for r in csv.DictReader(f)}


