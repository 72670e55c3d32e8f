"""The whole chain on the simulator's `small` site (3 dates x 4 scenes), volumes against its truth.

This is what `make demo` runs; the truth is read only here, to measure.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from wf_utils import read_truth, read_volumes, snakemake

from stockvol.simulate import load_config, run_simulation

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    site = tmp_path_factory.mktemp("small") / "site"
    run_simulation(load_config("small"), site)
    work = tmp_path_factory.mktemp("small_run")
    snakemake(site, work, "small")
    return site, work


def _errors_pct(small_run: tuple[Path, Path]) -> tuple[dict[str, float], dict[str, float]]:
    """Per-date error against the truth and stated 1-sigma, both % of the truth."""
    site, work = small_run
    truth, vols = read_truth(site), read_volumes(work)
    assert sorted(vols) == sorted(truth)
    err = {d: 100.0 * (float(vols[d]["volume_m3"]) - truth[d]) / truth[d] for d in truth}
    sigma = {d: 100.0 * float(vols[d]["uncertainty_m3"]) / truth[d] for d in truth}
    return err, sigma


def test_small_site_volumes_against_truth(small_run: tuple[Path, Path]) -> None:
    err_pct, sigma_pct = _errors_pct(small_run)
    # the product's promise: the stated 1-sigma covers the truth within 2 sigma on every date
    assert all(abs(err_pct[d]) <= 2.0 * sigma_pct[d] for d in err_pct), (err_pct, sigma_pct)
    # the bulk density fitted on the simulator's tonnage records (true 0.85 t/m3; measured 0.823)
    fit = json.loads((small_run[1] / "results" / "validation" / "validation.json").read_text())
    assert abs(fit["a_t_per_m3"] / 0.85 - 1) <= 0.05, fit["a_t_per_m3"]


def test_small_site_within_2_pct_every_date(small_run: tuple[Path, Path]) -> None:
    """The issues' target: <= 2 % on every date (-0.32, -1.73, -1.03 % once the plane DTM left the blurred
    toes out of its ground; -0.36, -2.01, -1.32 % before)."""
    err_pct, _ = _errors_pct(small_run)
    assert max(abs(e) for e in err_pct.values()) <= 2.0, err_pct


def test_small_site_qa_columns(small_run: tuple[Path, Path]) -> None:
    _, work = small_run
    for row in read_volumes(work).values():
        assert int(row["n_scenes"]) == 4 and int(row["n_pairs"]) >= 3
        assert float(row["ba_rms_px"]) <= 0.3  # bundle adjustment, paper 3.1
        assert float(row["inter_pair_std_m"]) <= 0.3  # refined RPCs make the pair DSMs agree (Fig. 2c)
        assert float(row["coverage_pct"]) >= 95.0
    report = json.loads(next((work / "results" / "bundle").glob("*/report.json")).read_text())
    assert report["rms_before_px"] > 3.0  # the delivered RPCs really disagree
