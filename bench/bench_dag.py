"""Benchmark: build the DAG (`snakemake -n`) of a 43-date x 10-scene site, then add a 44th date.

Scene files are empty placeholders: the DAG is built from file names only (the scene contents are
read by the jobs, which a dry run does not execute).  Prints the wall time of each dry run and the
number of jobs the 44th date adds, by rule.

    .venv/bin/python bench/bench_dag.py
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from datetime import date, timedelta
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))


def make_site(root: Path, n_dates: int, n_scenes: int) -> None:
    aoi = {"type": "Polygon", "coordinates": [[[32.0, -28.8], [32.016, -28.8], [32.016, -28.79], [32.0, -28.79], [32.0, -28.8]]]}
    (root / "aoi.geojson").write_text(json.dumps(aoi))
    d0 = date(2020, 1, 2)
    for i in range(n_dates):
        add_date(root, d0 + timedelta(days=4 * i), n_scenes)


def add_date(root: Path, day: date, n_scenes: int) -> None:
    folder = root / day.isoformat()
    folder.mkdir(parents=True)
    for k in range(n_scenes):
        stem = f"{day:%Y%m%d}_0800{k:02d}_ssc4d2_{k:04d}_basic_panchromatic_dn"
        (folder / f"{stem}.tif").write_bytes(b"")
        (folder / f"{stem}_RPC.TXT").write_text("")


def dry_run(site: Path, work: Path) -> tuple[float, Counter[str]]:
    cmd = [SNAKEMAKE, "-n", "--snakefile", str(REPO / "Snakefile"), "--directory", str(work),
           "--configfile", str(REPO / "config/config.yaml"), "--config", f"site_dir={site}", "--cores", "2",
           "--quiet", "rules"]  # fmt: skip
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=True).stdout
    dt = time.perf_counter() - t0
    jobs: Counter[str] = Counter()
    for line in out.splitlines():
        m = re.match(r"^(\w+)\s+(\d+)$", line.strip())
        if m and m.group(1) != "total":
            jobs[m.group(1)] = int(m.group(2))
    return dt, jobs


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        site, work = Path(tmp) / "site", Path(tmp) / "work"
        site.mkdir()
        make_site(site, 43, 10)
        t43, jobs43 = dry_run(site, work)
        add_date(site, date(2020, 8, 1), 10)
        t44, jobs44 = dry_run(site, work)
    print(f"43 dates x 10 scenes: dry run {t43:.2f} s, {sum(jobs43.values())} jobs {dict(jobs43)}")
    print(f"44 dates x 10 scenes: dry run {t44:.2f} s, {sum(jobs44.values())} jobs")
    print(f"the 44th date adds: {dict(jobs44 - jobs43)} (on a fresh work folder, nothing done yet)")


if __name__ == "__main__":
    main()
