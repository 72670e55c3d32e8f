"""Figures: what each plot draws (data, colour ranges, flagged dates), and the PNG they are saved to."""

from __future__ import annotations

import matplotlib.image
import numpy as np
import pytest

from stockvol import io, report, shapes
from stockvol.grid import Grid
from stockvol.validate import fit_density

G = Grid(32631, 500000.0, 4000000.0, 1.0, 500, 400)
DATES = ["2020-01-01", "2020-02-01", "2020-03-01"]


def _yard() -> tuple[np.ndarray, np.ndarray]:
    """A DSM (ground 100 m, a 12 m cone and a 6 m windrow on 0.7 % of the grid, voids) and its nDSM."""
    piles = [shapes.Cone(G.x0_m + 50, G.y0_m - 50, 16.5), shapes.Windrow(G.x0_m + 140, G.y0_m - 100, 40, 12, 6.0)]
    ndsm = shapes.render(G, piles, 0.0, origin_xy_m=(G.x0_m, G.y0_m))[0]
    dsm = 100.0 + ndsm + np.random.default_rng(0).normal(0, 0.1, G.shape)
    dsm[5:9, 5:9] = np.nan
    return dsm, ndsm


def test_maps_colour_ranges_span_the_heights(tmp_path) -> None:
    dsm, ndsm = _yard()
    std = np.abs(np.random.default_rng(1).normal(0, 0.3, G.shape))
    fig = report.fig_maps(G, dsm, std, ndsm, "2020-01-01")
    (lo_d, hi_d), (lo_s, hi_s), (lo_n, hi_n) = (ax.images[0].get_clim() for ax in fig.axes[0::2])
    assert 99.0 < lo_d < 100.0 < hi_d < 101.0  # the piles are 0.7 % of the cells: the ground
    assert 0 <= lo_s < 0.05 and 0.7 < hi_s < 1.0  # 99th percentile of |N(0, 0.3)|: 0.77 m
    assert (lo_n, hi_n) == (0.0, pytest.approx(float(np.percentile(ndsm[ndsm > 0], 99)))) and hi_n > 10.0
    assert np.array_equal(fig.axes[4].images[0].get_array(), ndsm)
    io.write_figure(tmp_path / "maps.png", fig)
    png = matplotlib.image.imread(tmp_path / "maps.png")
    assert png.shape[:2] == (round(4.8 * 110), 15 * 110)  # the figure's size at the saving dpi


def test_colour_range_of_empty_and_flat_maps() -> None:
    assert report.colour_range(np.full((4, 4), np.nan)) == (0.0, 1.0)
    assert report.colour_range(np.zeros((4, 4)), from_zero=True) == (0.0, 1.0)  # no pile: a 0-1 m scale
    assert report.colour_range(np.full((4, 4), 30.0)) == (30.0, 30.01)  # a flat map still gets a range


def test_volume_series_draws_the_volumes_their_band_and_the_flagged_dates() -> None:
    fig = report.fig_volume_series(DATES, [1e4, 1.2e4, 9e3], [200, 250, 220], [9e3, 1.1e4, 8e3], ["", "mostly_void", ""])
    (ax,) = fig.axes
    volume, strict, flagged = ax.lines
    assert volume.get_ydata().tolist() == [1e4, 1.2e4, 9e3] and strict.get_ydata().tolist() == [9e3, 1.1e4, 8e3]
    assert flagged.get_ydata().tolist() == [1.2e4] and flagged.get_markeredgecolor() == "red"
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(9e3 - 220) and band.max() == pytest.approx(1.2e4 + 250)


def test_mask_and_validation_figures_draw_their_data() -> None:
    dsm, ndsm = _yard()
    fig = report.fig_mask(G, ndsm > 3, np.abs(dsm - 100), 0.5)
    assert np.array_equal(fig.axes[-1].images[0].get_array(), (ndsm > 3).astype(float))
    assert "0.50 m" in fig.axes[-1].get_title()
    fit = fit_density(DATES, [1e4, 1.2e4, 9e3], DATES, [8.5e3, 1.03e4, 7.6e3], train_share=0.7)
    fig = report.fig_validation(fit)
    scatter = fig.axes[2]
    xs = np.concatenate([ln.get_xdata() for ln in scatter.lines[:2]])
    assert sorted(xs.tolist()) == sorted(np.asarray(fit.volume_m3).tolist())
    line = scatter.lines[2]
    assert line.get_ydata() == pytest.approx(fit.a_t_per_m3 * np.asarray(line.get_xdata()) + fit.b_t)


def test_qa_table_html_formats_and_highlights_flags() -> None:
    from stockvol.report import qa_table_html

    cols = {"date": ["2020-04-13", "2020-04-29"], "volume_m3": ["118867.43", "nan"], "n_pairs": ["6", "0"],
            "flags": ["", "no_dsm"], "unknown_col": ["x", "y"]}  # fmt: skip
    html = qa_table_html(cols)
    assert "<td>118,867</td>" in html and "<td>nan</td>" in html
    assert html.count("class=flagged") == 1 and "<td>no_dsm</td>" in html
    assert "unknown_col" not in html and "<th>pairs</th>" in html
