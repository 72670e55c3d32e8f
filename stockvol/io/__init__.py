"""All file I/O of stockvol; stage modules never touch files.

``from stockvol import io`` gives every reader and writer, by subject:

* :mod:`stockvol.io.files`: JSON (NaN and infinities written as null), GeoTIFF rasters and scene
  images, RPCs, text, CSV, YAML, GeoJSON, PNG figures; atomic writes.
* :mod:`stockvol.io.site`: the site's date folders, the scene images' headers, the AOI, the
  scenes' metadata.
* :mod:`stockvol.io.arrays`: keypoints and tracks (``.npz``).
* :mod:`stockvol.io.tables`: ``volumes.csv``, ``measurements.csv`` and the NetCDF series.

:class:`~stockvol.errors.InputError` is re-exported: ``io.InputError`` is the one error class for
bad inputs.
"""

from __future__ import annotations

from stockvol.errors import InputError
from stockvol.io.arrays import (keypoints_failure, read_keypoints, read_tracks, write_failed_keypoints,
                                write_keypoints, write_tracks)  # fmt: skip
from stockvol.io.files import (ensure_parent, json_safe, read_image, read_json, read_raster, read_rpc, read_text,
                               read_yaml, write_csv, write_figure, write_geojson, write_image_uint16, write_json,
                               write_raster, write_rpc, write_text)  # fmt: skip
from stockvol.io.site import ImageInfo, list_site_dir, probe_scene_image, read_acquired, read_aoi
from stockvol.io.tables import (discard_netcdf, finish_netcdf, read_measurements_csv, read_netcdf, read_table_csv,
                                read_volumes_csv, start_netcdf, write_netcdf, write_volumes_csv)  # fmt: skip

__all__ = [
    "InputError", "ImageInfo", "discard_netcdf", "ensure_parent", "finish_netcdf", "json_safe", "keypoints_failure",
    "list_site_dir", "probe_scene_image", "read_acquired", "read_aoi", "read_image", "read_json", "read_keypoints",
    "read_measurements_csv", "read_netcdf", "read_raster", "read_rpc", "read_table_csv", "read_text", "read_tracks",
    "read_volumes_csv", "read_yaml", "start_netcdf", "write_csv", "write_failed_keypoints", "write_figure",
    "write_geojson", "write_image_uint16", "write_json", "write_keypoints", "write_netcdf", "write_raster",
    "write_rpc", "write_text", "write_tracks", "write_volumes_csv",
]  # fmt: skip
