"""Scene ingestion: discover a site's SkySat scenes, group them by date, and inventory them.

Input layout (one site)::

    site/
      aoi.geojson                 area of interest, lon/lat (optional property ground_alt_m)
      measurements.csv, truth/    ignored here
      2020-04-13/                 one folder per acquisition date, YYYY-MM-DD
        20200413_151408_ssc4d2_0011_basic_panchromatic_dn.tif       uint16 pan DN
        20200413_151408_ssc4d2_0011_basic_panchromatic_dn_RPC.TXT   RPC (or .rpc, .RPB, or tags)
        20200413_151408_ssc4d2_0011_metadata.json                   optional, key "acquired"

A scene is any ``*.tif`` of a date folder with an RPC (GeoTIFF tags or a sidecar
``<stem>_RPC.TXT``, ``<stem>.rpc`` or ``<stem>.RPB``; the sidecar wins).  Its id is the file
stem without the ``_basic_panchromatic_dn`` suffix.  Its acquisition time is the metadata
``acquired`` time, else the ``YYYYMMDD_HHMMSS`` file-name prefix, else the folder date; scenes
are grouped by the UTC date of that time, and a date differing from the folder name is
reported.  Footprints are the RPC localization of the image border at the site's ground
height; view angles come from the RPC ray through the image centre.

Pixel convention: ``(col, row)``, (0, 0) = top-left corner of the top-left pixel (as
:mod:`stockvol.rpc`), so the image border runs from 0 to ``width`` / ``height``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stockvol import geo, io
from stockvol._typing import NDArrayf
from stockvol.pairs import footprint
from stockvol.aoi import AOI, as_ring, site_ground_alt_m
from stockvol.provenance import sha256
from stockvol.rpc import RPCError, RPCModel

log = logging.getLogger(__name__)

DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
STAMP_RE = re.compile(r"^(\d{8})_(\d{6})")
PAN_SUFFIX = "_basic_panchromatic_dn"
#: folder names of a site that are not date folders and are ignored without a message
IGNORED_FOLDERS = frozenset({"truth"})
#: sidecar RPC name endings, in order of preference (matched case-insensitively after the stem)
RPC_SUFFIXES = ("_rpc.txt", ".rpc", ".rpb")
#: a share of the AOI below this counts as "outside the AOI"
MIN_AOI_SHARE = 1e-9
#: the inventory's footprints: the image border localised at this many points per edge
FOOTPRINT_POINTS_PER_EDGE = 10
#: scene ids become file names and Snakemake wildcards (pairs are ``<a>__<b>``): no space, no ``__``
SCENE_ID_RE = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.\-]|_(?!_))*$")


def valid_scene_id(scene_id: str) -> bool:
    """Whether a scene id is usable in output paths: letters, digits, ``.``, ``-`` and single ``_``.

    >>> valid_scene_id("20200413_082157_ssc11d1_0001"), valid_scene_id("scene 1"), valid_scene_id("a__b")
    (True, False, False)
    """
    return bool(SCENE_ID_RE.match(scene_id))


#: kinds of scene exclusion (:attr:`Problem.kind`); each is also a flag of the date's QA
KIND_NAME, KIND_IMAGE, KIND_RPC, KIND_AOI = "bad_scene_name", "bad_image", "bad_rpc", "outside_aoi"


class SceneRejected(io.InputError):
    """A scene that cannot be used (an :class:`~stockvol.errors.InputError` with the kind of defect).

    :ivar kind: ``"bad_scene_name"``, ``"bad_image"``, ``"bad_rpc"`` or ``"outside_aoi"``.
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Problem:
    """A file or folder that was skipped or excluded, why, and the kind of defect (``KIND_*``, or ``""``)."""

    path: str
    reason: str
    kind: str = ""

    def to_dict(self) -> dict[str, str]:
        d = {"path": self.path, "reason": self.reason}
        if self.kind:
            d["kind"] = self.kind
        return d


@dataclass(frozen=True)
class SceneCandidate:
    """A scene found by file names only (nothing opened but its optional metadata JSON).

    :ivar scene_id: file stem without ``_basic_panchromatic_dn``.
    :ivar image: the GeoTIFF.
    :ivar rpc_path: sidecar RPC file, or ``None`` (then the GeoTIFF's RPC tags are tried).
    :ivar metadata_path: Planet metadata JSON, or ``None``.
    :ivar folder_date: name of the date folder holding it, ``YYYY-MM-DD``.
    :ivar acquired: acquisition time, ISO-8601 UTC (``...Z``), or the bare folder date.
    :ivar date_source: ``"metadata"``, ``"filename"`` or ``"folder"``: where ``acquired`` came from.
    """

    scene_id: str
    image: Path
    rpc_path: Path | None
    metadata_path: Path | None
    folder_date: str
    acquired: str
    date_source: str

    @property
    def date(self) -> str:
        """The acquisition date ``YYYY-MM-DD`` (UTC) the scene is grouped under."""
        return self.acquired[:10]

    @property
    def rpc(self) -> Path | None:
        """Alias of :attr:`rpc_path`."""
        return self.rpc_path

    @property
    def metadata(self) -> Path | None:
        """Alias of :attr:`metadata_path`."""
        return self.metadata_path

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_id": self.scene_id, "image": str(self.image),
            "rpc_path": None if self.rpc_path is None else str(self.rpc_path),
            "metadata_path": None if self.metadata_path is None else str(self.metadata_path),
            "folder_date": self.folder_date, "acquired": self.acquired, "date_source": self.date_source,
            "date": self.date,
        }  # fmt: skip


@dataclass(frozen=True)
class SiteListing:
    """The scenes of a site by acquisition date, and what was skipped.

    :ivar dates: ``YYYY-MM-DD`` -> candidates in data order (:func:`_data_order`); an empty date
        folder appears with an empty tuple.
    :ivar problems: skipped folders/files and date mismatches, in a deterministic order.
    """

    site_dir: Path
    dates: dict[str, tuple[SceneCandidate, ...]]
    problems: tuple[Problem, ...] = ()

    def images(self, date: str) -> list[str]:
        """The image paths of one date (for Snakemake inputs)."""
        return [str(c.image) for c in self.dates.get(date, ())]

    def input_files(self, date: str) -> list[str]:
        """Every file of one date's scenes: images, RPC sidecars and metadata JSONs."""
        out: list[str] = []
        for c in self.dates.get(date, ()):
            out += [str(p) for p in (c.image, c.rpc_path, c.metadata_path) if p is not None]
        return out


def _valid_date(name: str) -> bool:
    if not DATE_RE.match(name):
        return False
    try:
        dt.date.fromisoformat(name)
    except ValueError:
        return False
    return True


def normalise_time(text: str) -> str:
    """An ISO-8601 time as UTC ``YYYY-MM-DDTHH:MM:SS[.ffffff]Z`` (naive times are taken as UTC).

    >>> normalise_time("2020-04-13T17:14:08.5+02:00")
    '2020-04-13T15:14:08.500000Z'
    """
    t = dt.datetime.fromisoformat(text.strip())
    if t.tzinfo is not None:
        t = t.astimezone(dt.timezone.utc).replace(tzinfo=None)
    return t.isoformat() + "Z"


def time_from_name(stem: str) -> str | None:
    """The UTC time of a Planet ``YYYYMMDD_HHMMSS_...`` file name, or ``None``.

    >>> time_from_name("20200413_151408_ssc4d2_0011_basic_panchromatic_dn")
    '2020-04-13T15:14:08Z'
    """
    m = STAMP_RE.match(stem)
    if not m:
        return None
    try:
        t = dt.datetime.strptime(m.group(1) + m.group(2), "%Y%m%d%H%M%S")
    except ValueError:
        return None
    return t.isoformat() + "Z"


def scene_id_of(stem: str) -> str:
    """The scene id: the stem without the ``_basic_panchromatic_dn`` suffix."""
    return stem[: -len(PAN_SUFFIX)] if stem.endswith(PAN_SUFFIX) else stem


def _find(names_lower: dict[str, str], stems: list[str], suffixes: tuple[str, ...]) -> str | None:
    for suffix in suffixes:
        for stem in stems:
            hit = names_lower.get(stem.lower() + suffix)
            if hit is not None:
                return hit
    return None


def _data_order(c: SceneCandidate) -> tuple[str, str, str, str]:
    """Scenes are ordered by the data, not their names: acquisition time, then the RPC's checksum.

    The order decides the matching, the bundle's inputs and the pairs, so renaming the files of a
    site (even when its acquisition times tie) leaves every number unchanged.
    """
    return c.acquired, "" if c.rpc_path is None else sha256(c.rpc_path), c.scene_id, str(c.image)


def list_candidates(site_dir: str | Path, read_metadata: bool = True) -> SiteListing:
    """Discover the scenes of a site from file names (no TIFF is opened): cheap and deterministic.

    :param site_dir: the site folder (one ``YYYY-MM-DD`` sub-folder per acquisition date).
    :param read_metadata: read each scene's small metadata JSON for its ``acquired`` time
        (else the file name's time is used).
    :returns: the candidates by acquisition date and the problems met (non-date folders, empty
        date folders, unreadable metadata, a scene whose date differs from its folder's).
    """
    site_dir = Path(site_dir)
    folders = io.list_site_dir(site_dir)
    problems: list[Problem] = []
    dates: dict[str, list[SceneCandidate]] = {}
    for folder, names in folders.items():
        fpath = site_dir / folder
        if folder in IGNORED_FOLDERS or folder.startswith("."):
            continue
        if not _valid_date(folder):
            problems.append(Problem(str(fpath), "folder name is not a date YYYY-MM-DD; skipped"))
            log.warning("%s: folder name is not a date YYYY-MM-DD; skipped", fpath)
            continue
        lower = {n.lower(): n for n in names}
        tifs = [n for n in names if n.lower().endswith((".tif", ".tiff"))]
        if not tifs:
            problems.append(Problem(str(fpath), "empty date folder: no .tif scene"))
            log.warning("%s: empty date folder: no .tif scene", fpath)
            dates.setdefault(folder, [])
            continue
        for name in tifs:
            stem = name.rsplit(".", 1)[0]
            sid = scene_id_of(stem)
            stems = [stem] if sid == stem else [stem, sid]
            rpc_name = _find(lower, stems, RPC_SUFFIXES)
            meta_name = _find(lower, stems, ("_metadata.json",))
            acquired, source = None, "folder"
            if meta_name is not None and read_metadata:
                try:
                    acquired, source = normalise_time(io.read_acquired(fpath / meta_name)), "metadata"
                except io.InputError as exc:
                    problems.append(Problem(str(fpath / meta_name), f"{exc}; using the file-name time"))
                    log.warning("%s; using the file-name time", exc)
                except ValueError as exc:
                    reason = f"'acquired' is not an ISO-8601 time ({exc}); using the file-name time"
                    problems.append(Problem(str(fpath / meta_name), reason))
                    log.warning("%s: %s", fpath / meta_name, reason)
            if acquired is None:
                acquired = time_from_name(stem)
                source = "filename" if acquired else "folder"
            if acquired is None:
                acquired = folder
            cand = SceneCandidate(
                sid, fpath / name, None if rpc_name is None else fpath / rpc_name,
                None if meta_name is None else fpath / meta_name, folder, acquired, source,
            )  # fmt: skip
            if cand.date != folder:
                reason = f"acquired {acquired} ({source}) is not on the folder date {folder}; grouped under {cand.date}"
                problems.append(Problem(str(cand.image), reason))
                log.warning("%s: %s", cand.image, reason)
            dates.setdefault(cand.date, []).append(cand)
    out = {d: tuple(sorted(c, key=_data_order)) for d, c in sorted(dates.items())}
    return SiteListing(site_dir, out, tuple(problems))


@dataclass(frozen=True)
class InventoryScene:
    """A valid scene of the inventory: its image, RPC, footprint and viewing geometry.

    (The geometry the pairs are chosen from is :class:`stockvol.pairs.Scene`.)

    :ivar footprint_lonlat: ``(k, 2)`` lon/lat degrees of the image border localized at
        ``ground_alt_m`` (corner convention: from (0, 0) to (width, height)), in the order
        top edge, right edge, bottom edge, left edge (:func:`stockvol.pairs.footprint`).
    :ivar incidence_deg: angle between the local vertical and the direction to the satellite
        at the footprint centre, degrees.
    :ivar azimuth_deg: azimuth of the satellite seen from the ground, degrees clockwise from north.
    :ivar aoi_share: share (0-1) of the AOI area inside the footprint.
    """

    scene_id: str
    date: str
    acquired: str
    image: Path
    rpc_path: Path
    width: int
    height: int
    footprint_lonlat: NDArrayf
    incidence_deg: float
    azimuth_deg: float
    aoi_share: float
    folder_date: str = ""
    date_source: str = "folder"
    metadata_path: Path | None = None
    ground_alt_m: float = 0.0
    rpc: RPCModel | None = field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_id": self.scene_id, "date": self.date, "acquired": self.acquired,
            "image": str(self.image), "rpc_path": str(self.rpc_path),
            "metadata_path": None if self.metadata_path is None else str(self.metadata_path),
            "folder_date": self.folder_date, "date_source": self.date_source,
            "width": self.width, "height": self.height, "ground_alt_m": self.ground_alt_m,
            "footprint_lonlat": np.asarray(self.footprint_lonlat).tolist(),
            "incidence_deg": self.incidence_deg, "azimuth_deg": self.azimuth_deg, "aoi_share": self.aoi_share,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InventoryScene:
        """Inverse of :meth:`to_dict` (the RPC is not loaded: read ``rpc_path`` with :mod:`stockvol.io`)."""
        return cls(
            d["scene_id"], d["date"], d["acquired"], Path(d["image"]), Path(d["rpc_path"]), int(d["width"]),
            int(d["height"]), np.asarray(d["footprint_lonlat"], dtype=np.float64), float(d["incidence_deg"]),
            float(d["azimuth_deg"]), float(d["aoi_share"]), d.get("folder_date", ""), d.get("date_source", "folder"),
            None if d.get("metadata_path") is None else Path(d["metadata_path"]), float(d.get("ground_alt_m", 0.0)),
        )  # fmt: skip


def view_angles(
    rpc: RPCModel, col: float, row: float, ground_alt_m: float, dz_m: float = 100.0
) -> tuple[float, float]:
    """Incidence and azimuth of the RPC viewing ray through pixel ``(col, row)``.

    The pixel is localized at ``ground_alt_m`` and ``ground_alt_m + dz_m``; the ECEF segment
    between the two points points to the satellite.

    :returns: ``(incidence_deg, azimuth_deg)``: angle from the local vertical (ellipsoid
        normal) and azimuth of the satellite seen from the ground, degrees clockwise from north
        in ``[0, 360)``.
    """
    alts = np.array([ground_alt_m, ground_alt_m + dz_m], dtype=np.float64)
    lon, lat = rpc.localization(np.full(2, col), np.full(2, row), alts)
    xyz = np.stack(geo.lonlatalt_to_ecef(lon, lat, alts), axis=-1)
    east, north, up = geo.enu_basis(float(lon[0]), float(lat[0])) @ (xyz[1] - xyz[0])
    incidence = math.degrees(math.atan2(math.hypot(east, north), up))
    azimuth = math.degrees(math.atan2(east, north)) % 360.0
    return incidence, azimuth


def _as_aoi(aoi_lonlat: AOI | NDArrayf) -> AOI:
    return aoi_lonlat if isinstance(aoi_lonlat, AOI) else AOI.from_ring(aoi_lonlat)


def inspect_scene(candidate: SceneCandidate, aoi_lonlat: AOI | NDArrayf,
                  ground_alt_m: float | None = None) -> InventoryScene:  # fmt: skip
    """Validate one scene and compute its footprint, view angles and AOI share.

    :param candidate: from :func:`list_candidates`.
    :param aoi_lonlat: the AOI (an :class:`~stockvol.aoi.AOI` or a ``(k, 2)`` lon/lat ring).
    :param ground_alt_m: the site's ground height above the WGS84 ellipsoid, metres (config key
        ``ground_alt_m``); the AOI's own ``ground_alt_m`` takes precedence, and one of the two is
        needed (:func:`stockvol.aoi.site_ground_alt_m`).
    :raises io.InputError: naming the file and the reason: no ground height, unreadable or truncated TIFF, not a
        single-band uint16 image, missing or malformed RPC, footprint outside the AOI, a scene id
        that cannot be a file name (:func:`valid_scene_id`).
    """
    aoi = _as_aoi(aoi_lonlat)
    alt_m = site_ground_alt_m(aoi, ground_alt_m)
    image = candidate.image
    if not valid_scene_id(candidate.scene_id):
        raise SceneRejected(KIND_NAME, f"{image}: scene id {candidate.scene_id!r} has characters other than letters, "
                            "digits, '.', '-' and single '_' (a space, a double underscore, ...): rename its files")
    try:
        info = io.probe_scene_image(image)
    except io.InputError as exc:
        raise SceneRejected(KIND_IMAGE, str(exc)) from exc
    if info.count != 1:
        raise SceneRejected(KIND_IMAGE, f"{image}: has {info.count} bands, expected a single panchromatic band")
    if info.dtype != "uint16":
        raise SceneRejected(KIND_IMAGE, f"{image}: pixels are {info.dtype}, expected uint16 panchromatic DN")
    if candidate.rpc_path is not None:
        rpc_path = candidate.rpc_path
    elif info.has_rpc_tags:
        rpc_path = image
    else:
        raise SceneRejected(KIND_RPC, f"{image}: missing RPC: no RPC tags in the GeoTIFF and no sidecar "
                            f"({image.stem}_RPC.TXT, {image.stem}.rpc or {image.stem}.RPB)")  # fmt: skip
    try:
        rpc = io.read_rpc(rpc_path)
    except RPCError as exc:
        raise SceneRejected(KIND_RPC, f"malformed RPC for {image.name}: {exc}") from exc
    fp = footprint(rpc, info.width, info.height, alt_m, FOOTPRINT_POINTS_PER_EDGE)
    if not np.all(np.isfinite(fp)):
        raise SceneRejected(KIND_RPC, f"{rpc_path}: RPC localization of the image border failed (non-finite footprint)")
    share = aoi.share_covered(fp)
    if share <= MIN_AOI_SHARE:
        raise SceneRejected(KIND_AOI, f"{image}: scene outside the AOI (its footprint does not intersect {aoi.source})")
    incidence, azimuth = view_angles(rpc, info.width / 2.0, info.height / 2.0, alt_m)
    return InventoryScene(
        candidate.scene_id, candidate.date, candidate.acquired, image, rpc_path, info.width, info.height, fp,
        incidence, azimuth, share, candidate.folder_date, candidate.date_source, candidate.metadata_path, alt_m, rpc,
    )  # fmt: skip


@dataclass(frozen=True)
class Inventory:
    """The scenes of one acquisition date.

    :ivar date: ``YYYY-MM-DD``.
    :ivar scenes: the valid scenes, in the candidates' data order (acquisition time first).
    :ivar excluded: the scenes left out, with the reason.
    :ivar notes: scenes kept but suspect, with the reason (two scenes with the same RPC).
    :ivar flags: date-level notes: ``"no_valid_scene"``, ``"duplicate_rpc"``, ``"date_mismatch"`` (a scene's
        acquisition date differs from its folder's).
    :ivar ground_alt_m: the height of the footprints, metres above the ellipsoid.
    """

    date: str
    scenes: tuple[InventoryScene, ...]
    excluded: tuple[Problem, ...] = ()
    flags: tuple[str, ...] = ()
    ground_alt_m: float = 0.0
    notes: tuple[Problem, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "date": self.date, "ground_alt_m": self.ground_alt_m, "n_scenes": len(self.scenes),
            "scenes": [s.to_dict() for s in self.scenes], "excluded": [p.to_dict() for p in self.excluded],
            "flags": list(self.flags), "notes": [p.to_dict() for p in self.notes],
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Inventory:
        """Inverse of :meth:`to_dict`."""
        return cls(
            d["date"], tuple(InventoryScene.from_dict(s) for s in d["scenes"]),
            tuple(Problem(p["path"], p["reason"], p.get("kind", "")) for p in d.get("excluded", [])),
            tuple(d.get("flags", [])), float(d.get("ground_alt_m", 0.0)),
            tuple(Problem(p["path"], p["reason"], p.get("kind", "")) for p in d.get("notes", [])),
        )  # fmt: skip


def duplicate_rpcs(scenes: list[InventoryScene]) -> tuple[Problem, ...]:
    """Scenes of one date sharing an RPC: each image has its own pointing, so one RPC is another scene's.

    Which one is wrong cannot be told from the RPCs; the bundle stage's sanity flags catch the date.
    """
    first: dict[tuple[float, ...], InventoryScene] = {}
    notes = []
    for sc in scenes:
        if sc.rpc is None:
            continue
        key = tuple(np.hstack([np.ravel(np.asarray(v, np.float64)) for v in sc.rpc.to_dict().values()]).tolist())
        if key in first:
            reason = f"same RPC as {first[key].rpc_path}: one of the two belongs to another scene"
            log.warning("%s: %s", sc.rpc_path, reason)
            notes.append(Problem(str(sc.rpc_path), reason, KIND_RPC))
        else:
            first[key] = sc
    return tuple(notes)


def build_inventory(
    date: str, candidates: tuple[SceneCandidate, ...] | list[SceneCandidate], aoi_lonlat: AOI | NDArrayf,
    ground_alt_m: float | None = None,
) -> Inventory:  # fmt: skip
    """Inspect every candidate of one date; a bad scene is excluded with its reason, never raised.

    :param date: ``YYYY-MM-DD``.
    :param candidates: the date's candidates (``SiteListing.dates[date]``).
    :param aoi_lonlat: the AOI (see :func:`inspect_scene`).
    :param ground_alt_m: ground height, metres above the ellipsoid (the AOI's own wins; see :func:`inspect_scene`).
    """
    aoi = _as_aoi(aoi_lonlat)
    alt_m = site_ground_alt_m(aoi, ground_alt_m)
    scenes: list[InventoryScene] = []
    excluded: list[Problem] = []
    for cand in candidates:
        try:
            scenes.append(inspect_scene(cand, aoi, alt_m))
        except io.InputError as exc:
            log.warning("excluded scene %s: %s", cand.scene_id, exc)
            excluded.append(Problem(str(cand.image), str(exc), getattr(exc, "kind", "")))
    flags: list[str] = []
    if not scenes:
        flags.append("no_valid_scene")
        log.warning("%s: no valid scene", date)
    if any(c.folder_date != date for c in candidates):
        flags.append("date_mismatch")
    notes = duplicate_rpcs(scenes)
    if notes:
        flags.append("duplicate_rpc")
    # the candidates' (data) order is kept; InventoryScene.acquired is already the first key
    return Inventory(date, tuple(scenes), tuple(excluded), tuple(flags), alt_m, notes)


# ---------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``stockvol inventory``."""
    parser.add_argument("site_dir", type=Path, help="site folder: one YYYY-MM-DD folder per date")
    parser.add_argument("--aoi", type=Path, help="AOI GeoJSON, lon/lat (default: SITE_DIR/aoi.geojson)")
    parser.add_argument(
        "--ground-alt-m", type=float, default=None,
        help="site ground height above the WGS84 ellipsoid, metres (the AOI's ground_alt_m property wins; "
        "one of the two is needed)",
    )  # fmt: skip
    parser.add_argument("--date", action="append", help="only this date (repeatable)")
    parser.add_argument(
        "--out-dir", type=Path, default=Path("results/inventory"),
        help="writes OUT_DIR/<date>/inventory.json and OUT_DIR/listing.json",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Write one inventory JSON per date; 0 unless the site or AOI cannot be read or there is no ground height."""
    try:
        aoi = io.read_aoi(args.aoi or args.site_dir / "aoi.geojson")
        ground_alt_m = site_ground_alt_m(aoi, args.ground_alt_m)
        listing = list_candidates(args.site_dir)
    except io.InputError as exc:
        log.error("%s", exc)
        return 2
    dates = args.date or list(listing.dates)
    io.write_json(
        args.out_dir / "listing.json",
        {
            "site_dir": str(listing.site_dir), "problems": [p.to_dict() for p in listing.problems],
            "dates": {d: [c.to_dict() for c in cands] for d, cands in listing.dates.items()},
        },
    )  # fmt: skip
    for date in dates:
        inv = build_inventory(date, listing.dates.get(date, ()), aoi, ground_alt_m)
        io.write_json(args.out_dir / date / "inventory.json", inv.to_dict())
        log.info("%s: %d scenes, %d excluded, flags %s", date, len(inv.scenes), len(inv.excluded), list(inv.flags))
    return 0

