"""The compiled SGM loops (stockvol/stereo/sgm_kernels.py) against a direct transcription of the recursion."""

from __future__ import annotations

import numpy as np
import pytest

from stockvol.stereo.census import census_cost_volume, census_transform, sgm_aggregate
from stockvol.stereo.sgm_kernels import winners


def _oracle_paths(cost: np.ndarray, p1: int, p2: int, n_paths: int, img: np.ndarray, p2_sigma: float) -> np.ndarray:
    """``sum_r L_r - (n_paths - 1) C``, one pixel and one disparity at a time (Hirschmüller 2008, eq. 13)."""
    c = np.minimum(cost, 33).astype(np.int64)
    rows, cols, nd = c.shape
    # (row step, column step): a path reaches (i, j) from (i - row step, j - column step)
    moves = [(1, 0), (-1, 0), (0, 1), (0, -1)] + ([(1, 1), (1, -1), (-1, 1), (-1, -1)] if n_paths == 8 else [])
    total = np.zeros(c.shape, np.int64)
    for di, dj in moves:
        path = np.zeros(c.shape, np.int64)
        i_order = range(rows) if di >= 0 else range(rows - 1, -1, -1)
        j_order = range(cols) if dj >= 0 else range(cols - 1, -1, -1)
        for i in i_order:
            for j in j_order:
                ip, jp = i - di, min(max(j - dj, 0), cols - 1) if di != 0 else j - dj
                if not (0 <= ip < rows and 0 <= jp < cols):  # the path enters the image here
                    path[i, j] = c[i, j]
                    continue
                pen2 = p2
                if p2_sigma > 0:
                    pen2 = max(p1, round(p2 / (1.0 + abs(float(img[i, j]) - float(img[ip, jp])) / p2_sigma)))
                prev = path[ip, jp]
                m = prev.min()
                for d in range(nd):
                    best = min(prev[d], m + pen2)
                    if d > 0:
                        best = min(best, prev[d - 1] + p1)
                    if d < nd - 1:
                        best = min(best, prev[d + 1] + p1)
                    path[i, j, d] = c[i, j, d] + best - m
        total += path
    return total - (n_paths - 1) * c


@pytest.mark.parametrize(("p1", "p2", "n_paths", "p2_sigma"), [(8, 32, 8, 0.0), (3, 100, 4, 0.0), (0, 0, 8, 0.0),
                                                               (8, 32, 8, 5.0), (2, 60, 4, 0.5)])  # fmt: skip
def test_aggregation_is_the_recursion(p1: int, p2: int, n_paths: int, p2_sigma: float) -> None:
    rng = np.random.default_rng(3)
    cost = rng.integers(0, 25, (7, 9, 6)).astype(np.uint8)
    cost[2, 3, :2] = 255  # invalid costs count as 33
    img = rng.normal(0.0, 4.0, (7, 9)).astype(np.float32)
    agg = sgm_aggregate(cost, p1, p2, n_paths, img, p2_sigma)
    assert agg.dtype == np.int16
    np.testing.assert_array_equal(agg, _oracle_paths(cost, p1, p2, n_paths, img, p2_sigma))


def test_adaptive_p2_needs_the_image() -> None:
    with pytest.raises(ValueError, match="image"):
        sgm_aggregate(np.zeros((4, 5, 3), np.uint8), 8, 32, 8, None, 1.0)


def test_winners_of_both_views() -> None:
    rng = np.random.default_rng(4)
    codes, ok = census_transform(rng.random((12, 30)), np.ones((12, 30), bool))
    agg = sgm_aggregate(census_cost_volume(codes, ok, np.roll(codes, -4, axis=1), ok, 9), 8, 32)
    d_left, best, second, d_right = winners(agg)
    np.testing.assert_array_equal(d_left, np.argmin(agg, axis=2))
    np.testing.assert_array_equal(best, agg.min(axis=2))
    far = np.abs(np.arange(9)[None, None, :] - d_left[..., None]) > 1
    np.testing.assert_array_equal(second, np.where(far, agg, np.iinfo(np.int16).max).min(axis=2))
    i, j = 5, 20  # the right view at column j: argmin over d of S(i, j + d, d), d < cols - j
    assert d_right[i, j] == int(np.argmin([agg[i, j + d, d] for d in range(9)]))
    assert d_right[i, 25] == int(np.argmin([agg[i, 25 + d, d] for d in range(5)]))


def test_valid_median_is_nanmedian_over_the_window() -> None:
    from stockvol.stereo.sgm_kernels import valid_median

    rng = np.random.default_rng(5)
    d = rng.random((20, 25)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = np.nan
    padded = np.pad(d, 1, constant_values=np.nan)
    windows = np.stack([padded[i : i + 20, j : j + 25] for i in range(3) for j in range(3)])
    finite = np.isfinite(windows)
    expected = np.array([[np.median(windows[:, i, j][finite[:, i, j]]) for j in range(25)] for i in range(20)])
    out = valid_median(d, 1)
    assert np.array_equal(np.isnan(out), np.isnan(d))  # a rejected pixel stays rejected
    np.testing.assert_allclose(out[np.isfinite(d)], expected[np.isfinite(d)], rtol=0, atol=1e-7)


def test_census_median_keeps_the_shift_and_the_rejections() -> None:
    from stockvol.stereo.census import census_sgm

    rng = np.random.default_rng(6)
    base = rng.random((40, 90)).astype(np.float32) * 255.0
    valid = np.ones(base.shape, bool)
    right = np.roll(base, -5, axis=1)
    plain = census_sgm(base, right, valid, valid, 16)
    filtered = census_sgm(base, right, valid, valid, 16, median_px=3)
    core = (slice(5, -5), slice(25, -5))
    assert np.nanmax(np.abs(filtered[core] - 5.0)) <= np.nanmax(np.abs(plain[core] - 5.0))
    assert np.array_equal(np.isnan(filtered), np.isnan(plain))
