"""Keypoints and tracks as ``.npz`` (the features and tracks stages)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from stockvol._typing import NDArrayf
from stockvol.errors import InputError
from stockvol.io.files import _atomic_replace, ensure_parent

log = logging.getLogger(__name__)


def _write_npz(path: str | Path, arrays: dict[str, Any]) -> None:
    path = ensure_parent(path)
    tmp = path.with_name(f".tmp_{path.name}")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        _atomic_replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OSError(f"{path}: cannot write ({exc.strerror})") from exc


def _read_npz(path: str | Path, keys: tuple[str, ...]) -> dict[str, NDArrayf]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise InputError(f"{path}: missing arrays {', '.join(missing)}")
            return {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise InputError(f"{path}: file not found") from exc
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from exc


def write_keypoints(path: str | Path, kp: Any) -> None:
    """Write :class:`stockvol.features.Keypoints` as ``.npz`` (descriptors as uint8 when lossless)."""
    desc = np.asarray(kp.descriptors)
    if desc.size and np.all(desc == np.round(desc)) and desc.min() >= 0 and desc.max() <= 255:
        desc = desc.astype(np.uint8)
    _write_npz(path, {
        "xy_colrow": kp.xy_colrow, "descriptors": desc, "response": kp.response, "size_px": kp.size_px,
        "angle_deg": kp.angle_deg, "image_shape": np.asarray(kp.image_shape, dtype=np.int64),
    })  # fmt: skip


def read_keypoints(path: str | Path) -> Any:
    """Read :class:`stockvol.features.Keypoints` written by :func:`write_keypoints`."""
    from stockvol.features import Keypoints

    z = _read_npz(path, ("xy_colrow", "descriptors", "response", "size_px", "angle_deg", "image_shape"))
    xy = np.asarray(z["xy_colrow"], dtype=np.float64).reshape(-1, 2)
    desc = np.asarray(z["descriptors"], dtype=np.float32).reshape(-1, 128)
    if len(xy) != len(desc):
        raise InputError(f"{path}: {len(xy)} keypoints but {len(desc)} descriptors")
    shape = tuple(int(v) for v in z["image_shape"])
    return Keypoints(xy, desc, z["response"], z["size_px"], z["angle_deg"], shape)  # type: ignore[arg-type]


_TRACK_KEYS = ("track_id", "image_index", "keypoint_index", "col", "row", "xyz_ecef", "n_images")


def write_tracks(path: str | Path, tracks: Any) -> None:
    """Write :class:`stockvol.tracks.Tracks` as ``.npz``."""
    _write_npz(path, {
        "track_id": tracks.track_id, "image_index": tracks.image_index, "keypoint_index": tracks.keypoint_index,
        "col": tracks.col, "row": tracks.row, "xyz_ecef": tracks.xyz_ecef, "n_images": np.int64(tracks.n_images),
        "scene_ids": np.asarray(tracks.scene_ids, dtype=str),
        "image_shapes": np.asarray(tracks.image_shapes, dtype=np.int64).reshape(-1, 2),
    })  # fmt: skip


def read_tracks(path: str | Path) -> Any:
    """Read :class:`stockvol.tracks.Tracks` written by :func:`write_tracks`."""
    from stockvol.tracks import Tracks

    z = _read_npz(path, _TRACK_KEYS)
    n_obs = z["track_id"].size
    if any(z[k].size != n_obs for k in ("image_index", "keypoint_index", "col", "row")):
        raise InputError(f"{path}: observation arrays have different lengths")
    xyz = np.asarray(z["xyz_ecef"], dtype=np.float64).reshape(-1, 3)
    if n_obs and int(z["track_id"].max()) >= len(xyz):
        raise InputError(f"{path}: track ids exceed the {len(xyz)} tie points")
    ids = tuple(str(s) for s in z.get("scene_ids", np.zeros(0, dtype=str)))
    shapes = tuple((int(a), int(b)) for a, b in z.get("image_shapes", np.zeros((0, 2), dtype=np.int64)))
    return Tracks(
        z["track_id"].astype(np.int64), z["image_index"].astype(np.int64), z["keypoint_index"].astype(np.int64),
        z["col"].astype(np.float64), z["row"].astype(np.float64), xyz, int(z["n_images"]), ids, shapes,
    )  # fmt: skip


def write_failed_keypoints(path: str | Path, reason: str) -> None:
    """Write an empty keypoints file for a scene that could not be read, recording ``reason``.

    :func:`read_keypoints` reads it as zero keypoints of shape ``(0, 0)``;
    :func:`keypoints_failure` returns the reason.
    """
    _write_npz(path, {
        "xy_colrow": np.zeros((0, 2)), "descriptors": np.zeros((0, 128), np.uint8), "response": np.zeros(0),
        "size_px": np.zeros(0), "angle_deg": np.zeros(0), "image_shape": np.zeros(2, dtype=np.int64),
        "failure": np.asarray(str(reason)),
    })  # fmt: skip


def keypoints_failure(path: str | Path) -> str:
    """The reason recorded by :func:`write_failed_keypoints`, ``""`` for a regular keypoints file."""
    z = _read_npz(path, ("xy_colrow",))
    return str(z["failure"]) if "failure" in z else ""
