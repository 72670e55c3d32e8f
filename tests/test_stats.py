"""Robust statistics (stockvol.stats)."""

from __future__ import annotations

import numpy as np
import pytest

from stockvol.stats import MAD_TO_STD, robust_std


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 8, 101, 1000, 250_001])
@pytest.mark.parametrize("zero_share", [0.0, 0.45, 0.5, 0.55, 0.9, 1.0])
def test_the_shortcut_for_mostly_zero_values_is_the_mad_to_the_bit(n: int, zero_share: float) -> None:
    """More than half of the values 0 (some -0.0), with and without a NaN: the same float as the two
    medians of the definition, whichever way."""
    rng = np.random.default_rng(n)
    for dtype in (np.float32, np.float64):
        v = rng.normal(0.0, 1.0, n).astype(dtype)
        v[rng.random(n) < zero_share] = 0.0
        v[rng.random(n) < 0.05] = -0.0
        for values in (v, np.r_[v, np.nan].astype(dtype)):
            sub = values[:: max(1, values.size // 200_000)]
            want = MAD_TO_STD * float(np.median(np.abs(sub - np.median(sub))))
            got = robust_std(values)
            assert (np.isnan(got) and np.isnan(want)) or np.float64(got).tobytes() == np.float64(want).tobytes()
