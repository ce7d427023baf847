"""The counting rule on the CPU: blockers and transmittance at arbitrary world points, the same
lookup the render's fragment shader does per pixel (see the package docstring)."""
from __future__ import annotations

import math

import numpy as np

from ...errors import SlicemapError
from ...grid import WORD_BITS, Grid
from ...slicemap import Slicemap, popcount
from .layers import LightMaps, check_solid_light_grid

#: Most slices the receiver-plane correction may move a receiver towards the light: beyond it a
#: surface is so steep to the light (grazing, N.L near 0) that it is barely lit anyway.
RECEIVER_PLANE_MAX_SLICES = 8.0


def receiver_depth(grid: Grid, points: np.ndarray, normals: np.ndarray | None,
                   max_shift: float = RECEIVER_PLANE_MAX_SLICES) -> np.ndarray:
    """(N,) slice coordinate w each receiver counts its blockers from.

    Without ``normals`` this is the point's own w. With them (N, 3, any orientation) it is w
    moved towards the light to where the point's own plane crosses its column's centre line,
    by at most ``max_shift`` slices (of the base grid, on a fitted one); see the module docstring.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    w = grid.to_grid(pts)[:, 2]
    if normals is None or max_shift <= 0:
        return w
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    base = grid.base()
    # The plane n.x = n.p in homogeneous grid coordinates: pi_grid = grid_to_world^T pi_world.
    planes = np.c_[n, -np.sum(n * pts, axis=1)] @ base.grid_to_world
    with np.errstate(invalid="ignore", divide="ignore"):
        uvw = base.to_grid(pts)
        uv = np.floor(uvw[:, :2]) + 0.5
        s = -(planes[:, 0] * uv[:, 0] + planes[:, 1] * uv[:, 1] + planes[:, 3]) / planes[:, 2]
        centre = base.slice_coordinate(np.where(np.isfinite(s), s, -1e30))
        most = np.full(len(pts), float(max_shift))
        if grid.is_fitted:
            # Both depths into the column's own slices; the cap stays max_shift base slices
            # (how far a steep surface's centre-line crossing lies is geometric).
            near, far, _ = grid._column_of(uvw)
            scale = grid.depth / (far - near)
            centre = (centre - near) * scale
            most = np.nan_to_num(most * scale, nan=0.0)
        shift = np.clip(np.nan_to_num(w - centre, nan=0.0, posinf=np.inf), 0.0, most)
    return w - shift


def transmittance_at(
    maps: LightMaps,
    points: np.ndarray,
    bias: float = 1.0,
    normals: np.ndarray | None = None,
    max_shift: float = RECEIVER_PLANE_MAX_SLICES,
) -> tuple[np.ndarray, np.ndarray]:
    """T and the blocker counts at world points, on the CPU (the same rule as the shader).

    Parameters
    ----------
    points : (N, 3) float
    bias : float
        Slices skipped before each point's own; see the module docstring.
    normals : (N, 3) float, optional
        The receivers' surface normals, for the receiver-plane correction (``receiver_depth``);
        without them the rule uses the points' own depth, as ``render_shadows(receiver_plane=False)``.

    Returns
    -------
    T : (N,) float64
    counts : (L, N) int64
        Blockers per layer.
    """
    check_bias(bias)
    grid = maps.grid
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    uvw = grid.to_grid(pts)
    n_points = len(uvw)
    counts = np.zeros((len(maps.layers), n_points), dtype=np.int64)
    # behind a perspective grid's eye the division flips the columns: such points are outside
    front = pts @ grid.world_to_grid[3, :3] + grid.world_to_grid[3, 3] > 0
    w = receiver_depth(grid, pts, normals, max_shift)
    with np.errstate(invalid="ignore"):
        inside = front & (uvw[:, 0] >= 0) & (uvw[:, 1] >= 0) & (uvw[:, 0] < grid.width) & (uvw[:, 1] < grid.height)
        limit = np.clip(np.floor(w - bias), 0, grid.depth)
    limit = np.where(np.isfinite(limit), limit, 0).astype(np.int64)
    sel = np.nonzero(inside)[0]
    i = np.floor(uvw[sel, 0]).astype(np.int64)
    j = np.floor(uvw[sel, 1]).astype(np.int64)
    # mask[q] keeps the bits of word q below the point's limit: all, some or none of them.
    first = np.arange(grid.words)[:, None] * WORD_BITS
    keep = np.clip(limit[sel][None, :] - first, 0, WORD_BITS).astype(np.uint64)
    masks = ((np.uint64(1) << keep) - np.uint64(1)).astype(np.uint32)
    for index, layer in enumerate(maps.layers):
        words = layer.slicemap.words[:, j, i]  # (Q, n)
        counts[index, sel] = popcount(words & masks).sum(axis=0, dtype=np.int64)
    t = np.ones(n_points, dtype=np.float64)
    for index, alpha in enumerate(maps.alphas):
        n = counts[index]
        t *= np.where(n > 0, (1.0 - alpha) ** n if alpha < 1.0 else 0.0, 1.0)
    return t, counts


def check_bias(bias: float) -> None:
    if not (math.isfinite(bias) and bias >= 0):
        raise SlicemapError(f"bias must be a number of slices >= 0, got {bias}")



def solid_slice_length(grid: Grid) -> float:
    """World length of one slice along a light grid's depth axis: the w axis of an orthographic
    grid, (far - near) / D along a perspective grid's view axis."""
    if grid.is_affine:
        return float(np.linalg.norm(grid.grid_to_world[:3, 2]))
    return (float(grid.view["far"]) - float(grid.view["near"])) / grid.depth


def solid_depth_at(slicemap: Slicemap, points: np.ndarray) -> np.ndarray:
    """(N,) float64 d_light: the inside length, world units, of the light ray reaching each
    point through a light-space solid slicemap (the rule of ``shadow.solid.glsl``, on the CPU).

    For a point with light-grid coordinates (u, v, w) in column (floor(u), floor(v)): the set
    slices k < floor(w) of that column, plus w - floor(w) when the point's own voxel is set,
    times the length of a slice along the ray (``solid_slice_length``, over the cosine to a
    spot's axis). 0 outside the columns or behind a spot's eye; w is clamped to [0, D].
    """
    grid = slicemap.grid
    check_solid_light_grid(grid)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(pts), dtype=np.float64)
    front = pts @ grid.world_to_grid[3, :3] + grid.world_to_grid[3, 3] > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        uvw = grid.to_grid(pts)
        inside = front & (uvw[:, 0] >= 0) & (uvw[:, 1] >= 0) & (uvw[:, 0] < grid.width) & (uvw[:, 1] < grid.height)
    sel = np.nonzero(inside & np.all(np.isfinite(uvw), axis=1))[0]
    if not len(sel):
        return out
    w = np.clip(uvw[sel, 2], 0.0, grid.depth)
    own = np.floor(w).astype(np.int64)
    i = np.floor(uvw[sel, 0]).astype(np.int64)
    j = np.floor(uvw[sel, 1]).astype(np.int64)
    words = slicemap.words[:, j, i]  # (Q, n)
    first = np.arange(grid.words)[:, None] * WORD_BITS
    keep = np.clip(own[None, :] - first, 0, WORD_BITS).astype(np.uint64)
    masks = ((np.uint64(1) << keep) - np.uint64(1)).astype(np.uint32)
    count = popcount(words & masks).sum(axis=0).astype(np.float64)
    q = np.minimum(own // WORD_BITS, grid.words - 1)
    own_set = (own < grid.depth) & (((words[q, np.arange(len(sel))] >> (own % WORD_BITS).astype(np.uint32)) & 1) == 1)
    count += np.where(own_set, w - own, 0.0)
    along = np.full(len(sel), solid_slice_length(grid))
    if not grid.is_affine:
        eye = np.asarray(grid.view["eye"], dtype=np.float64)
        axis = np.asarray(grid.view["target"], dtype=np.float64) - eye
        ray = pts[sel] - eye
        along *= np.linalg.norm(ray, axis=1) / np.maximum(ray @ (axis / np.linalg.norm(axis)), 1e-30)
    out[sel] = count * along
    return out
