"""Files of a signed distance field (``slicemap sdf -o``): .npy, .exr, .vdb, .nvdb.

- ``.npy``: float32 ``sdf[i, j, k]``, shape (W, H, D) (the axis order of the dense formats,
  docs/CONVERT.md), with a JSON sidecar ``<file>.json``: ``grid`` (Grid.to_metadata(), with
  ``grid_to_world``), ``band_voxels`` (null: every voxel), ``band_width``, ``voxel_edge``,
  ``units`` ('world'), ``sign`` ('negative inside'), ``source``.
- ``.exr``: scanline, ZIP, W x H pixels, one FLOAT channel per slice ``sdf.00000`` ...
  (slice k, five digits); image row r is grid row H - 1 - r (as our slicemap EXRs); header
  attributes ``sdfGridToWorld`` (M44d, column-vector convention: grid (u, v, w) -> world) and
  ``sdfMetadata`` (the sidecar's JSON).
- ``.vdb``: an OpenVDB level set 'surface' (``vdb.level_set_file``); ``.nvdb`` its NanoVDB.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..io.atomic import replace_atomically, write_atomically
from ..io.jsonvalues import json_default
from ..io.registry import fail
from .vdb import level_set_file, nvdb_from_vdb

#: Extensions ``write_field`` knows.
FIELD_FORMATS = (".npy", ".exr", ".vdb", ".nvdb")


def _metadata_json(field: Any) -> str:
    return json.dumps(field.metadata(), sort_keys=True, allow_nan=False, default=json_default)


def write_field(field: Any, path: str | Path) -> list[Path]:
    """Write ``field`` (an ``sdf.DistanceField``) by ``path``'s extension; the files written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        def fill_npy(fp: BinaryIO) -> None:
            np.save(fp, np.ascontiguousarray(field.values.transpose(2, 1, 0)), allow_pickle=False)

        sidecar = path.with_name(path.name + ".json")
        text = _metadata_json(field) + "\n"
        replace_atomically([(path, fill_npy), (sidecar, lambda fp: fp.write(text.encode()))])
        return [path, sidecar]
    if suffix == ".exr":
        return [write_atomically(path, lambda fp: _encode_exr(field, fp, str(path)))]
    if suffix in (".vdb", ".nvdb"):
        data = level_set_file(field)
        if suffix == ".nvdb":
            data = nvdb_from_vdb(data, str(path))
        return [write_atomically(path, lambda fp: fp.write(data))]
    raise fail(str(path), f"unknown distance-field format {suffix or '(no extension)'!r} "
                          f"(known: {', '.join(FIELD_FORMATS)})")


def _encode_exr(field: Any, fp: BinaryIO, where: str) -> None:
    try:
        import OpenEXR
    except ImportError:
        raise fail(where, "writing .exr needs the OpenEXR python package (pip install 'OpenEXR>=3.3')") from None
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "sdfGridToWorld": np.asarray(field.grid.grid_to_world, dtype=np.float64),
              "sdfMetadata": _metadata_json(field)}
    channels = {f"sdf.{k:05d}": np.ascontiguousarray(field.values[k, ::-1], dtype=np.float32)
                for k in range(field.values.shape[0])}
    try:
        OpenEXR.File(header, channels).write(fp)
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError/ValueError/TypeError
        raise fail(where, f"OpenEXR could not write the image ({exc})") from None
