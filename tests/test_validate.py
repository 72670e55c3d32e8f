"""Validation against on-site stock weights: density recovered, splits, no-overlap and bad-file errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stockvol import io
from stockvol.validate import NoOverlapError, common_grid, fit_density, train_mask

DENSITY = 0.85  # t/m3


def _synthetic(seed: int = 0):
    """43 volume dates over a year; weights measured on other days, S = rho V(t) + b + noise."""
    rng = np.random.default_rng(seed)
    days = np.sort(rng.choice(365, 43, replace=False))
    t = np.arange(365)
    stock_v = 3.0e5 + 1.2e5 * np.sin(2 * np.pi * t / 200) + np.cumsum(rng.normal(0, 3e3, t.size))
    v_dates = [str(np.datetime64("2020-01-01") + int(d)) for d in days]
    volumes = stock_v[days] * (1 + rng.normal(0, 0.01, days.size))  # 1 % volume noise
    m_days = np.arange(3, 360, 7)
    s_dates = [str(np.datetime64("2020-01-01") + int(d)) for d in m_days]
    tonnes = DENSITY * stock_v[m_days] + 2.0e4 + rng.normal(0, 2e3, m_days.size)
    return v_dates, volumes, s_dates, tonnes


@pytest.mark.parametrize("split", ["chronological", "random"])
def test_density_recovered_within_5_percent(split: str) -> None:
    r = fit_density(*_synthetic(), train_share=0.85, split=split, seed=1)
    assert r.a_t_per_m3 == pytest.approx(DENSITY, rel=0.05)
    assert r.r2_train > 0.9 and r.r2_test > 0.5
    assert r.n_train + r.n_test == len(r.times)
    assert r.n_train == round(0.85 * len(r.times))
    assert len(r.residuals_test_t) == r.n_test
    assert r.rmse_test_t < 0.05 * np.mean(r.tonnes)


def test_overlap_only_and_grid() -> None:
    t, v, s = common_grid(["2020-01-05", "2020-01-25"], [10.0, 30.0], ["2020-01-01", "2020-01-15", "2020-02-01"],
                          [0.0, 14.0, 31.0], sampling="grid")  # fmt: skip
    assert t.size == 21  # 5 .. 25 January, daily
    assert v[0] == 10.0 and v[-1] == 30.0 and v[10] == pytest.approx(20.0)
    assert s[10] == pytest.approx(14.0) and s[15] == pytest.approx(14.0 + 5 * 17 / 17)  # Jan 15, Jan 20


def test_sampling_at_the_measurements_keeps_the_weights_as_recorded() -> None:
    v_dates = ["2020-01-05", "2020-01-15", "2020-01-25"]
    s_dates = ["2020-01-01", "2020-01-08", "2020-01-15", "2020-01-22", "2020-01-29"]
    t, v, s = common_grid(v_dates, [10.0, 30.0, 20.0], s_dates, [1.0, 2.0, 3.0, 4.0, 5.0])
    assert s.tolist() == [2.0, 3.0, 4.0]  # the records inside 5 .. 25 January, untouched
    assert v.tolist() == pytest.approx([16.0, 30.0, 23.0])  # the volumes interpolated at their dates
    with pytest.raises(NoOverlapError, match="only 1 measurement"):
        common_grid(v_dates, [10.0, 30.0, 20.0], ["2020-01-01", "2020-01-10", "2020-02-01"], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="sampling"):
        common_grid(v_dates, [10.0, 30.0, 20.0], s_dates, [1.0] * 5, sampling="weekly")


def test_grid_sampling_biases_the_density_when_the_stock_turns_between_records() -> None:
    """A piecewise-linear stock (turning at each acquisition), weighed every 7 days: interpolating the
    weights cuts the turns, sampling at the records does not."""
    days = np.array([0, 13, 27, 40, 55])
    stock = np.array([1.00e6, 1.08e6, 0.97e6, 1.05e6, 0.95e6])
    v_dates = [str(np.datetime64("2020-04-13") + int(d)) for d in days]
    m_days = np.arange(0, 56, 7)
    s_dates = [str(np.datetime64("2020-04-13") + int(d)) for d in m_days]
    tonnes = DENSITY * np.interp(m_days, days, stock) + 5e3
    exact = fit_density(v_dates, stock, s_dates, tonnes, train_share=1.0)
    paper = fit_density(v_dates, stock, s_dates, tonnes, train_share=1.0, sampling="grid")
    assert exact.a_t_per_m3 == pytest.approx(DENSITY, rel=1e-9)
    assert abs(paper.a_t_per_m3 / DENSITY - 1) > 0.01


def test_no_overlap_gives_a_clear_error() -> None:
    with pytest.raises(NoOverlapError, match=r"2020-01-01 .. 2020-02-01.*2021-03-01 .. 2021-04-01.*do not overlap"):
        fit_density(["2020-01-01", "2020-02-01"], [1.0, 2.0], ["2021-03-01", "2021-04-01"], [1.0, 2.0])


def test_nan_volumes_dropped_and_constant_volumes_rejected() -> None:
    r = fit_density(["2020-01-01", "2020-01-06", "2020-01-11"], [100.0, np.nan, 200.0],
                    ["2020-01-01", "2020-01-11"], [80.0, 160.0], train_share=1.0)  # fmt: skip
    assert r.a_t_per_m3 == pytest.approx(0.8) and r.b_t == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="constant"):
        fit_density(["2020-01-01", "2020-01-11"], [5.0, 5.0], ["2020-01-01", "2020-01-11"], [1.0, 2.0])


def test_train_mask_is_seeded() -> None:
    a = train_mask(100, 0.85, "random", seed=3)
    assert a.sum() == 85 and np.array_equal(a, train_mask(100, 0.85, "random", seed=3))
    assert not np.array_equal(a, train_mask(100, 0.85, "random", seed=4))
    assert train_mask(10, 0.8)[:8].all() and not train_mask(10, 0.8)[8:].any()
    with pytest.raises(ValueError, match="split"):
        train_mask(10, 0.8, "shuffled")


def test_json_and_csv_io(tmp_path) -> None:
    v_dates, volumes, s_dates, tonnes = _synthetic()
    path = tmp_path / "measurements.csv"
    path.write_text("date,tonnes\n" + "".join(f"{d},{x}\n" for d, x in zip(s_dates, tonnes)))
    d, s = io.read_measurements_csv(path)
    assert d == s_dates and np.allclose(s, tonnes)
    r = fit_density(v_dates, volumes, d, s)
    io.write_json(tmp_path / "validation.json", r.to_dict())
    back = json.loads((tmp_path / "validation.json").read_text())
    assert back["a_t_per_m3"] == pytest.approx(r.a_t_per_m3) and len(back["residuals_test_t"]) == r.n_test
    bad = tmp_path / "bad.csv"
    bad.write_text("day,weight\n2020-01-01,3\n")
    with pytest.raises(io.InputError, match=r"bad.csv: missing column\(s\) date, tonnes"):
        io.read_measurements_csv(bad)
    bad.write_text("date,tonnes\n2020-13-45,3\n")
    with pytest.raises(io.InputError, match="bad date"):
        io.read_measurements_csv(bad)
    with pytest.raises(io.InputError, match="not found"):
        io.read_measurements_csv(tmp_path / "missing.csv")


@pytest.mark.allow_warnings
def test_fewer_than_two_usable_dates_is_a_result_not_an_error() -> None:
    from stockvol.validate import FLAG_INSUFFICIENT, validate_series

    s_dates, tonnes = ["2020-01-01", "2020-01-05", "2020-01-11"], np.array([100.0, 120.0, 150.0])
    record, res = validate_series(["2020-01-01", "2020-01-11"], np.array([100.0, np.nan]), ["", "unusable;no_scene"],
                                  s_dates, tonnes)  # fmt: skip
    assert res is None and record["status"] == FLAG_INSUFFICIENT and record["flags"] == [FLAG_INSUFFICIENT]
    assert record["n_usable_dates"] == 1 and record["excluded_dates"] == ["2020-01-11"] and "two" in record["reason"]
    # an unusable date's number (0 m3 of a black date) never enters the fit
    record, res = validate_series(["2020-01-01", "2020-01-06", "2020-01-11"], np.array([100.0, 0.0, 200.0]),
                                  ["", "unusable;featureless", ""], s_dates, tonnes)  # fmt: skip
    assert record["status"] == "ok" and record["excluded_dates"] == ["2020-01-06"]
    assert res is not None and res.a_t_per_m3 == pytest.approx(0.5) and record["flags"] == []
    json.dumps(record, allow_nan=False)


@pytest.mark.allow_warnings
def test_implausible_density_is_flagged() -> None:
    from stockvol.validate import FLAG_DENSITY_RANGE, FLAG_NEGATIVE_SLOPE, density_flags, validate_series

    assert density_flags(0.85) == [] and density_flags(4.5) == [FLAG_DENSITY_RANGE]
    dates = ["2020-01-01", "2020-01-11", "2020-01-21"]
    record, res = validate_series(dates, np.array([100.0, 200.0, 300.0]), ["", "", ""], dates,
                                  np.array([300.0, 280.0, 250.0]))  # fmt: skip
    assert res is not None and res.a_t_per_m3 < 0
    assert record["flags"] == [FLAG_NEGATIVE_SLOPE, FLAG_DENSITY_RANGE]


@pytest.mark.parametrize(("text", "message"), [
    ("date,tonnes\n2020-01-01,5\n2020-01-02,-1\n", "row 3: tonnes '-1' must be a finite number >= 0"),
    ("date,tonnes\n2020-01-01,five\n", "row 2: tonnes 'five' is not a number"),
    ("date,tonnes\n2020-01-01,\n", "row 2: tonnes '' is not a number"),
    ("date,tonnes\n2020-01-01,inf\n", "row 2: tonnes 'inf' must be a finite"),
    ("date,tonnes\n2020-01-01,1\n2020-01-01,2\n", "row 3: date 2020-01-01 already given on row 2"),
    ("date,tonnes\n2020-02-30,1\n", "row 2: bad date '2020-02-30'"),
])  # fmt: skip
def test_measurements_are_checked_row_by_row(tmp_path, text: str, message: str) -> None:
    path = tmp_path / "measurements.csv"
    path.write_text(text)
    with pytest.raises(io.InputError, match=f"measurements.csv: {message}"):
        io.read_measurements_csv(path)
