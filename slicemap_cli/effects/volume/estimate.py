"""Volume, centroid and an error bound from solid slicemaps.

A solid slicemap sets voxel (i, j, k) when its centre is inside a closed mesh (parity along the
column, see ``voxelize``). Its volume estimate is the set voxels times the voxel volume. The
estimate can only be wrong in voxels whose box straddles the surface: a voxel entirely inside is
set and one entirely outside is clear, so each straddling voxel adds an error of less than one
voxel volume. The bound reported here counts the **boundary voxels**: set voxels with at least
one clear voxel among their 26 neighbours, plus clear voxels with at least one set neighbour
(voxels beyond the grid count as clear). Where the surface is flat over the 3 x 3 x 3
neighbourhood of a voxel this catches every straddling voxel: if a plane n.x = d cuts the box of
a voxel with centre c, the neighbour c + sign(n) lies on the other side of the plane, because
|n.(c + sign(n)) - n.c| = |n|_1 is twice the largest offset of the box from its centre. The
6-neighbourhood would miss planes that cut a box near a corner. So::

    |volume - exact| <= error_bound = boundary_voxels * voxel_volume

for surfaces that are flat at the scale of 3 voxels. Finer detail (thin sheets, sharp needles
thinner than a voxel) can straddle voxels that no neighbour test sees.

On a fitted grid (each column its own depth range) a voxel of column (i, j) has volume
``voxel_volume * depth_scale()[j, i]`` and the neighbour test runs on boxes of different
heights, counting also the depths a column's range leaves out; see ``volume.fitted``.

numpy only: no GL, no click. ``object_volumes`` voxelizes, on GL or the CPU, through
``slicemap_cli.voxelize``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import GridError, SlicemapError
from ...grid import WORD_BITS, Grid
from ...scene import Scene, SceneObject
from ...slicemap import Slicemap, popcount

#: Rows per block when dilating, so that the temporaries stay near 8 x (D/32) x rows x W words.
_ROWS_PER_BLOCK = 64

_ALL = np.uint32(0xFFFFFFFF)

_BYTE_POPCOUNT = np.array([bin(v).count("1") for v in range(256)], dtype=np.uint8)

#: Per byte value: the sum of the positions (0..7) of its set bits, for centroids along w.
_BYTE_POSITION_SUM = np.array([sum(b for b in range(8) if v >> b & 1) for v in range(256)], dtype=np.uint16)


@dataclass(frozen=True)
class VolumeEstimate:
    """The volume of the set voxels of a solid slicemap.

    Attributes
    ----------
    volume : float
        ``voxels * voxel_volume``, in world units cubed.
    error_bound : float
        ``boundary_voxels * voxel_volume``: the largest error for surfaces that are flat at the
        scale of 3 voxels (see the module docstring).
    voxels : int
        Set voxels.
    boundary_voxels : int
        Set voxels with a clear 26-neighbour plus clear voxels with a set 26-neighbour.
    voxel_volume : float
        World volume of one voxel.
    centroid : (3,) float64 or None
        World centre of mass of the set voxels (uniform density); None when none is set.
    """

    volume: float
    error_bound: float
    voxels: int
    boundary_voxels: int
    voxel_volume: float
    centroid: np.ndarray | None

    @property
    def relative_error_bound(self) -> float:
        """``error_bound / volume`` (inf for an empty slicemap)."""
        return self.error_bound / self.volume if self.volume > 0 else float("inf")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready numbers."""
        return {
            "volume": self.volume,
            "error_bound": self.error_bound,
            "relative_error_bound": self.relative_error_bound if self.volume > 0 else None,
            "voxels": self.voxels,
            "boundary_voxels": self.boundary_voxels,
            "voxel_volume": self.voxel_volume,
            "centroid": None if self.centroid is None else [float(x) for x in self.centroid],
        }


def require_solid(slicemap: Slicemap, what: str = "slicemap") -> None:
    """Raise ``SlicemapError`` unless ``slicemap`` holds filled (solid) voxels."""
    if slicemap.mode != "solid":
        raise SlicemapError(
            f"{what} is a '{slicemap.mode}' slicemap; volumes and refraction need filled voxels: "
            "make one with 'slicemap voxelize --mode solid'"
        )


def estimate_volume(slicemap: Slicemap) -> VolumeEstimate:
    """Volume, centroid and error bound of a solid slicemap.

    Parameters
    ----------
    slicemap : Slicemap
        ``mode == 'solid'`` on an affine (orthographic) grid, regular or fitted.

    Raises
    ------
    SlicemapError
        The slicemap is not solid.
    GridError
        The grid is projective (voxels of different sizes).
    """
    require_solid(slicemap)
    grid = slicemap.grid
    if not grid.is_affine:
        raise GridError("volume needs an orthographic grid (all voxels the same size); this one is projective")
    voxel_volume = grid.voxel_volume
    if grid.is_fitted:
        from .fitted import fitted_volume

        terms = fitted_volume(slicemap.words, grid.column_range, grid.depth)
        centroid = None
        if terms["voxels"]:
            centroid = grid.base().to_world(terms["centroid"][None, :])[0]
        return VolumeEstimate(
            volume=terms["volume"] * voxel_volume,
            error_bound=terms["boundary_volume"] * voxel_volume,
            voxels=terms["voxels"],
            boundary_voxels=terms["boundary_voxels"],
            voxel_volume=voxel_volume,
            centroid=centroid,
        )
    voxels = slicemap.count()
    boundary = boundary_voxels(slicemap.words)
    centroid = None
    if voxels:
        centroid = grid.to_world(voxel_centroid(slicemap.words)[None, :])[0]
    return VolumeEstimate(
        volume=voxels * voxel_volume,
        error_bound=boundary * voxel_volume,
        voxels=voxels,
        boundary_voxels=boundary,
        voxel_volume=voxel_volume,
        centroid=centroid,
    )


def voxel_centroid(words: np.ndarray) -> np.ndarray:
    """Mean grid position (u, v, w) of the centres of the set voxels of ``words`` (D/32, H, W).

    Sums positions per word from byte lookups instead of unpacking to (D, H, W) bools, which
    would be 1 GiB at 1024^3. Returns (3,) float64; NaN when no voxel is set.
    """
    q, h, w = words.shape
    total = 0
    sums = np.zeros(3, dtype=np.float64)
    for start in range(0, h, _ROWS_PER_BLOCK):
        block = np.ascontiguousarray(words[:, start : start + _ROWS_PER_BLOCK], dtype="<u4")
        counts = popcount(block).astype(np.int64)  # (Q, rows, W)
        per_column = counts.sum(axis=0)
        total += int(per_column.sum())
        rows = np.arange(start, start + block.shape[1], dtype=np.float64)
        sums[0] += float((per_column.sum(axis=0) * np.arange(w)).sum())
        sums[1] += float((per_column.sum(axis=1) * rows).sum())
        as_bytes = block.view(np.uint8).reshape(q, block.shape[1], w, 4)
        # slice of bit b of byte t of word p is 32p + 8t + b
        within = _BYTE_POSITION_SUM[as_bytes].sum(axis=(1, 2), dtype=np.int64)  # (Q, 4)
        byte_counts = popcount_bytes(as_bytes).sum(axis=(1, 2), dtype=np.int64)  # (Q, 4)
        offsets = WORD_BITS * np.arange(q)[:, None] + 8 * np.arange(4)[None, :]
        sums[2] += float((within + byte_counts * offsets).sum())
    if total == 0:
        return np.full(3, np.nan)
    return sums / total + 0.5


def popcount_bytes(as_bytes: np.ndarray) -> np.ndarray:
    """Bit counts of a uint8 array (same shape, uint8)."""
    return _BYTE_POPCOUNT[as_bytes]


def boundary_voxels(words: np.ndarray) -> int:
    """Voxels that differ from at least one of their 26 neighbours (see the module docstring).

    ``dilate(S) & dilate(~S)`` with the 3 x 3 x 3 box, worked on the packed words: shifts of
    one bit along w (with carries between words), of one column along u and one row along v.
    Voxels beyond the grid are clear. ``words`` is (D/32, H, W) uint32.
    """
    words = np.asarray(words, dtype=np.uint32)
    q, h, w = words.shape
    count = 0
    for start in range(0, h, _ROWS_PER_BLOCK):
        stop = min(h, start + _ROWS_PER_BLOCK)
        lo, hi = max(0, start - 1), min(h, stop + 1)  # one halo row each side
        block = words[:, lo:hi]
        pad_before, pad_after = start - lo == 0, hi - stop == 0
        set_side = _dilate(block, pad_before, pad_after, outside=np.uint32(0))
        clear_side = _dilate(~block, pad_before, pad_after, outside=_ALL)
        inner = slice(start - lo, start - lo + (stop - start))
        both = set_side[:, inner] & clear_side[:, inner]
        count += int(popcount(both).sum(dtype=np.int64))
    return count


def _dilate(block: np.ndarray, edge_before: bool, edge_after: bool, outside: np.uint32) -> np.ndarray:
    """3x3x3 box dilation of packed bits; ``outside`` fills beyond the grid (0 or all ones).

    ``edge_before``/``edge_after``: the first/last row of ``block`` is the grid's edge (no halo
    row there), so the row beyond it is ``outside``.
    """
    fill_bit = np.uint32(int(outside) & 1)
    # along w: slice k sees k - 1 and k + 1, across word boundaries
    carry_down = np.empty_like(block)  # bit 31 of the word before, moved to bit 0
    carry_down[0] = fill_bit
    carry_down[1:] = block[:-1] >> np.uint32(31)
    carry_up = np.empty_like(block)  # bit 0 of the word after, moved to bit 31
    carry_up[-1] = fill_bit << np.uint32(31)
    carry_up[:-1] = block[1:] << np.uint32(31)
    out = block | (block << np.uint32(1)) | carry_down | (block >> np.uint32(1)) | carry_up
    del carry_down, carry_up
    # along u (axis 2)
    along_u = out.copy()
    along_u[:, :, 1:] |= out[:, :, :-1]
    along_u[:, :, :-1] |= out[:, :, 1:]
    along_u[:, :, 0] |= outside
    along_u[:, :, -1] |= outside
    # along v (axis 1)
    out = along_u.copy()
    out[:, 1:] |= along_u[:, :-1]
    out[:, :-1] |= along_u[:, 1:]
    if edge_before:
        out[:, 0] |= outside
    if edge_after:
        out[:, -1] |= outside
    return out


@dataclass(frozen=True)
class ObjectVolume:
    """One object's estimate, from voxelizing it alone on the shared grid."""

    object: SceneObject
    estimate: VolumeEstimate

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.object.id, "name": self.object.name, "watertight": self.object.watertight,
                **self.estimate.to_dict()}


def object_volumes(
    scene: Scene,
    grid: Grid,
    backend: str = "gl",
    ctx: Any = None,
    whole: Slicemap | None = None,
    timings: Any = None,
    fitted: bool = False,
) -> list[ObjectVolume]:
    """Per-object estimates: each object voxelized alone (solid) on ``grid``.

    ``fitted``: each object on ``grid.base()`` fitted to that object alone (``voxelize.fit_grid``).

    Objects are measured apart because parity runs per column over every crossing: two objects
    that overlap would cancel each other's voxels in one solid slicemap. ``whole`` (the solid
    slicemap of the entire scene on ``grid``) is reused for a one-object scene.
    """
    from ...voxelize import fit_grid, voxelize

    if whole is not None and len(scene.objects) == 1:
        return [ObjectVolume(scene.objects[0], estimate_volume(whole))]
    out = []
    for obj in scene.objects:
        if obj.face_count == 0:
            continue
        sub = _only(scene, obj)
        own = fit_grid(sub, grid.base(), "solid") if fitted else grid
        slicemap = voxelize(sub, own, mode="solid", backend=backend, ctx=ctx, timings=timings)
        out.append(ObjectVolume(obj, estimate_volume(slicemap)))
    return out


def _only(scene: Scene, obj: SceneObject) -> Scene:
    # Scene.select takes globs; object names may contain glob characters, so cut the rows here.
    rows = slice(obj.first_face, obj.first_face + obj.face_count)
    kept = SceneObject(obj.id, obj.name, 0, obj.face_count, obj.base_color, obj.opacity,
                       obj.alpha_mode, obj.watertight)
    return Scene(scene.vertices, scene.faces[rows], scene.face_object[rows], [kept], scene.source,
                 scene.sha256, list(scene.warnings))
