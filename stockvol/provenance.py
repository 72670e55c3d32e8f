"""Provenance of a run: input checksums, package versions, config — what an auditor re-checks."""

from __future__ import annotations

import hashlib
import logging
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

log = logging.getLogger(__name__)

#: the repository of the installed (editable) package, and its lock file
REPO = Path(__file__).resolve().parents[1]
LOCK_FILE = REPO / "requirements.lock"

PACKAGES = (
    "stockvol", "numpy", "scipy", "opencv-python-headless", "rasterio", "xarray", "rioxarray", "pyproj",
    "snakemake", "matplotlib", "netCDF4",
)  # fmt: skip


def sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def file_checksums(paths: list[str]) -> dict[str, str]:
    """``path -> sha256`` for every file, sorted by path."""
    return {str(p): sha256(p) for p in sorted(set(paths))}


def package_versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    """Installed version of each package (``"not installed"`` when absent), plus Python's."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _git(repo: Path, *args: str) -> str | None:
    """Output of ``git -C repo args`` (stripped), or ``None`` when git or the repository is missing."""
    try:
        proc = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.debug("git %s in %s: %s", " ".join(args), repo, exc)
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def code_state(repo: Path = REPO, lock_file: Path = LOCK_FILE) -> dict[str, str | bool | None]:
    """The code a run used: git commit of ``repo``, whether its tree was dirty, the lock file's SHA-256.

    ``dirty`` is true when a tracked file differs from the commit or an untracked, not ignored file
    exists (it may be imported); ``None`` values mean "unknown" (no git, not a checkout, no lock).
    """
    commit = _git(repo, "rev-parse", "HEAD")
    status = _git(repo, "status", "--porcelain") if commit else None
    return {
        "commit": commit,
        "dirty": None if status is None else bool(status),
        "lock_file": lock_file.name,
        "lock_sha256": sha256(lock_file) if lock_file.is_file() else None,
    }
