"""Mesh checks that loading runs: is an object watertight, how many triangles have zero area.

Both run on every triangle of a scene. Plain numpy: a hash table written with scatter and
gather was slower here than numpy's vectorised sort of one int64 column (random access into a
table of millions of slots), so the watertight test sorts one 64-bit key per vertex and one code
per edge, never the rows themselves.
"""
from __future__ import annotations

import numpy as np

#: trimesh rounds positions to this many decimals before merging (trimesh.tol.merge = 1e-8).
MERGE_DIGITS = 8

# odd 64-bit multipliers that mix the three rounded coordinates into one sort key
_MIX = (np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0xD6E8FEB86659FD93))


def merged_vertex_ids(keys: np.ndarray) -> np.ndarray:
    """For (N, 3) int64 ``keys``, ids 0..K-1 that are equal exactly for equal rows.

    One sort of a 64-bit mix of each row stands in for the lexicographic sort of three columns
    (several times slower). Equal rows mix alike, so they end up next to each other; the rows
    next to an equal mix are compared in full (few: the duplicates), and should two different
    rows share a mix, the exact three-column sort takes over.
    """
    u = keys.astype(np.uint64)
    with np.errstate(over="ignore"):
        mixed = u[:, 0] * _MIX[0] ^ u[:, 1] * _MIX[1] ^ u[:, 2] * _MIX[2]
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


def every_edge_twice(codes: np.ndarray) -> bool:
    """True when each value of ``codes`` (edge codes) occurs exactly twice."""
    if len(codes) % 2:
        return False
    pairs = np.sort(codes).reshape(-1, 2)
    # sorted, every edge exactly twice: equal pairs, and no pair equal to the next one
    return bool(np.all(pairs[:, 0] == pairs[:, 1]) and np.all(pairs[1:, 0] != pairs[:-1, 0]))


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
    keys = np.round(vertices * 10.0**digits).astype(np.int64)
    merged = merged_vertex_ids(keys)
    a = merged[np.ascontiguousarray(faces.T)]  # (3, F): each corner row contiguous
    b = np.roll(a, -1, axis=0)
    code = np.minimum(a, b)
    code *= int(merged.max()) + 1
    code += np.maximum(a, b)
    return every_edge_twice(code.reshape(-1))


def count_zero_area(vertices: np.ndarray, faces: np.ndarray) -> int:
    """How many triangles have an exactly zero cross product (repeated or collinear corners)."""
    x, y, z = np.ascontiguousarray(vertices.T)
    f0, f1, f2 = np.ascontiguousarray(faces.T)
    ax, ay, az = x[f0], y[f0], z[f0]
    e1x, e1y, e1z = x[f1] - ax, y[f1] - ay, z[f1] - az
    e2x, e2y, e2z = x[f2] - ax, y[f2] - ay, z[f2] - az
    # np.cross is several times slower than writing out the three components
    nonzero = e1y * e2z != e1z * e2y
    nonzero |= e1z * e2x != e1x * e2z
    nonzero |= e1x * e2y != e1y * e2x
    return int(len(faces) - np.count_nonzero(nonzero))
