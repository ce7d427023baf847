"""The counting rule on the CPU: blockers and transmittance at arbitrary world points, the same
lookup the render's fragment shader does per pixel (see the package docstring)."""
from __future__ import annotations

import math

import numpy as np

from ...errors import SlicemapError
from ...grid import WORD_BITS, Grid
from ...slicemap import popcount
from .layers import LightMaps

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

