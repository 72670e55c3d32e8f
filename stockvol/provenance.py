"""Provenance of a run: input checksums, package versions, config — what an auditor re-checks."""

from __future__ import annotations

import hashlib
import platform
import sys
from importlib import metadata
from pathlib import Path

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
