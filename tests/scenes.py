"""Scene builders and comparisons that several test files share (one copy each).

Meshes come from trimesh's creation module or from seeded numpy, never from the code under
test; comparisons measure the GL backend against the CPU rules outside the tie mask.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import trimesh
from hypothesis import strategies as st

from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import popcount
from slicemap_cli.voxelize import grid_triangles, voxelize
from slicemap_cli.voxelize.cpu import voxelize_cpu
from slicemap_cli.voxelize.ties import ambiguous_cpu


def box_mesh(lo: Sequence[float] | float, hi: Sequence[float] | float) -> trimesh.Trimesh:
    """The closed box [lo, hi] (a scalar means the same on every axis)."""
    lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (3,))
    hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (3,))
    return trimesh.creation.box(bounds=[lo, hi])


def box_scene(lo: Sequence[float] | float = 0.25, hi: Sequence[float] | float = 0.75) -> Scene:
    mesh = box_mesh(lo, hi)
    return Scene.from_arrays(mesh.vertices, mesh.faces, name="box")


def box_triangles(lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """(12, 3, 3) float64 corners of the box's triangles."""
    mesh = box_mesh(lo, hi)
    return np.asarray(mesh.vertices, dtype=np.float64)[mesh.faces]


def write_box_obj(path: Path, lo: Sequence[float] | float = (0, 0, 0), hi: Sequence[float] | float = (1, 1, 1)) -> Path:
    box_mesh(lo, hi).export(path)
    return path


def icosphere_scene(subdivisions: int = 3, radius: float = 1.0) -> tuple[Scene, trimesh.Trimesh]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Scene.from_arrays(mesh.vertices, mesh.faces, name="sphere"), mesh


@st.composite
def random_meshes(draw: Any, kinds: Sequence[str] = ("hull", "soup")) -> Scene:
    """A convex hull of random points, or a soup of random triangles ("flat": all facing +z)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    kind = draw(st.sampled_from(list(kinds)))
    if kind == "hull":
        mesh = trimesh.convex.convex_hull(rng.normal(size=(draw(st.integers(4, 40)), 3)))
        return Scene.from_arrays(mesh.vertices, mesh.faces)
    count = draw(st.integers(1, 60))
    tris = rng.uniform(-1, 1, size=(count, 3, 3))
    if kind == "flat":  # triangles facing the view: flat columns
        tris[:, :, 2] = rng.uniform(-1, 1, size=(count, 1))
    return Scene.from_arrays(tris.reshape(-1, 3), np.arange(count * 3).reshape(-1, 3))


def gl_cpu_disagreement(scene: Scene, grid: Grid, mode: str, gl_ctx: Any) -> tuple[int, int, int]:
    """(voxels that differ outside the tie mask, tie voxels, CPU set voxels): the GL backend
    against the CPU rules on the same grid (regular, fitted or perspective)."""
    gl_words = voxelize(scene, grid, mode=mode, backend="gl", ctx=gl_ctx).words
    vertices, faces = grid_triangles(scene, grid)
    tris = vertices.astype(np.float64)[faces]
    cpu = voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio, grid.column_range)
    ties = ambiguous_cpu(tris, grid.width, grid.height, grid.depth, mode,
                         eye_linear_ratio=grid.eye_linear_ratio, column_range=grid.column_range)
    differ = (gl_words ^ cpu) & ~ties
    return int(popcount(differ).sum()), int(popcount(ties).sum()), int(popcount(cpu).sum())
