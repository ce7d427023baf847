"""The JSON sidecar that carries the grid of the array formats (.npy, .u32).

``out.npy`` is described by ``out.npy.json`` (the data file's full name plus ``.json``). A
fitted grid's column ranges go to ``out.npy.range``: bare little-endian float32, (2, H, W) C
order, near plane then far plane, rows not flipped. All are written through temporary files
and renamed, data first, then the ranges, then the JSON.

``sidecar_format`` makes the ``Format`` of such a pair: the format module gives only how its
data file holds the words (a reader and a writer of the bytes); reading, checking and writing
the sidecar and the ranges around them is the same for every array format and lives here.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, BinaryIO, Callable

import numpy as np

from ..grid import Grid
from ..io.atomic import replace_atomically
from ..io.registry import fail, read_failure
from ..slicemap import Slicemap
from .base import (
    LAYOUT,
    RANGE_DTYPE,
    Format,
    check_metadata,
    dumps,
    expected_shape,
    fitted_grid,
    metadata_of,
    slicemap_of,
)

#: Reads the words of a data file once its metadata is known: (path, metadata, grid) -> words.
WordReader = Callable[[Path, dict[str, Any], Grid], np.ndarray]

#: Writes the whole data file: (open file, (D/32, H, W) little-endian uint32 C-order words).
WordWriter = Callable[[BinaryIO, np.ndarray], None]


def sidecar_path(path: Path) -> Path:
    """``out.npy`` -> ``out.npy.json``."""
    return path.with_name(path.name + ".json")


def range_path(path: Path) -> Path:
    """``out.npy`` -> ``out.npy.range`` (a fitted grid's column ranges)."""
    return path.with_name(path.name + ".range")


def sidecar_json(slicemap: Slicemap, data_path: Path) -> bytes:
    """The sidecar's bytes: indented, key order fixed, newline at the end (deterministic)."""
    md = metadata_of(slicemap, str(data_path))
    if "column_range" in md:
        md["column_range"] = {"data": range_path(data_path).name, **md["column_range"]}
    if slicemap.attributes is not None:  # voxelize --attributes: the records beside the data
        from .attrs import attrs_path, descriptor

        md["attributes"] = descriptor(slicemap, attrs_path(data_path).name)
    md["data"] = data_path.name
    md["layout"] = LAYOUT
    # One top-level field per line, each value compact, so the matrix reads as four rows.
    lines = [f"  {dumps(key)}: {dumps(value, spaced=True)}" for key, value in md.items()]
    return ("{\n" + ",\n".join(lines) + "\n}\n").encode("ascii")


def _foreign_npy_hint(path: Path) -> str:
    """For a .npy without a sidecar whose array is not our uint32 words: say it looks like a
    dense voxel array and how to read one (issue 15: the two kinds of .npy are told apart)."""
    if path.suffix.lower() != ".npy":
        return ""
    try:
        from numpy.lib import format as npformat

        with open(path, "rb") as fp:
            version = npformat.read_magic(fp)
            header = npformat.read_array_header_1_0 if version == (1, 0) else npformat.read_array_header_2_0
            _shape, _fortran, dtype = header(fp)  # the header only, not the data
    except Exception:  # noqa: BLE001 - only a hint; the missing sidecar is the error
        return ""
    if dtype == np.uint32:
        return ""
    return f"; it holds a {dtype} array, not uint32 words: for a dense voxel array, convert --from dense"


def read_sidecar(path: Path) -> dict[str, Any]:
    """Parse and check the sidecar of data file ``path``; return its metadata dict.

    Raises ``FormatError`` naming the file when the sidecar is missing, is not JSON, is not a
    slicemap sidecar, or has an unknown version or bad fields.
    """
    side = sidecar_path(path)
    try:
        text = side.read_bytes()
    except FileNotFoundError:
        raise fail(path, f"sidecar {side.name} is missing (the grid and mode live there; keep it beside the data)"
                         + _foreign_npy_hint(path)) from None
    except OSError as exc:
        raise fail(side, f"cannot read sidecar ({exc.strerror or exc})") from None
    try:
        md = json.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise fail(side, "sidecar is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise fail(side, f"sidecar is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    if not isinstance(md, dict):
        raise fail(side, "sidecar must hold a JSON object")
    if md.get("format") != "slicemap":
        raise fail(side, f"not a slicemap sidecar (format is {md.get('format')!r}, expected 'slicemap')")
    return md


def read_with_sidecar(path: Path, read_words: WordReader) -> Slicemap:
    """Read sidecar, check it, then let ``read_words`` load the data; assemble the slicemap."""
    file_size(path)  # a missing data file is the first thing to report, before its sidecar
    md = read_sidecar(path)
    grid = check_metadata(md, str(sidecar_path(path)))
    if "column_range" in md:
        check_range_file(path, md)  # cheap size check before the words are read
    words = read_words(path, md, grid)
    if words.shape != expected_shape(md):  # a reader bug, not a user error; keep the check cheap
        raise fail(path, f"decoded words have shape {words.shape}, metadata says {expected_shape(md)}")
    if "column_range" in md:
        grid = read_range(path, md, grid)
    slicemap = slicemap_of(md, grid, words, str(path))
    if "attributes" in md:
        from .attrs import decode_file

        slicemap.attributes = decode_file(path, md["attributes"], slicemap.words, str(sidecar_path(path)))
    return slicemap


def metadata_with_sidecar(path: Path) -> dict[str, Any]:
    """The sidecar's metadata dict, validated, without touching the data file's words."""
    file_size(path)
    md = read_sidecar(path)
    check_metadata(md, str(sidecar_path(path)))
    if "column_range" in md:
        check_range_file(path, md)
    return md


def check_range_file(path: Path, md: dict[str, Any]) -> int:
    """Bytes the range file of data file ``path`` must have; refuses a missing or wrong-size one."""
    side = range_path(path)
    need = 2 * md["height"] * md["width"] * 4
    if os.path.isdir(side):
        raise fail(side, "is a folder, not a column range file")
    try:
        size = os.stat(side).st_size
    except FileNotFoundError:
        raise fail(path, f"column range file {side.name} is missing (the sidecar says the grid is fitted; keep it beside the data)") from None
    except OSError as exc:
        raise fail(side, f"cannot read ({exc.strerror or exc})") from None
    if size != need:
        raise fail(side, f"{size} bytes, the sidecar's 2 x {md['height']} x {md['width']} float32 column ranges need {need}")
    return need


def read_range(path: Path, md: dict[str, Any], grid: Grid) -> Grid:
    """``grid`` fitted with the column ranges of ``path.range`` (validated)."""
    side = range_path(path)
    need = check_range_file(path, md)
    try:
        values = np.fromfile(side, dtype=RANGE_DTYPE, count=need // 4)
    except OSError as exc:
        raise fail(side, f"cannot read ({exc.strerror or exc})") from None
    if values.size != need // 4:
        raise fail(side, f"truncated: read {values.size * 4} bytes, the column ranges need {need}")
    return fitted_grid(grid, values.reshape(2, md["height"], md["width"]).astype(np.float32), str(side))


def write_with_sidecar(slicemap: Slicemap, path: Path, fill_data: Callable[[BinaryIO], None]) -> Path:
    """Write data file ``path`` (through ``fill_data``), a fitted grid's ``path.range`` and the
    sidecar, all atomically (every temporary file complete before the first rename)."""
    payload = sidecar_json(slicemap, path)
    targets: list[tuple[Path, Callable[[BinaryIO], Any]]] = [(path, fill_data)]
    column_range = slicemap.grid.column_range
    if column_range is not None:
        ranges = np.ascontiguousarray(column_range, dtype=RANGE_DTYPE)
        targets.append((range_path(path), lambda fp: fp.write(memoryview(ranges).cast("B"))))
    if slicemap.attributes is not None:
        from .attrs import attrs_path, encode_file

        records = encode_file(slicemap)
        targets.append((attrs_path(path), lambda fp: fp.write(records)))
    targets.append((sidecar_path(path), lambda fp: fp.write(payload)))
    replace_atomically(targets)
    return path


def file_size(path: Path) -> int:
    """Size in bytes, or a ``FormatError`` naming the file when it cannot be opened."""
    if os.path.isdir(path):
        raise fail(path, "is a folder, not a slicemap file")
    try:
        return os.stat(path).st_size
    except OSError as exc:
        raise read_failure(path, exc) from None


def sidecar_format(name: str, description: str, probe: Callable[[bytes], bool],
                   read_words: WordReader, write_words: WordWriter) -> Format:
    """The ``Format`` of a data file ``name`` described by a sidecar: ``read`` checks the sidecar
    (and a fitted grid's ``.range``) and then calls ``read_words``; ``write`` writes the data
    through ``write_words``, the ranges and the sidecar, all atomically. No stream form: the
    grid lives in a second file."""

    def read(path: Path) -> Slicemap:
        return read_with_sidecar(Path(path), read_words)

    def read_metadata(path: Path) -> dict[str, Any]:
        return metadata_with_sidecar(Path(path))

    def write(slicemap: Slicemap, path: Path) -> Path:
        words = np.ascontiguousarray(slicemap.words, dtype="<u4")
        return write_with_sidecar(slicemap, Path(path), lambda fp: write_words(fp, words))

    return Format(name=name, description=description, read=read, write=write, probe=probe,
                  read_metadata=read_metadata)
