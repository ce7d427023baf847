"""A pose applied to a rig's vertices, in numba: morph deltas, then the weighted matrices.

``pose_vertices(rig, matrices, weights)`` gives (V, 3) float64 positions: for each vertex
p = rest + sum_k weights[morph_first_weight + k] * delta[k], then
sum_i influence[i] * (matrices[joints[i]] @ (p, 1)). ``matrices`` may already include any
affine map after the pose (the world -> grid matrix of a voxelization), so the same kernel
gives grid coordinates. One pass over the vertices, no Python per vertex.
"""
from __future__ import annotations

import numpy as np

from ..jit import njit


@njit(cache=True)
def _pose(rest, joints, influence, morph, deltas, matrices, weights, out):
    for v in range(rest.shape[0]):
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
        out[v, 0] = ox
        out[v, 1] = oy
        out[v, 2] = oz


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
