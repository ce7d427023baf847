"""The Slicemap value type: bit-packed voxel columns plus the grid they live on.

``words`` is a uint32 array of shape (D/32, H, W): bit b (least significant first) of
``words[q, j, i]`` is voxel (i, j, 32*q + b). Every command reads and writes this one type.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .attribute_names import ATTRIBUTE_NAMES, parse_attributes  # noqa: F401 - re-exported
from .errors import FormatError
from .grid import WORD_BITS, Grid

MODES = ("surface", "solid", "conservative")

#: popcount of every byte value, for counting set voxels without unpacking.
_BYTE_POPCOUNT = np.array([bin(b).count("1") for b in range(256)], dtype=np.uint8)


def popcount(words: np.ndarray) -> np.ndarray:
    """Per-word bit counts of a uint32 array (same shape, uint8)."""
    if hasattr(np, "bitwise_count"):  # numpy >= 2: one pass, no (..., 4) byte temporary
        return np.bitwise_count(np.asarray(words, dtype=np.uint32)).astype(np.uint8, copy=False)
    as_bytes = np.ascontiguousarray(words, dtype=np.uint32).view(np.uint8)
    counts = _BYTE_POPCOUNT[as_bytes].reshape(*np.shape(words), 4)
    return counts.sum(axis=-1, dtype=np.uint8)


@dataclass(eq=False)
class Slicemap:
    """Voxels as bits, with their grid.

    Attributes
    ----------
    words : (D/32, H, W) uint32
        The bits; see the module docstring for the layout.
    grid : Grid
        Dimensions and placement.
    mode : str
        How the voxels were made: 'surface', 'solid' or 'conservative'.
    meta : dict
        Provenance carried through files: ``source`` (file name), ``source_sha256``,
        ``objects`` (names voxelized), anything a command adds.
    attributes : VoxelAttributes or None
        Colour / material / normal per set voxel (``voxelize --attributes``); None for bits only.
    """

    words: np.ndarray
    grid: Grid
    mode: str = "surface"
    meta: dict[str, Any] = field(default_factory=dict)
    attributes: "VoxelAttributes | None" = None

    def __post_init__(self) -> None:
        expected = (self.grid.words, self.grid.height, self.grid.width)
        if self.words.dtype != np.uint32 or self.words.shape != expected:
            raise FormatError(
                f"slicemap words must be uint32 of shape {expected}, "
                f"got {self.words.dtype} {self.words.shape}"
            )
        if self.mode not in MODES:
            raise FormatError(f"unknown slicemap mode {self.mode!r} (known: {', '.join(MODES)})")
        if self.attributes is not None and self.attributes.count != self.count():
            raise FormatError(f"slicemap attributes hold {self.attributes.count} records for {self.count()} set voxels")

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def empty(cls, grid: Grid, mode: str = "surface", meta: dict[str, Any] | None = None) -> "Slicemap":
        """All voxels clear."""
        return cls(np.zeros((grid.words, grid.height, grid.width), np.uint32), grid, mode, dict(meta or {}))

    @classmethod
    def from_dense(
        cls, dense: np.ndarray, grid: Grid, mode: str = "surface", meta: dict[str, Any] | None = None
    ) -> "Slicemap":
        """Pack a bool array of shape (D, H, W) (``to_dense`` order)."""
        dense = np.asarray(dense, dtype=bool)
        if dense.shape != grid.shape:
            raise FormatError(f"dense voxels have shape {dense.shape}, grid needs {grid.shape}")
        d, h, w = dense.shape
        # (D, H, W) -> (D/32, 32, H, W); pack the 32 slices of each word little-endian.
        bits = dense.reshape(d // WORD_BITS, WORD_BITS, h, w).transpose(0, 2, 3, 1)
        packed = np.packbits(bits, axis=-1, bitorder="little")  # (D/32, H, W, 4) uint8
        words = np.ascontiguousarray(packed).view("<u4")[..., 0].astype(np.uint32)
        return cls(np.ascontiguousarray(words), grid, mode, dict(meta or {}))

    # -- queries ---------------------------------------------------------------------------

    def to_dense(self) -> np.ndarray:
        """bool array of shape (D, H, W): ``dense[k, j, i]`` is voxel (i, j, k)."""
        q, h, w = self.words.shape
        as_bytes = np.ascontiguousarray(self.words.astype("<u4")).view(np.uint8).reshape(q, h, w, 4)
        bits = np.unpackbits(as_bytes, axis=-1, bitorder="little")  # (Q, H, W, 32)
        return np.ascontiguousarray(bits.transpose(0, 3, 1, 2).reshape(q * WORD_BITS, h, w).astype(bool))

    def count(self) -> int:
        """Number of set voxels."""
        return int(popcount(self.words).sum(dtype=np.int64))

    def column_counts(self) -> np.ndarray:
        """(H, W) int64: set voxels per column."""
        return popcount(self.words).sum(axis=0, dtype=np.int64)

    def occupied(self, ijk: np.ndarray) -> np.ndarray:
        """Look up voxels (N, 3) int (i, j, k) -> (N,) bool. Out-of-grid indices are False."""
        ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        i, j, k = ijk.T
        ok = (i >= 0) & (i < self.grid.width) & (j >= 0) & (j < self.grid.height) & (k >= 0) & (k < self.grid.depth)
        out = np.zeros(len(ijk), dtype=bool)
        sel = np.nonzero(ok)[0]
        word = self.words[k[sel] // WORD_BITS, j[sel], i[sel]]
        out[sel] = ((word >> (k[sel] % WORD_BITS).astype(np.uint32)) & 1).astype(bool)
        return out

    def occupied_at(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> (N,) bool: is the voxel containing each point set."""
        ijk, inside = self.grid.voxel_of(points)
        return self.occupied(ijk) & inside

    @property
    def nbytes(self) -> int:
        """Size of the bits in memory."""
        return int(self.words.nbytes)

    def equals(self, other: "Slicemap") -> bool:
        """Same grid and identical bits."""
        return self.grid.same_as(other.grid) and np.array_equal(self.words, other.words)

    # -- files -----------------------------------------------------------------------------

    @classmethod
    def read(cls, path: str | Path, format: str | None = None) -> "Slicemap":
        """Read any slicemap file the format registry knows (.exr, .npy, .u32)."""
        from . import formats

        return formats.read(path, format=format)

    def write(self, path: str | Path, format: str | None = None) -> Path:
        """Write atomically (temporary file in the target folder, then rename)."""
        from . import formats

        return formats.write(self, path, format=format)


#: ``VoxelAttributes.material`` of a voxel that no surface sample reached (a solid's interior).
NO_MATERIAL = 0xFFFFFFFF


@dataclass(eq=False)
class VoxelAttributes:
    """What the surface looked like in each set voxel: one record per set voxel, in voxel order
    (rows j, then columns i, then slices k ascending; see docs/FORMAT.md, "Attributes").

    Attributes
    ----------
    coverage : (N,) uint32
        Surface samples (covered pixel centres) averaged into the record; 0: none reached it.
    color : (N, 4) uint8 or None
        sRGB R, G, B and linear alpha, 8 bits each (the mean was taken in linear light).
    normal : (N, 3) float32 or None
        Mean geometric unit normal (world space); 0 where coverage is 0.
    material : (N,) uint32 or None
        Index into ``materials`` of the most frequent material, ties to the lower index;
        ``NO_MATERIAL`` where coverage is 0.
    materials : list of str
        Material names by index (the voxel's label).
    """

    coverage: np.ndarray
    color: np.ndarray | None = None
    normal: np.ndarray | None = None
    material: np.ndarray | None = None
    materials: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        return int(len(self.coverage))

    @property
    def names(self) -> tuple[str, ...]:
        """The attributes present, in ``ATTRIBUTE_NAMES`` order."""
        return tuple(n for n in ATTRIBUTE_NAMES if getattr(self, n) is not None)


def column_offsets(words: np.ndarray) -> np.ndarray:
    """(H, W) int64: the set voxels of all columns before (j, i) in row-major order (the first
    record of column (j, i)); with ``offsets[-1, -1] + count(column)`` the total."""
    counts = popcount(words).sum(axis=0, dtype=np.int64)
    return (np.cumsum(counts.ravel()) - counts.ravel()).reshape(counts.shape)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 decoding of values in [0, 1] (glTF's transfer function)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> 8-bit sRGB (rounded to nearest)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def record_index(words: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """(N,) int64 record of each voxel (i, j, k) of ``ijk`` (N, 3), which must be set."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    i, j, k = ijk[:, 0], ijk[:, 1], ijk[:, 2]
    columns = np.asarray(words)[:, j, i].T.astype(np.uint64)  # (N, Q)
    q = k >> 5
    below = np.where(np.arange(columns.shape[1])[None, :] < q[:, None], columns, 0)
    partial = columns[np.arange(len(ijk)), q] & ((np.uint64(1) << (k & 31).astype(np.uint64)) - np.uint64(1))
    counts = popcount(below.astype(np.uint32)).sum(axis=1, dtype=np.int64) + popcount(partial.astype(np.uint32))
    return column_offsets(words)[j, i] + counts


def record_voxels(words: np.ndarray) -> np.ndarray:
    """(N, 3) int64 (i, j, k) of every set voxel, in record order (j, then i, then k)."""
    q, h, w = words.shape
    as_bytes = np.ascontiguousarray(words.astype("<u4")).view(np.uint8).reshape(q, h, w, 4)
    bits = np.unpackbits(as_bytes, axis=-1, bitorder="little")  # (Q, H, W, 32)
    j, i, qq, b = np.nonzero(bits.transpose(1, 2, 0, 3))
    return np.stack([i, j, qq * WORD_BITS + b], axis=1).astype(np.int64)
