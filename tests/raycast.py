"""The tests' exact ray caster: brute-force Moller-Trumbore in numba, every ray against every
triangle (no acceleration structure, no code shared with slicemap), for the shadow and
refraction oracles."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _ray_hits(tris, origins, dirs, tmin, det_min, max_hits, out_t, out_f, out_uv, out_n):  # pragma: no cover
    """All hits t > tmin of each ray, nearest first (the first max_hits of them, with their
    barycentric u, v); out_n counts all. Triangles with |det| < det_min are skipped."""
    for r in range(origins.shape[0]):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        count = 0
        for f in range(tris.shape[0]):
            ax, ay, az = tris[f, 0, 0], tris[f, 0, 1], tris[f, 0, 2]
            e1x, e1y, e1z = tris[f, 1, 0] - ax, tris[f, 1, 1] - ay, tris[f, 1, 2] - az
            e2x, e2y, e2z = tris[f, 2, 0] - ax, tris[f, 2, 1] - ay, tris[f, 2, 2] - az
            px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
            det = e1x * px + e1y * py + e1z * pz
            if abs(det) < det_min:
                continue
            inv = 1.0 / det
            sx, sy, sz = ox - ax, oy - ay, oz - az
            u = (sx * px + sy * py + sz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            t = (e2x * qx + e2y * qy + e2z * qz) * inv
            if t <= tmin:
                continue
            if count < max_hits or t < out_t[r, max_hits - 1]:
                k = min(count, max_hits - 1)  # insertion; when full the farthest falls off
                while k > 0 and out_t[r, k - 1] > t:
                    out_t[r, k] = out_t[r, k - 1]
                    out_f[r, k] = out_f[r, k - 1]
                    out_uv[r, k] = out_uv[r, k - 1]
                    k -= 1
                out_t[r, k] = t
                out_f[r, k] = f
                out_uv[r, k, 0] = u
                out_uv[r, k, 1] = v
            count += 1
        out_n[r] = count


def cast(tris: np.ndarray, origins: np.ndarray, dirs: np.ndarray, tmin: float, max_hits: int = 64,
         nearest_only: bool = False, det_min: float = 1e-18, with_uv: bool = False):
    """(t (N, K), faces (N, K), counts (N,)) of every ray, nearest first; unused slots are
    inf / -1. Unless ``nearest_only``, every hit must fit in the K slots. ``with_uv`` also
    returns each hit's barycentric (u, v), (N, K, 2)."""
    n = len(origins)
    out_t = np.full((n, max_hits), np.inf)
    out_f = np.full((n, max_hits), -1, dtype=np.int64)
    out_uv = np.zeros((n, max_hits, 2))
    out_n = np.zeros(n, dtype=np.int64)
    _ray_hits(np.ascontiguousarray(tris, dtype=np.float64), np.ascontiguousarray(origins, dtype=np.float64),
              np.ascontiguousarray(dirs, dtype=np.float64), float(tmin), float(det_min), max_hits, out_t, out_f,
              out_uv, out_n)
    assert nearest_only or out_n.max(initial=0) <= max_hits, "more crossings than the oracle keeps"
    return (out_t, out_f, out_n, out_uv) if with_uv else (out_t, out_f, out_n)
