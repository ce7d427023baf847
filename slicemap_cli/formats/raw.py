"""``.u32``: the words as bare little-endian uint32, plus a JSON sidecar (``out.u32.json``).

No header at all: the file is exactly W*H*D/8 bytes, word ``words[q, j, i]`` at byte offset
4 * ((q * H + j) * W + i). Made for C, GLSL (a buffer upload) and ``numpy.fromfile``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..grid import Grid
from ..io.registry import fail
from .base import expected_shape
from .sidecar import file_size, sidecar_format


def probe(head: bytes) -> bool:
    """Raw words have no magic number: never claimed by content."""
    return False


def _read_words(path: Path, md: dict[str, Any], grid: Grid) -> np.ndarray:
    want = expected_shape(md)
    need = int(np.prod(want, dtype=np.int64)) * 4
    size = file_size(path)
    # Checked before reading so that a small file claiming a huge grid is refused at once.
    if size < need:
        raise fail(path, f"truncated: {size} bytes, the sidecar's {md['width']}x{md['height']}x{md['slices']} grid needs {need}")
    if size > need:
        raise fail(path, f"{size} bytes, more than the {need} the sidecar's {md['width']}x{md['height']}x{md['slices']} grid needs")
    try:
        words = np.fromfile(path, dtype="<u4", count=need // 4)
    except OSError as exc:
        raise fail(path, f"cannot read ({exc.strerror or exc})") from None
    if words.size != need // 4:
        raise fail(path, f"truncated: read {words.size * 4} bytes, the grid needs {need}")
    return words.reshape(want).astype(np.uint32, copy=False)


def _write_words(fp: BinaryIO, words: np.ndarray) -> None:
    fp.write(memoryview(words).cast("B"))


formats = {
    "u32": sidecar_format("u32", "raw little-endian uint32 words (D/32, H, W) plus a .json sidecar",
                          probe, _read_words, _write_words),
}
