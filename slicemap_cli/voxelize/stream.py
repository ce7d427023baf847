"""Grids bigger than memory: voxelize in row bands and stream each band to the output file.

A *band* is grid rows v0..v1-1 with every column's full depth. It is voxelized on a sub-grid
whose ``grid_to_world`` is the parent's translated by v0 rows, so the band's words are the
parent's words ``[:, v0:v1, :]``; ``prepare.grid_triangles`` clips the scene to the band's
rows. Each finished band goes straight to the file, so peak memory is one band's words plus
a bounded working set (the scene arrays, one render tile, one EXR chunk group), whatever the
grid's size:

- ``.npy`` / ``.u32``: positional writes into a preallocated temporary file (word plane q of a
  band is one contiguous run of the (D/32, H, W) array; .npy after ``formats.npy.header_bytes``),
  then the sidecar, then both renamed.
  Plain ``pwrite`` rather than ``numpy.memmap``: a mapping keeps every page written through it
  in the process's resident set, so an 8 GiB map shows up as 8 GiB of RSS.
- ``.exr``: a scanline writer of our own: the header ``formats.exr_stream.header_bytes`` gives (the
  attributes, channel list and order OpenEXR writes), a placeholder offset table, the ZIP
  chunks (16 scanlines each) as they come, then the table filled in by seeking back. Image row
  r is grid row H-1-r, so bands run from the top grid row down. Each chunk's compressed bytes
  come from the OpenEXR library itself (``exr_stream.zip_chunks``: the rows of a few chunks at a time
  written as a small image, its chunks lifted out), so the file is byte-identical to what
  ``formats.write`` makes of the same words.

Fitted grids (``fit_grid``: a (near, far) range per column, computed up front for the
whole grid; a small (2, H, W) float32 array) stream the same way: each band is voxelized on
its rows' ranges, an .exr carries the ranges' rows in the FLOAT channels ``near`` and ``far``
of the band's own chunks, and .npy / .u32 get the ``.range`` file (written whole when the data
is complete, before the sidecar). The files are byte-identical to ``formats.write``'s.

Nothing is left behind on failure or interrupt: the temporary files live in the target folder
(``.<name>.<random>.tmp``) and are removed in a ``finally`` block, KeyboardInterrupt included.

numpy and the format modules only; no click, no printing.
"""
from __future__ import annotations

import logging
import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import gl
from ..errors import FormatError, GridError
from ..formats import exr, exr_stream, format_for, npy
from ..io.atomic import TempFile, check_target, new_temp
from ..io.registry import STDIO, fail
from ..formats.base import RANGE_DTYPE
from ..formats.sidecar import range_path, sidecar_json, sidecar_path
from ..grid import Grid
from ..scene import Scene
from ..slicemap import Slicemap, popcount
from ..timings import Progress, Timings
from .api import check_request, voxelize
from .gl_voxelizer import GLVoxelizer
from .prepare import CLIP_MARGIN, available_memory, grid_triangles

log = logging.getLogger(__name__)

#: Default memory for one band's words.
DEFAULT_BAND_BYTES = 512 * 2**20

#: ``slicemap voxelize`` streams by itself when the grid's bits exceed this: one default band.
#: Beyond it streaming only saves memory (the in-memory path holds the words, and the EXR
#: writer a flipped copy of them); the files are the same.
STREAM_THRESHOLD = 512 * 2**20

#: Formats a band can be streamed to.
STREAM_FORMATS = ("exr", "npy", "u32")

#: Scanlines per ZIP chunk (OpenEXR's constant for ZIP compression).
EXR_CHUNK_ROWS = exr_stream.ZIP_CHUNK_ROWS

#: Rows handed to OpenEXR in one go when compressing chunks: at most this many bytes of words.
EXR_GROUP_BYTES = 64 * 2**20

#: Working memory beyond the band itself: scene arrays, a render tile, an EXR chunk group.
WORKING_BYTES = 256 * 2**20


def grid_bytes(grid: Grid) -> int:
    """Bytes of the grid's words (W * H * D / 8)."""
    return grid.words * grid.height * grid.width * 4


def should_stream(grid: Grid, threshold: int | None = None) -> bool:
    """True when the grid's bits exceed ``threshold`` bytes (default ``STREAM_THRESHOLD``)."""
    return grid_bytes(grid) > (STREAM_THRESHOLD if threshold is None else threshold)


def band_rows(grid: Grid, band_bytes: int = DEFAULT_BAND_BYTES, multiple: int = EXR_CHUNK_ROWS) -> int:
    """Rows per band: as many as fit ``band_bytes``, a multiple of ``multiple``, at least one multiple.

    ``multiple`` is 16 for EXR (bands must end on chunk boundaries), 1 for the array formats.
    """
    row = grid.words * grid.width * 4
    rows = max(1, int(band_bytes) // row) // multiple * multiple
    rows = max(multiple, rows)
    return min(rows, -(-grid.height // multiple) * multiple)


def plan_bands(grid: Grid, rows: int) -> list[tuple[int, int]]:
    """Row ranges (v0, v1) covering the grid, top row (v = H) first.

    Counted from the top so that every band but the last starts on a multiple of ``rows``
    image rows (image row r is grid row H-1-r): EXR chunks never straddle two bands.
    """
    height = grid.height
    bands = []
    top = height
    while top > 0:
        bottom = max(0, top - rows)
        bands.append((bottom, top))
        top = bottom
    return bands


def band_grid(grid: Grid, v0: int, v1: int) -> Grid:
    """The sub-grid of rows v0..v1-1: ``grid_to_world`` translated by v0 rows.

    Works for perspective grids too: the translation acts on homogeneous grid coordinates.
    """
    if not 0 <= v0 < v1 <= grid.height:
        raise GridError(f"band rows {v0}..{v1} are outside the grid's 0..{grid.height}")
    # grid_to_world @ translate(0, v0, 0), written out: the same bits on every machine. A
    # fitted grid's ranges are in base slice coordinates, which the translation leaves alone.
    matrix = np.array(grid.grid_to_world, dtype=np.float64)
    matrix[:, 3] = matrix[:, 3] + float(v0) * matrix[:, 1]
    ranges = None if grid.column_range is None else np.array(grid.column_range[:, v0:v1])
    return Grid(grid.width, v1 - v0, grid.depth, matrix, dict(grid.view), grid.slice_mapping, ranges)


def output_bytes(grid: Grid, fmt: str) -> int:
    """File size of the words: exact for .npy (header included) and .u32, an upper bound for
    .exr (ZIP chunks are stored raw when they do not shrink)."""
    data = grid_bytes(grid)
    if grid.column_range is not None:  # the .range file, or the EXR's near/far channels
        data += 8 * grid.width * grid.height
    if fmt == "npy":
        return data + _npy_header_length(grid)
    if fmt == "exr":
        return data + 8 * (-(-grid.height // EXR_CHUNK_ROWS)) * 2 + 64 * 1024
    return data


def can_stream(grid: Grid) -> bool:
    """True: every grid streams, fitted ones included (kept for callers that ask)."""
    return True


def _stream_format(path: str | os.PathLike[str], format: str | None) -> str:
    if os.fspath(path) == STDIO:
        raise fail("<stdout>", "a streamed slicemap needs a file, not '-' (the file is written in place, band by band)")
    fmt = format_for(path, format, writing=True).name
    if fmt not in STREAM_FORMATS:
        raise fail(path, f"cannot stream to .{fmt} (streams: {', '.join('.' + f for f in STREAM_FORMATS)})")
    return fmt


def check_stream(
    grid: Grid,
    path: str | os.PathLike[str],
    format: str | None = None,
    band_bytes: int = DEFAULT_BAND_BYTES,
    scene_bytes: int = 0,
    assume_compression: bool = False,
) -> int:
    """Refuse, with the numbers, a streamed run that cannot fit; return the rows per band.

    The output is on disk, not in memory: memory must hold one band plus ``scene_bytes`` and a
    working set; the target's folder must have room for the file (.npy/.u32: its exact size;
    .exr: its uncompressed size, or with ``assume_compression`` only a warning, since ZIP
    usually shrinks voxel words many times).

    Raises
    ------
    GridError
        One band does not fit in memory.
    FormatError
        The target cannot be written (missing folder) or the disk is too small.
    """
    fmt = _stream_format(path, format)
    target = Path(path)
    check_target(target)
    rows = band_rows(grid, band_bytes, EXR_CHUNK_ROWS if fmt == "exr" else 1)
    row = grid.words * grid.width * 4
    band = rows * row
    needed = int(band * 1.25) + WORKING_BYTES + int(scene_bytes)
    if fmt == "exr":  # a group of flipped rows for OpenEXR, and its compressed copy
        needed += 2 * min(band, max(EXR_CHUNK_ROWS * row, EXR_GROUP_BYTES))
    available = available_memory()
    if available is not None and needed > available:
        smallest = rows <= (EXR_CHUNK_ROWS if fmt == "exr" else 1)
        raise GridError(
            f"streaming a {grid.width}x{grid.height}x{grid.depth} grid needs {needed / 2**30:.2f} GiB "
            f"for {'even the smallest band' if smallest else 'one band'} of {rows} rows, "
            f"{available / 2**30:.2f} GiB available; use a smaller "
            + ("--resolution" if smallest else "--band-memory or --resolution")
        )
    try:
        free = shutil.disk_usage(target.parent).free
    except OSError as exc:
        raise fail(target, f"cannot check free space ({exc.strerror or exc})") from None
    size = output_bytes(grid, fmt)
    if size > free:
        where = f"{free / 2**30:.1f} GiB available in '{target.parent}'"
        if fmt == "exr" and assume_compression:
            log.warning("%s: takes up to %.1f GiB if its words do not compress, %s", target, size / 2**30, where)
        else:
            kind = "uncompressed " if fmt == "exr" else ""
            hint = " (ZIP usually shrinks it: pass --stream to try anyway)" if fmt == "exr" else ""
            raise fail(target, f"a {grid.width}x{grid.height}x{grid.depth} grid needs {size / 2**30:.1f} GiB "
                               f"{kind}on disk, {where}{hint}")
    return rows


# -- band writers --------------------------------------------------------------------------------


class BandWriter:
    """Receives a slicemap's words band by band and leaves the finished file under ``path``.

    Use as a context manager: leaving the block normally commits (renames the temporary
    files over the targets); an exception, KeyboardInterrupt included, removes them.

        with open_writer("out.exr", grid, "surface", meta) as writer:
            for v0, v1 in plan_bands(grid, 64):   # EXR: a multiple of 16 rows
                writer.write_band(v0, words)      # (D/32, v1 - v0, W) uint32
    """

    #: Band heights must be a multiple of this (the last band excepted).
    rows_multiple = 1

    def __init__(self, path: Path, grid: Grid, mode: str, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.grid = grid
        # Metadata without words: a zero-strided array of the right dtype and shape passes the
        # Slicemap checks and lets the format modules build their headers and sidecars.
        words = np.broadcast_to(np.zeros((), np.uint32), (grid.words, grid.height, grid.width))
        self.placeholder = Slicemap(words, grid, mode, dict(meta))
        self.temps: list[TempFile] = []
        self.voxels_set = 0
        self.committed = False

    def __enter__(self) -> "BandWriter":
        return self

    def __exit__(self, kind: Any, value: Any, traceback: Any) -> None:
        if kind is None:
            self.commit()
        else:
            self.abort()

    def _check_band(self, v0: int, words: np.ndarray) -> np.ndarray:
        grid = self.grid
        words = np.asarray(words)
        if words.dtype != np.uint32 or words.ndim != 3 or words.shape[0] != grid.words or words.shape[2] != grid.width:
            raise FormatError(f"band words must be uint32 ({grid.words}, rows, {grid.width}), got {words.dtype} {words.shape}")
        if v0 < 0 or v0 + words.shape[1] > grid.height:
            raise FormatError(f"band rows {v0}..{v0 + words.shape[1]} are outside the grid's 0..{grid.height}")
        self.voxels_set += _count(words)
        return np.ascontiguousarray(words, dtype="<u4")

    def write_band(self, v0: int, words: np.ndarray) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError

    def commit(self) -> Path:
        """Complete every temporary file, then rename them over the targets (data first)."""
        if self.committed:
            return self.path
        try:
            self._finish()
            for temp in self.temps:
                temp.commit()
            self.temps.clear()
            self.committed = True
        except OSError as exc:
            raise fail(self.path, f"cannot write ({exc.strerror or exc})") from None
        finally:
            self.abort()
        return self.path

    def abort(self) -> None:
        """Remove every temporary file (idempotent)."""
        for temp in self.temps:
            temp.discard()
        self.temps.clear()


def _count(words: np.ndarray) -> int:
    # one word plane at a time: the per-word counts are never as big as the band
    return sum(int(popcount(words[q]).sum(dtype=np.int64)) for q in range(words.shape[0]))


def _pwrite_all(fd: int, data: memoryview, offset: int) -> None:
    # One write moves at most ~2 GiB on Linux; loop until everything is out.
    data = data.cast("B")
    while len(data):
        written = os.pwrite(fd, data, offset)
        data = data[written:]
        offset += written


def _npy_header(grid: Grid) -> bytes:
    return npy.header_bytes((grid.words, grid.height, grid.width))


def _npy_header_length(grid: Grid) -> int:
    return len(_npy_header(grid))


class ArrayWriter(BandWriter):
    """``.npy`` (format 1.0 header, as ``numpy.save``) or ``.u32`` (no header), plus the sidecar."""

    def __init__(self, path: Path, grid: Grid, mode: str, meta: dict[str, Any], npy: bool) -> None:
        super().__init__(path, grid, mode, meta)
        # The sidecar first: metadata that cannot be stored fails before the data file exists.
        self.sidecar = sidecar_json(self.placeholder, self.path)
        header = _npy_header(grid) if npy else b""
        self.offset = len(header)
        try:
            data = new_temp(self.path, self.temps)
            data.fp.write(header)
            data.fp.flush()
            os.ftruncate(data.fp.fileno(), self.offset + grid_bytes(grid))
        except OSError as exc:
            self.abort()
            raise fail(self.path, f"cannot write ({exc.strerror or exc})") from None
        except BaseException:
            self.abort()
            raise

    def write_band(self, v0: int, words: np.ndarray) -> None:
        """Words (D/32, rows, W) of grid rows v0..v0+rows-1, in any band order."""
        words = self._check_band(v0, words)
        grid = self.grid
        fd = self.temps[0].fp.fileno()
        rows = words.shape[1]
        try:
            for q in range(grid.words):
                offset = self.offset + 4 * (q * grid.height + v0) * grid.width
                _pwrite_all(fd, memoryview(words[q]), offset)
        except OSError as exc:
            raise fail(self.path, f"cannot write band {v0}..{v0 + rows} ({exc.strerror or exc})") from None

    def _finish(self) -> None:
        self.temps[0].finish()
        if self.grid.column_range is not None:  # data, ranges, sidecar: write_with_sidecar's order
            ranges = new_temp(range_path(self.path), self.temps)
            ranges.fp.write(memoryview(np.ascontiguousarray(self.grid.column_range, dtype=RANGE_DTYPE)).cast("B"))
            ranges.finish()
        side = new_temp(sidecar_path(self.path), self.temps)
        side.fp.write(self.sidecar)
        side.finish()


class ExrWriter(BandWriter):
    """A scanline EXR, ZIP compressed, written chunk by chunk; bands from the top row down."""

    rows_multiple = EXR_CHUNK_ROWS

    def __init__(self, path: Path, grid: Grid, mode: str, meta: dict[str, Any]) -> None:
        super().__init__(path, grid, mode, meta)
        exr.openexr_module(str(self.path))  # missing OpenEXR fails here, before any file exists
        self.header = exr_stream.header_bytes(self.placeholder, str(self.path))
        self.count = -(-grid.height // EXR_CHUNK_ROWS)
        self.offsets: list[int] = []
        self.next_row = 0  # next image row expected (image row r is grid row H-1-r)
        try:
            data = new_temp(self.path, self.temps)
            data.fp.write(self.header)
            data.fp.write(bytes(8 * self.count))  # the offset table, filled in by _finish
        except OSError as exc:
            self.abort()
            raise fail(self.path, f"cannot write ({exc.strerror or exc})") from None
        except BaseException:
            self.abort()
            raise

    def write_band(self, v0: int, words: np.ndarray) -> None:
        """Words (D/32, rows, W) of grid rows v0..v0+rows-1; bands must come top first, each
        ending on a 16-row chunk boundary of the image (``plan_bands`` with rows % 16 == 0)."""
        words = self._check_band(v0, words)
        grid = self.grid
        rows = words.shape[1]
        first = grid.height - (v0 + rows)  # image row of the band's top grid row
        if first != self.next_row or (first % EXR_CHUNK_ROWS) or (v0 > 0 and rows % EXR_CHUNK_ROWS):
            raise FormatError(
                f"{self.path}: EXR bands must come from the top row down in multiples of "
                f"{EXR_CHUNK_ROWS} rows (expected image row {self.next_row}, got {first})"
            )
        row_bytes = grid.words * grid.width * 4
        group = max(EXR_CHUNK_ROWS, EXR_GROUP_BYTES // row_bytes // EXR_CHUNK_ROWS * EXR_CHUNK_ROWS)
        fp = self.temps[0].fp
        for start in range(0, rows, group):
            n = min(group, rows - start)
            # image rows first+start .. first+start+n-1 are band rows rows-1-start down to rows-start-n
            lo, hi = rows - start - n, rows - start
            ranges = None
            if grid.column_range is not None:
                ranges = grid.column_range[:, v0 + lo:v0 + hi]
            for y, payload in exr_stream.zip_chunks(words[:, lo:hi], ranges, str(self.path)):
                self.offsets.append(fp.tell())
                fp.write(struct.pack("<ii", first + start + y, len(payload)))
                fp.write(payload)
        self.next_row = first + rows

    def _finish(self) -> None:
        if self.next_row != self.grid.height or len(self.offsets) != self.count:
            raise FormatError(f"{self.path}: only {self.next_row} of {self.grid.height} rows were written")
        fp = self.temps[0].fp
        fp.seek(len(self.header))
        fp.write(struct.pack(f"<{self.count}Q", *self.offsets))
        self.temps[0].finish()


def open_writer(
    path: str | os.PathLike[str], grid: Grid, mode: str, meta: dict[str, Any] | None = None, format: str | None = None
) -> BandWriter:
    """A ``BandWriter`` for ``path`` (.exr, .npy or .u32, from ``format`` or the extension)."""
    fmt = _stream_format(path, format)
    target = Path(path)
    check_target(target)
    if fmt == "exr":
        return ExrWriter(target, grid, mode, dict(meta or {}))
    return ArrayWriter(target, grid, mode, dict(meta or {}), npy=fmt == "npy")


# -- voxelize to a file --------------------------------------------------------------------------


@dataclass
class StreamResult:
    """What a streamed run wrote."""

    path: Path
    voxels_set: int
    bands: int
    band_rows: int


def _face_rows(scene: Scene, grid: Grid) -> tuple[np.ndarray, np.ndarray] | None:
    """(F,) min and max grid row coordinate v of each face, for affine grids (else None)."""
    if not grid.is_affine or len(scene.faces) == 0:
        return None
    m = grid.world_to_grid[1]
    pts = scene.vertices
    v = pts[:, 0] * m[0] + pts[:, 1] * m[1] + pts[:, 2] * m[2] + m[3]
    corners = [v[scene.faces[:, c]] for c in range(3)]
    return np.minimum(np.minimum(corners[0], corners[1]), corners[2]), np.maximum(np.maximum(corners[0], corners[1]), corners[2])


def _band_scene(scene: Scene, rows: tuple[np.ndarray, np.ndarray] | None, v0: int, v1: int) -> Scene:
    """The faces that can reach rows v0..v1 (with the clip margin and some slack); all of them
    for perspective grids. Only ``vertices`` and ``faces`` matter to ``grid_triangles``."""
    if rows is None:
        return scene
    margin = CLIP_MARGIN + 2.0
    keep = np.flatnonzero((rows[1] >= v0 - margin) & (rows[0] <= v1 + margin))
    if len(keep) == len(scene.faces):
        return scene
    return Scene(scene.vertices, scene.faces[keep], scene.face_object[keep], scene.objects, scene.source, scene.sha256)


def voxelize_to_file(
    scene: Scene,
    grid: Grid,
    path: str | os.PathLike[str],
    mode: str = "surface",
    backend: str = "gl",
    format: str | None = None,
    ctx: Any = None,
    timings: Timings | None = None,
    progress: Progress | None = None,
    band_bytes: int = DEFAULT_BAND_BYTES,
    meta: dict[str, Any] | None = None,
    assume_compression: bool = False,
) -> StreamResult:
    """Voxelize ``scene`` into ``grid`` band by band, streaming the words to ``path``.

    Gives the same file as ``formats.write(voxelize(scene, grid, ...), path)`` up to voxels
    that lie on a sampling tie (each band's triangles are moved into its own grid frame, so a
    vertex's float32 position can differ in the last bit), with peak memory of one band.

    Parameters
    ----------
    scene, grid, mode, backend, ctx, timings, progress
        As for ``voxelize``; ``progress(done, total)`` counts thousandths of the run.
    path : str or PathLike
        .exr, .npy or .u32 (or ``format``); the folder must exist. Not '-'.
    band_bytes : int
        Memory for one band's words; rows per band follow (``band_rows``).
    meta : dict, optional
        Extra ``Slicemap.meta`` entries (source, objects and backend are filled in).
    assume_compression : bool
        An .exr whose uncompressed size exceeds the free disk space is tried anyway (see
        ``check_stream``).

    Returns
    -------
    StreamResult
        The path written, voxels set, bands and rows per band.

    Raises
    ------
    GridError, FormatError
        Refused before anything is allocated (``check_stream``), or the write failed; the
        target is then untouched and no temporary file is left.
    """
    check_request(grid, mode, backend)
    scene_bytes = 4 * (scene.vertices.nbytes + scene.faces.nbytes)  # transformed and clipped copies
    rows = check_stream(grid, path, format, band_bytes, scene_bytes, assume_compression)
    timings = timings if timings is not None else Timings()
    full_meta = {
        "source": scene.source.rsplit("/", 1)[-1] if scene.source else "",
        "source_sha256": scene.sha256,
        "objects": scene.object_names(),
        "backend": backend,
    }
    full_meta.update(meta or {})
    bands = plan_bands(grid, rows)
    with timings.timed("transform"):
        face_rows = _face_rows(scene, grid)
    own_ctx = None
    try:
        if backend == "gl" and ctx is None:
            ctx = own_ctx = gl.create_context()
        gl_voxelizer = GLVoxelizer(ctx) if backend == "gl" else None
        with open_writer(path, grid, mode, full_meta, format) as writer:
            for index, (v0, v1) in enumerate(bands):
                sub = band_grid(grid, v0, v1)
                with timings.timed("transform"):
                    sub_scene = _band_scene(scene, face_rows, v0, v1)

                def inner(done: int, total: int, index: int = index) -> None:
                    if progress:
                        progress(int(1000 * (index + done / max(total, 1))), 1000 * len(bands))

                if len(sub_scene.faces) == 0:
                    words = np.zeros((grid.words, v1 - v0, grid.width), np.uint32)
                elif gl_voxelizer is not None:
                    with timings.timed("transform"):
                        vertices, faces = grid_triangles(sub_scene, sub)
                    words = gl_voxelizer.run(vertices, faces, sub, mode, timings, inner)
                    del vertices, faces
                else:
                    words = voxelize(sub_scene, sub, mode=mode, backend="cpu", timings=timings, progress=inner).words
                with timings.timed("write"):
                    writer.write_band(v0, words)
                del words
                if progress:
                    progress(1000 * (index + 1), 1000 * len(bands))
            with timings.timed("write"):
                writer.commit()
    finally:
        if own_ctx is not None:
            gl.release_context(own_ctx)
    return StreamResult(Path(path), writer.voxels_set, len(bands), rows)


def band_plan(grid: Grid, format: str, band_bytes: int = DEFAULT_BAND_BYTES) -> Sequence[tuple[int, int]]:
    """The bands ``voxelize_to_file`` would use for ``format`` ('exr', 'npy', 'u32')."""
    return plan_bands(grid, band_rows(grid, band_bytes, EXR_CHUNK_ROWS if format == "exr" else 1))


__all__ = [
    "DEFAULT_BAND_BYTES", "STREAM_THRESHOLD", "ArrayWriter", "BandWriter", "ExrWriter", "StreamResult",
    "band_grid", "band_plan", "band_rows", "can_stream", "check_stream", "grid_bytes", "open_writer",
    "output_bytes", "plan_bands", "should_stream", "voxelize_to_file",
]
