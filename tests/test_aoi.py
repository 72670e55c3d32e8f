"""The AOI as users draw it: a hole, two yards in one file, honoured by every stage that uses the AOI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon
from test_pairs import LAT0, LON0, frame_scene
from yard_fixtures import X0, Y0, grid

from stockvol import features, geo, io, pairs, shapes
from stockvol.aoi import AOI, outline, site_ground_alt_m
from stockvol.volume import measure_volume

EPSG = 32631  # the yard fixtures' UTM zone


def _rect_lonlat(x0: float, y0: float, x1: float, y1: float, epsg: int = EPSG) -> np.ndarray:
    """A UTM rectangle (metres) as a lon/lat ring."""
    xs, ys = np.array([x0, x1, x1, x0]), np.array([y0, y0, y1, y1])
    return np.stack(geo.utm_to_lonlat(xs, ys, epsg), axis=-1)


def _two_yards_one_hole(epsg: int = EPSG, e: float = X0, n: float = Y0) -> AOI:
    """Yard A (180 x 280 m) with an 80 x 100 m hole, a 70 m gap, yard B (130 x 280 m), below ``(e, n)``."""
    yard_a = _rect_lonlat(e + 10, n - 290, e + 190, n - 10, epsg)
    hole = _rect_lonlat(e + 60, n - 200, e + 140, n - 100, epsg)
    yard_b = _rect_lonlat(e + 260, n - 290, e + 390, n - 10, epsg)
    return AOI(((yard_a, hole), (yard_b,)))


def test_geojson_multipolygon_with_a_hole_is_read_as_drawn(tmp_path: Path) -> None:
    aoi = _two_yards_one_hole()
    rings = [[r.tolist() + [r[0].tolist()] for r in poly] for poly in aoi.polygons]
    path = tmp_path / "aoi.geojson"
    path.write_text(json.dumps({"type": "Feature", "properties": {"ground_alt_m": 12.5},
                                "geometry": {"type": "MultiPolygon", "coordinates": rings}}))  # fmt: skip
    read = io.read_aoi(path)
    assert [len(p) for p in read.polygons] == [2, 1] and read.ground_alt_m == 12.5
    # 180 x 280 - 80 x 100 + 130 x 280 m2
    assert read.area_m2() == pytest.approx(180 * 280 - 80 * 100 + 130 * 280, rel=1e-4)
    lon, lat = geo.utm_to_lonlat(np.array([X0 + 100, X0 + 100, X0 + 225, X0 + 325]),
                                 np.array([Y0 - 250, Y0 - 150, Y0 - 150, Y0 - 150]), EPSG)  # fmt: skip
    assert read.contains_lonlat(lon, lat).tolist() == [True, False, False, True]  # yard, hole, gap, yard


@pytest.mark.parametrize(("geometry", "reason"), [
    ({"type": "Polygon", "coordinates": [[[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]]]}, "Self-intersection"),
    ({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]],
                                         [[2, 2], [3, 2], [3, 3], [2, 2]]]}, "invalid"),
    ({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [0, 0]]]}, ">= 3 vertices"),
])  # fmt: skip
def test_an_invalid_aoi_is_refused_naming_the_file(tmp_path: Path, geometry: dict, reason: str) -> None:
    path = tmp_path / "aoi.geojson"
    path.write_text(json.dumps(geometry))
    with pytest.raises(io.InputError, match=str(path)) as err:
        io.read_aoi(path)
    assert reason in str(err.value)


def test_grid_cells_leave_out_the_hole_and_the_gap() -> None:
    g = grid()
    cells = _two_yards_one_hole().cells(g)
    x, y = g.cell_centers()
    in_a = (x > X0 + 10) & (x < X0 + 190) & (y > Y0 - 290) & (y < Y0 - 10)
    in_hole = (x > X0 + 60) & (x < X0 + 140) & (y > Y0 - 200) & (y < Y0 - 100)
    in_b = (x > X0 + 260) & (x < X0 + 390) & (y > Y0 - 290) & (y < Y0 - 10)
    assert np.array_equal(cells, (in_a & ~in_hole) | in_b)


def test_stock_in_the_hole_or_between_the_yards_is_not_counted() -> None:
    g = grid()
    inside = [shapes.Cone(X0 + 100, Y0 - 250, 15.0), shapes.Cone(X0 + 325, Y0 - 150, 15.0)]
    outside = [shapes.Cone(X0 + 100, Y0 - 150, 15.0), shapes.Cone(X0 + 225, Y0 - 150, 15.0)]  # hole, gap
    ground = np.full(g.shape, 100.0)
    dsm = ground + shapes.render(g, inside + outside, 0.0, origin_xy_m=(X0, Y0))[0]
    aoi = _two_yards_one_hole()
    counted = measure_volume(dsm, ground, np.ones(g.shape, bool), g.gsd_m, (X0, Y0), aoi=aoi.cells(g))
    truth = sum(c.volume_m3 for c in inside)
    assert len(counted.piles) == 2 and counted.volume_m3 == pytest.approx(truth, rel=0.05)
    hull = measure_volume(dsm, ground, np.ones(g.shape, bool), g.gsd_m, (X0, Y0),
                          aoi=AOI.from_ring(aoi.lonlat).cells(g))  # fmt: skip
    assert len(hull.piles) == 4  # the outline of the two yards would count all four


def _yards_around_the_scenes() -> tuple[AOI, AOI]:
    """Around (LON0, LAT0): two yards 500-1100 m east and west of it; one yard with a 1.2 km hole there."""
    epsg = geo.utm_epsg(LON0, LAT0)
    e, n = geo.lonlat_to_utm(LON0, LAT0, epsg)
    west = _rect_lonlat(e - 1100, n - 1000, e - 500, n + 1000, epsg)
    east = _rect_lonlat(e + 500, n - 1000, e + 1100, n + 1000, epsg)
    square, hole = _rect_lonlat(e - 2000, n - 2000, e + 2000, n + 2000, epsg), _rect_lonlat(e - 600, n - 600, e + 600, n + 600, epsg)
    return AOI(((west,), (east,))), AOI(((square, hole),))


@pytest.mark.allow_warnings  # "none of the 1 pairs passes the selection"
def test_pairs_seeing_only_the_gap_or_the_hole_overlap_nothing() -> None:
    sa, _ = frame_scene("a", -0.15)
    sb, _ = frame_scene("b", 0.15)  # both see ~700 x 430 m around (LON0, LAT0)
    for aoi in _yards_around_the_scenes():
        (pair,) = pairs.select_pairs([sa, sb], aoi, 0.0).pairs
        assert not pair.kept and (pair.bbox_width_m, pair.bbox_height_m) == (0.0, 0.0), pair.reason
        assert len(pairs.pair_polygon(sa, sb, aoi, 0.0)) == 0
        (by_outline,) = pairs.select_pairs([sa, sb], AOI.from_ring(aoi.lonlat), 0.0).pairs
        assert by_outline.kept  # the outline alone would take the pair


def test_scene_share_of_an_aoi_seen_in_its_gap_only() -> None:
    sa, _ = frame_scene("a", -0.15)
    foot = pairs.footprint(sa.rpc, sa.width, sa.height, 0.0)
    two_yards, holed = _yards_around_the_scenes()
    assert two_yards.share_covered(foot) == 0.0 and holed.share_covered(foot) == 0.0
    assert AOI.from_ring(two_yards.lonlat).share_covered(foot) > 0.05


def test_feature_mask_leaves_out_a_hole_then_adds_the_margin() -> None:
    sa, _ = frame_scene("a", -0.15)
    epsg = geo.utm_epsg(LON0, LAT0)
    e, n = geo.lonlat_to_utm(LON0, LAT0, epsg)
    ring = _rect_lonlat(e - 300, n - 200, e + 300, n + 200, epsg)
    holed = AOI(((ring, _rect_lonlat(e - 100, n - 100, e + 100, n + 100, epsg)),))
    centre, edge = (300, 500), (300, 500 + int(200 / 0.72))  # (row, col): the AOI centre, 200 m east
    plain = features.aoi_mask(sa.rpc, (sa.height, sa.width), ring, 0.0, 0.0)
    assert np.array_equal(features.aoi_mask(sa.rpc, (sa.height, sa.width), AOI.from_ring(ring), 0.0, 0.0), plain)
    mask = features.aoi_mask(sa.rpc, (sa.height, sa.width), holed, 0.0, 0.0)
    assert plain[centre] and not mask[centre] and mask[edge]
    hole_px = int((plain & ~mask).sum())
    assert hole_px == pytest.approx((200 / 0.72) ** 2, rel=0.1)  # a 200 m square hole at ~0.72 m/px
    wide = features.aoi_mask(sa.rpc, (sa.height, sa.width), holed, 0.0, 20.0)
    assert not wide[centre] and int((plain & ~wide).sum()) < hole_px  # the margin shrinks the hole


def test_outline_is_the_exterior_or_the_hull_of_the_parts() -> None:
    aoi = _two_yards_one_hole()
    hull = outline(aoi.geometry)
    assert np.array_equal(aoi.lonlat, hull) and Polygon(hull).contains(aoi.geometry)
    assert Polygon(hull).area > 1.2 * aoi.geometry.area  # the gap and the hole are in the outline
    assert aoi.bounds_lonlat() == pytest.approx((hull[:, 0].min(), hull[:, 1].min(), hull[:, 0].max(), hull[:, 1].max()))
    assert len(outline(aoi.geometry.intersection(AOI.from_ring(_rect_lonlat(X0 + 200, Y0 - 50, X0 + 250, Y0 - 20)).geometry))) == 0


def test_ground_height_is_the_aois_then_the_configs_and_never_a_silent_zero() -> None:
    ring = _rect_lonlat(X0, Y0 - 100, X0 + 100, Y0)
    assert site_ground_alt_m(AOI.from_ring(ring, ground_alt_m=31.5), 12.0) == 31.5
    assert site_ground_alt_m(AOI.from_ring(ring), 12.0) == 12.0
    assert site_ground_alt_m(AOI.from_ring(ring), 0.0) == 0.0  # a configured 0 is a value
    with pytest.raises(io.InputError, match=r"<memory>: no ground height: add the property \"ground_alt_m\"") as err:
        site_ground_alt_m(AOI.from_ring(ring), None, (3500.0, 3500.0))
    assert "RPC height offsets (3500 m)" in str(err.value)
