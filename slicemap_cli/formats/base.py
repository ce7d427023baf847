"""What every slicemap file format shares: the ``Format`` record and the metadata dict.

Each format module turns a file into a *metadata dict* (the keys of the JSON sidecar in
docs/FORMAT.md) plus a (D/32, H, W) uint32 word array, and back. This module converts between
that dict and a ``Slicemap``, so the formats agree on meaning and differ only in bytes.
"""
from __future__ import annotations

import importlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from ..errors import FormatError, GridError
from ..grid import SLICE_MAPPINGS, WORD_BITS, Grid
from ..io.jsonvalues import json_default
from ..io.registry import fail
from ..slicemap import Slicemap

#: The version this code writes and the only one it reads.
FORMAT_VERSION = 1

#: ``Slicemap.meta`` keys stored as fields of their own; every other key goes to "meta".
PROVENANCE_KEYS = ("source", "source_sha256")

#: Sidecar field: how words map to voxels, for a person reading the JSON.
LAYOUT = "words[q, j, i], bit b of word is voxel (i, j, 32q+b)"

#: A fitted grid's column ranges: little-endian float32, (near, far) planes of H x W.
RANGE_DTYPE = "<f4"
RANGE_ORDER = "near, far"


@dataclass(frozen=True)
class Format:
    """One slicemap file format.

    Attributes
    ----------
    name : str
        Lower-case extension without the dot ("exr"); also the ``--format`` value.
    description : str
        One line for ``--help`` and error messages.
    read : callable (Path) -> Slicemap
    write : callable (Slicemap, Path) -> Path
        Atomic: a temporary file in the target folder, then a rename.
    probe : callable (bytes) -> bool
        True when the first bytes of a file look like this format (magic numbers).
    read_metadata : callable (Path) -> dict
        The metadata dict without decoding the words (cheap on big files).
    read_bytes, write_bytes : callable or None
        Whole-file forms for ``-`` (stdin/stdout); None where a format cannot be one stream.
    """

    name: str
    description: str
    read: Callable[[Path], Slicemap]
    write: Callable[[Slicemap, Path], Path]
    probe: Callable[[bytes], bool]
    read_metadata: Callable[[Path], dict[str, Any]]
    read_bytes: Optional[Callable[[bytes, str], Slicemap]] = None
    write_bytes: Optional[Callable[[Slicemap], bytes]] = None

    @property
    def extension(self) -> str:
        return "." + self.name


def tool_version() -> str:
    """The version string written into files."""
    try:
        package = importlib.import_module("slicemap_cli")
    except Exception:  # noqa: BLE001 - a broken package import must not stop a write
        return "0.1.0"
    return str(getattr(package, "__version__", "0.1.0"))


def dumps(value: Any, *, spaced: bool = False) -> str:
    """Deterministic one-line ASCII JSON (same value -> same bytes); raises TypeError/ValueError."""
    separators = (", ", ": ") if spaced else (",", ":")
    return json.dumps(value, separators=separators, ensure_ascii=True, allow_nan=False, default=json_default)


def metadata_of(slicemap: Slicemap, where: str) -> dict[str, Any]:
    """The metadata dict of a slicemap, in sidecar key order (see docs/FORMAT.md)."""
    meta = dict(slicemap.meta)
    provenance = {key: meta.pop(key, None) for key in PROVENANCE_KEYS}
    for key, value in provenance.items():
        if value is not None and not isinstance(value, str):
            provenance[key] = os.fspath(value) if isinstance(value, os.PathLike) else str(value)
    try:
        # Round-trip through JSON now so that a value that cannot be stored fails before any
        # byte is written, and so that every format stores the same plain values.
        rest = json.loads(dumps(meta))
    except (TypeError, ValueError) as exc:
        raise fail(where, f"slicemap meta cannot be stored as JSON ({exc})") from None
    grid = slicemap.grid.to_metadata()
    md: dict[str, Any] = {
        "format": "slicemap",
        "version": FORMAT_VERSION,
        "width": grid["width"],
        "height": grid["height"],
        "slices": grid["slices"],
        "mode": slicemap.mode,
        "grid_to_world": grid["grid_to_world"],
        # Informational: readers that cannot invert a 4x4 matrix (or want no rounding of their
        # own) map world points with this; ours recomputes it from grid_to_world.
        "world_to_grid": [[float(x) for x in row] for row in slicemap.grid.world_to_grid],
        "view": grid["view"],
        "slice_mapping": grid["slice_mapping"],
    }
    if slicemap.grid.is_fitted:
        # Only for fitted grids, so regular files stay exactly as they were.
        md["column_range"] = range_descriptor(slicemap.grid)
    return md | {
        "source": provenance["source"],
        "source_sha256": provenance["source_sha256"],
        "tool_version": tool_version(),
        "meta": rest,
    }


def range_descriptor(grid: Grid) -> dict[str, Any]:
    """What the metadata says about a fitted grid's column ranges (the sidecar adds "data")."""
    return {"dtype": RANGE_DTYPE, "shape": [2, grid.height, grid.width], "order": RANGE_ORDER}


def check_metadata(md: dict[str, Any], where: str) -> Grid:
    """Validate a metadata dict read from a file; return its grid (for a fitted grid, the
    base grid: the format reads the column ranges and calls ``fitted_grid``).

    Raises ``FormatError`` naming ``where`` on an unknown version or slice mapping, a missing
    or malformed field, or an impossible grid. Allocates nothing in proportion to the grid.
    """
    version = md.get("version")
    if version != FORMAT_VERSION:
        raise fail(where, f"unsupported slicemap version {version!r} (this reader knows {FORMAT_VERSION})")
    mapping = md.get("slice_mapping", "linear")
    if mapping not in SLICE_MAPPINGS:
        raise fail(where, f"unsupported slice mapping {mapping!r} (known: {', '.join(SLICE_MAPPINGS)})")
    for key in ("width", "height", "slices"):
        value = md.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail(where, f"metadata field {key!r} must be an integer, got {value!r}")
    if md["slices"] % WORD_BITS:
        raise fail(where, f"slices must be a multiple of {WORD_BITS}, got {md['slices']}")
    if not isinstance(md.get("mode"), str):
        raise fail(where, f"metadata field 'mode' must be a string, got {md.get('mode')!r}")
    if not isinstance(md.get("view", {}), dict):
        raise fail(where, "metadata field 'view' must be a JSON object")
    if not isinstance(md.get("meta", {}), dict):
        raise fail(where, "metadata field 'meta' must be a JSON object")
    for key in PROVENANCE_KEYS:
        if md.get(key) is not None and not isinstance(md[key], str):
            raise fail(where, f"metadata field {key!r} must be a string or null")
    if md.get("grid_to_world") is None:
        raise fail(where, "metadata field 'grid_to_world' is missing")
    try:
        matrix = np.array(md["grid_to_world"], dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(where, "metadata field 'grid_to_world' must be 4 rows of 4 numbers") from None
    if matrix.shape != (4, 4):
        raise fail(where, f"metadata field 'grid_to_world' must be 4 rows of 4 numbers, got shape {matrix.shape}")
    fitted = check_range_descriptor(md, where)
    try:
        # A fitted grid's ranges are binary data the format reads next (``fitted_grid``):
        # this is its base grid.
        return Grid.from_metadata({k: v for k, v in md.items() if k != "fitted"} if fitted else md)
    except GridError as exc:
        raise fail(where, f"bad grid ({exc})") from None


def check_range_descriptor(md: dict[str, Any], where: str) -> bool:
    """True when the metadata describes a fitted grid; checks its ``column_range`` entry.

    The entry is ``{"data": ..., "dtype": "<f4", "shape": [2, H, W], "order": "near, far"}``
    (the sidecar's; the EXR reader makes one with ``"channels"`` instead of ``"data"``).
    """
    desc = md.get("column_range")
    if desc is None:
        return False
    if not isinstance(desc, dict):
        raise fail(where, "metadata field 'column_range' must be a JSON object")
    want = [2, md["height"], md["width"]]
    if desc.get("shape") != want:
        raise fail(where, f"column_range shape {desc.get('shape')!r} does not match the grid: [2, height, width] = {want}")
    if desc.get("dtype") != RANGE_DTYPE:
        raise fail(where, f"column_range dtype {desc.get('dtype')!r} is not {RANGE_DTYPE!r} (little-endian float32)")
    if desc.get("order") != RANGE_ORDER:
        raise fail(where, f"column_range order {desc.get('order')!r} is not {RANGE_ORDER!r}")
    return True


def fitted_grid(grid: Grid, column_range: np.ndarray, where: str) -> Grid:
    """``grid`` with the column ranges read from a file, refused in one line when inconsistent
    (infinite values, one NaN of a pair, near >= far)."""
    try:
        return grid.fitted(np.ascontiguousarray(column_range, dtype=np.float32))
    except GridError as exc:
        raise fail(where, f"bad fitted grid ({exc})") from None


def slicemap_of(md: dict[str, Any], grid: Grid, words: np.ndarray, where: str) -> Slicemap:
    """Assemble a ``Slicemap`` from validated metadata and its (D/32, H, W) uint32 words."""
    meta = dict(md.get("meta") or {})
    for key in PROVENANCE_KEYS:
        if md.get(key) is not None:
            meta[key] = md[key]
    try:
        return Slicemap(np.ascontiguousarray(words, dtype=np.uint32), grid, md["mode"], meta)
    except FormatError as exc:
        raise fail(where, str(exc)) from None


def expected_shape(md: dict[str, Any]) -> tuple[int, int, int]:
    """(D/32, H, W) of the words a metadata dict describes."""
    return (md["slices"] // WORD_BITS, md["height"], md["width"])
