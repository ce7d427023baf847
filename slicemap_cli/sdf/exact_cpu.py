"""Exact unsigned distance from voxel centres to triangles within a band, in numba.

Every triangle visits the voxel centres of its bounding box grown by the band radius ``r``
(world units), and within each column only the slices where the triangle's plane is within
``r``; at each such centre it computes the exact point-triangle distance (Ericson, *Real-Time
Collision Detection*, 5.1.5: closest point by Voronoi regions, float64) and keeps the least one
below ``r``, with the triangle's index. Slabs of ``SLAB`` slices run in parallel, each owning its
slices, so no two threads write the same voxel.
"""
from __future__ import annotations

import numpy as np

from ..jit import njit, prange

#: Slices per parallel slab.
SLAB = 16


@njit(cache=True, fastmath=False, inline="always")
def point_triangle_sq(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):  # noqa: PLR0913
    """Squared distance from p to triangle abc (Ericson 5.1.5), float64."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax, ay, az
    else:
        bpx, bpy, bpz = px - bx, py - by, pz - bz
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        vc = d1 * d4 - d3 * d2
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = bx, by, bz
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v = d1 / (d1 - d3)
            qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
        else:
            cpx, cpy, cpz = px - cx, py - cy, pz - cz
            d5 = abx * cpx + aby * cpy + abz * cpz
            d6 = acx * cpx + acy * cpy + acz * cpz
            vb = d5 * d2 - d1 * d6
            va = d3 * d6 - d5 * d4
            if d6 >= 0.0 and d5 <= d6:
                qx, qy, qz = cx, cy, cz
            elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
                w = d2 / (d2 - d6)
                qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
            elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
                w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
                qx, qy, qz = bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
            else:
                denom = va + vb + vc
                if denom == 0.0:  # degenerate (zero-area) triangle: nearest of its points
                    qx, qy, qz = ax, ay, az
                else:
                    v = vb / denom
                    w = vc / denom
                    qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, parallel=True)
def band_distance_cpu(tri, boxes, order, starts, g2w, radius, width, height, depth, dist, ids):  # noqa: PLR0913
    """Fill ``dist`` (D, H, W) float32 (pre-filled with inf) with the least exact distance below
    ``radius`` and ``ids`` (D, H, W) int32 with the triangle that gives it.

    ``tri`` (F, 3, 3) float64 world vertices; ``boxes`` (F, 6) int64 voxel ranges
    [i0, i1] x [j0, j1] x [k0, k1] (inclusive); ``order``/``starts`` the triangles of each slab
    (CSR); ``g2w`` the affine grid_to_world.
    """
    slabs = len(starts) - 1
    r2 = radius * radius
    ex, ey, ez = g2w[0, 2], g2w[1, 2], g2w[2, 2]  # world step of one slice
    for s in prange(slabs):
        k_lo, k_hi = s * SLAB, min(s * SLAB + SLAB, depth) - 1
        for n in range(starts[s], starts[s + 1]):
            f = order[n]
            ax, ay, az = tri[f, 0, 0], tri[f, 0, 1], tri[f, 0, 2]
            bx, by, bz = tri[f, 1, 0], tri[f, 1, 1], tri[f, 1, 2]
            cx, cy, cz = tri[f, 2, 0], tri[f, 2, 1], tri[f, 2, 2]
            nx = (by - ay) * (cz - az) - (bz - az) * (cy - ay)
            ny = (bz - az) * (cx - ax) - (bx - ax) * (cz - az)
            nz = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            planar = norm > 0.0
            if planar:
                nx, ny, nz = nx / norm, ny / norm, nz / norm
            slope = nx * ex + ny * ey + nz * ez  # plane distance change per slice
            k0, k1 = max(boxes[f, 4], k_lo), min(boxes[f, 5], k_hi)
            for j in range(boxes[f, 2], boxes[f, 3] + 1):
                for i in range(boxes[f, 0], boxes[f, 1] + 1):
                    u, v = i + 0.5, j + 0.5
                    ox = g2w[0, 0] * u + g2w[0, 1] * v + g2w[0, 3]
                    oy = g2w[1, 0] * u + g2w[1, 1] * v + g2w[1, 3]
                    oz = g2w[2, 0] * u + g2w[2, 1] * v + g2w[2, 3]
                    ka, kb = k0, k1
                    if planar and abs(slope) > 1e-12:
                        # |plane(k)| <= r for k + 0.5 in [lo, hi]: the only slices that can be near
                        s0 = nx * (ox - ax) + ny * (oy - ay) + nz * (oz - az)
                        t0, t1 = (-radius - s0) / slope, (radius - s0) / slope
                        if t0 > t1:
                            t0, t1 = t1, t0
                        ka = max(ka, int(np.floor(t0 - 0.5)))
                        kb = min(kb, int(np.ceil(t1 - 0.5)))
                    for k in range(ka, kb + 1):
                        w = k + 0.5
                        d2 = point_triangle_sq(ox + ex * w, oy + ey * w, oz + ez * w,
                                               ax, ay, az, bx, by, bz, cx, cy, cz)
                        if d2 <= r2:
                            d = np.float32(np.sqrt(d2))
                            if d < dist[k, j, i] or (d == dist[k, j, i] and f < ids[k, j, i]):
                                dist[k, j, i] = d
                                ids[k, j, i] = f


@njit(cache=True, parallel=True)
def distance_to_ids_cpu(points, tri, ids, out):
    """``out[n]`` = exact distance from ``points[n]`` (world) to triangle ``ids[n]``."""
    for n in prange(len(ids)):
        f = ids[n]
        out[n] = np.sqrt(point_triangle_sq(points[n, 0], points[n, 1], points[n, 2],
                                           tri[f, 0, 0], tri[f, 0, 1], tri[f, 0, 2],
                                           tri[f, 1, 0], tri[f, 1, 1], tri[f, 1, 2],
                                           tri[f, 2, 0], tri[f, 2, 1], tri[f, 2, 2]))


#: Voxels per axis of the blocks that share one candidate-triangle pass in ``refine_far_cpu``.
REFINE_BLOCK = 8


@njit(cache=True, parallel=True)
def refine_far_cpu(points, bound, starts, tri, lo, hi, out):  # noqa: PLR0913
    """Exact distance of far voxels, given an upper bound.

    ``points`` (N, 3) world voxel centres grouped by block (``starts`` the CSR of the blocks),
    ``bound`` (N,) float64 a distance to some triangle (so the nearest is no further), ``tri``
    (F, 3, 3), ``lo``/``hi`` (F, 3) the triangles' world AABBs; ``out`` (N,) float64 gets the
    least exact point-triangle distance.

    Candidate set (provable): a triangle T with dist(p, T) <= bound(p) for some p of the block
    has dist(box, AABB(T)) <= dist(p, AABB(T)) <= dist(p, T) <= max bound, box being the AABB of
    the block's points; every such T is measured at every point of the block (and per point
    skipped only when dist(p, AABB(T)) already exceeds the running minimum, which again it
    cannot be below). So the minimum is taken over a superset of the triangles that can be the
    nearest: it is the exact one.
    """
    blocks = len(starts) - 1
    for b in prange(blocks):
        s, e = starts[b], starts[b + 1]
        bx0, by0, bz0 = points[s, 0], points[s, 1], points[s, 2]
        bx1, by1, bz1 = bx0, by0, bz0
        worst = 0.0
        for n in range(s, e):
            out[n] = bound[n] * bound[n]
            bx0, bx1 = min(bx0, points[n, 0]), max(bx1, points[n, 0])
            by0, by1 = min(by0, points[n, 1]), max(by1, points[n, 1])
            bz0, bz1 = min(bz0, points[n, 2]), max(bz1, points[n, 2])
            worst = max(worst, bound[n])
        worst2 = worst * worst * (1.0 + 1e-9)
        for f in range(len(tri)):
            gx = max(lo[f, 0] - bx1, 0.0, bx0 - hi[f, 0])
            gy = max(lo[f, 1] - by1, 0.0, by0 - hi[f, 1])
            gz = max(lo[f, 2] - bz1, 0.0, bz0 - hi[f, 2])
            if gx * gx + gy * gy + gz * gz > worst2:
                continue
            for n in range(s, e):
                px, py, pz = points[n, 0], points[n, 1], points[n, 2]
                gx = max(lo[f, 0] - px, 0.0, px - hi[f, 0])
                gy = max(lo[f, 1] - py, 0.0, py - hi[f, 1])
                gz = max(lo[f, 2] - pz, 0.0, pz - hi[f, 2])
                if gx * gx + gy * gy + gz * gz > out[n]:
                    continue
                d2 = point_triangle_sq(px, py, pz, tri[f, 0, 0], tri[f, 0, 1], tri[f, 0, 2],
                                       tri[f, 1, 0], tri[f, 1, 1], tri[f, 1, 2],
                                       tri[f, 2, 0], tri[f, 2, 1], tri[f, 2, 2])
                if d2 < out[n]:
                    out[n] = d2
        for n in range(s, e):
            out[n] = np.sqrt(out[n])
