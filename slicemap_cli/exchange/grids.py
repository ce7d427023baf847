"""Slicemaps on world axes: alignment tests, world-ordered dense arrays, resampling.

.binvox and .vox store a dense block of cubic voxels on the world axes and nothing else, so a
slicemap goes there only when its grid is affine, each grid axis runs along a world axis
(either sign: grids seen along -x are fine) and its voxels are cubes. Any other grid (a rotated
``Grid.for_view`` grid, a perspective grid, ``--size`` with stretched voxels) is refused, or on
request resampled: every voxel of a new axis-aligned grid over the old grid's world box takes
the value of the old voxel that contains its centre (nearest neighbour by voxel centres).

Arrays here are indexed ``xyz[x, y, z]`` (world axes) unless they say otherwise.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..grid import AXIS_FRAMES, Grid, round_up_depth, transform_points
from ..io.registry import fail
from ..slicemap import Slicemap
from .base import Options

log = logging.getLogger(__name__)

#: Relative size under which a grid matrix entry counts as zero (float noise from for_view).
_ZERO = 1e-9

#: Target voxels resampled per numpy batch: bounds the temporaries to ~100 MB.
_BATCH = 1 << 21


@dataclass(frozen=True)
class Alignment:
    """How an axis-aligned grid sits on the world axes.

    Attributes
    ----------
    world_axis : (3,) int
        World axis (0 = x, 1 = y, 2 = z) that grid axis u, v, w runs along.
    sign : (3,) int
        +1 where the grid axis runs along the world axis, -1 where against it.
    edge : (3,) float64
        Voxel edge along u, v, w.
    """

    world_axis: np.ndarray
    sign: np.ndarray
    edge: np.ndarray

    @property
    def cubic(self) -> bool:
        return bool(np.allclose(self.edge, self.edge[0], rtol=1e-9, atol=0))


def alignment(grid: Grid) -> Alignment | None:
    """The grid's ``Alignment``, or None when it is not affine and axis-aligned."""
    if not grid.is_affine or grid.eye_linear_ratio != 1.0:
        return None
    matrix = grid.grid_to_world[:3, :3]
    nonzero = np.abs(matrix) > _ZERO * np.abs(matrix).max()
    if not (np.all(nonzero.sum(axis=0) == 1) and np.all(nonzero.sum(axis=1) == 1)):
        return None
    world_axis = np.argmax(nonzero, axis=0)
    entries = matrix[world_axis, np.arange(3)]
    return Alignment(world_axis, np.sign(entries).astype(np.int64), np.abs(entries))


#: What ``describe_misfit`` says of a fitted grid.
FITTED_MISFIT = "fitted (each column has its own depth range)"


def describe_misfit(grid: Grid) -> str | None:
    """Why a grid cannot go into a cubic-voxel world format ('rotated ...'), or None if it can."""
    if grid.is_fitted:
        return FITTED_MISFIT
    if not grid.is_affine or grid.eye_linear_ratio != 1.0:
        return "a perspective grid"
    found = alignment(grid)
    if found is None:
        direction = grid.view.get("direction")
        shown = f" (view direction {_vector(direction)})" if direction is not None else ""
        return f"rotated against the world axes{shown}"
    if not found.cubic:
        return "made of non-cubic voxels (" + " x ".join(f"{e:.6g}" for e in found.edge) + ")"
    return None


def natural_edge(grid: Grid) -> float:
    """Voxel edge a resampled grid gets by default: the smallest edge of the source's voxels.

    For a perspective grid, the voxel at the grid's centre is measured.
    """
    if grid.is_affine:
        return float(grid.voxel_size.min())
    centre = np.array([grid.width, grid.height, grid.depth], dtype=np.float64) / 2
    steps = np.eye(3) * 0.5
    edges = np.linalg.norm(grid.to_world(centre + steps) - grid.to_world(centre - steps), axis=1)
    return float(edges.min())


def resample(slicemap: Slicemap, voxel_size: float | None = None, axis: str = "z") -> Slicemap:
    """Nearest-neighbour resampling into an axis-aligned world grid of cubic voxels.

    Parameters
    ----------
    slicemap : Slicemap
        On any grid, perspective included.
    voxel_size : float, optional
        Edge of the new voxels; default ``natural_edge(slicemap.grid)``.
    axis : str
        View axis of the new grid ('x', 'y' or 'z').

    Returns
    -------
    Slicemap
        On ``Grid.for_bounds(old grid's world box, axis, voxel_size=...)``; a new voxel is set
        when the old voxel containing its centre is set.
    """
    source = slicemap.grid
    edge = float(voxel_size) if voxel_size is not None else natural_edge(source)
    target = Grid.for_bounds(source.world_bounds(), axis=axis, voxel_size=edge)
    # One matrix from target grid coordinates to source grid coordinates, so each batch is a
    # single product (plus a divide for perspective sources); a source whose slices are not
    # linear in grid_to_world's third coordinate (eye_linear) goes through the world instead.
    linear = source.slice_mapping == "linear" and not source.is_fitted
    to_source = source.world_to_grid @ target.grid_to_world if linear else None
    dims = np.array([source.width, source.height, source.depth])
    total = target.width * target.height * target.depth
    flat = np.zeros(total, dtype=bool)  # (D, H, W) order, C-contiguous
    for start in range(0, total, _BATCH):
        index = np.arange(start, min(start + _BATCH, total), dtype=np.int64)
        k, rest = np.divmod(index, target.height * target.width)
        j, i = np.divmod(rest, target.width)
        centres = np.stack([i, j, k], axis=1).astype(np.float64) + 0.5
        uvw = transform_points(to_source, centres) if to_source is not None else source.to_grid(target.to_world(centres))
        # closed-box rule (docs/FORMAT.md): a centre on the far face of a grid (or of a fitted
        # column's range) belongs to the last voxel
        inside = np.all((uvw >= 0) & (uvw <= dims), axis=1)
        ijk = np.minimum(np.floor(np.where(inside[:, None], uvw, 0)).astype(np.int64), dims - 1)
        flat[start:start + len(index)] = slicemap.occupied(ijk) & inside
    dense = flat.reshape(target.shape)
    meta = dict(slicemap.meta, resampled_from=source.to_metadata())
    out = Slicemap.from_dense(dense, target, slicemap.mode, meta)
    log.info(
        "resampled the %s grid (%s) into an axis-aligned world grid: %s, nearest voxel centre; "
        "%d voxels set, %d before",
        "fitted" if source.is_fitted else "perspective" if not source.is_affine
        else "rotated" if alignment(source) is None else "stretched",
        source.describe(), target.describe(), out.count(), slicemap.count(),
    )
    return out


def prepare(slicemap: Slicemap, options: Options, where: str, target: str | None = None) -> Slicemap:
    """Apply ``--resample`` where it is asked for or needed.

    Parameters
    ----------
    target : str, optional
        Name of a format that carries only axis-aligned cubic-voxel grids ('.binvox'); a grid
        that does not fit is resampled with ``options.resample`` and refused without it.
        None: the format carries any grid, so only an explicit ``options.resample`` resamples.

    Raises
    ------
    FormatError
        ``target`` cannot carry the grid and ``options.resample`` is off; the message says why
        and what ``--resample`` would do.
    """
    misfit = describe_misfit(slicemap.grid)
    if options.resample and (misfit is not None or options.voxel_size is not None):
        return resample(slicemap, options.voxel_size, options.axis)
    if options.resample:
        log.debug("%s: the grid is already axis-aligned with cubic voxels; not resampled", where)
    if target is not None and misfit is not None:
        edge = options.voxel_size or natural_edge(slicemap.grid)
        raise fail(
            where,
            f"{target} holds only axis-aligned grids of cubic voxels and this grid is {misfit}; "
            f"pass --resample to resample it into an axis-aligned world grid of voxel size "
            f"{edge:.6g} (nearest voxel centre), or write a format that keeps "
            + ("fitted grids (.exr, .npy, .u32; .ply points; .obj, .glb, .ply boxes)"
               if slicemap.grid.is_fitted else "any grid (.exr, .npy, .u32, .npz)"),
        )
    return slicemap


def one_lattice(slicemap: Slicemap, options: Options, where: str, target: str) -> Slicemap:
    """For formats that store one regular lattice but any ``grid_to_world`` (dense .npy, .npz):
    a fitted slicemap is resampled with ``options.resample`` and refused without it; any other
    grid goes through ``prepare`` (resampled only when asked).

    Raises
    ------
    FormatError
        A fitted grid without ``options.resample``; the message says what would work.
    """
    if slicemap.grid.is_fitted and not options.resample:
        edge = options.voxel_size or natural_edge(slicemap.grid)
        raise fail(
            where,
            f"{target} holds one regular lattice and this slicemap's depth is fitted per column; "
            f"pass --resample to resample it into an axis-aligned world grid of voxel size {edge:.6g} "
            f"(nearest voxel centre), or write a format that keeps fitted grids (.exr, .npy, .u32; "
            f".ply points; .obj, .glb, .ply boxes)",
        )
    return prepare(slicemap, options, where)


def world_dense(slicemap: Slicemap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The voxels of an axis-aligned slicemap on world axes.

    Returns
    -------
    xyz : (X, Y, Z) bool
        ``xyz[x, y, z]``; x, y, z count voxels from the grid's minimum world corner.
    origin : (3,) float64
        World position of that corner.
    edge : (3,) float64
        Voxel edge along world x, y, z.

    Raises
    ------
    ValueError
        The grid is not axis-aligned (call ``prepare`` first).
    """
    grid = slicemap.grid
    found = alignment(grid)
    if found is None:
        raise ValueError("world_dense needs an axis-aligned grid")
    grid_axis_of_world = np.argsort(found.world_axis)
    xyz = world_array(slicemap, slicemap.to_dense())
    return xyz, grid.world_bounds()[0], found.edge[grid_axis_of_world]


def world_array(slicemap: Slicemap, dense: np.ndarray) -> np.ndarray:
    """Any (D, H, W) array of an axis-aligned slicemap (``to_dense`` order) on world axes
    [x, y, z], as ``world_dense`` puts the voxels."""
    found = alignment(slicemap.grid)
    if found is None:
        raise ValueError("world_array needs an axis-aligned grid")
    ijk = dense.transpose(2, 1, 0)  # [i, j, k]
    grid_axis_of_world = np.argsort(found.world_axis)
    xyz = ijk.transpose(grid_axis_of_world)
    for world in range(3):
        if found.sign[grid_axis_of_world[world]] < 0:
            xyz = np.flip(xyz, axis=world)
    return np.ascontiguousarray(xyz)


def from_world_dense(
    xyz: np.ndarray,
    origin: np.ndarray,
    edge: np.ndarray | float,
    axis: str = "z",
    mode: str = "surface",
    meta: dict[str, Any] | None = None,
) -> Slicemap:
    """A slicemap looking along world ``axis`` from voxels on world axes.

    Parameters
    ----------
    xyz : (X, Y, Z) bool
        ``xyz[x, y, z]``, counted from ``origin``.
    origin : (3,) float
        World position of voxel (0, 0, 0)'s minimum corner.
    edge : float or (3,) float
        Voxel edge(s) along world x, y, z.

    Returns
    -------
    Slicemap
        Grid axes u, v, w along world ``AXIS_FRAMES[axis]``, slice 0 at the minimum of
        ``axis``; the depth is padded with empty slices up to a multiple of 32.
    """
    frame = AXIS_FRAMES[axis]
    xyz = np.asarray(xyz, dtype=bool)
    edges = np.broadcast_to(np.asarray(edge, dtype=np.float64), (3,))
    ijk = xyz.transpose(frame)
    width, height, requested = ijk.shape
    depth = round_up_depth(requested)
    matrix = np.eye(4)
    matrix[:3, :3] = 0.0
    for grid_axis, world in enumerate(frame):
        matrix[world, grid_axis] = edges[world]
    matrix[:3, 3] = np.asarray(origin, dtype=np.float64)
    grid = Grid(width, height, depth, matrix, {"kind": "axis", "axis": axis, "requested_depth": int(requested)})
    dense = np.zeros(grid.shape, dtype=bool)
    dense[:requested] = ijk.transpose(2, 1, 0)
    if requested != depth:
        log.debug("depth padded from %d to %d slices (a multiple of 32)", requested, depth)
    return Slicemap.from_dense(dense, grid, mode, meta)


def _vector(values: Any) -> str:
    return "(" + ", ".join(f"{float(v):.3g}" for v in values) + ")"
