"""Figures: every plot renders to a PNG file."""

from __future__ import annotations

import numpy as np

from stockvol import io, report
from stockvol.grid import Grid
from stockvol.validate import fit_density

PNG = b"\x89PNG\r\n\x1a\n"


def test_figures_write_png(tmp_path) -> None:
    g = Grid(32631, 500000.0, 4000000.0, 1.0, 60, 40)
    rng = np.random.default_rng(0)
    dsm = rng.normal(100, 1, g.shape)
    dsm[5:9, 5:9] = np.nan
    dates = ["2020-01-01", "2020-02-01", "2020-03-01"]
    figs = {
        "series.png": report.fig_volume_series(dates, [1e4, 1.2e4, 9e3], [200, 250, 220], [9e3, 1.1e4, 8e3],
                                               ["", "mostly_void", ""]),
        "maps.png": report.fig_maps(g, dsm, np.abs(rng.normal(0, 1, g.shape)), np.clip(dsm - 100, 0, None), "x"),
        "mask.png": report.fig_mask(g, dsm > 100, np.abs(dsm - 100), 0.5),
        "validation.png": report.fig_validation(
            fit_density(dates, [1e4, 1.2e4, 9e3], dates, [8.5e3, 1.03e4, 7.6e3], train_share=0.7)),
    }  # fmt: skip
    for name, fig in figs.items():
        io.write_figure(tmp_path / name, fig)
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name


def test_qa_table_html_formats_and_highlights_flags() -> None:
    from stockvol.report import qa_table_html

    cols = {"date": ["2020-04-13", "2020-04-29"], "volume_m3": ["118867.43", "nan"], "n_pairs": ["6", "0"],
            "flags": ["", "no_dsm"], "unknown_col": ["x", "y"]}  # fmt: skip
    html = qa_table_html(cols)
    assert "<td>118,867</td>" in html and "<td>nan</td>" in html
    assert html.count("class=flagged") == 1 and "<td>no_dsm</td>" in html
    assert "unknown_col" not in html and "<th>pairs</th>" in html
