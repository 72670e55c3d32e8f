"""Multi-date DSM alignment: injected 3-D shifts recovered on flat and tilted yards that changed."""

from __future__ import annotations

import numpy as np
import pytest
from yard_fixtures import X0, Y0, Crane, grid, noisy, render

from stockvol import shapes
from stockvol.align import Align3D, AlignResult, align_dsm, apply_shift, shift_image

SHIFT = (2.3, -1.7, 0.8)  # the tba surface is the reference moved +2.3 m east, -1.7 m north, +0.8 m up


def _pair(gx: float, gy: float, seed: int = 0, sigma_m: float = 0.25):
    """Reference and to-be-aligned DSMs of a yard whose piles changed, and whose crane moved, between the dates."""
    g = grid()
    rng = np.random.default_rng(seed)
    before = [shapes.Windrow(X0 + 150, Y0 - 110, 160, 30, 10.0), shapes.Cone(X0 + 320, Y0 - 170, 18.0),
              shapes.Windrow(X0 + 140, Y0 - 200, 110, 40, 9.0, azimuth_deg=15)]  # fmt: skip
    after = [shapes.Windrow(X0 + 150, Y0 - 110, 160, 30, 7.0),  # lowered
             shapes.Windrow(X0 + 140, Y0 - 200, 110, 40, 9.0, azimuth_deg=15),  # cone removed, new cone below
             shapes.Cone(X0 + 300, Y0 - 100, 14.0)]  # fmt: skip
    ref, _ = render(g, before, gx=gx, gy=gy, cranes=(Crane(X0 + 40, Y0 - 150, X0 + 200, Y0 - 60),))
    tba, _ = render(g, after, gx=gx, gy=gy, offset_m=SHIFT[:2], cranes=(Crane(X0 + 250, Y0 - 280, X0 + 380, Y0 - 200),))
    return g, noisy(ref, sigma_m, rng), noisy(tba + SHIFT[2], sigma_m, rng)


@pytest.mark.parametrize(("gx", "gy"), [(0.0, 0.0), (0.03, -0.02)], ids=["flat", "tilted"])
def test_recovers_injected_shift(gx: float, gy: float) -> None:
    g, ref, tba = _pair(gx, gy)
    res = Align3D(g.gsd_m, max_shift_m=15.0).fit(ref, tba).result
    # the shift applied to tba to match ref undoes the injected one
    assert res.dx_m == pytest.approx(-SHIFT[0], abs=0.1)
    assert res.dy_m == pytest.approx(-SHIFT[1], abs=0.1)
    assert res.dz_m == pytest.approx(-SHIFT[2], abs=0.05)
    assert res.ncc > res.ncc_before + 0.2 and res.ncc > 0.4
    assert 0.6 < res.stable_fraction < 0.98  # the changed piles were excluded
    assert res.flags == ()


def test_apply_reduces_height_differences() -> None:
    g, ref, tba = _pair(0.0, 0.0, seed=1)
    al = Align3D(g.gsd_m, max_shift_m=15.0).fit(ref, tba)
    out = al.apply(tba)
    assert out.shape == ref.shape and out.dtype == np.float32
    before = np.nanmedian(np.abs(ref - tba))
    after = np.nanmedian(np.abs(ref - out))
    assert after < 0.5 * before
    assert after < 0.3  # noise of both DSMs (sqrt(2) 0.25 m x 0.67)


def test_sign_convention_exact_integer_shift() -> None:
    """Noise-free integer shift: tba = ref moved 3 m east, 2 m south, 1.5 m down."""
    g = grid(200, 160)
    ref, _ = render(g, [shapes.Cone(X0 + 80, Y0 - 70, 15.0)])
    tba = shift_image(ref, 2, 3) - 1.5  # +2 rows = 2 m south, +3 cols = 3 m east
    res = align_dsm(ref, tba, g.gsd_m, max_shift_m=8)
    assert (res.dx_m, res.dy_m, res.dz_m) == pytest.approx((-3.0, 2.0, 1.5), abs=0.02)
    out = apply_shift(tba, res, g.gsd_m)
    ok = np.isfinite(out)
    assert np.abs(out[ok] - ref[ok]).max() < 0.05


def test_voids_and_flat_site_with_structures_only() -> None:
    """Only the static boxes carry the horizontal position; a third of the tba is void."""
    g = grid()
    rng = np.random.default_rng(3)
    ref, _ = render(g, [])
    tba, _ = render(g, [], offset_m=(-1.4, 0.9))
    tba = noisy(tba - 0.4, 0.2, rng)
    tba[:, 260:] = np.nan
    res = align_dsm(noisy(ref, 0.2, rng), tba, g.gsd_m, max_shift_m=15.0)
    assert (res.dx_m, res.dy_m, res.dz_m) == pytest.approx((1.4, -0.9, 0.4), abs=0.1)


def test_featureless_site_is_flagged() -> None:
    rng = np.random.default_rng(4)
    ref = rng.normal(100, 0.2, (120, 150))
    tba = rng.normal(100, 0.2, (120, 150))
    res = align_dsm(ref, tba, 1.0, max_shift_m=5)
    assert "low_ncc" in res.flags


def test_result_roundtrip_and_errors() -> None:
    r = AlignResult(1.0, -2.0, 0.5, 0.9, 0.4, 0.8, 0.2, 1000, ("at_search_edge",))
    assert AlignResult.from_dict(r.to_dict()) == r
    assert AlignResult.identity().dx_m == 0.0
    with pytest.raises(ValueError, match="same grid"):
        align_dsm(np.zeros((10, 10)), np.zeros((10, 11)))
    with pytest.raises(RuntimeError, match="fit"):
        Align3D().apply(np.zeros((5, 5)))


def test_reference_is_the_first_usable_date() -> None:
    from stockvol.align import choose_reference
    from stockvol.errors import InputError

    dates = ["2020-04-01", "2020-04-13", "2020-04-25"]
    qa = [{"flags": ["inventory:no_valid_scene", "unusable", "no_scene"]}, {"flags": []}, {"flags": ["bad_rpc"]}]
    assert choose_reference(dates, qa) == "2020-04-13"
    assert choose_reference(dates, qa, "2020-04-25") == "2020-04-25"
    assert choose_reference(dates[:1], qa[:1]) is None
    with pytest.raises(InputError, match="2020-04-01: the date is unusable .*no_scene"):
        choose_reference(dates, qa, "2020-04-01")
    with pytest.raises(InputError, match="not a date of the site"):
        choose_reference(dates, qa, "2021-01-01")


@pytest.mark.allow_warnings
def test_unaligned_dates_have_unknown_shifts() -> None:
    import json

    from stockvol import io
    from stockvol.align import FLAG_FAILED, FLAG_NO_REFERENCE, FLAG_SKIPPED, align_to_reference

    dsm = np.ones((20, 20))
    void = np.full((20, 20), np.nan)
    for ref, tba, usable, flag in ((dsm, void, True, FLAG_FAILED), (None, dsm, True, FLAG_NO_REFERENCE),
                                   (dsm, dsm, False, FLAG_SKIPPED)):  # fmt: skip
        out, res = align_to_reference(ref, tba, usable=usable)
        assert res.flags == (flag,) and np.isnan([res.dx_m, res.dy_m, res.dz_m]).all()
        np.testing.assert_array_equal(out, np.asarray(tba, np.float32))
        text = json.dumps(io.json_safe(res.to_dict()), allow_nan=False)  # null, not NaN
        back = AlignResult.from_dict(json.loads(text))
        assert back.flags == (flag,) and np.isnan(back.dx_m)
    assert FLAG_FAILED == "failed"  # the volume table prefixes "align_": align_failed, not align_align_failed
