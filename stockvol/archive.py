"""``stockvol archive RUN_DIR OUT.tar.gz``: one file that holds a run for an audit.

Members (``RUN_DIR`` is the working folder of the run, the one holding ``results/``)::

    manifest.json                 format, code state, site, inputs (path, SHA-256, size), members
    config.yaml                   the run's whole config (results/provenance/config.yaml)
    requirements.lock             the lock file the environment was built from
    results/provenance/...        config, input checksums, versions, code state, as the run wrote them
    results/volumes.csv, results/validation/..., results/piles/piles.geojson,
    results/dsm_merged/{date}.tif (within 0.5 mm, see Rasters), {date}_count.tif,
    results/volume/*.json         the final outputs
    inputs/<path in site_dir>     the input scenes, RPCs, metadata, AOI, measurements (not with --no-inputs)

``manifest.json`` lists every other member with its SHA-256, so an edited member is found; its
``inputs`` list is there with or without the input files.

Rasters.  A merged DSM is archived with LERC (GDAL's bounded-error codec), every height within
:data:`RASTER_MAX_ERROR_M` (0.5 mm) of the run's: the low float32 bits are stereo noise, and lossless
codecs gain < 4 % on them (BENCHMARKS.md, Archives).  Its member records the ``content_sha256`` of
the run's own raster (:func:`raster_digest`: grid and every value), so verify still proves a re-run
bit for bit.  The inter-pair std rasters (``*_std.tif``, summarised in ``qa/`` and ``volumes.csv``)
are not archived; the manifest's ``digests`` hold their ``content_sha256`` for verify.  The inputs are those of the provenance
record (what the run read), re-hashed here: an input changed since the run stops the archive.
This module and :mod:`stockvol.verify` read and write files themselves (tar members, hashes):
they are the audit's I/O, kept out of the stage modules.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import io as _bytesio
import json
import logging
import os
import tarfile
import tempfile
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import rasterio

from stockvol import io, provenance

log = logging.getLogger(__name__)

FORMAT = "stockvol-archive/2"
#: formats this code reads (/1: rasters archived as the run wrote them, no digests)
READABLE_FORMATS = ("stockvol-archive/1", FORMAT)
MANIFEST = "manifest.json"
CONFIG = "config.yaml"
LOCK = "requirements.lock"
INPUTS = "inputs"
EXTERNAL = "_external"
PROVENANCE_DIR = "results/provenance"
#: the final outputs, as globs relative to the run folder
OUTPUT_GLOBS = (
    "results/volumes.csv", "results/validation/**/*", "results/piles/piles.geojson",
    "results/dsm_merged/*.tif", "results/volume/*.json",
)  # fmt: skip


#: the merged DSMs, archived within RASTER_MAX_ERROR_M of the run's heights (LERC)
BOUNDED_GLOB = "results/dsm_merged/????-??-??.tif"
#: largest |archived - run| of a bounded raster, metres
RASTER_MAX_ERROR_M = 0.0005
#: outputs not archived, checked by their content SHA-256 only
DIGEST_ONLY_GLOB = "results/dsm_merged/*_std.tif"


class ArchiveError(RuntimeError):
    """A run that cannot be archived (no provenance, inputs changed since the run), or a bad archive."""


def output_files(run_dir: Path) -> list[str]:
    """Final outputs of the run in ``run_dir``, as sorted POSIX paths relative to it."""
    found = {p for pattern in OUTPUT_GLOBS for p in run_dir.glob(pattern) if p.is_file() and p.name[0] != "."}
    return sorted(p.relative_to(run_dir).as_posix() for p in found)


def raster_digest(path: str | Path) -> str:
    """SHA-256 of what a raster says: its grid and every value (NaN for every void), not its encoding.

    Two GeoTIFFs with the same grid and values have the same digest whatever their compression.
    """
    values, grid = io.read_raster(path)
    h = hashlib.sha256(repr(grid).encode())
    h.update(np.where(np.isnan(values), np.nan, values).astype("<f8").tobytes())
    return h.hexdigest()


def write_bounded(src: Path, dst: Path, max_error_m: float = RASTER_MAX_ERROR_M) -> None:
    """Copy the raster ``src`` to ``dst`` with LERC+ZSTD, every value within ``max_error_m``, voids kept."""
    with rasterio.open(src) as ds:
        profile, values = ds.profile, ds.read(1)
    profile.update(compress="lerc_zstd", max_z_error=max_error_m, zstd_level=19)
    profile.pop("predictor", None)
    with rasterio.open(dst, "w", **profile) as out:
        out.write(values, 1)


def input_member(path: str, site_dir: str) -> str:
    """Archive name of an input file: ``inputs/<path below site_dir>``, or ``inputs/_external/<name>``.

    >>> input_member("/data/rbct/2020-04-13/a.tif", "/data/rbct")
    'inputs/2020-04-13/a.tif'
    >>> input_member("/elsewhere/aoi.geojson", "/data/rbct")
    'inputs/_external/aoi.geojson'
    """
    p, site = PurePosixPath(path), PurePosixPath(site_dir)
    rel = p.relative_to(site).as_posix() if p.is_relative_to(site) else f"{EXTERNAL}/{p.name}"
    return f"{INPUTS}/{rel}"


def input_records(checksums: dict[str, str], site_dir: str) -> list[dict[str, str]]:
    """The manifest's ``inputs``: ``path`` (below the site), ``original`` (as the run read it), ``sha256``."""
    records = []
    for original, digest in sorted(checksums.items()):
        member = input_member(original, site_dir)
        records.append({"path": member[len(INPUTS) + 1 :], "original": original, "sha256": digest})
    return records


def changed_inputs(checksums: dict[str, str]) -> list[str]:
    """``"<path>: missing"`` / ``"<path>: changed since the run"`` for every input that no longer matches."""
    problems = []
    for path, digest in sorted(checksums.items()):
        if not Path(path).is_file():
            problems.append(f"{path}: missing")
        elif provenance.sha256(path) != digest:
            problems.append(f"{path}: changed since the run")
    return problems


def _read_run(run_dir: Path) -> tuple[dict[str, Any], Path]:
    record_path = run_dir / PROVENANCE_DIR / "provenance.json"
    config_path = run_dir / PROVENANCE_DIR / "config.yaml"
    if not record_path.is_file() or not config_path.is_file():
        raise ArchiveError(f"{run_dir}: no {PROVENANCE_DIR}/provenance.json and config.yaml (is it a finished run?)")
    if not (run_dir / "results" / "volumes.csv").is_file():
        raise ArchiveError(f"{run_dir}: no results/volumes.csv")
    return io.read_json(record_path), config_path


def _add_bytes(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = int(dt.datetime.now(dt.timezone.utc).timestamp())
    info.mode = 0o644
    tar.addfile(info, _bytesio.BytesIO(data))


def create_archive(run_dir: Path, out: Path, include_inputs: bool = True) -> dict[str, Any]:
    """Write ``out`` (tar.gz) from the finished run in ``run_dir``; returns the manifest.

    :raises ArchiveError: no provenance, or (with inputs) an input missing or changed since the run.
    """
    run_dir = Path(run_dir)
    record, config_path = _read_run(run_dir)
    here = str(run_dir.absolute())  # relative paths of the record are relative to the run's folder
    checksums = {os.path.normpath(os.path.join(here, k)): v for k, v in record["inputs_sha256"].items()}
    site_dir = os.path.normpath(os.path.join(here, str(record["config"]["site_dir"])))
    if include_inputs and (problems := changed_inputs(checksums)):
        raise ArchiveError("inputs differ from the run's provenance:\n  " + "\n  ".join(problems))
    code = record.get("code") or {"commit": None, "dirty": None, "lock_sha256": None}
    lock_sha = provenance.sha256(provenance.LOCK_FILE) if provenance.LOCK_FILE.is_file() else None
    if lock_sha is None or lock_sha != code.get("lock_sha256"):
        log.warning("%s (sha256 %s) is not the lock the run recorded (%s)", provenance.LOCK_FILE, lock_sha,
                    code.get("lock_sha256"))  # fmt: skip

    inputs = input_records(checksums, site_dir)
    for rec in inputs:  # sizes when the files are at hand (always with inputs: they were checked above)
        if Path(rec["original"]).is_file():
            rec["size"] = Path(rec["original"]).stat().st_size
    sources = _sources(run_dir, config_path, lock_sha is not None, inputs if include_inputs else [])
    digests = [{"name": rel, "content_sha256": raster_digest(run_dir / rel), "size": (run_dir / rel).stat().st_size}
               for rel in _globbed(run_dir, DIGEST_ONLY_GLOB)]  # fmt: skip
    out = Path(out)
    part = io.ensure_parent(out).with_name(f".part_{out.name}")
    with tempfile.TemporaryDirectory(prefix="stockvol_archive_") as tmp:
        members = _members(sources, set(_globbed(run_dir, BOUNDED_GLOB)), Path(tmp))
        manifest = {
            "format": FORMAT,
            "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "run_dir": str(run_dir.resolve()),
            "code": code,
            "lock_matches_run": lock_sha is not None and lock_sha == code.get("lock_sha256"),
            "site_dir": site_dir,
            "inputs_included": include_inputs,
            "inputs": inputs,
            "members": members,
            "digests": digests,
        }
        with tarfile.open(part, "w:gz", compresslevel=6, dereference=True) as tar:
            _add_bytes(tar, MANIFEST, json.dumps(manifest, indent=1).encode())
            for name, path in sources.items():
                tar.add(path, arcname=name, recursive=False)
    os.replace(part, out)
    in_mb = sum(r.get("size", 0) for r in inputs) / 1e6
    out_mb = (sum(m.get("run_size", m["size"]) for m in members if m["name"].startswith("results/"))
              + sum(d["size"] for d in digests)) / 1e6  # fmt: skip
    size_mb = out.stat().st_size / 1e6
    log.info("%s: %d members, %.1f MB = %.3f x (inputs %.1f MB %s + outputs and provenance %.1f MB)", out,
             len(members) + 1, size_mb, size_mb / max(in_mb + out_mb, 1e-9), in_mb,
             "included" if include_inputs else "listed only", out_mb)  # fmt: skip
    return manifest


def _globbed(run_dir: Path, pattern: str) -> list[str]:
    return sorted(p.relative_to(run_dir).as_posix() for p in run_dir.glob(pattern) if p.is_file())


def _sources(run_dir: Path, config_path: Path, with_lock: bool, inputs: list[dict[str, Any]]) -> dict[str, Path]:
    """``member name -> file`` of everything archived (the digest-only outputs left out)."""
    sources: dict[str, Path] = {CONFIG: config_path}
    if with_lock:
        sources[LOCK] = provenance.LOCK_FILE
    for rel in _globbed(run_dir, f"{PROVENANCE_DIR}/**/*"):
        sources[rel] = run_dir / rel
    digest_only = set(_globbed(run_dir, DIGEST_ONLY_GLOB))
    for rel in output_files(run_dir):
        if rel not in digest_only:
            sources[rel] = run_dir / rel
    for rec in inputs:
        sources[f"{INPUTS}/{rec['path']}"] = Path(rec["original"])
    return sources


def _members(sources: dict[str, Path], bounded: set[str], tmp: Path) -> list[dict[str, Any]]:
    """The manifest's ``members``; a bounded raster is re-encoded into ``tmp`` and ``sources`` points there."""
    members = []
    for i, (name, path) in enumerate(list(sources.items())):
        member: dict[str, Any] = {"name": name}
        if name in bounded:
            member.update(content_sha256=raster_digest(path), max_abs_error_m=RASTER_MAX_ERROR_M,
                          run_size=path.stat().st_size)  # fmt: skip
            sources[name] = tmp / f"{i}.tif"
            write_bounded(path, sources[name])
        members.append({**member, "sha256": provenance.sha256(sources[name]), "size": sources[name].stat().st_size})
    return members


def extract_archive(path: Path, dest: Path) -> dict[str, Any]:
    """Unpack the archive ``path`` into ``dest``; returns its manifest.

    :raises ArchiveError: not a stockvol archive (no manifest, or another format).
    """
    try:
        with tarfile.open(path, "r:*") as tar:
            tar.extractall(dest, filter="data")
    except (OSError, tarfile.TarError) as exc:
        raise ArchiveError(f"{path}: not a readable tar archive ({exc})") from exc
    manifest_path = Path(dest) / MANIFEST
    if not manifest_path.is_file():
        raise ArchiveError(f"{path}: no {MANIFEST}: not a stockvol archive")
    manifest: dict[str, Any] = io.read_json(manifest_path)
    if manifest.get("format") not in READABLE_FORMATS:
        raise ArchiveError(f"{path}: format {manifest.get('format')!r}, expected one of {READABLE_FORMATS}")
    return manifest


def edited_members(manifest: dict[str, Any], root: Path) -> list[tuple[str, str]]:
    """``(member, reason)`` for every member of an unpacked archive (in ``root``) missing or not as listed."""
    problems = []
    for m in manifest["members"]:
        path = root / m["name"]
        if not path.is_file():
            problems.append((m["name"], "missing from the archive"))
        elif provenance.sha256(path) != m["sha256"]:
            problems.append((m["name"], "differs from the manifest (edited after archiving)"))
    return problems


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``stockvol archive``."""
    parser.add_argument("run_dir", type=Path, help="working folder of a finished run (holds results/)")
    parser.add_argument("out", type=Path, help="archive to write (.tar.gz)")
    parser.add_argument("--no-inputs", action="store_true", help="list the inputs' paths and SHA-256 only")


def run(args: argparse.Namespace) -> int:
    """Write the archive; 2 when the run cannot be archived."""
    try:
        create_archive(args.run_dir, args.out, include_inputs=not args.no_inputs)
    except ArchiveError as exc:
        log.error("%s", exc)
        return 2
    return 0
