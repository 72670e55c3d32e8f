"""The compiled passes of the stereo (stockvol.stereo.match_kernels, raster_kernels) against their numpy
formulations, bit for bit."""

import cv2
import numpy as np

from stockvol.grid import Grid
from stockvol.stereo.match_kernels import core_matches, left_right_check
from stockvol.stereo.raster_kernels import bin_points
from stockvol.stereo.triangulate import rasterize_points


def _q16(a: np.ndarray) -> np.ndarray:
    """Float32 disparities on SGBM's 1/16 px steps."""
    return (np.round(a * 16) / 16).astype(np.float32)


def _disparities(rows: int, cols: int, seed: int) -> np.ndarray:
    """SGBM-like float32 disparities: 1/16 px steps, NaN holes, some beyond the row's start."""
    rng = np.random.default_rng(seed)
    d = (np.round(rng.uniform(-2.0, 30.0, (rows, cols)) * 16) / 16).astype(np.float32)
    d[rng.uniform(size=d.shape) < 0.1] = np.nan
    return d


def test_left_right_check_is_the_numpy_check():
    rows, cols = 40, 90
    rng = np.random.default_rng(0)
    d_lr = _q16(7.5 + rng.normal(0.0, 0.5, (rows, cols)))
    d_lr[:, -3:] = -4.0  # right pixels beyond the row's end: clamped for the look-up
    d_lr[rng.uniform(size=d_lr.shape) < 0.1] = np.nan
    d_rl = _q16(7.5 + rng.normal(0.0, 0.8, (rows, cols)))
    d_rl[rng.uniform(size=d_rl.shape) < 0.1] = np.nan
    d_rl = d_rl[:, ::-1][:, ::-1]  # a view, as the matcher passes it
    valid_l, valid_r = rng.uniform(size=(2, rows, cols)) > 0.05
    jj = np.arange(cols)[None, :] - np.nan_to_num(d_lr, nan=0.0)
    jr = np.clip(np.rint(jj).astype(np.int64), 0, cols - 1)
    back = d_rl[np.arange(rows)[:, None], jr]
    ok = np.isfinite(d_lr) & np.isfinite(back) & (np.abs(d_lr - back) <= 1.0)
    ok &= valid_l & valid_r[np.arange(rows)[:, None], jr] & (jj >= 0)
    ref = np.where(ok, d_lr, np.nan).astype(np.float32)
    out = left_right_check(d_lr, d_rl, valid_l, valid_r, np.float32(1.0))
    assert out.dtype == np.float32 and 0.3 < ok.mean() < 0.9  # both outcomes present
    assert np.array_equal(out, ref, equal_nan=True)


def test_core_matches_are_the_numpy_selection():
    rows, cols = 50, 70
    disp = _disparities(rows, cols, 2) + np.float32(0.0123)
    angle = 0.3
    h_a = np.array([[np.cos(angle), -np.sin(angle), 3.7], [np.sin(angle), np.cos(angle), -11.2], [0.0, 0.0, 1.0]])
    inv_a = np.linalg.inv(h_a)
    origin, roi, shift = (-20, 5), (4, 10, 30, 25), -17.3
    ii, jj = np.mgrid[0:rows, 0:cols]
    uc, vc = origin[0] + jj + 0.5, origin[1] + ii + 0.5
    ca = inv_a[0, 0] * uc + inv_a[0, 1] * vc + inv_a[0, 2]
    ra = inv_a[1, 0] * uc + inv_a[1, 1] * vc + inv_a[1, 2]
    core = (ca >= roi[0]) & (ca < roi[0] + roi[2]) & (ra >= roi[1]) & (ra < roi[1] + roi[3]) & np.isfinite(disp)
    u, v, d = core_matches(disp, origin, inv_a, roi, np.float32(shift))
    assert 0 < core.sum() < core.size and d.dtype == np.float32
    assert np.array_equal(u, uc[core]) and np.array_equal(v, vc[core]) and np.array_equal(d, disp[core] + shift)


def _rasterize_numpy(x, y, z, grid, fill):
    """The bincount formulation the kernel replaced."""
    with np.errstate(invalid="ignore"):  # NaN coordinates: cast to an out-of-grid index
        row, col = grid.index(x, y)
    ok = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width) & np.isfinite(z)
    dsm = np.full(grid.shape, np.nan)
    r0, c0 = max(int(row[ok].min()) - 1, 0), max(int(col[ok].min()) - 1, 0)
    r1, c1 = min(int(row[ok].max()) + 2, grid.height), min(int(col[ok].max()) + 2, grid.width)
    shape = (r1 - r0, c1 - c0)
    flat = (row[ok] - r0) * shape[1] + (col[ok] - c0)
    cnt = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape)
    tot = np.bincount(flat, weights=z[ok], minlength=shape[0] * shape[1]).reshape(shape)
    mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)

    def box3(v):
        return cv2.boxFilter(v.astype(np.float64), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)

    gap = (cnt == 0) & (box3(cnt > 0) >= fill)
    mean[gap] = (box3(tot) / np.maximum(box3(cnt), 1))[gap]
    dsm[r0:r1, c0:c1] = mean
    return dsm


def test_rasterize_is_the_bincount_mean_bit_for_bit():
    """Random heights (their sums round), points off the grid, NaN heights and coordinates, sparse cells."""
    rng = np.random.default_rng(3)
    grid = Grid(32740, 1000.0, 2000.0, 0.5, 80, 60)
    n = 20000
    x, y = rng.uniform(1005.0, 1035.0, n), rng.uniform(1975.0, 1998.0, n)
    z = rng.normal(500.0, 40.0, n)
    x[:50] = rng.uniform(900.0, 1200.0, 50)  # some off the grid on both sides
    y[50:100] = rng.uniform(1900.0, 2100.0, 50)
    z[100:110], x[110:115], y[115:120] = np.nan, np.nan, np.inf
    sparse = rng.uniform(size=n) < 0.7
    x, y, z = x[sparse], y[sparse], z[sparse]
    dsm, cnt = rasterize_points(x, y, z, grid, 4)
    assert np.array_equal(dsm, _rasterize_numpy(x, y, z, grid, 4), equal_nan=True)
    with np.errstate(invalid="ignore"):
        row, col = grid.index(x, y)
    inside = (row >= 0) & (row < 60) & (col >= 0) & (col < 80) & np.isfinite(z)
    assert cnt.sum() == inside.sum() and cnt[row[inside][0], col[inside][0]] > 0


def test_bin_points_reports_the_cells_it_filled():
    cnt, tot = np.zeros((4, 5), np.int64), np.zeros((4, 5))
    box = bin_points(np.array([1.5, 3.2, 9.0]), np.array([2.5, 0.1, 1.0]), np.array([1.0, 2.0, 3.0]), 0.0, 4.0, 1.0,
                     cnt, tot)  # fmt: skip
    assert box == (1, 3, 1, 3) and cnt.sum() == 2 and tot[1, 1] == 1.0 and tot[3, 3] == 2.0
    assert bin_points(np.zeros(0), np.zeros(0), np.zeros(0), 0.0, 4.0, 1.0, cnt, tot) == (4, -1, 5, -1)
