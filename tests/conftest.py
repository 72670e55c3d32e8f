"""Shared fixtures: the real data in ../shared/data and a guard that fails on logged warnings."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("STOCKVOL_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the repository (CI lays a copy there)."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.fail(f"{path}: the shared real data are missing (set STOCKVOL_SHARED)")
    return path


@pytest.fixture(autouse=True)
def _fail_on_unexpected_warning(caplog: pytest.LogCaptureFixture, request: pytest.FixtureRequest):
    """Fail any test that logs a WARNING it did not expect (mark it ``allow_warnings``)."""
    yield
    if request.node.get_closest_marker("allow_warnings"):
        return
    bad = [r for r in caplog.get_records("call") if r.levelno >= logging.WARNING]
    if bad:
        pytest.fail("unexpected warning logged: " + "; ".join(r.getMessage() for r in bad[:3]))


# --- stereo: the tiny simulated site (truth for accuracy tests) ---
@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory: pytest.TempPathFactory):
    """The ``tiny`` simulator preset written to a temporary directory: ``(site_dir, SitePlan)``."""
    from stockvol.simulate import load_config, run_simulation

    out = tmp_path_factory.mktemp("sim_tiny")
    plan = run_simulation(load_config("tiny"), out)
    return out, plan
