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

from scenes import icosphere_scene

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


# -- fitted grids --------------------------------------------------------------------------------


def _fitted_volume_module():
    from slicemap_cli.effects.volume import fitted as volume_fitted

    return volume_fitted


@pytest.mark.parametrize("shape", [(32, 5, 3), (64, 70, 33)])
@pytest.mark.parametrize("fraction", [0.03, 0.5, 0.97])
def test_fitted_terms_reduce_to_the_regular_ones_for_full_ranges(shape, fraction):
    # a fitted grid whose every column spans [0, D] is the regular grid: same count, centroid and
    # boundary (the 26-neighbourhood, scipy above), and no uncovered depths
    rng = np.random.default_rng(sum(shape) + int(fraction * 100))
    dense = rng.random(shape) < fraction
    grid = Grid(shape[2], shape[1], shape[0], np.eye(4))
    words = Slicemap.from_dense(dense, grid, "solid").words
    ranges = np.stack([np.zeros(shape[1:]), np.full(shape[1:], shape[0])]).astype(np.float32)
    terms = _fitted_volume_module().fitted_volume(words, ranges, shape[0])
    box = np.ones((3, 3, 3), bool)
    expected = ndimage.binary_dilation(dense, box) & ~ndimage.binary_erosion(dense, box, border_value=0)
    assert terms["boundary_voxels"] == int(expected.sum()) and terms["virtual_boundary_voxels"] == 0
    assert terms["boundary_volume"] == pytest.approx(float(expected.sum()))
    k, j, i = np.nonzero(dense)
    assert terms["voxels"] == dense.sum() and terms["volume"] == pytest.approx(float(dense.sum()))
    assert np.allclose(terms["centroid"], [i.mean() + 0.5, j.mean() + 0.5, k.mean() + 0.5])


def test_fitted_volume_weights_each_column_by_its_depth_scale():
    # one set voxel per column, in two columns of different heights, one empty column
    grid = Grid(3, 1, 32, np.diag([2.0, 3.0, 5.0, 1.0])).fitted(
        np.array([[[0.0, 4.0, np.nan]], [[32.0, 12.0, np.nan]]], dtype=np.float32))
    dense = np.zeros((32, 1, 3), bool)
    dense[0, 0, 0] = dense[31, 0, 1] = True
    estimate = estimate_volume(Slicemap.from_dense(dense, grid, "solid"))
    # column 0: scale 1 (voxel 30.0); column 1: scale 8 / 32 (voxel 7.5)
    assert estimate.volume == pytest.approx(30.0 + 7.5) and estimate.voxels == 2
    # volume-weighted mean of the world centres: (0.5, 0.5, 0.5) and (1.5, 0.5, 4 + 31.5 / 4)
    expected = (30.0 * np.array([1.0, 1.5, 2.5]) + 7.5 * np.array([3.0, 1.5, 5 * (4 + 31.5 / 4)])) / 37.5
    assert np.allclose(estimate.centroid, expected)


@pytest.mark.parametrize("name, resolution", [("creature", 128), ("sphere", 64), ("sphere", 128)])
def test_fitted_volume_against_trimesh_is_as_good_as_regular(sample_scenes, name, resolution):
    from slicemap_cli.voxelize import fit_grid

    if name == "creature":
        exact, centre = exact_volume(sample_scenes / "creature.obj")
        scene = load_scene(sample_scenes / "creature.obj")
    else:
        scene, mesh = icosphere_scene(5, 0.8)
        exact, centre = float(mesh.volume), np.asarray(mesh.center_mass)
    base = Grid.for_bounds(scene.bounds(), resolution=resolution)
    regular = _check(scene, exact, centre, resolution)
    grid = fit_grid(scene, base, "solid")
    fitted = estimate_volume(voxelize(scene, grid, mode="solid", backend="cpu"))
    error, regular_error = abs(fitted.volume - exact), abs(regular.volume - exact)
    print(f"{name} {resolution}: fitted error {error / exact:.4%} bound {fitted.relative_error_bound:.2%}, "
          f"regular error {regular_error / exact:.4%} bound {regular.relative_error_bound:.2%}")
    assert error / exact <= 0.005 and error <= fitted.error_bound
    assert error <= max(regular_error, 2e-4 * exact)  # tighter than regular, or both tiny
    assert fitted.error_bound <= 1.05 * regular.error_bound
    assert np.linalg.norm(fitted.centroid - centre) <= 2 * float(base.voxel_size.max())


@pytest.mark.parametrize("size", [(64, 64, 32), (40, 40, 32)])
def test_fitted_bound_covers_every_misclassified_point(size):
    # independent oracle: a million random points in the base box, inside/outside from the
    # convex polyhedron's half-spaces, against the voxel each maps to (none where a column's
    # range leaves the depth out): the volume of the misclassified points is at least the
    # volume error and must stay under the bound
    from slicemap_cli.voxelize import fit_grid

    scene, mesh = icosphere_scene(3, 1.0)
    base = Grid.for_bounds([[-1, -1, -1], [1, 1, 1]], size=size)
    grid = fit_grid(scene, base, "solid")
    solid = voxelize(scene, grid, mode="solid", backend="cpu")
    estimate = estimate_volume(solid)
    normals = mesh.face_normals
    offsets = np.einsum("ij,ij->i", normals, mesh.vertices[mesh.faces[:, 0]])
    rng = np.random.default_rng(7)
    n = 1_000_000
    points = base.to_world(rng.uniform(0, 1, (n, 3)) * [base.width, base.height, base.depth])
    inside = np.concatenate([(p @ normals.T - offsets).max(axis=1) < 0 for p in np.array_split(points, 200)])
    ijk, in_grid = grid.voxel_of(points)
    occupied = np.zeros(n, bool)
    occupied[in_grid] = solid.occupied(ijk[in_grid])
    box_volume = base.voxel_volume * base.width * base.height * base.depth
    wrong = float((inside != occupied).mean()) * box_volume
    assert abs(estimate.volume - mesh.volume) <= wrong + 4 * box_volume / np.sqrt(n)
    print(f"{size}: misclassified volume {wrong:.4f}, bound {estimate.error_bound:.4f}")
    assert wrong < estimate.error_bound
    # the uncovered depths matter: without them the bound would be the real voxels' alone
    terms = _fitted_volume_module().fitted_volume(solid.words, grid.column_range, grid.depth)
    assert terms["virtual_boundary_voxels"] > 0


@pytest.mark.parametrize("source", ["file", "scene"])
def test_cli_volume_of_a_fitted_slicemap(invoke, sample_scenes, tmp_path, source):
    path = sample_scenes / "creature.obj"
    exact, _ = exact_volume(path)
    if source == "file":
        target = tmp_path / "fitted.exr"
        made = invoke("-q", "voxelize", path, "--grid", "fitted", "--mode", "solid", "-r", 128,
                      "--backend", "cpu", "-o", target)
        assert made.exit_code == 0, made.output
        args = [target]
    else:
        args = [path, "--grid", "fitted", "-r", 128, "--backend", "cpu"]
    result = invoke("volume", *args, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["grid"]["fitted"]["mean_depth_gain"] > 1
    assert abs(report["volume"] - exact) / exact <= 0.005
    assert report["error_bound"] >= abs(report["volume"] - exact)
    # independent of estimate_volume: per-column counts from the file's bits times the column's
    # voxel volume, (far - near) / D of the base one
    if source == "file":
        sm = formats.read(target)
        near, far = sm.grid.column_range.astype(np.float64)
        per_column = sm.grid.voxel_volume * (far - near) / sm.grid.depth
        assert report["volume"] == pytest.approx(float(np.nansum(sm.column_counts() * per_column)), rel=1e-12)
    assert "depth fitted per column" in invoke("volume", *args).stdout


def test_cli_volume_refuses_a_fitted_perspective_slicemap(invoke, tmp_path):
    base = Grid.for_perspective((0, 0, -4.0), (0, 0, 0), fov=40, near=1.0, far=9.0, resolution=32)
    ranges = np.stack([np.full((32, 32), 2.0), np.full((32, 32), 9.0)]).astype(np.float32)
    target = formats.write(Slicemap.empty(base.fitted(ranges), "solid"), tmp_path / "p.npy")
    result = invoke("volume", target)
    assert result.exit_code != 0 and "orthographic" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
