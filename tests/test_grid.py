"""Grids: regular, any-direction orthographic and perspective; mapping and metadata."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from slicemap_cli import formats
from slicemap_cli.errors import GridError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import Slicemap


def test_for_bounds_cube_gives_exactly_n_cubed_and_fills_the_box():
    grid = Grid.for_bounds([[0, 0, 0], [0.3, 0.3, 0.3]], resolution=96)
    assert grid.shape == (96, 96, 96)
    assert np.allclose(grid.world_bounds(), [[0, 0, 0], [0.3, 0.3, 0.3]])


@pytest.mark.parametrize("axis, along", [("x", 0), ("y", 1), ("z", 2)])
def test_axis_frames_are_right_handed_and_look_along_the_axis(axis, along):
    grid = Grid.for_bounds([[0, 0, 0], [1, 2, 3]], axis=axis, resolution=30)
    m = grid.grid_to_world[:3, :3]
    assert np.linalg.det(m) > 0
    assert np.argmax(np.abs(m[:, 2])) == along and m[along, 2] > 0


def test_for_view_frame_and_fit():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(500, 3))
    direction = np.array([1.0, -2.0, 0.5])
    grid = Grid.for_view(points, direction, up=(0, 0, 1), resolution=64)
    axes = grid.grid_to_world[:3, :3] / grid.voxel_size
    assert np.allclose(axes.T @ axes, np.eye(3), atol=1e-12) and np.linalg.det(axes) > 0
    assert np.allclose(axes[:, 2], direction / np.linalg.norm(direction))
    uvw = grid.to_grid(points)
    assert uvw.min() >= -1e-9
    assert uvw[:, 0].max() <= grid.width + 1e-9 and uvw[:, 2].max() <= grid.depth + 1e-9
    assert max(grid.width, grid.height, grid.view["requested_depth"]) == 64


def test_for_view_refuses_up_parallel_to_the_view():
    with pytest.raises(GridError, match="parallel"):
        Grid.for_view(np.zeros((2, 3)), (0, 0, 1), up=(0, 0, 2))


@pytest.mark.parametrize("spacing", ["linear", "ndc"])
def test_perspective_round_trip_and_columns_are_rays_from_the_eye(spacing):
    eye = np.array([0.5, 0.3, -4.0])
    grid = Grid.for_perspective(eye, (0, 0, 0), fov=40, near=1.0, far=9.0, resolution=64, spacing=spacing)
    rng = np.random.default_rng(2)
    uvw = rng.uniform([0, 0, 0], [64, 64, 64], size=(200, 3))
    world = grid.to_world(uvw)
    assert np.allclose(grid.to_grid(world), uvw, atol=1e-9)
    # a column's points all lie on one ray from the eye
    column = grid.to_world(np.c_[np.full(8, 10.5), np.full(8, 20.5), np.linspace(0, 64, 8)])
    rays = (column - eye) / np.linalg.norm(column - eye, axis=1, keepdims=True)
    assert np.allclose(rays, rays[0], atol=1e-12)
    # slice 0 starts on the near plane and the last ends on the far plane (eye depth)
    forward = -eye / np.linalg.norm(eye)
    depth_of = lambda w: float((grid.to_world([[32, 32, w]])[0] - eye) @ forward)
    assert depth_of(0) == pytest.approx(1.0) and depth_of(64) == pytest.approx(9.0)
    middle = depth_of(32)
    assert middle == pytest.approx(5.0 if spacing == "linear" else 1 / (0.5 / 1.0 + 0.5 / 9.0))


@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
def test_perspective_grid_survives_every_format(tmp_path, ext):
    grid = Grid.for_perspective((0, 0, -3), (0, 0, 0), fov=50, near=0.5, far=6, size=(20, 12, 40))
    rng = np.random.default_rng(5)
    slicemap = Slicemap.from_dense(rng.random(grid.shape) < 0.2, grid, "solid")
    slicemap.write(tmp_path / f"p.{ext}")
    again = formats.read(tmp_path / f"p.{ext}")
    assert again.equals(slicemap) and again.grid.slice_mapping == "eye_linear"
    points = rng.uniform(-1, 1, size=(100, 3))
    assert np.array_equal(again.grid.voxel_of(points)[0], grid.voxel_of(points)[0])
    assert np.array_equal(again.occupied_at(points), slicemap.occupied_at(points))


@pytest.mark.gl
@pytest.mark.parametrize("spacing", ["linear", "ndc"])
def test_perspective_solid_is_exact_at_voxel_centres(gl_ctx, scan, spacing):
    from slicemap_cli.voxelize import voxelize

    centre, radius = np.array([0.2, -0.1, 0.3]), 1.0
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.vertices += centre
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_perspective((0.5, 0.3, -4), (0, 0, 0), fov=40, points=scene.vertices, resolution=64, spacing=spacing)
    dense = voxelize(scene, grid, mode="solid", ctx=gl_ctx).to_dense()
    k, j, i = np.meshgrid(*(np.arange(n) + 0.5 for n in grid.shape), indexing="ij")
    world = grid.to_world(np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1))
    distance = np.linalg.norm(world - centre, axis=1).reshape(grid.shape)
    # The icosphere lies between radius cos(edge angle) and radius: decide outside that shell.
    assert not np.any(dense & (distance > radius))
    assert not np.any(~dense & (distance < radius * 0.999))
    assert dense.sum() > 1000


@pytest.mark.gl
def test_perspective_gl_matches_cpu_with_geometry_behind_the_eye(gl_ctx, scan):
    from slicemap_cli.voxelize.cpu import voxelize_cpu
    from slicemap_cli.voxelize.ties import ambiguous_cpu
    from slicemap_cli.slicemap import popcount
    from slicemap_cli.voxelize import grid_triangles, voxelize

    # A floor that reaches behind the eye: clipped to the half-space in front of it.
    floor = trimesh.creation.box(bounds=[[-20, -1.1, -20], [20, -1.0, 20]])
    ball = trimesh.creation.icosphere(subdivisions=3)
    mesh = trimesh.util.concatenate([floor, ball])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_perspective((0, 2, -5), (0, 0, 0), fov=60, near=1.0, far=30.0, resolution=64)
    for mode in ("surface", "solid"):
        gl_words = voxelize(scene, grid, mode=mode, ctx=gl_ctx).words
        vertices, faces = grid_triangles(scene, grid)
        tris = vertices.astype(np.float64)[faces]
        cpu = voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio)
        ties = ambiguous_cpu(tris, grid.width, grid.height, grid.depth, mode, eye_linear_ratio=grid.eye_linear_ratio)
        assert popcount(cpu).sum() > 0
        assert popcount((gl_words ^ cpu) & ~ties).sum() == 0
