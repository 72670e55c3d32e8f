"""Workflow fixtures: simulated sites and complete Snakemake runs, shared by the integration tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from wf_utils import snakemake


@pytest.fixture(scope="session")
def wf_site(tiny_site, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny simulated site the workflow tests run on (some tests edit it and restore it): a copy of
    the session's ``tiny_site`` (the same preset and seed: one simulation, not two)."""
    out = tmp_path_factory.mktemp("tiny") / "site"
    shutil.copytree(tiny_site[0], out)
    return out


@pytest.fixture(scope="session")
def tiny_run(wf_site: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One complete run of the tiny site (the reference for the incremental and fault tests)."""
    work = tmp_path_factory.mktemp("tiny_run")
    snakemake(wf_site, work, "tiny")
    return work
