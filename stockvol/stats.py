"""Robust statistics shared by the stages."""

from __future__ import annotations

import numpy as np

from stockvol._typing import NDArrayf

#: 1 / Phi^-1(3/4): the MAD of a normal sample times this is its standard deviation
MAD_TO_STD = 1.4826


def robust_std(values: NDArrayf, empty: float = float("nan"), max_n: int = 200_000) -> float:
    """1.4826 x MAD of ``values`` (a regular subsample of at most ~``max_n``); ``empty`` when there are none.

    :param values: any shape, same unit as the result; NaNs are not removed (pass finite values).
    :param max_n: beyond about this many values, every ``size // max_n``-th one is used (same result
        within sampling noise, a fraction of the time).

    >>> round(robust_std(np.array([0.0, 1.0, 2.0, 3.0, 4.0])), 3)
    1.483
    >>> robust_std(np.zeros(0), empty=0.0)
    0.0
    >>> robust_std(np.r_[np.zeros(5), 1.0, -2.0])  # most values 0: the median and the MAD are 0
    0.0
    """
    sub = np.asarray(values).ravel()[:: max(1, np.size(values) // max_n)]
    if not sub.size:
        return empty
    # more than half of the values exactly 0 and no NaN (a gradient off the objects, on a field zeroed
    # there): both middle values are 0 before and after the median is taken off, so the MAD is 0 --
    # what the two partial sorts would find, without them
    nonzero = sub[sub != 0]
    if 2 * nonzero.size + 2 < sub.size and not np.isnan(nonzero).any():
        return MAD_TO_STD * 0.0
    return MAD_TO_STD * float(np.median(np.abs(sub - np.median(sub))))
