"""Benchmark: one date end to end (keypoints -> merged DSM, every selected pair) with ``snakemake -j2``.

Builds a site folder holding only ``DATE`` (links to the scenes, a copy of the AOI), runs the workflow
on a fresh work folder up to ``results/dsm_merged/DATE.tif`` with the demo's command line
(:func:`stockvol.demo.snakemake_command`: greedy scheduler, ``OPENBLAS_NUM_THREADS=1``) and prints,
per rule, the jobs, the sum of the rule benchmarks' ``cpu_time`` and their largest ``max_rss``; then
the total, the wall time, the CPU of every process the run started (``RUSAGE_CHILDREN``: the jobs,
the rules without a benchmark and Snakemake itself) and the load average before and after.

Snakemake samples a job's CPU every 0.5 s for 15 s, then every 30 s: a benchmark's ``cpu_time`` misses
the CPU of its job's last interval (up to 30 s on a loaded machine, where the jobs last long).  This
script therefore also samples every process of the run itself, every 0.1 s (:class:`TreeSampler`), and
prints per rule the largest CPU each job's processes reached (``sampled``, short by at most 0.1 s a
process), and what is left of the exact total (``RUSAGE_CHILDREN``) for Snakemake itself.

    .venv/bin/python bench/bench_date.py /tmp/demo_skysat/skysat/site 2020-04-13
    .venv/bin/python bench/bench_date.py SITE DATE --config 'pairs={"max_pairs": 0}' --keep /tmp/run
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stockvol.demo import snakemake_command  # noqa: E402


def one_date_site(site: Path, date: str, out: Path) -> Path:
    """``out/site`` holding only ``date`` (symbolic links to its files) and the site's AOI."""
    dst = out / "site"
    (dst / date).mkdir(parents=True)
    shutil.copy(site / "aoi.geojson", dst / "aoi.geojson")
    for f in sorted((site / date).iterdir()):
        (dst / date / f.name).symlink_to(f.resolve())
    return dst


def rule_benchmarks(workdir: Path) -> dict[str, dict[str, float]]:
    """Per rule (the first folder under ``benchmarks/``): jobs, summed ``cpu_time`` s, largest ``max_rss`` MB."""
    out: dict[str, dict[str, float]] = defaultdict(lambda: {"jobs": 0, "cpu_s": 0.0, "max_rss_mb": 0.0})
    for tsv in sorted((workdir / "benchmarks").rglob("*.tsv")):
        rule = tsv.relative_to(workdir / "benchmarks").parts[0]
        with open(tsv) as f:
            for row in csv.DictReader(f, delimiter="\t"):
                rec = out[rule]
                rec["jobs"] += 1
                rec["cpu_s"] += float(row["cpu_time"]) if row["cpu_time"] != "NA" else 0.0
                rss = float(row["max_rss"]) if row["max_rss"] != "NA" else 0.0
                rec["max_rss_mb"] = max(rec["max_rss_mb"], rss)
    return dict(out)


class TreeSampler(threading.Thread):
    """Every ``interval_s``, the CPU (user + system, s) of each descendant of ``pid``, kept per process
    with the rule its script belongs to (Snakemake runs ``.snakemake/scripts/tmp*.<rule>.py``)."""

    def __init__(self, pid: int, interval_s: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.root, self.interval_s = psutil.Process(pid), interval_s
        self.cpu_s: dict[int, tuple[str, float]] = {}
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            try:  # a child that ends while the tree is walked makes the walk itself raise
                procs = self.root.children(recursive=True)
            except psutil.Error:
                procs = []
            for proc in procs:
                try:
                    with proc.oneshot():
                        t = proc.cpu_times()
                        rule = self.cpu_s.get(proc.pid, ("", 0.0))[0] or _rule_of(proc.cmdline())
                        self.cpu_s[proc.pid] = (rule, t.user + t.system)
                except psutil.Error:
                    continue
            time.sleep(self.interval_s)

    def per_rule(self) -> dict[str, float]:
        out: dict[str, float] = defaultdict(float)
        for rule, cpu in self.cpu_s.values():
            out[rule or "other"] += cpu
        return dict(out)


def _rule_of(cmdline: list[str]) -> str:
    for arg in cmdline:
        m = re.search(r"\.snakemake/scripts/tmp[^/]*?\.(\w+)\.py$", arg)
        if m:
            return m.group(1)
    return ""


def run(site: Path, date: str, workdir: Path, jobs: int, configfiles: list[str], config: list[str]) -> dict[str, float]:
    """Run the workflow up to the date's merged DSM; wall s, children's CPU s, load averages."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    cmd = snakemake_command(site, workdir, jobs, configfiles=configfiles, config_items=config)
    cmd.insert(1, f"results/dsm_merged/{date}.tif")  # before the options that take lists
    load0 = os.getloadavg()[0]
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=env)
    sampler = TreeSampler(proc.pid)
    sampler.start()
    if proc.wait() != 0:
        raise SystemExit(f"snakemake failed ({proc.returncode}): {' '.join(cmd)}")
    wall_s = time.perf_counter() - t0
    sampler.done.set()
    sampler.join()
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    return {"wall_s": wall_s, "children_cpu_s": cpu_s, "load_before": load0, "load_after": os.getloadavg()[0],
            "sampled": sampler.per_rule()}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", type=Path, help="the site folder (aoi.geojson, one folder per date)")
    ap.add_argument("date", help="the date folder to run, YYYY-MM-DD")
    ap.add_argument("--jobs", type=int, default=2, help="snakemake -j (default 2)")
    ap.add_argument("--configfile", nargs="*", default=[], help="more YAML overrides after config/config.yaml")
    ap.add_argument("--config", nargs="*", default=[], help="more key=value overrides (snakemake --config)")
    ap.add_argument("--keep", type=Path, help="keep the run in this (new) folder instead of a temporary one")
    args = ap.parse_args()
    tmp = None if args.keep else tempfile.TemporaryDirectory()
    root = args.keep or Path(tmp.name)  # type: ignore[union-attr]
    root.mkdir(parents=True, exist_ok=True)
    site = one_date_site(args.site.resolve(), args.date, root)
    res = run(site, args.date, root / "run", args.jobs, args.configfile, args.config)
    rules = rule_benchmarks(root / "run")
    sampled = res["sampled"]
    print(f"{'rule':<10}{'jobs':>6}{'CPU s':>9}{'sampled s':>11}{'max RSS MB':>12}")
    for rule in sorted(set(rules) | set(sampled) - {"other"}):
        rec = rules.get(rule, {"jobs": 0, "cpu_s": float("nan"), "max_rss_mb": float("nan")})
        print(f"{rule:<10}{rec['jobs']:>6.0f}{rec['cpu_s']:>9.1f}{sampled.get(rule, 0.0):>11.1f}{rec['max_rss_mb']:>12.0f}")
    total = sum(r["cpu_s"] for r in rules.values())
    in_rules = sum(sampled.get(r, 0.0) for r in rules)
    print(f"{'total':<10}{sum(r['jobs'] for r in rules.values()):>6.0f}{total:>9.1f}{in_rules:>11.1f}"
          f"{max(r['max_rss_mb'] for r in rules.values()):>12.0f}   (the rules with a benchmark)")  # fmt: skip
    jobs_s = sum(sampled.values())
    print(f"wall {res['wall_s']:.1f} s with -j{args.jobs}; CPU of every process of the run {res['children_cpu_s']:.1f} s "
          f"(jobs {jobs_s:.1f} s sampled, Snakemake itself and the rest {res['children_cpu_s'] - jobs_s:.1f} s); "
          f"load average {res['load_before']:.1f} before, {res['load_after']:.1f} after")  # fmt: skip
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
