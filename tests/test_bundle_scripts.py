"""The features / tracks / bundle Snakemake scripts on the tiny simulated site, with unreadable scenes."""

from __future__ import annotations

import runpy
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from stockvol import io
from stockvol.ground import GroundHeight
from stockvol.scenes import build_inventory, list_candidates

SCRIPTS = Path(__file__).resolve().parents[1] / "workflow" / "scripts"


class _Files(SimpleNamespace):
    def get(self, key, default=None):
        return getattr(self, key, default)


def _run(name: str, log: Path, inp: dict, out: dict, params: dict, date: str, threads: int = 1) -> None:
    smk = SimpleNamespace(input=_Files(**inp), output=_Files(**out), params=_Files(**params), log=[str(log)],
                          wildcards=SimpleNamespace(date=date), threads=threads)  # fmt: skip
    runpy.run_path(str(SCRIPTS / f"{name}.py"), init_globals={"snakemake": smk})


def _date_chain(site: Path, date: str, work: Path) -> tuple[dict, Path]:
    """Inventory, then the date's features (every candidate, on 2 threads), tracks and bundle as the rules run them."""
    aoi = io.read_aoi(site / "aoi.geojson")
    cands = list_candidates(site).dates[date]
    inv_path, ground_path = work / "inventory.json", work / "ground.json"
    io.write_json(inv_path, build_inventory(date, cands, aoi.lonlat, 0.0).to_dict())
    io.write_json(ground_path, GroundHeight(0.0, "config").to_dict())
    scenes = {c.scene_id: [str(c.image), str(c.rpc or c.image)] for c in cands}
    _run("features", work / "features.log", {"aoi": str(site / "aoi.geojson"), "ground": str(ground_path)},
         {"features": str(work / "features")}, {"scenes": scenes, "features": {"max_keypoints": 2000}}, date,
         threads=2)  # fmt: skip
    rpcs = [str(c.rpc or c.image) for c in cands]
    _run("tracks", work / "tracks.log", {"features": str(work / "features"), "rpcs": rpcs, "inventory": str(inv_path),
                                         "aoi": str(site / "aoi.geojson")},
         {"tracks": str(work / "tracks.npz"), "stats": str(work / "matches.json")},
         {"scenes": list(scenes), "matching": {}, "height_range_m": [-20.0, 60.0], "seed": 0}, date)  # fmt: skip
    _run("bundle", work / "bundle.log", {"tracks": str(work / "tracks.npz"), "rpcs": rpcs, "inventory": str(inv_path)},
         {"rpc_dir": str(work / "rpc"), "report": str(work / "report.json")},
         {"bundle": {"min_tracks": 30, "gauge_sigma_m": 30.0}, "height_range_m": [-20.0, 60.0]},
         date)  # fmt: skip
    return io.read_json(work / "report.json"), work / "rpc"


@pytest.fixture()
def site_copy(tiny_site, tmp_path: Path):
    site = tmp_path / "site"
    shutil.copytree(tiny_site[0], site, ignore=shutil.ignore_patterns("truth"))
    date = sorted(p.name for p in site.iterdir() if p.name[:2] == "20")[0]
    return site, date, sorted((site / date).glob("*.tif"))


def _truncate(tif: Path) -> None:
    tif.write_bytes(tif.read_bytes()[: tif.stat().st_size // 2])


@pytest.mark.allow_warnings
@pytest.mark.parametrize("n_bad", [1, 2, 3])
def test_truncated_scenes_are_left_out(site_copy, tmp_path: Path, n_bad: int, caplog) -> None:
    site, date, tifs = site_copy
    for tif in tifs[:n_bad]:
        _truncate(tif)
    report, rpc_dir = _date_chain(site, date, tmp_path / "work")
    n_ok = len(tifs) - n_bad
    # the bad scenes: an empty keypoints file with the reason, an ERROR naming the file
    for tif in tifs[:n_bad]:
        scene = tif.name.replace("_basic_panchromatic_dn.tif", "")
        assert str(tif) in io.keypoints_failure(tmp_path / "work" / "features" / f"{scene}.npz")
        assert any(r.levelname == "ERROR" and r.name == "stockvol.workflow.features" and str(tif) in r.getMessage()
                   for r in caplog.records)  # fmt: skip
    tracks = io.read_tracks(tmp_path / "work" / "tracks.npz")
    assert tracks.n_images == n_ok and len(tracks.scene_ids) == n_ok
    assert report["n_scenes"] == n_ok
    assert len(list(rpc_dir.glob("*.rpc"))) == n_ok
    if n_ok == 2:
        assert report["flags"] == [] and report["rms_after_px"] < 0.3 and abs(report["slide_m"]) < 5.0
    elif n_ok == 1:
        assert tracks.n_tracks == 0 and report["flags"] == ["single_scene"]
    else:
        assert tracks.n_tracks == 0 and report["flags"] == ["no_scene"]


@pytest.mark.allow_warnings
def test_valid_scene_without_keypoints_keeps_its_rpc(site_copy, tmp_path: Path, monkeypatch) -> None:
    """A scene the inventory found valid but whose image read fails later: RPC copied, listed as left out."""
    site, date, tifs = site_copy
    bad = tifs[0]
    real = io.read_image

    def failing(path, *a, **k):
        if Path(path) == bad:
            raise io.InputError(f"{path}: unreadable or truncated image (test)")
        return real(path, *a, **k)

    monkeypatch.setattr(io, "read_image", failing)
    report, rpc_dir = _date_chain(site, date, tmp_path / "work")
    scene = bad.name.replace("_basic_panchromatic_dn.tif", "")
    assert [e["scene"] for e in report["left_out"]] == [scene]
    assert (rpc_dir / f"{scene}.rpc").exists() and len(list(rpc_dir.glob("*.rpc"))) == len(tifs)
    assert report["n_scenes"] == len(tifs) - 1 and report["flags"] == []
