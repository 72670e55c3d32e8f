"""``stockvol verify OUT.tar.gz [--site DIR]``: are an archive's numbers what its inputs give?

1. Unpacks the archive and checks every member against the manifest (an edited member is named).
2. Checks the inputs against their SHA-256: those inside the archive, or the files of ``--site DIR``
   (same layout as the site the run read), or, for an archive made with ``--no-inputs`` and no
   ``--site``, the original paths.  Any changed or missing input is named and verify stops (exit 1):
   a re-run on other inputs proves nothing.
3. Re-runs the workflow in a temporary folder with the archived config (the same ``snakemake``
   command as ``stockvol demo``), with this checkout's code and environment; a commit, a dirty tree
   or a lock file other than the run's is logged as a warning.
4. Compares the re-run's outputs with the archived ones: numbers of ``volumes.csv`` cell by cell,
   rasters by their grid, voids and maximum absolute difference, JSON/GeoJSON leaf by leaf, other
   files (the validation plot) by SHA-256.  A merged DSM archived within ±0.5 mm
   (:data:`stockvol.archive.RASTER_MAX_ERROR_M`) is identical when the re-run's
   :func:`~stockvol.archive.raster_digest` is the run's; otherwise the cells beyond that bound are
   counted.  The std rasters, not archived, are compared by digest.

Prints ``identical`` (exit 0) or a table of what differs and by how much (exit 1).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from stockvol import archive, io, provenance
from stockvol._typing import NDArrayf
from stockvol.demo import snakemake_command

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Difference:
    """One line of the verify table: ``file``, ``what`` differs, the archived and re-run values, by how much."""

    file: str
    what: str
    archived: str = ""
    rerun: str = ""
    max_abs_diff: float | None = None


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _same(a: str, b: str) -> tuple[bool, float | None]:
    """Equal cells (NaN equals NaN), and ``|a - b|`` when both are finite numbers."""
    x, y = _number(a), _number(b)
    if x is None or y is None:
        return a == b, None
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y), None
    return x == y, abs(x - y)


def compare_tables(name: str, archived: list[dict[str, str]], rerun: list[dict[str, str]]) -> list[Difference]:
    """Cell-by-cell comparison of two CSV tables (rows in order), one :class:`Difference` per column.

    >>> a = [{"date": "2020-01-01", "volume_m3": "100.0"}, {"date": "2020-02-01", "volume_m3": "nan"}]
    >>> b = [{"date": "2020-01-01", "volume_m3": "101.5"}, {"date": "2020-02-01", "volume_m3": "nan"}]
    >>> compare_tables("volumes.csv", a, b)[0].max_abs_diff
    1.5
    """
    if len(archived) != len(rerun):
        return [Difference(name, "rows", str(len(archived)), str(len(rerun)))]
    out = []
    columns = list(dict.fromkeys([*(archived[0] if archived else {}), *(rerun[0] if rerun else {})]))
    for col in columns:
        bad = []
        for ra, rb in zip(archived, rerun, strict=True):
            same, delta = _same(ra.get(col, "<absent>"), rb.get(col, "<absent>"))
            if not same:
                bad.append((ra, rb, delta))
        if bad:
            ra, rb, _ = bad[0]
            deltas = [d for _, _, d in bad if d is not None]
            key = next(iter(ra.values()), "")
            out.append(Difference(
                name, f"{col}: {len(bad)} of {len(archived)} rows (first: {key})",
                ra.get(col, "<absent>"), rb.get(col, "<absent>"), max(deltas) if deltas else None,
            ))  # fmt: skip
    return out


def compare_arrays(name: str, archived: NDArrayf, rerun: NDArrayf, tolerance_m: float = 0.0) -> list[Difference]:
    """Shape, void (NaN) cells and maximum absolute difference of two rasters.

    :param tolerance_m: how far the archived values may be from the run's (its encoding's bound);
        only cells further apart than that are counted.
    """
    if archived.shape != rerun.shape:
        return [Difference(name, "shape", str(archived.shape), str(rerun.shape))]
    out = []
    va, vb = np.isnan(archived), np.isnan(rerun)
    if (n_void := int(np.count_nonzero(va != vb))) > 0:
        out.append(Difference(name, f"voids: {n_void} cells void in one only", str(int(va.sum())), str(int(vb.sum()))))
    both = ~va & ~vb
    if both.any():
        delta = np.abs(archived[both].astype(np.float64) - rerun[both].astype(np.float64))
        if (worst := float(delta.max())) > tolerance_m:
            n = int(np.count_nonzero(delta > tolerance_m))
            beyond = f" beyond the archive's ±{tolerance_m:g} m" if tolerance_m > 0 else ""
            out.append(Difference(name, f"values: {n} of {int(both.sum())} cells{beyond}", "", "", worst))
    return out


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Leaves of a JSON value as ``{"a.b[0]": leaf}``.

    >>> flatten({"a": {"b": [1, 2]}, "c": "x"})
    {'a.b[0]': 1, 'a.b[1]': 2, 'c': 'x'}
    """
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in flatten(val, f"{prefix}.{key}" if prefix else key).items()}
    if isinstance(obj, list):
        return {k: v for i, val in enumerate(obj) for k, v in flatten(val, f"{prefix}[{i}]").items()}
    return {prefix: obj}


def compare_json(name: str, archived: Any, rerun: Any) -> list[Difference]:
    """Leaf-by-leaf comparison of two JSON documents: one :class:`Difference` with the count and max |diff|."""
    a, b = flatten(archived), flatten(rerun)
    keys = list(dict.fromkeys([*a, *b]))
    bad = [k for k in keys if not _same(json.dumps(a.get(k, "<absent>")), json.dumps(b.get(k, "<absent>")))[0]]
    if not bad:
        return []
    deltas = [d for k in bad if (d := _same(json.dumps(a.get(k)), json.dumps(b.get(k)))[1]) is not None]
    return [Difference(
        name, f"{len(bad)} of {len(keys)} values (first: {bad[0]})", json.dumps(a.get(bad[0], "<absent>")),
        json.dumps(b.get(bad[0], "<absent>")), max(deltas) if deltas else None,
    )]  # fmt: skip


def _read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def compare_file(name: str, archived: Path, rerun: Path, member: dict[str, Any] | None = None) -> list[Difference]:
    """Differences between the archived output ``archived`` and the re-run's ``rerun`` (``name`` labels them).

    :param member: the file's manifest entry; a raster with a ``content_sha256`` (archived within
        ``max_abs_error_m``) is identical when the re-run's digest is that one.
    """
    if not rerun.is_file():
        return [Difference(name, "missing from the re-run")]
    if name.endswith(".csv"):
        return compare_tables(name, _read_rows(archived), _read_rows(rerun))
    if name.endswith(".tif"):
        digest = (member or {}).get("content_sha256")
        if digest is not None and archive.raster_digest(rerun) == digest:
            return []
        (a, grid_a), (b, grid_b) = io.read_raster(archived), io.read_raster(rerun)
        if grid_a != grid_b:
            return [Difference(name, "grid", str(grid_a), str(grid_b))]
        tolerance = float((member or {}).get("max_abs_error_m", 0.0))
        diffs = compare_arrays(name, a, b, tolerance)
        if digest is not None and not diffs:  # the digest differs, by less than the archive can show
            return [Difference(name, f"content SHA-256: values differ, all within the archive's ±{tolerance:g} m",
                               digest[:12], archive.raster_digest(rerun)[:12])]  # fmt: skip
        return diffs
    if name.endswith((".json", ".geojson")):
        return compare_json(name, io.read_json(archived), io.read_json(rerun))
    ha, hb = provenance.sha256(archived), provenance.sha256(rerun)
    return [] if ha == hb else [Difference(name, "sha256", ha[:12], hb[:12])]


def compare_outputs(archived_root: Path, rerun_dir: Path, manifest: dict[str, Any]) -> list[Difference]:
    """Every final output of the archive (and every digest-only one) against the re-run's, plus outputs
    only the re-run has."""
    archived, rerun = archive.output_files(archived_root), archive.output_files(rerun_dir)
    members = {m["name"]: m for m in manifest["members"]}
    diffs = [d for name in archived
             for d in compare_file(name, archived_root / name, rerun_dir / name, members.get(name))]  # fmt: skip
    for entry in manifest.get("digests", []):
        path = rerun_dir / entry["name"]
        if not path.is_file():
            diffs.append(Difference(entry["name"], "missing from the re-run"))
        elif (digest := archive.raster_digest(path)) != entry["content_sha256"]:
            diffs.append(Difference(entry["name"], "content SHA-256 (not archived: no values to compare)",
                                    entry["content_sha256"][:12], digest[:12]))  # fmt: skip
    known = set(archived) | {e["name"] for e in manifest.get("digests", [])}
    return diffs + [Difference(name, "only in the re-run") for name in rerun if name not in known]


def format_table(diffs: list[Difference]) -> str:
    """The differences as an aligned text table (file, what, archived, re-run, max |diff|)."""
    rows = [("file", "what", "archived", "re-run", "max |diff|")]
    rows += [(d.file, d.what, d.archived, d.rerun, "" if d.max_abs_diff is None else f"{d.max_abs_diff:.6g}")
             for d in diffs]  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)


def locate_inputs(manifest: dict[str, Any], site: Path | None, root: Path) -> tuple[Path, dict[str, Path]]:
    """The site folder to re-run on and where each input (by its ``path`` below the site) is read from."""
    if site is None and manifest["inputs_included"]:
        site = root / archive.INPUTS
    if site is None:
        return Path(manifest["site_dir"]), {r["path"]: Path(r["original"]) for r in manifest["inputs"]}
    files = {}
    for r in manifest["inputs"]:
        here = site / r["path"]
        external = r["path"].startswith(archive.EXTERNAL + "/") and not here.exists()
        files[r["path"]] = Path(r["original"]) if external else here
    return site, files


def input_problems(manifest: dict[str, Any], files: dict[str, Path]) -> list[Difference]:
    """Every input that is missing or whose SHA-256 is not the archived one."""
    out = []
    for r in manifest["inputs"]:
        path = files[r["path"]]
        if not path.is_file():
            out.append(Difference(str(path), "input missing", r["sha256"][:12], ""))
        elif (digest := provenance.sha256(path)) != r["sha256"]:
            out.append(Difference(str(path), "input changed", r["sha256"][:12], digest[:12]))
    return out


def rerun_config(config: dict[str, Any], manifest: dict[str, Any], site: Path, files: dict[str, Path]) -> dict[str, Any]:
    """The archived config with ``site_dir`` (and an AOI or measurements file given by path) moved to ``site``."""
    moved = {r["original"]: str(files[r["path"]].resolve()) for r in manifest["inputs"]}
    out = dict(config, site_dir=str(site.resolve()))
    for key in ("aoi", "measurements"):
        if out.get(key):
            original = os.path.normpath(os.path.join(manifest.get("run_dir", ""), str(out[key])))
            out[key] = moved.get(original, out[key])
    return out


def _warn_environment(manifest: dict[str, Any]) -> None:
    run, here = manifest.get("code") or {}, provenance.code_state()
    for key in ("commit", "lock_sha256"):
        if run.get(key) != here[key]:
            log.warning("the run's %s was %s, this checkout's is %s", key, run.get(key), here[key])
    if run.get("dirty") or here["dirty"]:
        log.warning("a working tree with uncommitted changes (run: %s, here: %s)", run.get("dirty"), here["dirty"])


def verify(path: Path, site: Path | None, workdir: Path, jobs: int = 2) -> tuple[bool, list[Difference]]:
    """Steps 1-4 of the module doc in ``workdir``: ``(identical, differences)``."""
    root = workdir / "archive"
    manifest = archive.extract_archive(path, root)
    edited = [Difference(name, reason) for name, reason in archive.edited_members(manifest, root)]
    site_dir, files = locate_inputs(manifest, site, root)
    if bad := input_problems(manifest, files):
        return False, bad + edited
    _warn_environment(manifest)
    config = rerun_config(io.read_yaml(root / archive.CONFIG), manifest, site_dir, files)
    io.write_text(workdir / "config.yaml", yaml.safe_dump(config, sort_keys=True))
    cmd = snakemake_command(site_dir, workdir / "run", jobs, configfiles=[str(workdir / "config.yaml")])
    log.info("re-running: %s", " ".join(cmd))
    (workdir / "run").mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode:
        log.error("the re-run failed (exit %d):\n%s", proc.returncode, proc.stderr[-4000:])
        return False, edited + [Difference("(workflow)", f"re-run failed (exit {proc.returncode})", "", "see the log")]
    diffs = edited + compare_outputs(root, workdir / "run", manifest)
    return not diffs, diffs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``stockvol verify``."""
    parser.add_argument("archive", type=Path, help="archive written by `stockvol archive`")
    parser.add_argument("--site", type=Path, help="site folder holding the inputs (default: the archived ones)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel Snakemake jobs of the re-run")
    parser.add_argument("--keep", type=Path, help="re-run in this folder and keep it (default: a temporary one)")


def run(args: argparse.Namespace) -> int:
    """Print ``identical`` and return 0, or print the differences and return 1 (2: unreadable archive)."""
    if args.keep and args.keep.exists() and any(args.keep.iterdir()):
        log.error("%s: not empty (a previous re-run there would be taken as up to date)", args.keep)
        return 2
    try:
        if args.keep:
            same, diffs = verify(args.archive, args.site, args.keep, args.jobs)
        else:
            with tempfile.TemporaryDirectory(prefix="stockvol_verify_") as tmp:
                same, diffs = verify(args.archive, args.site, Path(tmp), args.jobs)
    except archive.ArchiveError as exc:
        log.error("%s", exc)
        return 2
    sys.stdout.write("identical\n" if same else format_table(diffs) + "\n")
    return 0 if same else 1
