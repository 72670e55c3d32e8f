"""Benchmark of scene ingestion: the DAG-time listing and the per-scene inspection.

Usage: ``.venv/bin/python bench/scenes.py [SHARED_DATA]``.  Builds, in a temporary folder, a
site of 43 dates x 10 scenes (empty .tif placeholders + RPC sidecars + metadata JSONs) and
times :func:`stockvol.scenes.list_candidates`; then times :func:`inspect_scene` on a full-size
SkySat L1B pan scene (3199 x 1349 uint16, deflate) with a real SkySat RPC.
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import rasterio

from stockvol.aoi import AOI
from stockvol.rpc import RPCModel
from stockvol.scenes import footprint, inspect_scene, list_candidates

log = logging.getLogger("bench.scenes")


def main(shared: Path) -> None:
    rpc_src = shared / "skysat_rpc" / "20200413_151408_ssc4d2_0011_basic_panchromatic_dn.rpc"
    tmp = Path(tempfile.mkdtemp(prefix="bench_scenes_"))
    try:
        for d in range(43):
            day = tmp / f"2020-{1 + d // 28:02d}-{1 + d % 28:02d}"
            day.mkdir()
            for s in range(10):
                stem = f"{day.name.replace('-', '')}_1514{s:02d}_ssc4d2_{s:04d}_basic_panchromatic_dn"
                (day / f"{stem}.tif").write_bytes(b"")
                shutil.copy(rpc_src, day / f"{stem}_RPC.TXT")
                meta = {"id": stem[:-22], "properties": {"acquired": f"{day.name}T15:14:{s:02d}.000Z"}}
                (day / f"{stem[:-22]}_metadata.json").write_text(json.dumps(meta))
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            listing = list_candidates(tmp)
            times.append(time.perf_counter() - t0)
        n = sum(len(c) for c in listing.dates.values())
        log.info("list_candidates: %d dates, %d scenes: best %.3f s, median %.3f s (5 runs)",
                 len(listing.dates), n, min(times), float(np.median(times)))  # fmt: skip

        rpc = RPCModel.from_file(rpc_src)
        day = tmp / "2020-01-01"
        cand = listing.dates["2020-01-01"][0]
        data = np.random.default_rng(0).integers(0, 4096, (1, 1349, 3199), dtype=np.uint16)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(cand.image, "w", driver="GTiff", width=3199, height=1349, count=1, dtype="uint16",
                               compress="deflate") as ds:  # fmt: skip
                ds.write(data)
        fp = footprint(rpc, 3199, 1349, 0.0)
        aoi = AOI.from_ring(fp.mean(axis=0) + 0.5 * (fp - fp.mean(axis=0)))  # inside the footprint
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            scene = inspect_scene(cand, aoi, 0.0)
            times.append(time.perf_counter() - t0)
        log.info("inspect_scene (3199 x 1349 uint16 deflate, real RPC): best %.3f s, median %.3f s; "
                 "incidence %.2f deg, azimuth %.2f deg, AOI share %.3f",
                 min(times), float(np.median(times)), scene.incidence_deg, scene.azimuth_deg, scene.aoi_share)  # fmt: skip
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "tests" / "data")
