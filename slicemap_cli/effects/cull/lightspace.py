"""Light space: the receiver slicemap's grid coordinates (u, v, s), and the light grid itself.

u, v are the grid's columns and s the third coordinate ``grid_to_world`` takes (the slice
coordinate of an orthographic grid, projective depth of a perspective one). Light rays are the
lines u, v = const there and planes stay planes, so "project along the light" is "set s", for
directional and point lights alike. Footprints (``columns_touched``) are conservative: every
column whose closed square a triangle's projection touches.
"""
from __future__ import annotations

import math

import numpy as np

from ...errors import GridError
from ...grid import Grid
from ..defaults import CULL_LIGHT_DIRECTION
from ..light import Light

#: The sample room's suggested light (kept in ``effects.defaults``: ``slicemap cull --help`` shows it).
DEFAULT_LIGHT_DIRECTION = CULL_LIGHT_DIRECTION

#: Largest point-light frustum the fitted light grid may need.
MAX_POINT_FOV = 170.0

#: Column/triangle pairs tested at once by the footprint rasterizer (memory bound).
_PAIR_CHUNK = 1 << 22

#: The lights shadow volumes are built for.
CULL_LIGHTS = ("directional", "point")


def light_grid(light: Light, points: np.ndarray, resolution: int = 256) -> Grid:
    """The light grid fitted to ``points`` (N, 3): orthographic along a directional light, or a
    perspective frustum from a point light's position around the points (slices linear in eye
    depth)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if light.kind == "directional":
        return Grid.for_view(points, light.direction, resolution=resolution)
    light.require(CULL_LIGHTS, "shadow-volume culling")
    position = light.position
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = (lo + hi) / 2
    forward = target - position
    if not np.linalg.norm(forward) > 1e-9 * max(1.0, float(np.linalg.norm(hi - lo))):
        raise GridError("the point light sits at the centre of the receivers; a single light "
                        "frustum cannot see them all (use --light-dir or fewer --receivers)")
    frame = Grid.for_view(np.zeros((1, 3)), forward, resolution=1).grid_to_world[:3, :3]
    frame = frame / np.linalg.norm(frame, axis=0)
    local = (points - position) @ frame
    if not np.all(local[:, 2] > 0):
        raise GridError("receivers lie beside or behind the point light; a single light frustum "
                        "cannot see them all (use --light-dir or fewer --receivers)")
    spread = float(np.max(np.abs(local[:, :2]) / local[:, 2:3]))
    fov = 2.0 * math.degrees(math.atan(spread * 1.01 + 1e-9))
    if fov > MAX_POINT_FOV:
        raise GridError(f"the receivers span {fov:.0f} degrees from the point light, more than "
                        f"{MAX_POINT_FOV:g}; use --light-dir or fewer --receivers")
    return Grid.for_perspective(position, target, fov, points=points, resolution=resolution)


def to_light_space(grid: Grid, points: np.ndarray) -> np.ndarray:
    """World (N, 3) -> (u, v, s) (N, 3): grid columns and the projective third coordinate."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = np.c_[pts, np.ones(len(pts))] @ grid.world_to_grid.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :3] / h[:, 3:4]


def from_light_space(grid: Grid, uvs: np.ndarray) -> np.ndarray:
    """(u, v, s) (N, 3) -> world (N, 3)."""
    uvs = np.asarray(uvs, dtype=np.float64).reshape(-1, 3)
    h = np.c_[uvs, np.ones(len(uvs))] @ grid.grid_to_world.T
    return h[:, :3] / h[:, 3:4]


def light_plane(grid: Grid, axis: int, value: float) -> np.ndarray:
    """(4,) world plane of light-space coordinate ``axis`` (0 u, 1 v, 2 s) equal to ``value``."""
    m = grid.world_to_grid
    plane = m[axis] - value * m[3]
    return plane / np.linalg.norm(plane[:3])


def gradients(tris_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|grad s| over (u, v) (per column, inf for faces edge-on to the light) and the s extent."""
    e1 = tris_uvs[:, 1] - tris_uvs[:, 0]
    e2 = tris_uvs[:, 2] - tris_uvs[:, 0]
    n = np.cross(e1, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(n[:, 2] != 0, np.hypot(n[:, 0], n[:, 1]) / np.abs(n[:, 2]), np.inf)
    extent = tris_uvs[:, :, 2].max(axis=1) - tris_uvs[:, :, 2].min(axis=1)
    return slope, extent


def columns_touched(tris_uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Conservative footprint: every column whose closed square [i, i+1] x [j, j+1] meets a
    triangle's projection.

    Parameters
    ----------
    tris_uv : (M, 3, 2) float64
        Triangle corners in columns (u, v).

    Returns
    -------
    (triangle (P,) int64, column (P,) int64 = j * width + i), one row per touching pair; a
    separating-axis test (the square's two axes and the triangle's three edge normals) with a
    small tolerance towards touching.
    """
    tris_uv = np.asarray(tris_uv, dtype=np.float64).reshape(-1, 3, 2)
    finite = np.all(np.isfinite(tris_uv), axis=(1, 2))
    lo = np.ceil(tris_uv.min(axis=1)) - 1
    hi = np.floor(tris_uv.max(axis=1))
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    valid = finite & np.all(hi >= lo, axis=1)
    index = np.nonzero(valid)[0]
    if len(index) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lo_i, hi_i = lo[index].astype(np.int64), hi[index].astype(np.int64)
    span = hi_i - lo_i + 1
    counts = span[:, 0] * span[:, 1]
    out_t, out_c = [], []
    bounds = np.r_[0, np.cumsum(counts)]
    start = 0
    while start < len(index):
        stop = int(np.searchsorted(bounds, bounds[start] + _PAIR_CHUNK, side="right")) - 1
        stop = max(stop, start + 1)
        sel = slice(start, stop)
        c = counts[sel]
        t = np.repeat(index[sel], c)
        local = np.arange(int(c.sum())) - np.repeat(bounds[start:stop] - bounds[start], c)
        w = np.repeat(span[sel, 0], c)
        i = np.repeat(lo_i[sel, 0], c) + local % w
        j = np.repeat(lo_i[sel, 1], c) + local // w
        tri = tris_uv[t]
        centre = np.stack([i + 0.5, j + 0.5], axis=1)
        ok = np.ones(len(t), bool)
        for k in range(3):
            e = tri[:, (k + 1) % 3] - tri[:, k]
            normal = np.stack([-e[:, 1], e[:, 0]], axis=1)
            proj = np.einsum("nkc,nc->nk", tri, normal)
            radius = 0.5 * (np.abs(normal[:, 0]) + np.abs(normal[:, 1]))
            mid = np.einsum("nc,nc->n", centre, normal)
            slack = 1e-9 * (radius + np.abs(mid)) + 1e-300
            ok &= (mid - radius <= proj.max(axis=1) + slack) & (mid + radius >= proj.min(axis=1) - slack)
        out_t.append(t[ok])
        out_c.append((j * width + i)[ok])
        start = stop
    return np.concatenate(out_t), np.concatenate(out_c)


def centre_depths(tris_uvs: np.ndarray, tri: np.ndarray, col: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """For (triangle, column) pairs: does the triangle cover the column centre (closed test), and
    its s there."""
    t = tris_uvs[tri]
    p = np.stack([col % width + 0.5, col // width + 0.5], axis=1)
    a, b, c = t[:, 0, :2], t[:, 1, :2], t[:, 2, :2]

    def edge(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        return (p1[:, 0] - p0[:, 0]) * (p[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p[:, 0] - p0[:, 0])

    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    area = w0 + w1 + w2
    inside = ((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))
    inside &= area != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w0 * t[:, 0, 2] + w1 * t[:, 1, 2] + w2 * t[:, 2, 2]) / area
    return inside, s


def dilate(mask: np.ndarray) -> np.ndarray:
    """3 x 3 dilation of a (H, W) bool mask."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    grown = out.copy()
    grown[:, 1:] |= out[:, :-1]
    grown[:, :-1] |= out[:, 1:]
    return grown
