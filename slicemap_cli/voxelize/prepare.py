"""Scene triangles into a grid's coordinates, before either backend sees them.

``grid_triangles`` moves a scene's vertices into grid coordinates once, in float64, clips what
reaches outside the grid's columns (or behind a perspective eye) in homogeneous coordinates,
and rounds the result to float32: the GL and CPU backends (and ``fit_grid``'s pre-pass) all
start from exactly those values. The memory checks refuse, with the numbers, a grid whose
words cannot fit before anything is allocated. numpy only.
"""
from __future__ import annotations

import logging
import os
from collections.abc import Callable

import numpy as np

from ..errors import GridError, SlicemapError
from ..grid import Grid
from ..scene import Scene

log = logging.getLogger(__name__)


#: Triangles are clipped to the grid's columns grown by this many pixels: what lies outside
#: covers no pixel centre, and huge screen coordinates lose float32 precision on a GPU.
CLIP_MARGIN = 2.0


def grid_triangles(scene: Scene, grid: Grid,
                   carry: np.ndarray | Callable[[], np.ndarray] | None = None) -> tuple[np.ndarray, ...]:
    """Scene triangles in grid coordinates: ((V, 3) float32 vertices, (F, 3) uint32 faces).

    ``carry`` (F, 3, K), per corner of each face, is interpolated onto the clipped triangles'
    corners and returned third; given as a function that makes it, it is made only when some
    triangle is clipped, and None comes back third when none was (triangle t is face t).

    The third coordinate is the one ``grid_to_world`` takes (projective depth for perspective
    grids); the slice mapping is applied per fragment. Triangles reaching outside the grid's
    columns (or behind a perspective eye) are clipped there, in homogeneous coordinates and
    float64, and perspective grids are divided here; depth is never clipped, so every crossing
    of a column is kept. The result is rounded to float32 once: both backends use these exact
    values.
    """
    if len(scene.vertices) >= 2**32:
        raise SlicemapError("scene has too many vertices for 32-bit indices")
    if grid.is_affine:
        inside = _affine_inside(grid, scene.vertices)
        if inside is not None:
            faces = np.ascontiguousarray(scene.faces, dtype=np.uint32)
            return (inside, faces) if carry is None else (inside, faces, None if callable(carry) else carry)
    homogeneous = _transform(grid.world_to_grid, scene.vertices)
    q_min = 1.0
    if not grid.is_affine:
        near = float(grid.view.get("near", 0.0)) or float(np.abs(homogeneous[:, 3]).max()) * 1e-3
        # Half the near distance: nearer geometry is in front of the grid anyway (surface
        # ignores it) and would give huge screen coordinates.
        q_min = 0.5 * near
    planes = _column_planes(grid)
    if not grid.is_affine:
        planes = np.vstack([[0.0, 0.0, 0.0, 1.0], planes])  # q >= q_min first
        offsets = np.array([q_min, 0, 0, 0, 0])
    else:
        offsets = np.zeros(4)
    # Plane by plane, elementwise: a BLAS product here spins up threads that fight for the
    # cores (3-5x slower on a loaded 2-core machine) and gains nothing.
    outside = np.stack([_dot4(homogeneous, plane) < offset for plane, offset in zip(planes, offsets)], axis=1)
    if grid.is_affine and not outside.any():
        faces = np.ascontiguousarray(scene.faces, dtype=np.uint32)
        vertices = homogeneous[:, :3].astype(np.float32)
        return (vertices, faces) if carry is None else (vertices, faces, None if callable(carry) else carry)
    if callable(carry):
        carry = carry()
    corners = homogeneous[scene.faces]
    if carry is not None:  # as homogeneous coordinates (times q), so that they interpolate in world space
        corners = np.concatenate([corners, carry * corners[:, :, 3:4]], axis=2)
    if not grid.is_affine:
        near_eye = outside[scene.faces][:, :, 0] & (corners[:, :, 3] > 0)
        if near_eye.any():
            log.warning("geometry lies closer than half the near distance (%.4g) to the eye and is "
                        "clipped; solid columns through it may be inverted", q_min)
    for plane, offset in zip(planes, offsets):
        corners = clip_triangles(corners, plane, offset)
    divided = corners[..., :3] / corners[..., 3:4]
    vertices = divided.reshape(-1, 3).astype(np.float32)
    faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
    if carry is None:
        return vertices, faces
    return vertices, faces, corners[..., 4:] / corners[..., 3:4]


def triangle_corners(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 3) float64: the three corners of each face, as the CPU kernels take triangles.

    Each vertex is one 24-byte item for ``np.take``, which copies an item per index (the (F, 3)
    index array as it is, uint32 or not): 2-3x faster than indexing the (V, 3) rows, whose
    per-row copies took 80-180 ms for the dragon's 871k faces (same bytes)."""
    rows = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    items = rows.view(np.dtype((np.void, rows.itemsize * 3))).reshape(-1)
    return np.take(items, np.asarray(faces), axis=0).view(np.float64).reshape(len(faces), 3, 3)


#: Vertices per block of ``_affine_inside``: its float64 temporaries stay a few MB, which the
#: allocator reuses, instead of fresh pages per call (5.2M triangles took 7x the time of 1.3M).
TRANSFORM_BLOCK = 1 << 17


def _affine_inside(grid: Grid, points: np.ndarray) -> np.ndarray | None:
    """(N, 3) float32 grid coordinates of ``points`` when every one lies within the clip margin
    of an affine grid's columns (nothing to clip), else None. Block by block into reused
    contiguous buffers, with the same elementwise arithmetic, in the same order, as
    ``_transform`` and ``_dot4`` (so the same bits)."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    out = np.empty((n, 3), dtype=np.float32)
    matrix = grid.world_to_grid
    planes = _column_planes(grid)
    size = min(TRANSFORM_BLOCK, max(n, 1))
    xyz, uvwq = np.empty((3, size)), np.empty((4, size))
    term, total = np.empty(size), np.empty(size)
    for start in range(0, n, size):
        k = min(size, n - start)
        x, t, acc = xyz[:, :k], term[:k], total[:k]
        x[...] = pts[start:start + k].T
        for rows, weights in ((uvwq, matrix), (None, planes)):
            for r, weight in enumerate(weights):
                source = x if rows is not None else uvwq[:, :k]
                target = rows[r, :k] if rows is not None else acc
                # ((a0 w0 + a1 w1) + a2 w2) + (a3 w3 | w3), as _transform and _dot4 do it
                np.multiply(source[0], weight[0], out=target)
                np.multiply(source[1], weight[1], out=t)
                target += t
                np.multiply(source[2], weight[2], out=t)
                target += t
                if rows is not None:
                    target += weight[3]
                    continue
                np.multiply(source[3], weight[3], out=t)
                target += t
                if (target < 0.0).any():
                    return None
        out[start:start + k] = uvwq[:3, :k].T
    return out


def _column_planes(grid: Grid) -> np.ndarray:
    """(4, 4) homogeneous planes p . plane >= 0 of the grid's columns, widened by CLIP_MARGIN."""
    m = CLIP_MARGIN
    return np.array([
        [1.0, 0.0, 0.0, m],                   # u >= -m
        [-1.0, 0.0, 0.0, grid.width + m],     # u <= W + m
        [0.0, 1.0, 0.0, m],                   # v >= -m
        [0.0, -1.0, 0.0, grid.height + m],    # v <= H + m
    ])


def _transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N, 4) homogeneous ``matrix @ (x, y, z, 1)``, row by row.

    Elementwise rather than BLAS: the same bits on every machine (no FMA or blocking choices),
    so the same scene and grid give byte-identical slicemaps everywhere.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty((len(pts), 4))
    for row in range(4):
        m = matrix[row]
        out[:, row] = pts[:, 0] * m[0] + pts[:, 1] * m[1] + pts[:, 2] * m[2] + m[3]
    return out


def _dot4(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(..., 4) homogeneous points . plane, elementwise (see grid_triangles)."""
    return points[..., 0] * plane[0] + points[..., 1] * plane[1] + points[..., 2] * plane[2] + points[..., 3] * plane[3]


def clip_triangles(corners: np.ndarray, plane: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """Clip homogeneous triangles (F, 3, 4) to ``corners @ plane >= offset``; returns (F', 3, 4).

    A triangle with one corner outside becomes two, with two outside becomes one. Homogeneous
    coordinates are linear in world space, so interpolating them along an edge is exact. Each
    cut is computed from (inside corner, outside corner) in that order, so the two triangles
    sharing an edge get bit-identical new vertices and stay watertight.
    """
    distance = _dot4(corners, plane) - offset
    outside = distance < 0
    count = outside.sum(axis=1)
    if not count.any():
        return corners
    keep = [corners[count == 0]]

    def cut(a: np.ndarray, da: np.ndarray, b: np.ndarray, db: np.ndarray) -> np.ndarray:
        t = da / (da - db)  # a inside (da >= 0), b outside (db < 0)
        return a + t[:, None] * (b - a)

    for n_out in (1, 2):
        rows = count == n_out
        if not rows.any():
            continue
        sel, dist, flags = corners[rows], distance[rows], outside[rows]
        # rotate so the odd corner (the outside one, or the inside one) comes first, keeping the winding
        odd = np.argmax(flags if n_out == 1 else ~flags, axis=1)
        order = (odd[:, None] + np.arange(3)[None, :]) % 3
        a, b, c = (np.take_along_axis(sel, order[:, k : k + 1, None], axis=1)[:, 0] for k in range(3))
        da, db, dc = (np.take_along_axis(dist, order[:, k : k + 1], axis=1)[:, 0] for k in range(3))
        if n_out == 1:  # a outside: the quad (ab, b, c, ca) as two triangles
            ab, ca = cut(b, db, a, da), cut(c, dc, a, da)
            keep += [np.stack([ab, b, c], axis=1), np.stack([ab, c, ca], axis=1)]
        else:  # only a inside
            keep.append(np.stack([a, cut(a, da, b, db), cut(a, da, c, dc)], axis=1))
    return np.concatenate(keep, axis=0)


#: Environment variable: MiB the memory checks take as available instead of asking the kernel
#: (a job's own budget on a shared machine; the tests set it so that no check depends on what
#: else the machine is running).
MEMORY_ENV = "SLICEMAP_MEMORY_MIB"


def available_memory() -> int | None:
    """Bytes a new allocation can get: ``$SLICEMAP_MEMORY_MIB`` when set, else what the kernel
    says (MemAvailable), or None if unknown."""
    budget = os.environ.get(MEMORY_ENV, "").strip()
    if budget:
        try:
            return int(float(budget) * 2**20)
        except ValueError:
            raise GridError(f"${MEMORY_ENV} is {budget!r}, not a number of MiB") from None
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_memory(grid: Grid) -> None:
    """Refuse, with the numbers, a grid whose bits cannot fit in memory (before allocating)."""
    needed = grid.words * grid.height * grid.width * 4
    available = available_memory()
    # The words, plus one readback tile and the transform arrays: 1.25x is a safe margin.
    if available is not None and needed * 1.25 > available:
        raise GridError(
            f"a {grid.width}x{grid.height}x{grid.depth} grid needs {needed / 2**30:.1f} GiB, "
            f"{available / 2**30:.1f} GiB available; use a smaller --resolution"
        )

