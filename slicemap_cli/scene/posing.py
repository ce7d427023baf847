"""A pose applied to a rig's vertices, in numba: morph deltas, then the weighted matrices.

``pose_vertices(rig, matrices, weights)`` gives (V, 3) float64 positions: for each vertex
p = rest + sum_k weights[morph_first_weight + k] * delta[k], then
sum_i influence[i] * (matrices[joints[i]] @ (p, 1)). ``matrices`` may already include any
affine map after the pose (the world -> grid matrix of a voxelization), so the same kernel
gives grid coordinates. One pass over the vertices, no Python per vertex.

``pose_bounds(rig, matrices, weights, rows)`` gives the (2, 3) min and max of those rows posed,
without storing them: the same arithmetic as ``pose_vertices``, so bit for bit the box of its
output (an animated sequence's grid is built on them, every frame posed once more up front).
"""
from __future__ import annotations

import numpy as np

from ..jit import njit


@njit(cache=True, inline="always")
def _posed(v, rest, joints, influence, morph, deltas, matrices, weights):
    x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
    first, wfirst, count = morph[v, 0], morph[v, 1], morph[v, 2]
    for k in range(count):
        w = weights[wfirst + k]
        if w != 0.0:
            x += w * deltas[first + k, 0]
            y += w * deltas[first + k, 1]
            z += w * deltas[first + k, 2]
    ox = 0.0
    oy = 0.0
    oz = 0.0
    for i in range(joints.shape[1]):
        w = influence[v, i]
        if w == 0.0:
            continue
        m = matrices[joints[v, i]]
        ox += w * (m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3])
        oy += w * (m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3])
        oz += w * (m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + m[2, 3])
    return ox, oy, oz


@njit(cache=True)
def _bounds(rows, rest, joints, influence, morph, deltas, matrices, weights, out):
    """out[0] = min, out[1] = max of the posed ``rows``; False where one is not finite."""
    for c in range(3):
        out[0, c] = np.inf
        out[1, c] = -np.inf
    for r in range(rows.shape[0]):
        p = _posed(rows[r], rest, joints, influence, morph, deltas, matrices, weights)
        for c in range(3):
            value = p[c]
            if not np.isfinite(value):
                return False
            if value < out[0, c]:
                out[0, c] = value
            if value > out[1, c]:
                out[1, c] = value
    return True


@njit(cache=True)
def _pose(rest, joints, influence, morph, deltas, matrices, weights, out):
    for v in range(rest.shape[0]):
        out[v, 0], out[v, 1], out[v, 2] = _posed(v, rest, joints, influence, morph, deltas, matrices, weights)


def pose_vertices(rig, matrices: np.ndarray, weights: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """(V, 3) float64 posed positions (see the module doc); ``rows``: only those vertices
    (the same values, bit for bit, as those rows of the whole pose)."""
    rest, joints, influence, morph = rig.rest, rig.joints, rig.influence, rig.morph
    if rows is not None:
        rest, joints, influence, morph = (np.ascontiguousarray(a[rows]) for a in (rest, joints, influence, morph))
    out = np.empty((len(rest), 3))
    weights = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    if len(weights) == 0:
        weights = np.zeros(1)
    _pose(rest, joints, influence, morph, rig.deltas if len(rig.deltas) else np.zeros((1, 3)),
          np.ascontiguousarray(matrices, dtype=np.float64), weights, out)
    return out


def pose_bounds(rig, matrices: np.ndarray, weights: np.ndarray, rows: np.ndarray) -> np.ndarray | None:
    """(2, 3) float64 min and max of the vertices ``rows`` (int64) posed (see the module doc);
    None where a posed coordinate is not finite."""
    out = np.empty((2, 3))
    weights = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    if len(weights) == 0:
        weights = np.zeros(1)
    finite = _bounds(np.ascontiguousarray(rows, dtype=np.int64), rig.rest, rig.joints, rig.influence, rig.morph,
                     rig.deltas if len(rig.deltas) else np.zeros((1, 3)),
                     np.ascontiguousarray(matrices, dtype=np.float64), weights, out)
    return out if finite else None
