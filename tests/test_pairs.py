"""Tests of stockvol.pairs: footprints, polygon clipping, convergence angle, selection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stockvol import geo, pairs
from stockvol.camera import PinholeCamera
from stockvol.rpc import fit_rpc

LON0, LAT0 = 32.0, -28.8
W, H = 1000, 600


def frame_scene(name: str, tilt_north: float, shift_east_m: float = 0.0) -> tuple[pairs.Scene, np.ndarray]:
    """A nadir-ish frame camera 500 km up looking at (LON0, LAT0) + shift, tilted along north."""
    up = geo.enu_basis(LON0, LAT0)
    ground = np.array(geo.lonlatalt_to_ecef(LON0, LAT0, 0.0)) + shift_east_m * up[0]
    center = ground + 500e3 * (up[2] + tilt_north * up[1])
    z = (ground - center) / np.linalg.norm(ground - center)
    x = np.cross(z, up[1])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    k = np.array([[694e3, 0, W / 2], [0, 694e3, H / 2], [0, 0, 1]])
    cam = PinholeCamera(k, np.stack([x, y, z]), center)
    rpc, err = fit_rpc(cam.project, (LON0 - 0.02, LON0 + 0.02), (LAT0 - 0.02, LAT0 + 0.02), (-100.0, 200.0))
    assert err < 0.01
    return pairs.Scene(name, rpc, W, H), z


def square_aoi(half_m: float) -> np.ndarray:
    epsg = geo.utm_epsg(LON0, LAT0)
    e, n = geo.lonlat_to_utm(LON0, LAT0, epsg)
    xs = e + np.array([-1, 1, 1, -1]) * half_m
    ys = n + np.array([-1, -1, 1, 1]) * half_m
    return np.stack(geo.utm_to_lonlat(xs, ys, epsg), -1)


def test_convergence_angle_matches_geometry():
    sa, za = frame_scene("a", -0.15)
    sb, zb = frame_scene("b", 0.15)
    expected = np.degrees(np.arccos(np.dot(za, zb)))
    got = pairs.convergence_angle_deg(sa.rpc, sb.rpc, LON0, LAT0, 0.0)
    assert got == pytest.approx(expected, abs=0.01)
    assert 16.5 < got < 17.5


def test_selection_keeps_and_rejects_with_reasons():
    sa, _ = frame_scene("a", -0.15)
    sb, _ = frame_scene("b", 0.15)
    sc, _ = frame_scene("c", -0.14)  # ~0.5 deg from a: too small an angle
    sd, _ = frame_scene("d", 0.15, shift_east_m=600.0)  # overlaps a by ~120 m in easting
    sel = pairs.select_pairs([sa, sb, sc, sd], square_aoi(2000.0), 0.0)
    by = {p.name: p for p in sel.pairs}
    assert len(sel.pairs) == 6 and sel.flag == ""
    ab = by["a__b"]
    assert ab.kept and ab.reason == ""
    assert ab.bbox_width_m == pytest.approx(720, rel=0.05) and ab.bbox_height_m == pytest.approx(432, rel=0.08)
    assert not by["a__c"].kept and "convergence angle" in by["a__c"].reason
    assert not by["a__d"].kept and "overlap bbox" in by["a__d"].reason
    assert by["a__d"].bbox_width_m == pytest.approx(120, abs=15)
    d = sel.to_dict()
    json.dumps(d)
    assert {p["name"] for p in d["pairs"]} == {p.name for p in sel.kept}
    assert all(r["reason"] for r in d["rejected"])


@pytest.mark.allow_warnings
def test_aoi_limits_overlap_and_thresholds_are_parameters():
    sa, _ = frame_scene("a", -0.15)
    sb, _ = frame_scene("b", 0.15)
    sel = pairs.select_pairs([sa, sb], square_aoi(90.0), 0.0)  # 180 m AOI
    p = sel.pairs[0]
    assert p.bbox_width_m == pytest.approx(180, abs=1) and p.bbox_height_m == pytest.approx(180, abs=1)
    assert not p.kept
    assert pairs.select_pairs([sa, sb], square_aoi(90.0), 0.0, min_overlap_m=150.0).pairs[0].kept
    assert not pairs.select_pairs([sa, sb], square_aoi(2000.0), 0.0, max_convergence_deg=10.0).pairs[0].kept


@pytest.mark.allow_warnings
def test_date_without_valid_pair_is_flagged():
    sa, _ = frame_scene("a", -0.15)
    sc, _ = frame_scene("c", -0.14)
    sel = pairs.select_pairs([sa, sc], square_aoi(2000.0), 0.0)
    assert sel.kept == () and "none of the 1 pairs" in sel.flag
    assert pairs.select_pairs([sa], square_aoi(2000.0), 0.0).flag.startswith("only 1 scene")


def test_roi_in_image_covers_the_polygon():
    sa, _ = frame_scene("a", -0.15)
    roi = pairs.roi_in_image(sa.rpc, square_aoi(100.0), (0.0, 50.0), W, H)
    c0, r0, w, h = roi
    assert 0 < c0 and 0 < r0 and c0 + w < W and r0 + h < H
    assert w == pytest.approx(200 / 0.72, rel=0.05)
    full = pairs.roi_in_image(sa.rpc, square_aoi(5000.0), (0.0, 50.0), W, H)
    assert full == (0.0, 0.0, float(W), float(H))


def test_pair_polygon_matches_selection():
    sa, _ = frame_scene("a", -0.15)
    sb, _ = frame_scene("b", 0.15)
    aoi = square_aoi(2000.0)
    sel = pairs.select_pairs([sa, sb], aoi, 0.0)
    poly = pairs.pair_polygon(sa, sb, aoi, 0.0)
    assert np.allclose(poly, np.array(sel.pairs[0].polygon_lonlat))


@pytest.mark.allow_warnings  # the far AOI: no pair
def test_matching_pairs_are_the_pairs_overlapping_on_the_aoi() -> None:
    """The tracks stage's pair choice (0 m overlap, 0-90 deg): every pair meeting on the AOI, none elsewhere."""
    from ba_fixtures import make_date

    d = make_date(3, width=500, height=360, offsets_e_m=[-20.0, 0.0, 20.0], sigma_urad=20.0, seed=2,
                  tilts=[(-0.2, 0.2), (0.0, 0.2), (0.2, 0.2)])  # fmt: skip
    scenes = [pairs.Scene(str(k), r, s[1], s[0]) for k, (r, s) in enumerate(zip(d.rpcs, d.shapes))]
    feet = np.concatenate([pairs.footprint(s.rpc, s.width, s.height, 0.0) for s in scenes])
    (lo_lon, lo_lat), (hi_lon, hi_lat) = feet.min(axis=0), feet.max(axis=0)
    aoi = np.array([[lo_lon, lo_lat], [hi_lon, lo_lat], [hi_lon, hi_lat], [lo_lon, hi_lat]])
    sel = pairs.select_pairs(scenes, aoi, 0.0, 0.0, 90.0, 0.0)
    assert [p.name for p in sel.kept] == ["0__1", "0__2", "1__2"]
    angles = {p.name: p.convergence_deg for p in sel.pairs}
    assert 10.0 < angles["0__1"] < 12.5 and 21.0 < angles["0__2"] < 24.0
    assert [p.name for p in pairs.select_pairs(scenes, aoi, 0.0, 15.0, 90.0, 0.0).kept] == ["0__2"]
    far = np.array([[10.0, 10.0], [10.01, 10.0], [10.01, 10.01], [10.0, 10.01]])
    assert pairs.select_pairs(scenes, far, 0.0, 0.0, 90.0, 0.0).kept == ()


def test_footprint_corners_are_the_border_points() -> None:
    sa, _ = frame_scene("a", -0.15)
    corners = pairs.footprint(sa.rpc, sa.width, sa.height, 0.0)
    border = pairs.footprint(sa.rpc, sa.width, sa.height, 0.0, n_per_edge=10)
    assert corners.shape == (4, 2) and border.shape == (40, 2)
    np.testing.assert_array_equal(corners, border[::10])


def test_max_pairs_keeps_the_pairs_that_cover_the_aoi_then_the_most_convergent() -> None:
    """Four scenes along-track and one shifted east: the first pair chosen covers the AOI, the others
    add no coverage and are taken by fewest scene uses, then convergence; the rest rejected, saying why."""
    scenes = [frame_scene(n, t)[0] for n, t in (("a", -0.15), ("b", -0.05), ("c", 0.05), ("d", 0.15))]
    aoi = square_aoi(300.0)
    every = pairs.select_pairs(scenes, aoi, 0.0, max_pairs=0)
    assert len(every.kept) == 6  # 5.7 to 17 deg
    conv = {p.name: p.convergence_deg for p in every.pairs}
    two = pairs.select_pairs(scenes, aoi, 0.0, max_pairs=2)
    assert [p.name for p in two.kept] == ["a__d", "b__c"]  # a__d is the most convergent; b__c uses new scenes
    assert conv["a__d"] == max(conv.values())
    rejected = [p for p in two.pairs if not p.kept]
    assert len(rejected) == 4 and all("max_pairs 2" in p.reason for p in rejected)
    assert [p.name for p in pairs.select_pairs(scenes, aoi, 0.0, max_pairs=6).kept] == [p.name for p in every.kept]


def test_informative_order_prefers_new_coverage_over_convergence() -> None:
    from shapely.geometry import box

    cands = [pairs.PairCandidate(a, b, g, 0.0, 0.0, True, "", ()) for a, b, g in
             (("0", "1", 30.0), ("2", "3", 10.0), ("0", "3", 20.0))]  # fmt: skip
    west, east, both = box(0, 0, 50, 100), box(50, 0, 100, 100), box(0, 0, 100, 100)
    assert pairs.informative_order(cands, [west, east, both], 1e4, 3) == [2, 0, 1]  # the whole AOI first
    assert pairs.informative_order(cands, [west, east, west], 1e4, 2) == [0, 1]  # then the east half
