"""Mesh checks that loading runs: is an object watertight, how many triangles have zero area.

Both run on every triangle of a scene. Plain numpy: a hash table written with scatter and
gather was slower here than numpy's vectorised sort of one int64 column (random access into a
table of millions of slots), so the watertight test sorts one 64-bit key per vertex and one code
per edge (32 bits for the edges of nearby ids), never the rows themselves.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

#: trimesh rounds positions to this many decimals before merging (trimesh.tol.merge = 1e-8).
MERGE_DIGITS = 8

# odd 64-bit multipliers that mix the three rounded coordinates into one sort key
_MIX = (np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0xD6E8FEB86659FD93))
# the same for 32-bit codes: multiplier, shift, multiplier
_MIX32 = (np.uint32(0x9E3779B1), np.uint32(16), np.uint32(0x85EBCA6B))


#: Rows (vertices or triangles) per block of the checks' arithmetic. Whole-array temporaries
#: of a million-triangle mesh are fresh pages, and a fresh process pays for its first touch of
#: every page (about 1 ms per MB on the 2-core test machine: 3x the arithmetic); a block's few
#: hundred KB are handed back by the allocator to the next block and stay in cache.
BLOCK = 1 << 14


def _mix(keys: np.ndarray) -> np.ndarray:
    """One 64-bit value per row of (N, 3) int64 ``keys``; equal rows mix alike."""
    u = np.ascontiguousarray(keys, dtype=np.int64).view(np.uint64)
    mixed = np.empty(len(u), dtype=np.uint64)
    for start in range(0, len(u), BLOCK):
        mixed[start:start + BLOCK] = _mix_rows(u[start:start + BLOCK])
    return mixed


def _mix_rows(block: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        part = block[:, 0] * _MIX[0]
        part ^= block[:, 1] * _MIX[1]
        part ^= block[:, 2] * _MIX[2]
    return part


def rounded_keys(vertices: np.ndarray, scale: float) -> np.ndarray:
    """(N, 3) int64: each coordinate times ``scale``, rounded (what trimesh merges on)."""
    keys = np.empty((len(vertices), 3), dtype=np.int64)
    for start in range(0, len(vertices), BLOCK):
        keys[start:start + BLOCK] = np.round(vertices[start:start + BLOCK] * scale)
    return keys


def rounded_mix(vertices: np.ndarray, scale: float) -> np.ndarray:
    """``_mix(rounded_keys(vertices, scale))`` without the (N, 3) keys: a block's keys are made,
    mixed and dropped, so only the (N,) mixes are new memory."""
    mixed = np.empty(len(vertices), dtype=np.uint64)
    for start in range(0, len(vertices), BLOCK):
        keys = np.round(vertices[start:start + BLOCK] * scale).astype(np.int64)
        mixed[start:start + BLOCK] = _mix_rows(keys.view(np.uint64))
    return mixed


def merged_vertex_ids(keys: np.ndarray, mixed: np.ndarray | None = None) -> np.ndarray:
    """For (N, 3) int64 ``keys``, ids 0..K-1 that are equal exactly for equal rows.

    One sort of a 64-bit mix of each row stands in for the lexicographic sort of three columns
    (several times slower). Equal rows mix alike, so they end up next to each other; the rows
    next to an equal mix are compared in full (few: the duplicates), and should two different
    rows share a mix, the exact three-column sort takes over.
    """
    if mixed is None:
        mixed = _mix(keys)
    order = np.argsort(mixed)
    ranked = mixed[order]
    new = np.ones(len(keys), dtype=bool)
    np.not_equal(ranked[1:], ranked[:-1], out=new[1:])
    repeat = np.flatnonzero(~new)  # row order[r] mixes like row order[r - 1]
    if len(repeat) and np.any(keys[order[repeat]] != keys[order[repeat - 1]]):
        order = np.lexsort(keys.T[::-1])  # two different rows share a mix: sort the rows
        ranked_keys = keys[order]
        new[1:] = np.any(ranked_keys[1:] != ranked_keys[:-1], axis=1)
    ids = np.empty(len(keys), dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def merged_labels(keys: np.ndarray, mixed: np.ndarray | None = None) -> np.ndarray | None:
    """A label per row of (N, 3) int64 ``keys``, equal exactly for equal rows: the row's own
    index, or for a repeated row the smallest index among its equals. None when no two rows
    are equal (then the indices themselves are the labels).

    Labels need not be 0..K-1, which spares the argsort of every row that ``merged_vertex_ids``
    pays: one sort of the mixes finds the values that repeat, and only the rows with those
    mixes (the duplicates, usually few) are sorted exactly. Many duplicates (a triangle soup)
    go through ``merged_vertex_ids``.
    """
    return _labels(_mix(keys) if mixed is None else mixed, lambda rows: keys if rows is None else keys[rows])


def _labels(mixed: np.ndarray, keys_at: Callable[[np.ndarray | None], np.ndarray]) -> np.ndarray | None:
    """``merged_labels`` from the rows' mixes, asking ``keys_at(rows)`` for the exact keys of
    the few rows it compares (``keys_at(None)``: every row's, for a triangle soup)."""
    ranked = np.sort(mixed)
    same = ranked[1:] == ranked[:-1]
    if not same.any():
        return None
    repeated = ranked[1:][same]  # sorted; np.unique would import numpy.ma (20 ms) to dedupe it
    repeated = repeated[np.concatenate(([True], repeated[1:] != repeated[:-1]))]
    if len(repeated) * 8 > len(mixed):
        return merged_vertex_ids(keys_at(None), mixed)
    # rows whose mix repeats: a 64 KB table of the mixes' low 16 bits narrows them to a few
    # (a binary search of every row would cost 4x the sort), which are then looked up exactly
    table = np.zeros(1 << 16, dtype=bool)
    table[(repeated & np.uint64(0xFFFF)).astype(np.intp)] = True
    rows = np.flatnonzero(table[(mixed & np.uint64(0xFFFF)).astype(np.intp)])
    slot = np.minimum(np.searchsorted(repeated, mixed[rows]), len(repeated) - 1)
    rows = rows[repeated[slot] == mixed[rows]]  # ascending row indices
    sub = keys_at(rows)
    order = np.lexsort(sub.T[::-1])  # stable: equal rows keep ascending indices
    ranked_rows = rows[order]
    ranked_keys = sub[order]
    first = np.ones(len(rows), dtype=bool)
    first[1:] = np.any(ranked_keys[1:] != ranked_keys[:-1], axis=1)
    labels = np.arange(len(mixed), dtype=np.int64)
    labels[ranked_rows] = ranked_rows[np.flatnonzero(first)[np.cumsum(first) - 1]]
    return labels


def every_edge_twice(codes: np.ndarray) -> bool:
    """True when each value of ``codes`` (edge codes, int64 or uint32) occurs exactly twice;
    sorts ``codes`` in place."""
    if len(codes) % 2 or odd_code_seen(codes):
        return False
    codes.sort()
    pairs = codes.reshape(-1, 2)
    # sorted, every edge exactly twice: equal pairs, and no pair equal to the next one
    return bool(np.all(pairs[:, 0] == pairs[:, 1]) and np.all(pairs[1:, 0] != pairs[:-1, 0]))


def odd_code_seen(codes: np.ndarray) -> bool:
    """True only when some value of int64 or uint32 ``codes`` occurs an odd number of times (an open
    boundary's edges occur once). Values that occur an even number of times cancel in an XOR of
    their mixes, so a non-zero XOR proves an odd count; odd values whose mixes happen to cancel
    are missed (False), which the exact sort after it catches. One pass in blocks, no sort: it
    proves most open meshes open without the sort."""
    wide = codes.dtype.itemsize == 8
    # any function's values cancel in pairs; the mix only makes odd ones unlikely to cancel too
    first, shift, second = (_MIX[0], np.uint64(29), _MIX[1]) if wide else _MIX32
    parity = np.uint64(0) if wide else np.uint32(0)
    with np.errstate(over="ignore"):
        for start in range(0, len(codes), 3 * BLOCK):
            block = codes[start:start + 3 * BLOCK]
            x = (block.view(np.uint64) if wide else block) * first
            x ^= x >> shift
            x *= second
            parity ^= np.bitwise_xor.reduce(x)
    return bool(parity)


def is_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """trimesh's ``merge_vertices()`` + ``is_watertight``, without building a Trimesh.

    Positions are rounded to 1e-8 (trimesh.tol.merge) and merged; the mesh is watertight when
    every undirected edge belongs to exactly two triangles. Tests compare it with trimesh on real
    and random meshes.
    """
    if len(faces) == 0:
        return False
    # unreferenced vertices may join groups but no edge names them, so merge them all
    digits = MERGE_DIGITS
    extent = float(np.abs(vertices).max()) if len(vertices) else 0.0
    if extent * 10.0**digits > 2.0**62:  # keep the rounded keys inside int64
        digits = int(np.floor(np.log10(2.0**62 / extent)))
    scale = 10.0**digits
    # vertices that merge share a label; renaming them otherwise does not change which edges
    # pair up, so labels (not 0..K-1 ids) will do
    merged = _labels(rounded_mix(vertices, scale),
                     lambda rows: rounded_keys(vertices if rows is None else vertices[rows], scale))
    near, far = edge_codes(faces, len(vertices), merged)
    # an edge's code is either near or far (by its two ids alone): each set must pair up itself
    return len(far) % 2 == 0 and every_edge_twice(far) and every_edge_twice(near)


def edge_codes(faces: np.ndarray, count: int, labels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One code per corner's edge to the next corner, from the ids (0..count-1) of ``faces``, or
    of ``labels[faces]`` when given (looked up a block at a time, never as a whole (F, 3) copy):
    (near, far). An edge (low, high) whose ids differ by less than 2^(32 - bits of count) is
    ``near``, coded in 32 bits as low << (32 - bits) | high - low; any other is ``far``, coded
    low * count + high in int64. Neighbouring triangles mostly have nearby ids (99.4 % of the
    dragon's edges are near), and sorting 32-bit codes takes half the time of 64-bit ones."""
    free = 32 - max(int(count - 1).bit_length(), 1)
    if free < 8:  # too few bits for the differences: every edge is far
        free = 0
    near = np.empty(3 * len(faces), dtype=np.uint32)
    far: list[np.ndarray] = []
    filled = 0
    # ids fit 32 bits whenever near codes are made: half the memory traffic of int64
    kind = np.uint32 if free else np.int64
    for start in range(0, len(faces), BLOCK):
        block = faces[start:start + BLOCK]
        a = np.ascontiguousarray((block if labels is None else labels[block]).T, dtype=kind)
        b = a[[1, 2, 0]]
        low = np.minimum(a, b).reshape(-1)
        high = np.maximum(a, b).reshape(-1)
        if not free:
            far.append(low * count + high)
            continue
        high -= low
        beyond = high >= kind(1 << free)
        code = (low << kind(free)) | high
        if beyond.any():
            far.append(low[beyond].astype(np.int64) * count + (high[beyond].astype(np.int64) + low[beyond]))
            code = code[~beyond]
        near[filled:filled + len(code)] = code
        filled += len(code)
    return near[:filled], (np.concatenate(far) if far else np.zeros(0, np.int64))


def count_zero_area(vertices: np.ndarray, faces: np.ndarray) -> int:
    """How many triangles have an exactly zero cross product (repeated or collinear corners)."""
    x, y, z = np.ascontiguousarray(vertices.T, dtype=np.float64)
    nonzero_total = 0
    for start in range(0, len(faces), BLOCK):
        f0, f1, f2 = np.ascontiguousarray(faces[start:start + BLOCK].T)
        ax, ay, az = x[f0], y[f0], z[f0]
        e1x, e1y, e1z = x[f1] - ax, y[f1] - ay, z[f1] - az
        e2x, e2y, e2z = x[f2] - ax, y[f2] - ay, z[f2] - az
        # np.cross is several times slower than writing out the three components
        nonzero = e1y * e2z != e1z * e2y
        nonzero |= e1z * e2x != e1x * e2z
        nonzero |= e1x * e2y != e1y * e2x
        nonzero_total += int(np.count_nonzero(nonzero))
    return int(len(faces) - nonzero_total)
