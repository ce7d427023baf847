"""``.npy``: the words as a numpy array file, plus a JSON sidecar (``out.npy.json``).

The array is uint32 little-endian ('<u4'), C order, shape (D/32, H, W): ``numpy.load`` gives
``words`` directly. The grid, mode and provenance are in the sidecar (see ``sidecar.py``).
"""
from __future__ import annotations

import io
from pathlib import Path
from tokenize import TokenError
from typing import Any, BinaryIO

import numpy as np
from numpy.lib import format as npformat

from ..grid import Grid
from ..io.registry import fail
from .base import expected_shape
from .sidecar import file_size, sidecar_format

MAGIC = b"\x93NUMPY"


def probe(head: bytes) -> bool:
    """True for bytes that start like a .npy file."""
    return head.startswith(MAGIC)


def header_bytes(shape: tuple[int, int, int]) -> bytes:
    """The format 1.0 header ``write`` (``numpy.save``) puts before words of ``shape``: the
    data of a file written in place (``voxelize.stream``) starts after it."""
    buffer = io.BytesIO()
    npformat.write_array_header_1_0(buffer, {"descr": "<u4", "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def _read_words(path: Path, md: dict[str, Any], grid: Grid) -> np.ndarray:
    size = file_size(path)
    want = expected_shape(md)
    try:
        with open(path, "rb") as fp:
            try:
                version = npformat.read_magic(fp)
            except ValueError:
                raise fail(path, "not a .npy file (bad magic bytes)") from None
            try:
                if version == (1, 0):
                    shape, fortran, dtype = npformat.read_array_header_1_0(fp)
                elif version == (2, 0):
                    shape, fortran, dtype = npformat.read_array_header_2_0(fp)
                else:
                    raise fail(path, f"unsupported .npy version {version[0]}.{version[1]} (known: 1.0, 2.0)")
            except (ValueError, SyntaxError, TokenError, RecursionError, MemoryError) as exc:
                # numpy parses the header dict with tokenize and ast: a damaged one raises any of these
                raise fail(path, f"malformed .npy header ({type(exc).__name__}: {exc})") from None
            offset = fp.tell()
            # Everything below is decided from the header and the file size alone, so a small
            # file that claims a huge array is refused before anything is allocated.
            if dtype != np.dtype("<u4"):
                raise fail(path, f"array dtype is {dtype.str}, a slicemap needs little-endian uint32 '<u4'")
            if fortran:
                raise fail(path, "array is in Fortran order, a slicemap needs C order")
            if tuple(shape) != want:
                raise fail(path, f"array shape {tuple(shape)} does not match the sidecar: (slices/32, height, width) = {want}")
            need = int(np.prod(want, dtype=np.int64)) * 4
            have = size - offset
            if have < need:
                raise fail(path, f"truncated: {have} bytes of data, the header needs {need}")
            if have > need:
                raise fail(path, f"{have - need} unexpected bytes after the array data")
            words = np.fromfile(fp, dtype="<u4", count=need // 4)
    except OSError as exc:
        raise fail(path, f"cannot read ({exc.strerror or exc})") from None
    if words.size != need // 4:  # the file shrank under us
        raise fail(path, f"truncated: read {words.size * 4} bytes of data, the header needs {need}")
    return words.reshape(want).astype(np.uint32, copy=False)


def _write_words(fp: BinaryIO, words: np.ndarray) -> None:
    npformat.write_array(fp, words, version=(1, 0), allow_pickle=False)  # format 1.0


formats = {
    "npy": sidecar_format("npy", "numpy .npy of uint32 words (D/32, H, W) plus a .json sidecar",
                          probe, _read_words, _write_words),
}
