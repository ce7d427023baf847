"""Signed distance fields on a slicemap grid: exact to a scene's triangles, or from bits alone.

``signed_distance(scene, grid)`` gives, at every voxel centre within ``band`` voxels of the
surface, the exact Euclidean distance to the nearest triangle (world units, float32 of a float64
computation), negative inside. The sign comes from the solid slicemap of the same grid (parity
at voxel centres, ``--robust``: the three-axis vote). Beyond the band the value is
``±band_width`` (the band's edge, as OpenVDB's level-set background), or with ``band=None``
(``--band all``) exact everywhere too: beyond a 2-voxel exact band, the distance to the triangle
of the closest band voxel (an exact Euclidean distance transform of the band) is an upper bound
U, and every 8^3 block of such voxels is then measured against each triangle whose bounding box
lies within the block's largest U of the block (a provable superset of the triangles that can be
nearest; ``exact_cpu.refine_far_cpu``).

``distance_from_bits(slicemap)`` is for users who only have voxels: the exact Euclidean
distance transform of the set voxels' centres, d = e - h/2 outside and -(e - h/2) inside, with e
the distance to the nearest voxel centre of the other kind and h the smallest voxel edge, so
that two neighbouring voxels of different kinds get -h/2 and +h/2 (the zero level on the face
between them).

Values are float32 (D, H, W), indexed ``[k, j, i]`` as ``Slicemap.to_dense()``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from ..errors import GridError
from ..grid import Grid
from ..scene import Scene
from ..slicemap import Slicemap
from ..timings import Progress, Timings

#: Exact band, in voxels, that ``--band all`` propagates from.
ALL_SEED_BAND = 2.0

#: Largest grid (voxels) an SDF is made for: a float32 field and its int32 triangle ids.
MAX_VOXELS = 1 << 31


@dataclass
class DistanceField:
    """A signed distance field on ``grid``.

    Attributes
    ----------
    values : (D, H, W) float32
        Signed distance at voxel centres, world units, negative inside.
    band : float or None
        Band half-width in voxels (None: every voxel holds its distance).
    band_width : float
        ``band`` x ``voxel_edge`` in world units (the clamp beyond the band); for band None, the
        largest |value|.
    voxel_edge : float
        The grid's smallest voxel edge.
    source : str
        'triangles' (exact) or 'bits' (distance transform of a slicemap).
    """

    grid: Grid
    values: np.ndarray
    band: Optional[float]
    band_width: float
    voxel_edge: float
    source: str
    meta: dict[str, Any] = field(default_factory=dict)

    def metadata(self) -> dict[str, Any]:
        """What the files carry besides the values (JSON-able)."""
        return {"grid": self.grid.to_metadata(), "band_voxels": self.band, "band_width": self.band_width,
                "voxel_edge": self.voxel_edge, "source": self.source, "units": "world",
                "sign": "negative inside", "meta": self.meta}

    @property
    def in_band(self) -> np.ndarray:
        """(D, H, W) bool: the voxels whose value is a distance (not the clamp)."""
        if self.band is None:
            return np.ones(self.values.shape, dtype=bool)
        return np.abs(self.values) < np.float32(self.band_width)


def check_grid(grid: Grid, what: str) -> None:
    """Refuse the grids a distance field cannot be made on: perspective and fitted ones."""
    if grid.is_fitted:
        raise GridError(f"{what} needs a regular grid, not a fitted one (--grid fitted); resample it first "
                        f"(slicemap convert IN OUT.exr --resample)")
    if not grid.is_affine or grid.eye_linear_ratio != 1.0:
        raise GridError(f"{what} needs an orthographic grid: voxel distances on a perspective grid are not "
                        f"one length; resample it first (slicemap convert IN OUT.exr --resample)")
    if grid.width * grid.height * grid.depth > MAX_VOXELS:
        raise GridError(f"{what}: a {grid.width}x{grid.height}x{grid.depth} grid is over 2^31 voxels; "
                        f"use a smaller --resolution")


def band_boxes(tri: np.ndarray, grid: Grid, radius: float) -> np.ndarray:
    """(F, 6) int64 [i0, i1, j0, j1, k0, k1]: the voxels whose centres can lie within ``radius``
    (world) of each triangle, clipped to the grid; empty ranges have i1 < i0."""
    w2g = grid.world_to_grid
    flat = tri.reshape(-1, 3) @ w2g[:3, :3].T + w2g[:3, 3]
    uvw = flat.reshape(-1, 3, 3)
    # a world step of length r moves grid coordinate a by at most r * |row a of world_to_grid|
    grow = radius * np.linalg.norm(w2g[:3, :3], axis=1)
    low = uvw.min(axis=1) - grow
    high = uvw.max(axis=1) + grow
    dims = np.array([grid.width, grid.height, grid.depth])
    first = np.clip(np.ceil(low - 0.5), 0, dims)
    last = np.clip(np.floor(high - 0.5), -1, dims - 1)
    last = np.where(first > dims - 1, -1, last)
    boxes = np.empty((len(tri), 6), dtype=np.int64)
    boxes[:, 0::2] = first
    boxes[:, 1::2] = last
    return boxes


def unsigned_band(tri: np.ndarray, grid: Grid, radius: float, backend: str = "cpu", ctx: Any = None,
                  timings: Timings | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    """(dist, ids, path): exact unsigned distance (D, H, W) float32, inf beyond ``radius``, the
    nearest triangle's index (int32, -1 beyond), and which code ran ('cpu' or 'gl')."""
    timings = timings if timings is not None else Timings()
    boxes = band_boxes(tri, grid, radius)
    if backend == "gl":
        from .gl_exact import band_distance_gl

        with timings.timed("distance"):
            found = band_distance_gl(tri, boxes, grid, radius, ctx)
        if found is not None:
            return found[0], found[1], "gl"
    from .exact_cpu import SLAB, band_distance_cpu

    with timings.timed("distance"):
        dist = np.full(grid.shape, np.inf, dtype=np.float32)
        ids = np.full(grid.shape, -1, dtype=np.int32)
        valid = (boxes[:, 1] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 2]) & (boxes[:, 5] >= boxes[:, 4])
        faces = np.nonzero(valid)[0]
        slabs = -(-grid.depth // SLAB)
        first, last = boxes[faces, 4] // SLAB, boxes[faces, 5] // SLAB
        counts = last - first + 1
        order = np.repeat(faces, counts)
        slab_of = np.repeat(first, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        sort = np.argsort(slab_of, kind="stable")
        order, slab_of = order[sort], slab_of[sort]
        starts = np.searchsorted(slab_of, np.arange(slabs + 1))
        band_distance_cpu(tri, boxes, order.astype(np.int64), starts.astype(np.int64),
                          np.ascontiguousarray(grid.grid_to_world), float(radius), grid.width, grid.height,
                          grid.depth, dist, ids)
    return dist, ids, "cpu"


def signed_distance(
    scene: Scene,
    grid: Grid,
    band: Optional[float] = 3.0,
    backend: str = "cpu",
    robust: bool = False,
    ctx: Any = None,
    timings: Timings | None = None,
    progress: Progress | None = None,
) -> DistanceField:
    """The signed distance field of ``scene`` on ``grid`` (see the module docstring).

    Parameters
    ----------
    band : float or None
        Half-width of the exact band in voxels (of the smallest edge); None: every voxel.
    backend : {'gl', 'cpu'}
        Where the solid voxelization and the distances run (GL compute; numba).
    robust : bool
        Sign from the three-axis parity vote (meshes that are not watertight).
    """
    from ..voxelize import voxelize, voxelize_robust

    check_grid(grid, "a signed distance field")
    if band is not None and not band > 0:
        raise GridError(f"--band must be positive, got {band}")
    timings = timings if timings is not None else Timings()
    edge = float(np.min(grid.voxel_size))
    seed = band if band is not None else ALL_SEED_BAND
    tri = np.ascontiguousarray(scene.vertices[scene.faces], dtype=np.float64)
    if robust:
        solid, _ = voxelize_robust(scene, grid, backend=backend, ctx=ctx, timings=timings, progress=progress)
    else:
        solid = voxelize(scene, grid, mode="solid", backend=backend, ctx=ctx, timings=timings, progress=progress)
    dist, ids, path = unsigned_band(tri, grid, seed * edge, backend, ctx, timings)
    inside = solid.to_dense()
    with timings.timed("sign"):
        if band is None:
            dist = _propagate(dist, ids, tri, grid)
            width = float(dist.max()) if dist.size else 0.0
        else:
            width = band * edge
            np.minimum(dist, np.float32(width), out=dist)
        values = np.where(inside, -dist, dist).astype(np.float32)
    meta = {"source": scene.source or None, "source_sha256": scene.sha256 or None, "distance_path": path,
            "sign": "robust vote" if robust else "solid parity"}
    return DistanceField(grid, values, band, width, edge, "triangles", {k: v for k, v in meta.items() if v})


def _propagate(dist: np.ndarray, ids: np.ndarray, tri: np.ndarray, grid: Grid) -> np.ndarray:
    """Every voxel's exact distance: the band's, and beyond it the distance to the triangle of the
    nearest band voxel (exact EDT indices) as an upper bound, then refined exactly."""
    from scipy.ndimage import distance_transform_edt

    from .exact_cpu import REFINE_BLOCK, distance_to_ids_cpu, refine_far_cpu

    seeded = ids >= 0
    if not seeded.any():
        raise GridError("no triangle lies within the grid: the distance field would be empty")
    spacing = np.linalg.norm(grid.grid_to_world[:3, :3], axis=0)[::-1]  # (k, j, i) axes
    nearest = distance_transform_edt(~seeded, sampling=spacing, return_distances=False, return_indices=True)
    far = ~seeded
    owner = ids[nearest[0][far], nearest[1][far], nearest[2][far]]
    k, j, i = np.nonzero(far)
    points = grid.to_world(np.stack([i + 0.5, j + 0.5, k + 0.5], axis=1).astype(np.float64))
    out = dist.copy()
    bound = np.empty(len(owner), dtype=np.float64)
    distance_to_ids_cpu(np.ascontiguousarray(points), tri, owner.astype(np.int64), bound)
    # the bound made exact: blocks of far voxels, each measured against every triangle that can
    # be nearer than the bound (exact_cpu.refine_far_cpu)
    block = (k // REFINE_BLOCK * (-(-grid.height // REFINE_BLOCK)) + j // REFINE_BLOCK) \
        * (-(-grid.width // REFINE_BLOCK)) + i // REFINE_BLOCK
    order = np.argsort(block, kind="stable")
    starts = np.searchsorted(block[order], np.unique(block), side="left")
    starts = np.append(starts, len(order)).astype(np.int64)
    exact = np.empty(len(order), dtype=np.float64)
    refine_far_cpu(np.ascontiguousarray(points[order]), np.ascontiguousarray(bound[order]), starts, tri,
                   np.ascontiguousarray(tri.min(axis=1)), np.ascontiguousarray(tri.max(axis=1)), exact)
    far_values = np.empty(len(order), dtype=np.float64)
    far_values[order] = exact
    out[far] = far_values.astype(np.float32)
    return out


def distance_from_bits(slicemap: Slicemap, band: Optional[float] = 3.0) -> DistanceField:
    """The signed distance transform of ``slicemap``'s bits (see the module docstring)."""
    from scipy.ndimage import distance_transform_edt

    grid = slicemap.grid
    check_grid(grid, "a distance field")
    if band is not None and not band > 0:
        raise GridError(f"--band must be positive, got {band}")
    inside = slicemap.to_dense()
    edge = float(np.min(grid.voxel_size))
    spacing = np.linalg.norm(grid.grid_to_world[:3, :3], axis=0)[::-1]
    if inside.all() or not inside.any():
        raise GridError("the slicemap is " + ("full" if inside.all() else "empty") +
                        ": it has no surface to measure a distance to")
    outside = distance_transform_edt(~inside, sampling=spacing)  # to the nearest set centre
    within = distance_transform_edt(inside, sampling=spacing)    # to the nearest unset centre
    values = np.where(inside, -(within - edge / 2), outside - edge / 2).astype(np.float32)
    if band is None:
        width = float(np.abs(values).max())
    else:
        width = band * edge
        np.clip(values, np.float32(-width), np.float32(width), out=values)
    return DistanceField(grid, values, band, width, edge, "bits",
                         {"source": slicemap.meta.get("source"), "mode": slicemap.mode})
