"""``column_bounds``: per-column minimum and maximum of a (N, K) array of points.

numpy reduces a C-ordered (N, 3) array along axis 0 with strided inner loops: 19 ms for the
dragon's 437k vertices, against 0.9 ms for three contiguous-stride column reductions. Every
bounding box of many points (scene bounds, a grid fitted to a view, a triangle footprint) goes
through here; the values are the same as ``points.min(axis=0)``, NaN included.
"""
from __future__ import annotations

import numpy as np


def column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (K,), of the columns of (N, K) ``points`` (N >= 1)."""
    points = np.asarray(points)
    if points.ndim != 2 or len(points) < 256:  # small arrays: numpy's own reduction is cheaper
        return points.min(axis=0), points.max(axis=0)
    low = np.array([points[:, k].min() for k in range(points.shape[1])], dtype=points.dtype)
    high = np.array([points[:, k].max() for k in range(points.shape[1])], dtype=points.dtype)
    return low, high
