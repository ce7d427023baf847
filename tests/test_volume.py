"""Volumes from solid slicemaps against trimesh's exact mesh volumes, and the error bound."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from slicemap_cli import formats
from slicemap_cli.effects.volume import boundary_voxels, estimate_volume, voxel_centroid
from slicemap_cli.errors import SlicemapError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene, load_scene
from slicemap_cli.slicemap import Slicemap
from slicemap_cli.voxelize import voxelize

#: Watertight meshes of ../shared/scenes (SOURCES.md), with the loader's path.
SHARED_WATERTIGHT = [
    "classic/nefertiti.obj",
    "classic/igea_tris.ply",
    "gltf/Duck.glb",
    "gltf/BoxTextured/BoxTextured.gltf",
    "gltf/BoxTextured-Embedded/BoxTextured.gltf",
    "gltf/BoxInterleaved.glb",
]


def exact_volume(path) -> tuple[float, np.ndarray]:
    """trimesh's own load (node transforms applied) -> (signed volume, centre of mass)."""
    mesh = trimesh.load(path, force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # glTF repeats vertices along UV seams
    assert mesh.is_watertight, path
    return float(mesh.volume), np.asarray(mesh.center_mass)


# -- the bit arithmetic against scipy ----------------------------------------------------------


@pytest.mark.parametrize("shape", [(32, 5, 3), (64, 70, 33), (96, 130, 17)])
@pytest.mark.parametrize("fraction", [0.03, 0.5, 0.97])
def test_boundary_and_centroid_match_scipy(shape, fraction):
    rng = np.random.default_rng(sum(shape) + int(fraction * 100))
    dense = rng.random(shape) < fraction
    grid = Grid(shape[2], shape[1], shape[0], np.eye(4))
    words = Slicemap.from_dense(dense, grid, "solid").words
    box = np.ones((3, 3, 3), bool)
    # border_value=0: voxels beyond the grid are clear, so set voxels on the edge count
    expected = ndimage.binary_dilation(dense, box) & ~ndimage.binary_erosion(dense, box, border_value=0)
    assert boundary_voxels(words) == int(expected.sum())
    k, j, i = np.nonzero(dense)
    assert np.allclose(voxel_centroid(words), [i.mean() + 0.5, j.mean() + 0.5, k.mean() + 0.5])


def test_empty_slicemap_has_no_volume_and_no_centroid():
    grid = Grid(4, 4, 32, np.eye(4))
    estimate = estimate_volume(Slicemap.empty(grid, "solid"))
    assert estimate.volume == 0 and estimate.boundary_voxels == 0 and estimate.centroid is None


def test_surface_slicemaps_are_refused():
    grid = Grid(4, 4, 32, np.eye(4))
    with pytest.raises(SlicemapError, match="'surface' slicemap.*--mode solid"):
        estimate_volume(Slicemap.empty(grid, "surface"))


# -- against exact volumes -------------------------------------------------------------------------


def _check(scene: Scene, exact: float, centre: np.ndarray, resolution: int, backend: str = "cpu"):
    grid = Grid.for_bounds(scene.bounds(), resolution=resolution)
    estimate = estimate_volume(voxelize(scene, grid, mode="solid", backend=backend))
    error = abs(estimate.volume - exact)
    assert error / exact <= 0.005, f"relative error {error / exact:.4%} at {resolution}^3"
    assert error <= estimate.error_bound, "the bound does not hold"
    assert np.linalg.norm(estimate.centroid - centre) <= 2 * float(grid.voxel_size.max())
    return estimate


def test_sample_creature_volume_within_half_a_percent(sample_scenes):
    path = sample_scenes / "creature.obj"
    exact, centre = exact_volume(path)
    _check(load_scene(path), exact, centre, 256)


def test_sphere_volume_and_bound_shrink_with_resolution():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.8)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    coarse = _check(scene, float(mesh.volume), mesh.center_mass, 64)
    fine = _check(scene, float(mesh.volume), mesh.center_mass, 128)
    # boundary voxels scale with the surface in voxel units: about 4x from 64 to 128 per side,
    # so the bound in world units about halves
    assert 0.4 < fine.error_bound / coarse.error_bound < 0.6


@pytest.mark.parametrize("name", SHARED_WATERTIGHT)
def test_shared_watertight_meshes_within_half_a_percent(shared_scenes, name):
    path = shared_scenes / name
    exact, centre = exact_volume(path)
    _check(load_scene(path), exact, centre, 256, backend="cpu")


@pytest.mark.gl
def test_gl_volume_matches(gl_ctx, sample_scenes):
    path = sample_scenes / "creature.obj"
    exact, centre = exact_volume(path)
    scene = load_scene(path)
    grid = Grid.for_bounds(scene.bounds(), resolution=256)
    estimate = estimate_volume(voxelize(scene, grid, mode="solid", backend="gl", ctx=gl_ctx))
    assert abs(estimate.volume - exact) / exact <= 0.005


# -- the command -----------------------------------------------------------------------------------


def test_cli_volume_of_a_scene_reports_objects(invoke, sample_scenes):
    path = sample_scenes / "creature.obj"
    exact, _ = exact_volume(path)
    result = invoke("volume", path, "--resolution", 128, "--backend", "cpu", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert abs(report["volume"] - exact) / exact <= 0.01
    assert report["error_bound"] >= abs(report["volume"] - exact)
    assert [o["name"] for o in report["objects"]] == ["creature"]
    assert report["objects"][0]["volume"] == report["volume"]


def test_cli_volume_per_object_voxelizes_each_alone(invoke, tmp_path):
    # two overlapping cubes: one solid slicemap of both cancels the overlap by parity; each
    # object alone keeps its own 1.0
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation((0.5, 0, 0))
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a", geom_name="a")
    scene.add_geometry(b, node_name="b", geom_name="b")
    path = tmp_path / "two.glb"
    scene.export(path)
    result = invoke("volume", path, "--resolution", 96, "--backend", "cpu", "--json")  # faces on voxel planes
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    volumes = sorted(o["volume"] for o in report["objects"])
    assert np.allclose(volumes, [1.0, 1.0], rtol=1e-9)
    assert np.isclose(report["volume"], 1.0, rtol=1e-9)  # 1.5 covered, 0.5 cancelled


def test_cli_volume_of_a_solid_slicemap_file(invoke, sample_scenes, tmp_path):
    path = sample_scenes / "creature.obj"
    exact, _ = exact_volume(path)
    scene = load_scene(path)
    solid = voxelize(scene, Grid.for_bounds(scene.bounds(), resolution=128), mode="solid", backend="cpu")
    target = formats.write(solid, tmp_path / "solid.npy")
    result = invoke("volume", target, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["kind"] == "slicemap" and report["voxels"] == solid.count()
    assert abs(report["volume"] - exact) / exact <= 0.01
    text = invoke("volume", target)
    assert "volume:" in text.stdout and "centroid:" in text.stdout


def test_cli_volume_refuses_a_surface_slicemap(invoke, sample_scenes, tmp_path):
    scene = load_scene(sample_scenes / "creature.obj")
    surface = voxelize(scene, Grid.for_bounds(scene.bounds(), resolution=32), mode="surface", backend="cpu")
    target = formats.write(surface, tmp_path / "surface.npy")
    result = invoke("volume", target)
    assert result.exit_code == 1
    assert "surface" in result.stderr and "--mode solid" in result.stderr


def test_cli_volume_help(invoke):
    result = invoke("volume", "--help")
    assert result.exit_code == 0 and "error bound" in result.stdout
