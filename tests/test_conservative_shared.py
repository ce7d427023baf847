"""Conservative GL voxelization on every mesh of ../shared/scenes: recall 1.0, precision >= 0.98
against the exact triangle/box test (slicemap_cli.voxelize.conservative_cpu), at 128^3 and 256^3."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from slicemap_cli.voxelize.conservative_cpu import conservative_cpu
from slicemap_cli.grid import Grid
from slicemap_cli.scene import load_scene
from slicemap_cli.slicemap import popcount

vox = importlib.import_module("slicemap_cli.voxelize")

MESHES = [
    "classic/stanford-bunny.obj", "classic/nefertiti.obj", "classic/igea_tris.ply", "classic/dragon_vrip.ply",
    "gltf/2CylinderEngine.glb", "gltf/CesiumMilkTruck.glb", "gltf/Duck.glb", "gltf/DragonAttenuation.glb",
    "gltf/BoxTextured/BoxTextured.gltf", "gltf/BoxTextured-Embedded/BoxTextured.gltf", "gltf/BoxInterleaved.glb",
]


@pytest.mark.gl
@pytest.mark.parametrize("name", MESHES)
def test_conservative_recall_and_precision_on_shared_meshes(gl_ctx, shared_scenes, name):
    scene = load_scene(shared_scenes / name)
    for resolution in (128, 256):
        grid = Grid.for_bounds(scene.bounds(), resolution=resolution)
        gl_words = vox.voxelize(scene, grid, mode="conservative", ctx=gl_ctx).words
        vertices, faces = vox.grid_triangles(scene, grid)
        exact = conservative_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth)
        hit = int(popcount(gl_words & exact).sum())
        recall = hit / int(popcount(exact).sum())
        precision = hit / int(popcount(gl_words).sum())
        print(f"{name} {resolution}^3: recall {recall:.6f} precision {precision:.6f}")
        assert recall == 1.0, f"{name} at {resolution}: recall {recall}"
        assert precision >= 0.98, f"{name} at {resolution}: precision {precision}"


@pytest.mark.gl
@pytest.mark.parametrize("name", MESHES)
def test_fitted_conservative_recall_and_precision_on_shared_meshes(gl_ctx, shared_scenes, name):
    """The same on a grid fitted to the conservative rule, against the exact clipping method."""
    from slicemap_cli.voxelize.conservative_cpu import conservative_fitted_cpu

    scene = load_scene(shared_scenes / name)
    grid = vox.fit_grid(scene, Grid.for_bounds(scene.bounds(), resolution=128), mode="conservative")
    gl_words = vox.voxelize(scene, grid, mode="conservative", ctx=gl_ctx).words
    vertices, faces = vox.grid_triangles(scene, grid)
    exact = conservative_fitted_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth,
                                    grid.column_range)
    hit = int(popcount(gl_words & exact).sum())
    recall = hit / int(popcount(exact).sum())
    precision = hit / int(popcount(gl_words).sum())
    print(f"{name} fitted 128: gain {grid.depth_gain():.1f} recall {recall:.6f} precision {precision:.6f}")
    assert recall == 1.0, f"{name}: recall {recall}"
    assert precision >= 0.98, f"{name}: precision {precision}"
