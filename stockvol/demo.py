"""``stockvol demo``: simulate a site, run the whole workflow on it, print volumes beside the truth."""

from __future__ import annotations

import argparse
import csv
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", default="small", help="simulator preset in config/sim/ (tiny, small, skysat)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel Snakemake jobs")
    parser.add_argument("--outdir", default="demo", help="folder for the simulated site and the run")
    parser.add_argument("--fresh", action="store_true", help="delete a previous run of this site first")
    parser.add_argument("snakemake_args", nargs="*", help="extra arguments passed to snakemake (after --)")


def _bin(name: str) -> str:
    local = Path(sys.executable).with_name(name)
    return str(local) if local.exists() else name


def snakemake_command(
    site_dir: Path,
    workdir: Path,
    jobs: int = 2,
    site: str | None = None,
    extra: list[str] | None = None,
    configfiles: list[str] | None = None,
    config_items: list[str] | None = None,
) -> list[str]:
    """The ``snakemake`` command line running the workflow on ``site_dir`` in ``workdir``.

    :param site: a name in ``config/sites/`` whose overrides are layered on ``config/config.yaml``.
    :param configfiles: more YAML overrides, layered last (Snakemake takes one ``--configfile`` list).
    :param config_items: more ``key=value`` overrides (Snakemake takes one ``--config`` list).

    The greedy scheduler: Snakemake's default (ILP) solves a linear program with CBC at every
    scheduling step, about 7 % of the CPU of a tiny-site run, for DAGs this size and one node no better.
    """
    configs = [str(REPO / "config" / "config.yaml")]
    if site and (REPO / "config" / "sites" / f"{site}.yaml").exists():
        configs.append(str(REPO / "config" / "sites" / f"{site}.yaml"))
    configs += list(configfiles or [])
    return [
        _bin("snakemake"), "--snakefile", str(REPO / "Snakefile"), "--directory", str(workdir),
        "--configfile", *configs, "--config", f"site_dir={Path(site_dir).resolve()}", *(config_items or []),
        "--cores", str(jobs), "--jobs", str(jobs), "--scheduler", "greedy", "--quiet", "rules",
    ] + list(extra or [])  # fmt: skip


def run_workflow(
    site_dir: Path, workdir: Path, jobs: int, site: str | None = None, extra: list[str] | None = None
) -> int:
    """Run the Snakefile on ``site_dir`` with ``workdir`` as Snakemake's working directory."""
    workdir.mkdir(parents=True, exist_ok=True)
    cmd = snakemake_command(site_dir, workdir, jobs, site, extra)
    log.info("running: %s", " ".join(cmd))
    return subprocess.call(cmd, cwd=REPO)


def volume_table(results_csv: Path, truth_csv: Path | None) -> str:
    """The volume table, with the truth and the relative error when the truth is known."""
    with open(results_csv) as f:
        rows = list(csv.DictReader(f))
    truth: dict[str, float] = {}
    if truth_csv is not None and truth_csv.exists():
        with open(truth_csv) as f:
            truth = {r["date"]: float(r["volume_m3"]) for r in csv.DictReader(f)}
    lines = [f"{'date':<12}{'volume_m3':>14}{'± m3':>10}{'truth_m3':>14}{'error_%':>9}  flags"]
    for r in rows:
        vol = float(r["volume_m3"]) if r["volume_m3"] not in ("", "nan") else float("nan")
        t = truth.get(r["date"])
        err = f"{100 * (vol - t) / t:+.2f}" if t else ""
        unc = r.get("uncertainty_m3", "")
        unc_s = f"{float(unc):.0f}" if unc not in ("", "nan", None) else ""
        lines.append(f"{r['date']:<12}{vol:>14.0f}{unc_s:>10}{(f'{t:.0f}' if t else ''):>14}{err:>9}  {r.get('flags', '')}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    out = Path(args.outdir) / args.site
    site_dir = out / "site"
    if args.fresh and out.exists():
        shutil.rmtree(out)
    if not (site_dir / "aoi.geojson").exists():
        preset = REPO / "config" / "sim" / f"{args.site}.yaml"
        if not preset.exists():
            log.error("%s: no such simulator preset", preset)
            return 2
        log.info("simulating site %s into %s", args.site, site_dir)
        rc = subprocess.call([_bin("stockvol"), "simulate", str(preset), str(site_dir)], env=os.environ.copy())
        if rc:
            return rc
    rc = run_workflow(site_dir, out / "run", args.jobs, args.site, args.snakemake_args)
    if rc:
        log.error("the workflow failed (exit %d); see %s", rc, out / "run" / "logs")
        return rc
    sys.stdout.write(volume_table(out / "run" / "results" / "volumes.csv", site_dir / "truth" / "volumes.csv") + "\n")
    return 0
