"""Scene ingestion: listing, grouping, footprints, view angles and every bad input."""

from __future__ import annotations

import argparse
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.rpc import RPC

from shapely.geometry import Polygon

from stockvol import geo, io
from stockvol.camera import PinholeCamera
from stockvol.aoi import AOI
from stockvol.rpc import RPCModel, fit_rpc
from stockvol import scenes
from stockvol.pairs import footprint
from stockvol.scenes import (
    FOOTPRINT_POINTS_PER_EDGE,
    Inventory,
    build_inventory,
    inspect_scene,
    list_candidates,
    view_angles,
)

LON0, LAT0, ALT0 = 32.05, -28.80, 30.0  # site centre; ground height above the ellipsoid, m
W, H = 64, 48
STEM = "20200413_151408_ssc4d2_0011_basic_panchromatic_dn"
SKYSAT = [
    ("skysat_rpc/20200413_151408_ssc4d2_0011_basic_panchromatic_dn.rpc", 21.0),
    ("skysat_rpc/20200413_151442_ssc4d2_0011_basic_panchromatic_dn.rpc", 19.0),
]


def make_camera(incidence_deg: float, azimuth_deg: float, gsd_m: float = 1.0, orbit_alt_m: float = 500e3):
    """A frame camera whose central ray hits (LON0, LAT0, ALT0) from the given direction."""
    enu = geo.enu_basis(LON0, LAT0)
    inc, az = np.radians(incidence_deg), np.radians(azimuth_deg)
    to_sat = np.array([np.sin(inc) * np.sin(az), np.sin(inc) * np.cos(az), np.cos(inc)]) @ enu
    target = np.array(geo.lonlatalt_to_ecef(LON0, LAT0, ALT0), dtype=float)
    dist = orbit_alt_m / np.cos(inc)
    center = target + dist * to_sat
    z = -to_sat
    x = enu[0] - (enu[0] @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    f = dist / gsd_m
    k = np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]])
    return PinholeCamera(k, np.stack([x, y, z]), center)


def make_rpc(incidence_deg: float = 20.0, azimuth_deg: float = 100.0, lon_shift: float = 0.0) -> RPCModel:
    cam = make_camera(incidence_deg, azimuth_deg)

    def project(lon, lat, alt):
        return cam.project(lon - lon_shift, lat, alt)

    d = 0.002
    rpc, err_px = fit_rpc(project, (LON0 + lon_shift - d, LON0 + lon_shift + d), (LAT0 - d, LAT0 + d), (-70.0, 130.0))
    assert err_px < 1e-3
    return rpc


def write_tif(path: Path, data: np.ndarray | None = None, rpc: RPCModel | None = None, dtype: str = "uint16") -> Path:
    data = np.arange(W * H, dtype=dtype).reshape(1, H, W) if data is None else data
    profile = {"driver": "GTiff", "width": data.shape[2], "height": data.shape[1], "count": data.shape[0]}
    if rpc is not None:
        profile["rpcs"] = RPC(**{k.lower(): v for k, v in rpc.to_dict().items()})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(path, "w", dtype=data.dtype, **profile) as ds:
            ds.write(data)
    return path


def make_scene(folder: Path, stem: str = STEM, rpc: RPCModel | None = None, acquired: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    image = write_tif(folder / f"{stem}.tif")
    (rpc or make_rpc()).to_file(folder / f"{stem}_RPC.TXT")
    if acquired is not None:
        sid = stem.replace("_basic_panchromatic_dn", "")
        (folder / f"{sid}_metadata.json").write_text(json.dumps({"id": sid, "properties": {"acquired": acquired}}))
    return image


def aoi_around(half_deg: float = 0.0004, lon: float = LON0) -> AOI:
    ring = np.array([[lon - half_deg, LAT0 - half_deg], [lon + half_deg, LAT0 - half_deg],
                     [lon + half_deg, LAT0 + half_deg], [lon - half_deg, LAT0 + half_deg]])  # fmt: skip
    return AOI.from_ring(ring, ground_alt_m=ALT0)


def only_candidate(site: Path):
    listing = list_candidates(site)
    (cands,) = listing.dates.values()
    return cands[0]


# ----------------------------------------------------------------------- polygons
def test_nonconvex_aoi_share_of_a_footprint() -> None:
    # an L-shaped (non-convex) AOI, 100 m units, and a square footprint
    epsg = geo.utm_epsg(LON0, LAT0)
    e0, n0 = geo.lonlat_to_utm(LON0, LAT0, epsg)

    def lonlat(xy: list[list[float]]) -> np.ndarray:
        a = np.asarray(xy, float) * 100.0
        return np.stack(geo.utm_to_lonlat(e0 + a[:, 0], n0 + a[:, 1], epsg), axis=-1)

    ell = AOI.from_ring(lonlat([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]]))
    assert ell.area_m2() == pytest.approx(7.0e4, rel=1e-6)
    sq = [[0.5, 0.5], [3, 0.5], [3, 3], [0.5, 3]]
    # inside the square: the foot [0.5,3]x[0.5,1] (1.25) + the leg [0.5,1]x[1,3] (1.0)
    assert ell.intersection_area_m2(lonlat(sq)) == pytest.approx(2.25e4, rel=1e-6)
    assert ell.intersection_area_m2(lonlat(sq[::-1])) == pytest.approx(2.25e4, rel=1e-6)
    assert ell.share_covered(lonlat([[x + 10, y] for x, y in sq])) == 0.0


def test_aoi_with_hole_and_share() -> None:
    outer = np.array([[0, 0], [0.01, 0], [0.01, 0.01], [0, 0.01]]) + [LON0, LAT0]
    hole = np.array([[0.004, 0.004], [0.006, 0.004], [0.006, 0.006], [0.004, 0.006]]) + [LON0, LAT0]
    aoi = AOI(((outer, hole),))
    assert aoi.area_m2() == pytest.approx(AOI.from_ring(outer).area_m2() * 0.96, rel=1e-3)
    left_half = np.array([[0, -0.01], [0.005, -0.01], [0.005, 0.02], [0, 0.02]]) + [LON0, LAT0]
    assert aoi.share_covered(left_half) == pytest.approx(0.5, abs=2e-3)


# ---------------------------------------------------------------- geometry of scenes
def test_footprint_matches_localized_corners(tmp_path: Path) -> None:
    rpc = make_rpc()
    make_scene(tmp_path / "2020-04-13", rpc=rpc)
    scene = inspect_scene(only_candidate(tmp_path), aoi_around(), 0.0)
    assert scene.ground_alt_m == ALT0  # the AOI's ground_alt_m wins over the argument
    assert (scene.width, scene.height) == (W, H)
    fp = scene.footprint_lonlat
    assert fp.shape == (40, 2)
    corners = np.array(rpc.localization(np.array([0.0, W, W, 0.0]), np.array([0.0, 0.0, H, H]), ALT0)).T
    np.testing.assert_allclose(fp[[0, 10, 20, 30]], corners, atol=1e-10)
    # every footprint point projects back onto the image border
    col, row = rpc.projection(fp[:, 0], fp[:, 1], ALT0)
    on_border = np.minimum.reduce([np.abs(col), np.abs(col - W), np.abs(row), np.abs(row - H)])
    assert np.max(on_border) < 1e-6
    # 1 m GSD frame camera: footprint about 64 m x 48 m
    e, n = geo.lonlat_to_utm(fp[:, 0], fp[:, 1], geo.utm_epsg(LON0, LAT0))
    area = Polygon(np.stack([e, n], axis=-1)).area
    assert 0.9 * W * H < area < 1.3 * W * H
    assert 0.0 < scene.aoi_share < 1.0
    # the AOI (about 78 m x 89 m) ⊃ most of the footprint: share = footprint area / AOI area
    assert scene.aoi_share == pytest.approx(area / aoi_around().area_m2(), rel=0.02)


@pytest.mark.parametrize(("incidence", "azimuth"), [(20.0, 100.0), (5.0, 300.0), (30.0, 190.0)])
def test_view_angles_synthetic(incidence: float, azimuth: float) -> None:
    rpc = make_rpc(incidence, azimuth)
    inc, az = view_angles(rpc, W / 2.0, H / 2.0, ALT0)
    assert inc == pytest.approx(incidence, abs=0.01)
    assert az == pytest.approx(azimuth, abs=0.05)


@pytest.mark.parametrize(("name", "expected_incidence"), SKYSAT)
def test_view_angles_real_skysat(shared_data: Path, name: str, expected_incidence: float) -> None:
    rpc = RPCModel.from_file(shared_data / name)
    inc, az = view_angles(rpc, 3199 / 2.0, 1349 / 2.0, 0.0)
    assert inc == pytest.approx(expected_incidence, abs=0.5)
    assert 0.0 <= az < 360.0
    fp = footprint(rpc, 3199, 1349, 0.0)
    e, n = geo.lonlat_to_utm(fp[:, 0], fp[:, 1], geo.utm_epsg(rpc.lon_off, rpc.lat_off))
    # SkySat L1B pan: 3199 x 1349 px at ~0.8-1 m GSD (off-nadir) -> 2-6 km^2
    assert 2e6 < Polygon(np.stack([e, n], axis=-1)).area < 6e6


# ---------------------------------------------------------------- listing, grouping
@pytest.mark.allow_warnings
def test_listing_grouping_metadata_vs_filename(tmp_path: Path) -> None:
    day = tmp_path / "2020-04-13"
    make_scene(day)  # file-name time
    make_scene(day, "20200413_151442_ssc4d2_0012_basic_panchromatic_dn", acquired="2020-04-13T15:14:42.25Z")
    # metadata time wins over the file name: this one was acquired after midnight UTC
    make_scene(day, "20200413_235959_ssc4d2_0013_basic_panchromatic_dn", acquired="2020-04-14T00:00:03+00:00")
    write_tif(day / "no_time_in_name.tif")  # no time: the folder date
    (tmp_path / "truth").mkdir()
    (tmp_path / "measurements.csv").write_text("date,weight\n")
    listing = list_candidates(tmp_path)
    assert list(listing.dates) == ["2020-04-13", "2020-04-14"]
    c13 = listing.dates["2020-04-13"]
    assert [c.scene_id for c in c13] == ["no_time_in_name", "20200413_151408_ssc4d2_0011", "20200413_151442_ssc4d2_0012"]
    assert [c.date_source for c in c13] == ["folder", "filename", "metadata"]
    assert c13[2].acquired == "2020-04-13T15:14:42.250000Z"
    assert c13[1].rpc_path == day / f"{STEM}_RPC.TXT" and c13[1].metadata_path is None
    assert c13[0].rpc_path is None
    (c14,) = listing.dates["2020-04-14"]
    assert c14.date_source == "metadata" and c14.folder_date == "2020-04-13"
    (mismatch,) = listing.problems
    assert mismatch.path == str(c14.image) and "not on the folder date 2020-04-13" in mismatch.reason
    inv = build_inventory("2020-04-14", listing.dates["2020-04-14"], aoi_around())
    assert "date_mismatch" in inv.flags and len(inv.scenes) == 1
    # deterministic
    assert list_candidates(tmp_path) == listing


@pytest.mark.allow_warnings
def test_non_date_folder_and_empty_date_folder(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    make_scene(tmp_path / "2020-04-13")
    (tmp_path / "2020-04-31").mkdir()  # not a calendar date
    (tmp_path / "scenes_april").mkdir()
    (tmp_path / "2020-05-02").mkdir()
    (tmp_path / "2020-05-02" / "readme.txt").write_text("nothing here")
    listing = list_candidates(tmp_path)
    reasons = {Path(p.path).name: p.reason for p in listing.problems}
    assert "not a date YYYY-MM-DD" in reasons["2020-04-31"]
    assert "not a date YYYY-MM-DD" in reasons["scenes_april"]
    assert "empty date folder" in reasons["2020-05-02"]
    assert str(tmp_path / "scenes_april") in caplog.text
    assert listing.dates["2020-05-02"] == ()
    assert len(listing.dates["2020-04-13"]) == 1
    inv = build_inventory("2020-05-02", listing.dates["2020-05-02"], aoi_around())
    assert inv.scenes == () and inv.flags == ("no_valid_scene",)


# ---------------------------------------------------------------------- bad scenes
def _expect_excluded(tmp_path: Path, reason: str, name_in_message: Path, aoi: AOI | None = None) -> None:
    cand = only_candidate(tmp_path)
    with pytest.raises(io.InputError, match=reason) as info:
        inspect_scene(cand, aoi or aoi_around())
    assert str(name_in_message) in str(info.value)
    inv = build_inventory(cand.date, [cand], aoi or aoi_around())
    assert inv.scenes == () and inv.excluded[0].path == str(cand.image) and reason in inv.excluded[0].reason


@pytest.mark.allow_warnings
def test_unreadable_tiff(tmp_path: Path) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    image.write_bytes(b"this is not a TIFF at all" * 10)
    _expect_excluded(tmp_path, "unreadable or truncated TIFF: cannot open", image)


@pytest.mark.allow_warnings
def test_truncated_tiff(tmp_path: Path) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    rng = np.random.default_rng(0)
    write_tif(image, rng.integers(0, 4000, (1, 480, 640), dtype=np.uint16))  # incompressible enough
    data = image.read_bytes()
    image.write_bytes(data[: len(data) // 2])
    # the header survives, so the file opens: only decoding the pixels finds the truncation
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(image) as ds:
            assert (ds.width, ds.height) == (640, 480)
    _expect_excluded(tmp_path, "unreadable or truncated TIFF: its pixel data cannot be decoded", image)


@pytest.mark.allow_warnings
def test_not_uint16_single_band(tmp_path: Path) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    write_tif(image, np.zeros((1, H, W), dtype=np.float32))
    _expect_excluded(tmp_path, "pixels are float32, expected uint16", image)
    write_tif(image, np.zeros((3, H, W), dtype=np.uint16))
    _expect_excluded(tmp_path, "has 3 bands, expected a single", image)


@pytest.mark.allow_warnings
def test_missing_rpc(tmp_path: Path) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    (tmp_path / "2020-04-13" / f"{STEM}_RPC.TXT").unlink()
    _expect_excluded(tmp_path, "missing RPC", image)


@pytest.mark.allow_warnings
@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda t: "\n".join(ln for ln in t.splitlines() if not ln.startswith("LAT_OFF")), "missing RPC keys LAT_OFF"),
        (lambda t: t.replace("SAMP_NUM_COEFF_3: ", "SAMP_NUM_COEFF_3: nan #"), "NaN"),
        (lambda t: "\n".join("LINE_SCALE: 0.0" if ln.startswith("LINE_SCALE") else ln for ln in t.splitlines()),
         "row_scale must be finite and non-zero"),
    ],
)  # fmt: skip
def test_malformed_rpc(tmp_path: Path, edit, reason: str) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    rpc_file = tmp_path / "2020-04-13" / f"{STEM}_RPC.TXT"
    rpc_file.write_text(edit(rpc_file.read_text()))
    _expect_excluded(tmp_path, "malformed RPC", rpc_file)
    _expect_excluded(tmp_path, reason, image.name)


@pytest.mark.allow_warnings
def test_scene_outside_aoi(tmp_path: Path) -> None:
    image = make_scene(tmp_path / "2020-04-13")
    _expect_excluded(tmp_path, "scene outside the AOI", image, aoi=aoi_around(lon=LON0 + 0.01))


def test_rpc_from_geotiff_tags_and_rpb(tmp_path: Path) -> None:
    rpc = make_rpc()
    day = tmp_path / "2020-04-13"
    day.mkdir()
    write_tif(day / "tagged.tif", rpc=rpc)
    scene = inspect_scene(only_candidate(tmp_path), aoi_around())
    assert scene.rpc_path == day / "tagged.tif"
    ref = footprint(rpc, W, H, ALT0, FOOTPRINT_POINTS_PER_EDGE)
    np.testing.assert_allclose(scene.footprint_lonlat, ref, atol=1e-9)


@pytest.mark.allow_warnings
def test_one_bad_scene_does_not_stop_the_others(tmp_path: Path) -> None:
    day = tmp_path / "2020-04-13"
    make_scene(day)
    bad = make_scene(day, "20200413_151442_ssc4d2_0012_basic_panchromatic_dn")
    bad.write_bytes(b"garbage")
    listing = list_candidates(tmp_path)
    inv = build_inventory("2020-04-13", listing.dates["2020-04-13"], aoi_around())
    assert [s.scene_id for s in inv.scenes] == ["20200413_151408_ssc4d2_0011"]
    assert [e.path for e in inv.excluded] == [str(bad)]
    back = Inventory.from_dict(json.loads(json.dumps(inv.to_dict())))
    assert back.to_dict() == inv.to_dict()


# ---------------------------------------------------------------------- CLI, speed
def test_cli_writes_inventories(tmp_path: Path) -> None:
    site = tmp_path / "site"
    make_scene(site / "2020-04-13")
    make_scene(site / "2020-04-20", "20200420_151408_ssc4d2_0011_basic_panchromatic_dn", make_rpc(25.0, 80.0))
    ring = aoi_around().exteriors[0]
    feature = {"type": "Feature", "properties": {"ground_alt_m": ALT0},
               "geometry": {"type": "Polygon", "coordinates": [np.vstack([ring, ring[:1]]).tolist()]}}  # fmt: skip
    (site / "aoi.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    out = tmp_path / "out"
    parser = argparse.ArgumentParser()
    scenes.add_arguments(parser)
    assert scenes.run(parser.parse_args([str(site), "--out-dir", str(out)])) == 0
    inv = json.loads((out / "2020-04-20" / "inventory.json").read_text())
    assert inv["n_scenes"] == 1 and inv["ground_alt_m"] == ALT0
    assert inv["scenes"][0]["incidence_deg"] == pytest.approx(25.0, abs=0.01)
    assert inv["scenes"][0]["azimuth_deg"] == pytest.approx(80.0, abs=0.05)
    assert (out / "2020-04-13" / "inventory.json").exists()


def test_listing_is_cheap(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """43 dates x 10 scenes listed from names (and small metadata JSONs) only."""
    for d in range(43):
        day = tmp_path / f"2020-{1 + d // 28:02d}-{1 + d % 28:02d}"
        day.mkdir()
        for s in range(10):
            stem = f"2020{1 + d // 28:02d}{1 + d % 28:02d}_1514{s:02d}_ssc4d2_{s:04d}_basic_panchromatic_dn"
            (day / f"{stem}.tif").write_bytes(b"")  # never opened by the listing
            (day / f"{stem}_RPC.TXT").write_text("")
            (day / f"{stem[:-22]}_metadata.json").write_text(json.dumps({"acquired": f"{day.name}T15:14:{s:02d}Z"}))
    with caplog.at_level(logging.WARNING):
        listing = list_candidates(tmp_path)
    assert len(listing.dates) == 43 and all(len(c) == 10 for c in listing.dates.values())
    assert all(c.date_source == "metadata" for cs in listing.dates.values() for c in cs)
    assert listing.problems == ()


# ---------------------------------------------------------------------- names never decide
@pytest.mark.allow_warnings
def test_scene_id_with_a_space_is_excluded_with_its_reason(tmp_path: Path) -> None:
    day = tmp_path / "2020-04-13"
    make_scene(day)
    odd = make_scene(day, "scene two")
    listing = list_candidates(tmp_path)
    inv = build_inventory("2020-04-13", listing.dates["2020-04-13"], aoi_around())
    assert [s.scene_id for s in inv.scenes] == ["20200413_151408_ssc4d2_0011"]
    (problem,) = inv.excluded
    assert problem.path == str(odd) and "space" in problem.reason and problem.kind == scenes.KIND_NAME
    assert Inventory.from_dict(json.loads(json.dumps(inv.to_dict()))).excluded == inv.excluded
    assert not scenes.valid_scene_id("a__b") and scenes.valid_scene_id("yard_1.v2-b")


@pytest.mark.allow_warnings
def test_exclusions_carry_their_kind(tmp_path: Path) -> None:
    day = tmp_path / "2020-04-13"
    truncated = make_scene(day, "20200413_151408_ssc4d2_0001_basic_panchromatic_dn")
    truncated.write_bytes(truncated.read_bytes()[:100])
    no_rpc = make_scene(day, "20200413_151408_ssc4d2_0002_basic_panchromatic_dn")
    (day / f"{no_rpc.stem}_RPC.TXT").unlink()
    make_scene(day, "20200413_151408_ssc4d2_0003_basic_panchromatic_dn", rpc=make_rpc(lon_shift=0.01))
    inv = build_inventory("2020-04-13", list_candidates(tmp_path).dates["2020-04-13"], aoi_around())
    kinds = {Path(e.path).name[23:27]: e.kind for e in inv.excluded}
    assert kinds == {"0001": scenes.KIND_IMAGE, "0002": scenes.KIND_RPC, "0003": scenes.KIND_AOI}


def test_renamed_scenes_keep_their_order(tmp_path: Path) -> None:
    """Tied acquisition times (no metadata, no time in the name): the RPC's checksum orders the scenes."""
    rpcs = [make_rpc(20.0 + k) for k in range(3)]
    a, b = tmp_path / "a" / "2020-04-13", tmp_path / "b" / "2020-04-13"
    for k, rpc in enumerate(rpcs):
        make_scene(a, f"scene_{k}", rpc=rpc)
        make_scene(b, f"yard_{2 - k}", rpc=rpc)
    order_a = [c.rpc_path.read_text() for c in list_candidates(tmp_path / "a").dates["2020-04-13"]]
    order_b = [c.rpc_path.read_text() for c in list_candidates(tmp_path / "b").dates["2020-04-13"]]
    assert order_a == order_b
    inv = build_inventory("2020-04-13", list_candidates(tmp_path / "b").dates["2020-04-13"], aoi_around(0.0001))
    assert [s.rpc_path.read_text() for s in inv.scenes] == order_b


@pytest.mark.allow_warnings
def test_two_scenes_with_the_same_rpc_are_noted(tmp_path: Path) -> None:
    day = tmp_path / "2020-04-13"
    make_scene(day, "20200413_151408_ssc4d2_0001_basic_panchromatic_dn", rpc=make_rpc(20.0))
    copied = make_scene(day, "20200413_151408_ssc4d2_0002_basic_panchromatic_dn", rpc=make_rpc(20.0))
    make_scene(day, "20200413_151408_ssc4d2_0003_basic_panchromatic_dn", rpc=make_rpc(25.0))
    inv = build_inventory("2020-04-13", list_candidates(tmp_path).dates["2020-04-13"], aoi_around(0.0001))
    assert len(inv.scenes) == 3 and "duplicate_rpc" in inv.flags
    (note,) = inv.notes
    assert note.path == str(day / f"{copied.stem}_RPC.TXT") and note.kind == "bad_rpc"
    assert note.reason.startswith(f"same RPC as {day / '20200413_151408_ssc4d2_0001_basic_panchromatic_dn_RPC.TXT'}")
    assert Inventory.from_dict(json.loads(json.dumps(inv.to_dict()))).notes == inv.notes


def test_no_ground_height_is_refused_naming_the_aoi(tmp_path: Path) -> None:
    """No silent 0: without the AOI's ground_alt_m nor a configured one, the inventory stops."""
    make_scene(tmp_path / "2020-04-13")
    cands = list_candidates(tmp_path).dates["2020-04-13"]
    bare = AOI.from_ring(aoi_around().lonlat)
    with pytest.raises(io.InputError, match="no ground height"):
        build_inventory("2020-04-13", cands, bare)
    assert build_inventory("2020-04-13", cands, bare, ALT0).ground_alt_m == ALT0
