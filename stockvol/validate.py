"""Validation of the volume series against on-site stock weights (paper §4, Fig. 4).

The two series (volumes ``V`` in m^3, weights ``S`` in tonnes) are paired over their overlap in time
and ``S = a V + b`` is fitted by least squares on a training share of the pairs (chronological: the first ``train_share``; or seeded random).  ``a`` is the best-fitting
bulk density (t/m^3), ``b`` an offset (t).  R^2 and RMSE are reported on the training and held-out
samples, with the held-out residuals ``S - (a V + b)``.

Pairing (``sampling``): ``"measurements"`` (default) takes the weights as recorded, at their own dates
inside the volume series' span, and interpolates only the volumes there -- the weighed stock is the
reference, and interpolating it between records cuts the corners of its trend at every acquisition,
which biases ``a`` by several percent when the series has few dates; ``"grid"`` is the paper's
method, both series interpolated linearly on a common grid of ``step_days``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from stockvol._typing import NDArrayb, NDArrayf

log = logging.getLogger(__name__)

SPLITS = ("chronological", "random")


class NoOverlapError(ValueError):
    """The volume and measurement series do not overlap in time."""


@dataclass(frozen=True)
class ValidationResult:
    """Fit of the stock weights on the volumes.

    :ivar a_t_per_m3: fitted bulk density, t/m^3. :ivar b_t: offset, tonnes.
    :ivar r2_train, rmse_train_t: on the training samples. :ivar r2_test, rmse_test_t: on the held-out
        samples (NaN when there are none).
    :ivar n_train, n_test: sample counts. :ivar split: ``"chronological"`` or ``"random"``.
    :ivar train_share: requested training share. :ivar seed: seed of the random split.
    :ivar start, end: overlap, ISO dates. :ivar step_days: grid step.
    :ivar times: ISO dates of the grid samples. :ivar volume_m3, tonnes: the interpolated series.
    :ivar predicted_t: ``a V + b``. :ivar is_train: sample in the training set.
    """

    a_t_per_m3: float
    b_t: float
    r2_train: float
    rmse_train_t: float
    r2_test: float
    rmse_test_t: float
    n_train: int
    n_test: int
    split: str
    train_share: float
    seed: int
    start: str
    end: str
    step_days: float
    times: tuple[str, ...]
    volume_m3: tuple[float, ...]
    tonnes: tuple[float, ...]
    predicted_t: tuple[float, ...]
    is_train: tuple[bool, ...]

    @property
    def residuals_test_t(self) -> tuple[float, ...]:
        """Held-out residuals ``S - (a V + b)``, tonnes."""
        return tuple(s - p for s, p, tr in zip(self.tonnes, self.predicted_t, self.is_train) if not tr)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["residuals_test_t"] = list(self.residuals_test_t)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _days(dates: list[str] | tuple[str, ...] | NDArrayf) -> NDArrayf:
    """ISO dates (or datetimes) -> float days since 1970-01-01."""
    arr = np.asarray(dates).astype("datetime64[s]")
    return arr.astype(np.float64) / 86400.0


SAMPLINGS = ("measurements", "grid")


def common_grid(v_dates: Any, volumes_m3: NDArrayf, s_dates: Any, tonnes: NDArrayf,
                step_days: float = 1.0, sampling: str = "measurements") -> tuple[NDArrayf, NDArrayf, NDArrayf]:  # fmt: skip
    """Pair the two series over their overlap (see ``sampling`` in the module docstring).

    :param v_dates: ``(n,)`` ISO dates of the volumes. :param volumes_m3: ``(n,)`` m^3 (NaN dropped).
    :param s_dates: ``(m,)`` ISO dates of the weights. :param tonnes: ``(m,)`` t (NaN dropped).
    :param step_days: grid step, days (``sampling="grid"``).
    :param sampling: ``"measurements"`` or ``"grid"``.
    :returns: ``(t_days, V, S)``: sample times (days since 1970), volumes and weights there.
    :raises NoOverlapError: when the series do not overlap in time (or, sampling at the
        measurements, fewer than two of them fall inside the volume series).
    """
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling must be one of {SAMPLINGS}, not {sampling!r}")
    tv, v = _days(v_dates), np.asarray(volumes_m3, np.float64)
    ts, s = _days(s_dates), np.asarray(tonnes, np.float64)
    okv, oks = np.isfinite(v) & np.isfinite(tv), np.isfinite(s) & np.isfinite(ts)
    tv, v, ts, s = tv[okv], v[okv], ts[oks], s[oks]
    if tv.size < 2 or ts.size < 2:
        raise NoOverlapError(f"need at least two dated values in each series (volumes: {tv.size}, "
                             f"measurements: {ts.size})")  # fmt: skip
    ov, os_ = np.argsort(tv), np.argsort(ts)
    tv, v, ts, s = tv[ov], v[ov], ts[os_], s[os_]
    start, end = max(tv[0], ts[0]), min(tv[-1], ts[-1])

    def iso(d: float) -> str:
        return str(np.datetime64(int(round(d)), "D"))

    if end <= start:
        raise NoOverlapError(f"the volume series ({iso(tv[0])} .. {iso(tv[-1])}) and the measurements "
                             f"({iso(ts[0])} .. {iso(ts[-1])}) do not overlap in time")  # fmt: skip
    if sampling == "measurements":
        inside = (ts >= start) & (ts <= end)
        if inside.sum() < 2:
            raise NoOverlapError(f"only {int(inside.sum())} measurement(s) fall inside the volume series "
                                 f"({iso(tv[0])} .. {iso(tv[-1])}): use sampling 'grid' or more records")  # fmt: skip
        return ts[inside], np.interp(ts[inside], tv, v), s[inside]
    grid = np.arange(start, end + 1e-9, step_days)
    return grid, np.interp(grid, tv, v), np.interp(grid, ts, s)


def _r2_rmse(y: NDArrayf, pred: NDArrayf) -> tuple[float, float]:
    if y.size == 0:
        return float("nan"), float("nan")
    res = y - pred
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else float("nan")
    return r2, float(np.sqrt(np.mean(res**2)))


def train_mask(n: int, train_share: float = 0.85, split: str = "chronological", seed: int = 0) -> NDArrayb:
    """Boolean ``(n,)`` training selection: the first ``round(share n)`` samples, or a seeded random subset."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r} (choose from {', '.join(SPLITS)})")
    if not 0 < train_share <= 1:
        raise ValueError(f"train_share must be in (0, 1], got {train_share}")
    k = min(n, max(2, int(round(train_share * n))))
    mask = np.zeros(n, bool)
    if split == "chronological":
        mask[:k] = True
    else:
        mask[np.random.default_rng(seed).permutation(n)[:k]] = True
    return mask


def fit_density(
    v_dates: Any,
    volumes_m3: NDArrayf,
    s_dates: Any,
    tonnes: NDArrayf,
    train_share: float = 0.85,
    split: str = "chronological",
    seed: int = 0,
    step_days: float = 1.0,
    sampling: str = "measurements",
) -> ValidationResult:
    """Fit ``S = a V + b`` (see the module docstring).

    :param v_dates: ``(n,)`` ISO dates of the volumes. :param volumes_m3: ``(n,)`` volumes, m^3.
    :param s_dates: ``(m,)`` ISO dates of the measurements. :param tonnes: ``(m,)`` stock weights, t.
    :param train_share: share of the grid samples used for the fit.
    :param split: ``"chronological"`` or ``"random"``. :param seed: seed of the random split.
    :param step_days: common grid step, days (``sampling="grid"``).
    :param sampling: how the series are paired: ``"measurements"`` or ``"grid"`` (module docstring).
    :returns: the :class:`ValidationResult`.

    >>> r = fit_density(["2020-01-01", "2020-01-11"], [100.0, 200.0], ["2020-01-01", "2020-01-11"], [150.0, 250.0])
    >>> round(r.a_t_per_m3, 6), round(r.b_t, 6)
    (1.0, 50.0)
    """
    t, v, s = common_grid(v_dates, volumes_m3, s_dates, tonnes, step_days, sampling)
    tr = train_mask(t.size, train_share, split, seed)
    design = np.c_[v[tr], np.ones(tr.sum())]
    if np.ptp(v[tr]) == 0:
        raise ValueError("the volumes are constant over the training samples: the density is not identifiable")
    a, b = np.linalg.lstsq(design, s[tr], rcond=None)[0]
    pred = a * v + b
    r2_tr, rmse_tr = _r2_rmse(s[tr], pred[tr])
    r2_te, rmse_te = _r2_rmse(s[~tr], pred[~tr])
    times = tuple(str(np.datetime64(int(round(d * 86400)), "s").astype("datetime64[D]")) for d in t)
    res = ValidationResult(float(a), float(b), r2_tr, rmse_tr, r2_te, rmse_te, int(tr.sum()), int((~tr).sum()), split,
                           float(train_share), int(seed), times[0], times[-1], float(step_days), times,
                           tuple(map(float, v)), tuple(map(float, s)), tuple(map(float, pred)),
                           tuple(bool(x) for x in tr))  # fmt: skip
    log.info("S = %.4f t/m3 x V + %.1f t: R2 %.3f (train), %.3f (held out), RMSE %.1f / %.1f t", a, b, r2_tr, r2_te,
             rmse_tr, rmse_te)  # fmt: skip
    return res


# --- the validation step of the workflow: never sinks the run -----------------------------------------

#: plausible bulk densities of stockpiled material (coal ~0.8, ore up to ~3.5), t/m^3
DENSITY_RANGE_T_PER_M3 = (0.3, 4.0)
FLAG_INSUFFICIENT = "insufficient_data"
FLAG_DENSITY_RANGE = "density_out_of_range"
FLAG_NEGATIVE_SLOPE = "negative_slope"
#: a volume row whose flags hold this takes no part in the validation
UNUSABLE = "unusable"


def density_flags(a_t_per_m3: float, density_range: tuple[float, float] = DENSITY_RANGE_T_PER_M3) -> list[str]:
    """Sanity flags of a fitted density: ``negative_slope`` (a < 0), ``density_out_of_range``.

    >>> density_flags(0.85), density_flags(-0.26), density_flags(7.0)
    ([], ['negative_slope', 'density_out_of_range'], ['density_out_of_range'])
    """
    flags = []
    if a_t_per_m3 < 0:
        flags.append(FLAG_NEGATIVE_SLOPE)
    if not density_range[0] <= a_t_per_m3 <= density_range[1]:
        flags.append(FLAG_DENSITY_RANGE)
    return flags


def validate_series(v_dates: list[str], volumes_m3: NDArrayf, row_flags: list[str], s_dates: list[str],
                    tonnes: NDArrayf, **fit: Any) -> tuple[dict[str, Any], ValidationResult | None]:  # fmt: skip
    """The validation record of a run: the fit with its sanity flags, or why there is none.

    Dates whose volume row is flagged ``unusable`` or has no volume take no part.  Too few usable
    dates, no overlap with the measurements or constant volumes give a record with ``status``
    ``"insufficient_data"``, the reason and the flag of the same name, instead of an error.

    :param v_dates, volumes_m3, row_flags: ``volumes.csv`` (flags ``;``-separated per row).
    :param s_dates, tonnes: ``measurements.csv``. :param fit: keyword arguments of :func:`fit_density`.
    :returns: ``(record, result)``: the JSON-able record ``{"status", "reason", "flags",
        "n_usable_dates", "excluded_dates"}`` plus, when fitted, the :meth:`ValidationResult.to_dict`
        fields; and the :class:`ValidationResult` (``None`` when there is none).
    """
    vols = np.asarray(volumes_m3, np.float64)
    unusable = [UNUSABLE in f.split(";") for f in (row_flags or [""] * len(v_dates))]
    keep = [ok and np.isfinite(v) for ok, v in zip((not u for u in unusable), vols)]
    out: dict[str, Any] = {"n_usable_dates": int(sum(keep)),
                           "excluded_dates": [d for d, k in zip(v_dates, keep) if not k]}  # fmt: skip
    try:
        res = fit_density([d for d, k in zip(v_dates, keep) if k], vols[np.asarray(keep, bool)], s_dates, tonnes,
                          **fit)  # fmt: skip
    except ValueError as exc:  # NoOverlapError, or constant volumes
        log.warning("no validation: %s", exc)
        return {**out, "status": FLAG_INSUFFICIENT, "reason": str(exc), "flags": [FLAG_INSUFFICIENT]}, None
    flags = density_flags(res.a_t_per_m3)
    for f in flags:
        log.warning("validation: %s (a = %.3f t/m3)", f, res.a_t_per_m3)
    return {**res.to_dict(), **out, "status": "ok", "reason": "", "flags": flags}, res
