"""``stockvol lock``: the pinned environment (``requirements.lock``) and the conda env that agrees with it.

``requirements.lock`` holds the exact version and the SHA-256 of every distribution of every package
that ``.venv`` installs, for Python 3.11, resolved from ``pyproject.toml`` (runtime, the ``dev`` extra
and the build backend) by pip-tools.  ``make lock`` runs :func:`run`: pip-compile keeps the pins that
still satisfy ``pyproject.toml`` and resolves only what changed (``--upgrade`` moves every pin to
the newest allowed version), then ``envs/stockvol.yaml`` is rewritten from the lock.
"""

from __future__ import annotations

import argparse
import logging
import re
import subprocess
import sys
from pathlib import Path

from stockvol import io

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
LOCK_FILE = REPO / "requirements.lock"
CONDA_ENV = REPO / "envs" / "stockvol.yaml"
PYTHON = "3.11"

#: pip-compile options; the lock's header repeats them (they are the documented command).
COMPILE_OPTIONS = (
    "--extra=dev", "--all-build-deps", "--allow-unsafe", "--generate-hashes", "--strip-extras",
    "--no-emit-index-url", "--no-emit-find-links", "--no-emit-trusted-host",
)  # fmt: skip

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")


def normalise(name: str) -> str:
    """PEP 503 name: lower case, runs of ``-_.`` as one ``-``.

    >>> normalise("opencv_python.Headless")
    'opencv-python-headless'
    """
    return re.sub(r"[-_.]+", "-", name).lower()


def parse_lock(text: str) -> dict[str, str]:
    """``name -> version`` of every ``name==version`` line of a pip requirements file (names normalised).

    >>> parse_lock("numpy==2.4.6\\n    --hash=sha256:ab\\n    # via x\\nSciPy==1.17.1\\n")
    {'numpy': '2.4.6', 'scipy': '1.17.1'}
    """
    return {normalise(m.group(1)): m.group(2) for m in map(_PIN.match, text.splitlines()) if m}


def unhashed_pins(text: str) -> list[str]:
    """Packages of a lock whose pin carries no ``--hash`` (pip refuses them with ``--require-hashes``)."""
    blocks = re.split(r"\n(?=[A-Za-z0-9])", text)
    return [normalise(m.group(1)) for b in blocks if (m := _PIN.match(b)) and "--hash=sha256:" not in b]


def conda_env(pins: dict[str, str], python: str = PYTHON) -> str:
    """``envs/stockvol.yaml``: conda-forge gives Python and pip, pip installs every pin of the lock.

    The versions are the lock's; the hashes cannot be passed on (pip refuses ``--require-hashes``
    next to the editable install of the package), so ``.venv`` built by ``make`` is the checked one.
    """
    lines = [
        "# Conda env for `snakemake --use-conda` (every rule runs the stockvol package).",
        "# Generated from requirements.lock by `make lock`: do not edit, edit pyproject.toml and run it.",
        "channels:", "  - conda-forge", "dependencies:", f"  - python={python}", "  - pip", "  - pip:",
    ]  # fmt: skip
    lines += [f"      - {name}=={version}" for name, version in sorted(pins.items()) if name not in ("pip", "stockvol")]
    lines.append("      - -e ../")
    return "\n".join(lines) + "\n"


def compile_command(upgrade: bool = False) -> list[str]:
    """The pip-compile command line writing :data:`LOCK_FILE` from ``pyproject.toml`` (run in the repo)."""
    cmd = [sys.executable, "-m", "piptools", "compile", "--quiet", *COMPILE_OPTIONS]
    return cmd + (["--upgrade"] if upgrade else []) + [f"--output-file={LOCK_FILE.name}", "pyproject.toml"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``stockvol lock``."""
    parser.add_argument("--upgrade", action="store_true", help="move every pin to the newest allowed version")
    parser.add_argument("--env-only", action="store_true", help="only rewrite envs/stockvol.yaml from the lock")


def run(args: argparse.Namespace) -> int:
    """Re-resolve the lock (pip-tools, Python 3.11) and rewrite the conda env from it."""
    if sys.version_info[:2] != tuple(int(v) for v in PYTHON.split(".")):
        log.error("the lock is for Python %s; this is %s", PYTHON, sys.version.split()[0])
        return 2
    if not args.env_only:
        cmd = compile_command(args.upgrade)
        log.info("running: %s", " ".join(cmd))
        rc = subprocess.call(cmd, cwd=REPO)
        if rc:
            log.error("pip-compile failed (exit %d); is pip-tools installed (make lock installs it)?", rc)
            return rc
    text = LOCK_FILE.read_text()
    if missing := unhashed_pins(text):
        log.error("%s: pins without a hash: %s", LOCK_FILE, ", ".join(missing))
        return 1
    pins = parse_lock(text)
    io.write_text(CONDA_ENV, conda_env(pins))
    log.info("%s: %d pins; %s rewritten", LOCK_FILE.name, len(pins), CONDA_ENV.relative_to(REPO))
    return 0
