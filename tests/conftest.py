"""Shared fixtures: the real data in tests/data and a guard that fails on logged warnings."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test data in ``tests/data`` (provenance in its README.md)."""
    if not (DATA / "s2p_pair").is_dir():
        pytest.fail(f"{DATA}: the real test data are missing from the checkout")
    return DATA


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
