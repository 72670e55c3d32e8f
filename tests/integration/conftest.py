"""Workflow fixtures: simulated sites and complete Snakemake runs, shared by the integration tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from wf_utils import snakemake

from stockvol.simulate import load_config, run_simulation


@pytest.fixture(scope="session")
def wf_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny simulated site the workflow tests run on (some tests edit it and restore it)."""
    out = tmp_path_factory.mktemp("tiny") / "site"
    run_simulation(load_config("tiny"), out)
    return out


@pytest.fixture(scope="session")
def tiny_run(wf_site: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One complete run of the tiny site (the reference for the incremental and fault tests)."""
    work = tmp_path_factory.mktemp("tiny_run")
    snakemake(wf_site, work, "tiny")
    return work
