"""Figures of the time series: V(t), DSM / std / nDSM maps, the dynamic mask, the validation (paper Fig. 4).

Every function builds and returns a :class:`matplotlib.figure.Figure` (no pyplot, no global backend
state: Agg canvas); :func:`stockvol.io.write_figure` writes it as PNG.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from stockvol._typing import NDArrayf
from stockvol.grid import Grid

log = logging.getLogger(__name__)


def _figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _dates(iso: Any) -> NDArrayf:
    return np.asarray(iso).astype("datetime64[D]")


def fig_volume_series(dates: Any, volume_m3: Any, uncertainty_m3: Any | None = None,
                      volume_strict_m3: Any | None = None, flags: Any | None = None) -> Figure:  # fmt: skip
    """V(t): volumes (m^3) with the 1-sigma band, the strict volumes, flagged dates circled in red."""
    fig = _figure(8, 4)
    ax = fig.add_subplot()
    t = _dates(dates)
    v = np.asarray(volume_m3, float)
    ax.plot(t, v, "o-", color="C0", label="volume (grown to the toes)")
    if uncertainty_m3 is not None:
        u = np.asarray(uncertainty_m3, float)
        ax.fill_between(t, v - u, v + u, color="C0", alpha=0.25, label="±1σ")
    if volume_strict_m3 is not None:
        ax.plot(t, np.asarray(volume_strict_m3, float), "s--", color="C1", ms=3, label="strict 3–30 m (paper)")
    if flags is not None:
        bad = np.array([bool(f) for f in flags])
        if bad.any():
            ax.plot(t[bad], v[bad], "o", mfc="none", mec="red", ms=10, label="flagged")
    ax.set_ylabel("volume (m³)")
    ax.set_title("Stockpile volume V(t)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.autofmt_xdate()
    return fig


def _extent(grid: Grid) -> tuple[float, float, float, float]:
    xmin, ymin, xmax, ymax = grid.bounds
    return (xmin, xmax, ymin, ymax)


def colour_range(values: NDArrayf, from_zero: bool = False) -> tuple[float, float]:
    """Colour range of a map: the 1st-99th percentiles of its finite cells, at least 1 cm wide.

    :param from_zero: a height map that is 0 off the objects (an nDSM): the range starts at 0 and
        its top is the 99th percentile of the cells above 0, so that piles covering a few percent of
        the grid span the colours (the percentiles of the whole grid would both be 0).

    >>> ndsm = np.zeros((100, 100)); ndsm[:5, :5] = 10.0
    >>> colour_range(ndsm, from_zero=True)
    (0.0, 10.0)
    """
    finite = np.asarray(values, np.float64)[np.isfinite(values)]
    if from_zero:
        finite = finite[finite > 0]
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = (0.0, float(np.percentile(finite, 99))) if from_zero else (float(v) for v in np.percentile(finite, [1, 99]))
    return lo, max(hi, lo + 0.01)


def fig_maps(grid: Grid, dsm: NDArrayf, std_m: NDArrayf, ndsm: NDArrayf, title: str = "") -> Figure:
    """Three maps side by side: a DSM (m), the height std over time (m) and an nDSM (m), UTM axes.

    Each is coloured over :func:`colour_range` (the nDSM from 0 to its piles' heights).
    """
    fig = _figure(15, 4.8)
    ext = _extent(grid)
    for k, (arr, name, cmap) in enumerate(((dsm, "DSM (m)", "terrain"), (std_m, "height std over time (m)", "magma"),
                                           (ndsm, "nDSM: pile height (m)", "viridis"))):  # fmt: skip
        ax = fig.add_subplot(1, 3, k + 1)
        lo, hi = colour_range(arr, from_zero=k == 2)
        im = ax.imshow(arr, extent=ext, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
        ax.set_title(name)
        ax.set_xlabel("UTM x (m)")
        ax.tick_params(labelsize=7)
        fig.colorbar(im, ax=ax, shrink=0.8)
    if title:
        fig.suptitle(title)
    return fig


def fig_mask(grid: Grid, mask: NDArrayf, std_m: NDArrayf | None = None, threshold_m: float = float("nan")) -> Figure:
    """The dynamic mask (and the std it came from)."""
    n = 2 if std_m is not None else 1
    fig = _figure(6 * n, 5)
    ext = _extent(grid)
    if std_m is not None:
        ax = fig.add_subplot(1, n, 1)
        finite = std_m[np.isfinite(std_m)]
        hi = float(np.percentile(finite, 99)) if finite.size else 1.0
        im = ax.imshow(std_m, extent=ext, cmap="magma", vmin=0, vmax=max(hi, 1e-6), interpolation="nearest")
        ax.set_title("height std over time (m)")
        fig.colorbar(im, ax=ax, shrink=0.8)
    ax = fig.add_subplot(1, n, n)
    ax.imshow(np.asarray(mask, float), extent=ext, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(f"dynamic mask (std > {threshold_m:.2f} m)" if np.isfinite(threshold_m) else "dynamic mask")
    return fig


def fig_validation(result: Any) -> Figure:
    """The paper's Fig. 4: S(t), V(t), S against V with the fit, held-out residuals over time.

    :param result: a :class:`stockvol.validate.ValidationResult`.
    """
    fig = _figure(12, 8)
    t = _dates(result.times)
    s = np.asarray(result.tonnes)
    v = np.asarray(result.volume_m3)
    p = np.asarray(result.predicted_t)
    tr = np.asarray(result.is_train, bool)
    ax = fig.add_subplot(2, 2, 1)
    ax.plot(t, s, "-", color="C2", label="measured S")
    ax.plot(t, p, "--", color="C0", label="a V + b")
    ax.set_ylabel("stock (t)")
    ax.set_title("S(t)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 2, 2)
    ax.plot(t, v, "-", color="C0")
    ax.set_ylabel("volume (m³)")
    ax.set_title("V(t)")
    ax = fig.add_subplot(2, 2, 3)
    ax.plot(v[tr], s[tr], ".", color="C0", ms=3, label=f"train ({tr.sum()})")
    ax.plot(v[~tr], s[~tr], ".", color="C3", ms=3, label=f"held out ({(~tr).sum()})")
    vv = np.linspace(v.min(), v.max(), 2)
    ax.plot(vv, result.a_t_per_m3 * vv + result.b_t, "k-",
            label=f"S = {result.a_t_per_m3:.3f} V + {result.b_t:.0f}, R² {result.r2_train:.3f}")  # fmt: skip
    ax.set_xlabel("volume (m³)")
    ax.set_ylabel("stock (t)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 2, 4)
    res = s - p
    ax.axhline(0, color="k", lw=0.8)
    ax.plot(t[tr], res[tr], ".", color="C0", ms=3, label="train")
    ax.plot(t[~tr], res[~tr], ".", color="C3", ms=3, label=f"held out, RMSE {result.rmse_test_t:.0f} t")
    ax.set_ylabel("S − (aV + b) (t)")
    ax.set_title("residuals")
    ax.legend(fontsize=8)
    for a in fig.axes:
        a.grid(alpha=0.3)
    return fig


def fig_message(text: str) -> Figure:
    """A figure holding only a message (e.g. why there is no validation plot)."""
    fig = _figure(8, 2)
    ax = fig.add_subplot(1, 1, 1)
    ax.axis("off")
    ax.text(0.5, 0.5, text, ha="center", va="center", wrap=True)
    return fig


# columns of the per-date QA table: (csv column, header, format)
QA_COLUMNS = (
    ("date", "date", "{}"), ("volume_m3", "volume m³", "{:,.0f}"), ("uncertainty_m3", "± m³", "{:,.0f}"),
    ("volume_strict_m3", "strict 3–30 m, m³", "{:,.0f}"), ("n_piles", "piles", "{:.0f}"),
    ("area_m2", "area m²", "{:,.0f}"), ("n_scenes", "scenes", "{:.0f}"), ("n_pairs", "pairs", "{:.0f}"),
    ("coverage_pct", "coverage %", "{:.1f}"), ("ba_rms_px", "BA RMS px", "{:.3f}"),
    ("inter_pair_std_m", "inter-pair std m", "{:.2f}"), ("shift_x_m", "shift x m", "{:+.2f}"),
    ("shift_y_m", "shift y m", "{:+.2f}"), ("shift_z_m", "shift z m", "{:+.2f}"), ("flags", "flags", "{}"),
)  # fmt: skip


def qa_table_html(columns: dict[str, list[str]], title: str = "Per-date volumes and quality",
                  notes: list[str] | None = None) -> str:  # fmt: skip
    """A standalone HTML page with the per-date table of ``volumes.csv`` (for ``snakemake --report``).

    :param columns: the CSV columns by name (strings, as read); missing columns are left out, empty
        or non-numeric cells are shown as they are; flagged dates are highlighted.
    :param notes: lines listed under the table as "skipped inputs" (folders that are not dates, ...).
    :returns: the HTML text.
    """
    from html import escape

    cols = [(k, head, fmt) for k, head, fmt in QA_COLUMNS if k in columns]
    n = len(columns.get("date", []))

    def cell(key: str, fmt: str, i: int) -> str:
        raw = columns[key][i]
        try:
            return escape(fmt.format(float(raw))) if fmt != "{}" else escape(raw)
        except ValueError:
            return escape(raw)

    flags = columns.get("flags", [""] * n)
    rows = []
    for i in range(n):
        flagged = bool(flags[i].strip())
        tds = "".join(f"<td>{cell(k, fmt, i)}</td>" for k, _, fmt in cols)
        rows.append(f'<tr{" class=flagged" if flagged else ""}>{tds}</tr>')
    heads = "".join(f"<th>{escape(h)}</th>" for _, h, _ in cols)
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>" + escape(title) + "</title><style>"
        "body{font-family:sans-serif}table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;"
        "text-align:right}th{background:#eee}tr.flagged td{background:#fdd}</style></head><body>"
        f"<h3>{escape(title)}</h3><table><tr>{heads}</tr>\n" + "\n".join(rows) + "\n</table>"
        "<p>Flagged dates (red) are explained in the flags column; see README, 'Flags'.</p>"
        + ("<h4>Skipped inputs</h4><ul>" + "".join(f"<li>{escape(n)}</li>" for n in notes) + "</ul>" if notes else "")
        + "</body></html>\n"
    )
