"""``slicemap convert`` and slicemap_cli.exchange, checked with third-party readers.

Every foreign file is read back by someone else's code (trimesh, the ``binvox`` package, pyvox,
midvoxio, numpy) and compared voxel for voxel with expectations derived here from the bits, not
from the code under test.
"""
from __future__ import annotations

import json
import os
import struct

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from trimesh.exchange.binvox import load_binvox, parse_binvox

from slicemap_cli import exchange
from slicemap_cli.cli.main import cli
from slicemap_cli.errors import FormatError
from slicemap_cli.exchange import mesh as mesh_module
from slicemap_cli.grid import Grid
from slicemap_cli.slicemap import Slicemap


# -- helpers -------------------------------------------------------------------------------

def random_slicemap(grid: Grid, fill: float = 0.3, seed: int = 0) -> Slicemap:
    rng = np.random.default_rng(seed)
    return Slicemap.from_dense(rng.random(grid.shape) < fill, grid)


def dyadic_grid(axis: str = "z") -> Grid:
    """8 x 6 x 5 voxels of 0.25 (exact in float32 and in decimal), depth padded to 32 slices."""
    return Grid.for_bounds([[-1.0, 0.5, 2.0], [1.0, 2.0, 3.25]], axis=axis, voxel_size=0.25)


def rotated_grid() -> Grid:
    corners = np.array([[0, 0, 0], [1, 0.6, 0.4], [0.2, 1, 0.3], [0.5, 0.5, 1]], dtype=float)
    return Grid.for_view(corners, direction=(1, 1, 0.5), resolution=12)


def xyz_of(slicemap: Slicemap) -> np.ndarray:
    """World-ordered [x, y, z] voxels of a for_bounds grid, from the frames in grid.py's docs."""
    ijk = slicemap.to_dense().transpose(2, 1, 0)  # [i, j, k]
    axis = slicemap.grid.view["axis"]
    # grid u, v, w follow world axes (z: x y z), (x: y z x), (y: z x y)
    frame = {"z": (0, 1, 2), "x": (1, 2, 0), "y": (2, 0, 1)}[axis]
    return ijk.transpose(np.argsort(frame))


def run(*args: str) -> "object":
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result


def save(slicemap: Slicemap, path) -> str:
    slicemap.write(str(path))
    return str(path)


def boundary_face_count(dense: np.ndarray) -> int:
    padded = np.pad(dense, 1)
    return int(sum(np.count_nonzero(np.diff(padded.astype(np.int8), axis=a)) for a in range(3)))


# -- binvox ----------------------------------------------------------------------------------

@pytest.mark.parametrize("axis", ["z", "x"])
def test_binvox_matches_trimesh_loader_voxel_for_voxel(tmp_path, axis):
    sm = random_slicemap(dyadic_grid(axis), seed=1)
    source = save(sm, tmp_path / "in.npy")
    result = run("convert", source, tmp_path / "out.binvox")
    assert result.exit_code == 0, result.output
    assert "padded" in result.stderr and "cube" in result.stderr

    with open(tmp_path / "out.binvox", "rb") as fp:
        grid = load_binvox(fp)
    with open(tmp_path / "out.binvox", "rb") as fp:
        header = parse_binvox(fp)
    expected = xyz_of(sm)
    n = max(expected.shape)
    cube = np.zeros((n, n, n), dtype=bool)
    cube[: expected.shape[0], : expected.shape[1], : expected.shape[2]] = expected
    assert tuple(header.shape) == (n, n, n)
    assert np.array_equal(grid.matrix, cube)
    np.testing.assert_array_equal(header.translate, sm.grid.world_bounds()[0])
    assert header.scale == pytest.approx(0.25 * n, rel=1e-15)

    # binvox's own placement (centre of voxel i: translate + scale * (i + 0.5) / n) lands in
    # a set voxel of the slicemap for every set binvox voxel, and the counts agree.
    idx = np.argwhere(grid.matrix)
    centres = header.translate + header.scale * (idx + 0.5) / n
    assert sm.occupied_at(centres).all()
    assert len(idx) == sm.count()


def test_binvox_read_by_the_binvox_package(tmp_path):
    binvox_pkg = pytest.importorskip("binvox")
    sm = random_slicemap(dyadic_grid(), seed=2)
    exchange.write(sm, tmp_path / "out.binvox")
    model = binvox_pkg.Binvox.read(str(tmp_path / "out.binvox"), mode="dense")
    expected = xyz_of(sm)
    n = max(expected.shape)
    assert list(model.dims) == [n, n, n]
    assert model.data[: expected.shape[0], : expected.shape[1], : expected.shape[2]].tolist() == expected.tolist()
    assert model.data.sum() == expected.sum()
    assert model.translate == pytest.approx(list(sm.grid.world_bounds()[0]), abs=0)
    assert model.scale == pytest.approx(0.25 * n)


def test_binvox_written_by_the_binvox_package_reads_back(tmp_path):
    binvox_pkg = pytest.importorskip("binvox")
    rng = np.random.default_rng(3)
    data = rng.random((10, 10, 10)) < 0.4
    model = binvox_pkg.Binvox(data, [10, 10, 10], [1.0, -2.0, 0.5], 5.0, "xyz", "dense")
    model.write(str(tmp_path / "theirs.binvox"))
    result = run("convert", tmp_path / "theirs.binvox", tmp_path / "ours.npy")
    assert result.exit_code == 0, result.output
    back = Slicemap.read(tmp_path / "ours.npy")
    assert back.count() == data.sum()
    centres = np.array([1.0, -2.0, 0.5]) + 0.5 * (np.argwhere(data) + 0.5)
    assert back.occupied_at(centres).all()
    assert np.allclose(back.grid.voxel_size, 0.5)


def test_binvox_non_cubic_dims_read_as_trimesh_reads_them(tmp_path):
    rng = np.random.default_rng(4)
    xyz = rng.random((4, 5, 6)) < 0.5
    rle = trimesh.voxel.runlength.dense_to_rle(xyz.transpose(0, 2, 1).ravel(), dtype=np.uint8)
    data = trimesh.exchange.binvox.binvox_bytes(np.asarray(rle, np.uint8), (4, 5, 6), (0, 0, 0), 6.0)
    (tmp_path / "odd.binvox").write_bytes(data)
    with open(tmp_path / "odd.binvox", "rb") as fp:
        theirs = load_binvox(fp).matrix
    ours = exchange.read(tmp_path / "odd.binvox")
    assert np.array_equal(theirs, xyz)
    assert np.array_equal(xyz_of(ours)[:4, :5, :6], xyz)


def test_binvox_round_trip_through_the_cli(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=5)
    run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.binvox")
    result = run("convert", tmp_path / "a.binvox", tmp_path / "b.npy")
    assert result.exit_code == 0, result.output
    back = Slicemap.read(tmp_path / "b.npy")
    ijk = np.argwhere(sm.to_dense())[:, ::-1]
    assert back.count() == sm.count()
    assert back.occupied_at(sm.grid.to_world(ijk + 0.5)).all()


def test_binvox_truncated_is_one_line_error(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=6)
    exchange.write(sm, tmp_path / "a.binvox")
    (tmp_path / "cut.binvox").write_bytes((tmp_path / "a.binvox").read_bytes()[:-2])
    result = run("convert", tmp_path / "cut.binvox", tmp_path / "b.npy")
    assert result.exit_code == 1
    assert "voxels" in result.stderr and len(result.stderr.strip().splitlines()) == 1


# -- .vox --------------------------------------------------------------------------------------

def vox_box(sm: Slicemap) -> np.ndarray:
    """The bounding box of the set voxels on world axes: what a .vox keeps."""
    xyz = xyz_of(sm)
    idx = np.argwhere(xyz)
    low, high = idx.min(axis=0), idx.max(axis=0) + 1
    return xyz[low[0]:high[0], low[1]:high[1], low[2]:high[2]]


def test_vox_single_model_read_by_pyvox(tmp_path):
    pyvox_parser = pytest.importorskip("pyvox.parser")
    sm = random_slicemap(dyadic_grid(), seed=7)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.vox")
    assert result.exit_code == 0, result.output
    parsed = pyvox_parser.VoxParser(str(tmp_path / "a.vox")).parse()
    assert len(parsed.models) == 1
    model = parsed.models[0]
    expected = vox_box(sm)
    assert tuple(model.size) == expected.shape
    got = np.zeros(expected.shape, dtype=bool)
    for voxel in model.voxels:
        assert voxel.c == 1
        got[voxel.x, voxel.y, voxel.z] = True
    assert np.array_equal(got, expected)
    assert len(model.voxels) == sm.count()


def _midvoxio_union(path) -> np.ndarray:
    """Compose midvoxio's parsed models with MagicaVoxel's rule: v lands at t + v - size // 2."""
    parser = pytest.importorskip("midvoxio.parser")
    vox = parser.Parser(str(path)).parse()
    if vox.nshps:
        child_of = {trn.child_node_id: trn for trn in vox.ntrns}
        placed = []
        for shape in vox.nshps:
            trn = child_of[shape.node_id]
            t = np.array([int(v) for v in trn.frames[0].get("_t", "0 0 0").split()])
            for model in shape.models:
                size = np.array(vox.sizes[model.id])
                voxels = np.array(vox.voxels[model.id])[:, :3].astype(np.int64)
                placed.append(t + voxels - size // 2)
        cells = np.concatenate(placed)
    else:
        cells = np.array(vox.voxels[0])[:, :3].astype(np.int64)
    cells -= cells.min(axis=0)
    out = np.zeros(cells.max(axis=0) + 1, dtype=bool)
    out[tuple(cells.T)] = True
    return out


def test_vox_over_256_is_split_into_models_read_by_midvoxio(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [300, 5, 40]], size=(300, 5, 40))
    rng = np.random.default_rng(8)
    dense = rng.random(grid.shape) < 0.02
    dense[0, 0, 0] = dense[39, 4, 299] = True  # the set voxels span all 300 along x
    sm = Slicemap.from_dense(dense, grid)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.vox")
    assert result.exit_code == 0, result.output
    assert "split into 2 models" in result.stderr
    parser = pytest.importorskip("midvoxio.parser")
    vox = parser.Parser(str(tmp_path / "a.vox")).parse()
    box = vox_box(sm)
    assert box.shape[0] == 300
    assert [tuple(s) for s in vox.sizes[:2]] == [(256, 5, box.shape[2]), (44, 5, box.shape[2])]
    assert np.array_equal(_midvoxio_union(tmp_path / "a.vox"), box)


def test_vox_round_trip_keeps_the_set_voxels(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [270, 3, 20]], size=(270, 3, 20))
    sm = random_slicemap(grid, fill=0.05, seed=9)
    exchange.write(sm, tmp_path / "a.vox")
    back = exchange.read(tmp_path / "a.vox")
    assert np.allclose(back.grid.voxel_size, 1.0)
    assert np.array_equal(xyz_of(back)[tuple(slice(0, n) for n in vox_box(sm).shape)], vox_box(sm))
    assert back.count() == sm.count()


def test_vox_too_big_for_magicavoxel_is_refused_with_a_resolution(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [2100, 1, 32]], size=(2100, 1, 32))
    dense = np.zeros(grid.shape, dtype=bool)
    dense[0, 0, 0] = dense[0, 0, 2099] = True
    result = run("convert", save(Slicemap.from_dense(dense, grid), tmp_path / "a.npy"), tmp_path / "a.vox")
    assert result.exit_code == 1
    assert "--resolution 2000 " in result.stderr and "MagicaVoxel" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "a.vox").exists()


def test_vox_no_split_refuses_over_256(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [300, 2, 32]], size=(300, 2, 32))
    dense = np.zeros(grid.shape, dtype=bool)
    dense[0, 0, 0] = dense[0, 1, 299] = True
    result = run("convert", save(Slicemap.from_dense(dense, grid), tmp_path / "a.npy"), tmp_path / "a.vox", "--no-split")
    assert result.exit_code == 1
    assert "256 per axis" in result.stderr and "--resolution 256 " in result.stderr


# -- grids the format cannot carry -------------------------------------------------------------

@pytest.mark.parametrize("ext", [".binvox", ".vox"])
def test_rotated_grid_needs_resample(tmp_path, ext):
    sm = random_slicemap(rotated_grid(), seed=10)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / f"a{ext}")
    assert result.exit_code == 1
    assert "--resample" in result.stderr and "rotated" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / f"a{ext}").exists()
    assert [p for p in os.listdir(tmp_path) if p.endswith(".tmp")] == []


def test_resample_is_nearest_voxel_centre(tmp_path):
    sm = random_slicemap(rotated_grid(), fill=0.4, seed=11)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.binvox", "--resample")
    assert result.exit_code == 0, result.output
    assert "resampled" in result.stderr and "nearest voxel centre" in result.stderr
    with open(tmp_path / "a.binvox", "rb") as fp:
        header = parse_binvox(fp)
    with open(tmp_path / "a.binvox", "rb") as fp:
        matrix = load_binvox(fp).matrix
    n = matrix.shape[0]
    assert header.scale / n == pytest.approx(sm.grid.voxel_size.min())
    # every binvox voxel, set or not, has the value of the source voxel holding its centre
    idx = np.argwhere(np.ones_like(matrix))
    centres = header.translate + header.scale * (idx + 0.5) / n
    assert np.array_equal(matrix[tuple(idx.T)], sm.occupied_at(centres))
    assert matrix.any()


def _binvox_against_source(data: bytes, source: Slicemap) -> np.ndarray:
    """Every voxel of a binvox file (trimesh's reading) against the source voxel holding its
    centre (the spec's placement); returns the matrix."""
    import io

    header = parse_binvox(io.BytesIO(data))
    matrix = load_binvox(io.BytesIO(data)).matrix
    n = matrix.shape[0]
    idx = np.argwhere(np.ones_like(matrix))
    centres = header.translate + header.scale * (idx + 0.5) / n
    assert np.array_equal(matrix[tuple(idx.T)], source.occupied_at(centres))
    return matrix


def test_grid_looking_down_minus_z_goes_to_binvox_without_resampling():
    points = np.random.default_rng(25).random((20, 3))
    grid = Grid.for_view(points, direction=(0, 0, -1), up=(0, 1, 0), resolution=8)
    assert grid.grid_to_world[0, 0] < 0 and grid.grid_to_world[2, 2] < 0  # u = -x, w = -z
    sm = random_slicemap(grid, seed=26)
    data = exchange.writers["binvox"](sm, "flipped", exchange.Options())
    assert _binvox_against_source(data, sm).sum() == sm.count()


def test_perspective_grid_is_refused_then_resampled():
    matrix = np.eye(4)
    matrix[:3, :3] = np.diag([0.1, 0.1, 0.1])
    matrix[3, 2] = 0.02  # voxels shrink with depth
    sm = random_slicemap(Grid(8, 8, 32, matrix, {"kind": "perspective"}), seed=27)
    with pytest.raises(FormatError, match="perspective grid; pass --resample"):
        exchange.writers["binvox"](sm, "p", exchange.Options())
    data = exchange.writers["binvox"](sm, "p", exchange.Options(resample=True))
    assert _binvox_against_source(data, sm).any()


@pytest.mark.parametrize("spacing", ["linear", "ndc"])
def test_frustum_grid_resampled_into_vox_and_points(tmp_path, spacing):
    grid = Grid.for_perspective(eye=(0, 0, 5), target=(0, 0, 0), fov=40, near=3, far=7,
                                size=(10, 8, 32), spacing=spacing)
    sm = random_slicemap(grid, fill=0.3, seed=28)
    data = exchange.writers["binvox"](sm, "f", exchange.Options(resample=True))
    assert _binvox_against_source(data, sm).any()
    points = exchange.points.centres(sm)
    assert len(points) == sm.count() and sm.occupied_at(points).all()
    vertices, faces = mesh_module.mesh_of(sm)
    assert trimesh.Trimesh(vertices, faces, process=False).is_volume


def test_stretched_voxels_need_resample_for_binvox(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4, 8, 32))
    result = run("convert", save(random_slicemap(grid), tmp_path / "a.npy"), tmp_path / "a.binvox")
    assert result.exit_code == 1 and "non-cubic" in result.stderr


# -- dense arrays ----------------------------------------------------------------------------

def test_dense_npy_is_w_h_d_bool(tmp_path):
    sm = random_slicemap(rotated_grid(), seed=12)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "dense.npy", "--format", "dense")
    assert result.exit_code == 0, result.output
    array = np.load(tmp_path / "dense.npy", allow_pickle=False)
    assert array.dtype == bool and array.shape == (sm.grid.width, sm.grid.height, sm.grid.depth)
    ijk = np.argwhere(array)
    assert np.array_equal(sm.occupied(ijk), np.ones(len(ijk), dtype=bool))
    assert len(ijk) == sm.count()


def test_npz_carries_a_rotated_grid_and_reads_back_identical(tmp_path):
    sm = random_slicemap(rotated_grid(), seed=13)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.npz")
    assert result.exit_code == 0, result.output
    with np.load(tmp_path / "a.npz", allow_pickle=False) as archive:
        np.testing.assert_array_equal(archive["grid_to_world"], sm.grid.grid_to_world)
        occupancy = archive["occupancy"]
        metadata = json.loads(str(archive["metadata"]))
    assert np.array_equal(occupancy, sm.to_dense().transpose(2, 1, 0))
    assert metadata["grid"]["width"] == sm.grid.width
    result = run("convert", tmp_path / "a.npz", tmp_path / "b.npy")
    assert result.exit_code == 0, result.output
    assert Slicemap.read(tmp_path / "b.npy").equals(sm)


# -- points and meshes -------------------------------------------------------------------------

def test_ply_points_are_world_voxel_centres(tmp_path):
    sm = random_slicemap(rotated_grid(), seed=14)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.ply")
    assert result.exit_code == 0, result.output
    cloud = trimesh.load(tmp_path / "a.ply")
    assert isinstance(cloud, trimesh.PointCloud)
    points = np.asarray(cloud.vertices)
    assert len(points) == sm.count()
    uvw = sm.grid.to_grid(points)
    np.testing.assert_allclose(uvw - np.floor(uvw), 0.5, atol=1e-9)  # centres
    ijk = np.floor(uvw).astype(np.int64)
    assert sm.occupied(ijk).all()
    assert len(np.unique(ijk, axis=0)) == sm.count()


@pytest.mark.parametrize("ext", [".obj", ".glb", ".ply"])
def test_boxes_mesh_is_watertight_with_exact_volume(tmp_path, ext):
    sm = random_slicemap(dyadic_grid(), fill=0.35, seed=15)
    args = ["convert", save(sm, tmp_path / "a.npy"), tmp_path / f"a{ext}"]
    if ext == ".ply":
        args += ["--mesh", "boxes"]
    result = run(*args)
    assert result.exit_code == 0, result.output
    loaded = trimesh.load(tmp_path / f"a{ext}", force="mesh", process=False)
    assert loaded.is_watertight and loaded.is_winding_consistent and loaded.is_volume
    assert loaded.volume == pytest.approx(sm.count() * 0.25 ** 3, rel=1e-12)
    assert loaded.area == pytest.approx(boundary_face_count(sm.to_dense()) * 0.25 ** 2, rel=1e-12)


def test_boxes_mesh_of_rotated_grid(tmp_path):
    sm = random_slicemap(rotated_grid(), fill=0.5, seed=16)
    run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.ply", "--mesh", "boxes")
    loaded = trimesh.load(tmp_path / "a.ply", force="mesh", process=False)
    assert loaded.is_watertight and loaded.is_volume
    assert loaded.volume == pytest.approx(sm.count() * sm.grid.voxel_volume, rel=1e-9)


def test_boxes_without_diagonal_contacts_survive_vertex_welding(tmp_path):
    grid = dyadic_grid()
    dense = np.zeros(grid.shape, dtype=bool)
    dense[1:4, 1:5, 2:7] = True
    dense[3, 2:4, 0:2] = True  # an arm: face contacts only
    exchange.write(Slicemap.from_dense(dense, grid), tmp_path / "a.obj")
    loaded = trimesh.load(tmp_path / "a.obj", force="mesh")  # process=True merges vertices
    assert loaded.is_watertight
    assert loaded.volume == pytest.approx(dense.sum() * 0.25 ** 3)


def test_boxes_pinched_edges_keep_two_faces_per_edge():
    occupied = np.zeros((2, 2, 1), dtype=bool)
    occupied[0, 0, 0] = occupied[1, 1, 0] = True  # touching along one edge only
    vertices, faces = mesh_module.boxes(occupied)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert set(counts.tolist()) == {2}
    assert mesh.volume == pytest.approx(2.0)


def test_marching_cubes_mesh_is_watertight(tmp_path):
    pytest.importorskip("skimage")
    sm = random_slicemap(dyadic_grid(), fill=0.5, seed=17)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.obj", "--mesh", "marching-cubes")
    assert result.exit_code == 0, result.output
    loaded = trimesh.load(tmp_path / "a.obj", force="mesh", process=False)
    assert loaded.is_watertight and loaded.is_winding_consistent and loaded.volume > 0
    # the surface passes half way between set and empty voxel centres: inside the boxes
    assert loaded.volume < sm.count() * 0.25 ** 3


def test_marching_cubes_without_scikit_image_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setattr(mesh_module, "has_marching_cubes", lambda: False)
    sm = random_slicemap(dyadic_grid(), seed=18)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.obj", "--mesh", "marching-cubes")
    assert result.exit_code == 1
    assert "scikit-image" in result.stderr and ".venv/bin/pip install -e '.[mesh]'" in result.stderr


# -- the command itself ------------------------------------------------------------------------

def test_unknown_output_extension_is_one_line(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=19)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.xyz")
    assert result.exit_code in (1, 2)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown output format '.xyz'" in lines[0] and ".binvox" in lines[0]


def test_unknown_input_extension_is_one_line(tmp_path):
    (tmp_path / "a.xyz").write_bytes(b"solid")
    result = run("convert", tmp_path / "a.xyz", tmp_path / "b.binvox")
    assert result.exit_code in (1, 2)
    assert len(result.stderr.strip().splitlines()) == 1 and "unknown input format" in result.stderr


def test_a_scene_given_to_convert_names_voxelize(tmp_path):
    (tmp_path / "a.stl").write_bytes(b"solid")
    result = run("convert", tmp_path / "a.stl", tmp_path / "b.binvox")
    assert result.exit_code in (1, 2)
    assert len(result.stderr.strip().splitlines()) == 1 and "is a scene (.stl)" in result.stderr
    assert "voxelize" in result.stderr


def test_mesh_option_on_a_voxel_format_is_a_usage_error(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=20)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.binvox", "--mesh", "boxes")
    assert result.exit_code == 2 and "--mesh applies to" in result.stderr


def test_voxel_size_needs_resample(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=21)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.binvox", "--voxel-size", "0.5")
    assert result.exit_code == 2 and "--resample" in result.stderr


def test_between_our_formats(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=22)
    result = run("convert", save(sm, tmp_path / "a.npy"), tmp_path / "a.u32", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["output_format"] == "u32" and report["voxels_set"] == sm.count()
    assert Slicemap.read(tmp_path / "a.u32").equals(sm)


def test_stdout_with_format(tmp_path):
    sm = random_slicemap(dyadic_grid(), seed=23)
    result = run("convert", save(sm, tmp_path / "a.npy"), "-", "--format", "ply")
    assert result.exit_code == 0, result.output
    assert result.stdout_bytes.startswith(b"ply\n")
    count = int(result.stdout_bytes.split(b"element vertex ")[1].split(b"\n")[0])
    assert count == sm.count()


@pytest.mark.parametrize("name", ["binvox", "vox", "dense", "npz", "ply", "obj", "glb"])
def test_outputs_are_deterministic(tmp_path, name):
    sm = random_slicemap(dyadic_grid(), seed=24)
    first = exchange.writers[name](sm, "a", exchange.Options())
    second = exchange.writers[name](random_slicemap(dyadic_grid(), seed=24), "b", exchange.Options())
    assert first == second


def test_convert_help():
    result = run("convert", "--help")
    assert result.exit_code == 0
    assert "binvox" in result.output and "--resample" in result.output


def test_vox_reader_applies_rotation_and_translation(tmp_path):
    # A hand-made two-model scene: model 0 (2x1x1, voxel at x=1) at t=(10,0,0), model 1 (1x1x1)
    # rotated by _r=(row0 -> y, row1 -> x: a swap, bits 0b0001 | 0b0000 << 2) at t=(0,0,0).
    def chunk(name, content, children=b""):
        return name + struct.pack("<ii", len(content), len(children)) + content + children

    def vdict(items):
        out = struct.pack("<i", len(items))
        for k, v in items.items():
            out += struct.pack("<i", len(k)) + k.encode() + struct.pack("<i", len(v)) + v.encode()
        return out

    body = (chunk(b"SIZE", struct.pack("<3i", 2, 1, 1)) + chunk(b"XYZI", struct.pack("<i", 1) + bytes([1, 0, 0, 5]))
            + chunk(b"SIZE", struct.pack("<3i", 1, 1, 1)) + chunk(b"XYZI", struct.pack("<i", 1) + bytes([0, 0, 0, 9]))
            + chunk(b"nTRN", struct.pack("<i", 0) + vdict({}) + struct.pack("<iiii", 1, -1, -1, 1) + vdict({}))
            + chunk(b"nGRP", struct.pack("<i", 1) + vdict({}) + struct.pack("<iii", 2, 2, 4))
            + chunk(b"nTRN", struct.pack("<i", 2) + vdict({}) + struct.pack("<iiii", 3, -1, 0, 1) + vdict({"_t": "10 0 0"}))
            + chunk(b"nSHP", struct.pack("<i", 3) + vdict({}) + struct.pack("<ii", 1, 0) + vdict({}))
            + chunk(b"nTRN", struct.pack("<i", 4) + vdict({}) + struct.pack("<iiii", 5, -1, 0, 1) + vdict({"_r": str(0b0001), "_t": "0 3 0"}))
            + chunk(b"nSHP", struct.pack("<i", 5) + vdict({}) + struct.pack("<ii", 1, 1) + vdict({})))
    (tmp_path / "scene.vox").write_bytes(b"VOX " + struct.pack("<i", 150) + chunk(b"MAIN", b"", body))
    sm = exchange.read(tmp_path / "scene.vox")
    # model 0: voxel x=1, pivot size//2 = (1,0,0): lands at 10 + 1 - 1 = 10 -> cell (10, 0, 0)
    # model 1: cell [0,1]^3 (pivot 0), swapped x<->y stays [0,1]^3, + (0,3,0) -> cell (0, 3, 0)
    assert sm.meta["vox_origin"] == [0, 0, 0]
    xyz = xyz_of(sm)
    assert xyz.shape[:2] == (11, 4)
    assert np.argwhere(xyz).tolist() == [[0, 3, 0], [10, 0, 0]]


def test_vox_garbage_is_a_format_error(tmp_path):
    (tmp_path / "bad.vox").write_bytes(b"VOX " + struct.pack("<i", 150) + b"MAIN" + struct.pack("<ii", 0, 99))
    with pytest.raises(FormatError, match="truncated"):
        exchange.read(tmp_path / "bad.vox")


# -- fitted grids ------------------------------------------------------------------------------


def fitted_slicemap(seed: int, width: int = 6, height: int = 5, fill: float = 0.6) -> Slicemap:
    """A fitted grid over dyadic voxels of 0.25, ranges on half slices (so that run ends of
    neighbouring columns often coincide: the pinched cases), some columns empty."""
    rng = np.random.default_rng(seed)
    base = Grid.for_bounds([[-1.0, 0.5, 2.0], [-1.0 + 0.25 * width, 0.5 + 0.25 * height, 10.0]],
                           size=(width, height, 32))
    near = np.round(rng.uniform(0, 12, (height, width)) * 2) / 2
    far = np.minimum(32.0, near + np.maximum(1.0, np.round(rng.uniform(1, 20, (height, width)) * 2) / 2))
    near[rng.random((height, width)) < 0.2] = np.nan
    far[np.isnan(near)] = np.nan
    grid = base.fitted(np.stack([near, far]).astype(np.float32))
    dense = rng.random(grid.shape) < fill
    dense[:, grid.empty_columns] = False
    return Slicemap.from_dense(dense, grid, "solid")


def fitted_centres(sm: Slicemap) -> np.ndarray:
    """World centres of the set voxels by docs/FORMAT.md: w_b = near + (k + 0.5)(far - near)/D,
    then grid_to_world (i + 0.5, j + 0.5, w_b, 1)."""
    k, j, i = np.nonzero(sm.to_dense())
    near, far = sm.grid.column_range.astype(np.float64)
    wb = near[j, i] + (k + 0.5) * (far[j, i] - near[j, i]) / sm.grid.depth
    m = sm.grid.grid_to_world
    return np.c_[i + 0.5, j + 0.5, wb] @ m[:3, :3].T + m[:3, 3]


def fitted_occupied(sm: Slicemap, points: np.ndarray) -> np.ndarray:
    """docs/FORMAT.md's occupied_fitted, re-implemented from the formula."""
    g = sm.grid
    inv = np.linalg.inv(g.grid_to_world)
    u, v, wb = (points @ inv[:3, :3].T + inv[:3, 3]).T
    out = np.zeros(len(points), dtype=bool)
    ok = (u >= 0) & (u <= g.width) & (v >= 0) & (v <= g.height)
    i = np.minimum(np.floor(np.where(ok, u, 0)).astype(int), g.width - 1)
    j = np.minimum(np.floor(np.where(ok, v, 0)).astype(int), g.height - 1)
    n, f = g.column_range[0, j, i].astype(np.float64), g.column_range[1, j, i].astype(np.float64)
    with np.errstate(invalid="ignore"):
        w = g.depth * (wb - n) / (f - n)
        ok &= ~np.isnan(n) & (w >= 0) & (w <= g.depth)
    k = np.minimum(np.floor(np.where(ok, w, 0)).astype(int), g.depth - 1)
    dense = sm.to_dense()
    out[ok] = dense[k[ok], j[ok], i[ok]]
    return out


def fitted_volume(sm: Slicemap) -> float:
    near, far = sm.grid.column_range.astype(np.float64)
    scale = np.where(np.isnan(near), 0.0, (far - near) / sm.grid.depth)
    return float((sm.column_counts() * scale).sum() * sm.grid.voxel_volume)


def winding_numbers(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalized winding number of a closed triangle mesh at points (van Oosterom & Strackee):
    1 inside, 0 outside; independent of any mesh library."""
    out = np.zeros(len(points))
    for chunk in np.array_split(np.arange(len(points)), max(1, len(points) // 256)):
        a, b, c = (vertices[faces[:, q]][None, :, :] - points[chunk, None, :] for q in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
               + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[chunk] = 2 * np.arctan2(det, den).sum(axis=1) / (4 * np.pi)
    return out


def test_fitted_ply_points_are_the_fitted_voxel_centres(tmp_path):
    sm = fitted_slicemap(30)
    result = run("convert", save(sm, tmp_path / "a.exr"), tmp_path / "a.ply")
    assert result.exit_code == 0, result.output
    cloud = trimesh.load(tmp_path / "a.ply")
    points = np.asarray(cloud.vertices)
    expected = fitted_centres(sm)
    assert len(points) == sm.count() == len(expected)
    np.testing.assert_allclose(np.sort(points, axis=0), np.sort(expected, axis=0), atol=1e-12)
    np.testing.assert_allclose(points[np.lexsort(points.T)], expected[np.lexsort(expected.T)], atol=1e-12)


@pytest.mark.parametrize("ext", [".obj", ".glb", ".ply"])
def test_fitted_boxes_mesh_is_the_union_of_the_fitted_boxes(tmp_path, ext):
    sm = fitted_slicemap(31)
    args = ["convert", save(sm, tmp_path / "a.npy"), tmp_path / f"a{ext}"]
    if ext == ".ply":
        args += ["--mesh", "boxes"]
    result = run(*args)
    assert result.exit_code == 0, result.output
    loaded = trimesh.load(tmp_path / f"a{ext}", force="mesh", process=False)
    assert loaded.is_watertight and loaded.is_winding_consistent and loaded.is_volume
    rel = 1e-6 if ext == ".glb" else 1e-12  # glb positions are float32
    assert loaded.volume == pytest.approx(fitted_volume(sm), rel=rel)
    assert np.all(loaded.bounds[0] >= sm.grid.world_bounds()[0] - 1e-6)
    # inside/outside at every voxel centre of every non-empty column, set or clear, from the
    # winding number of the file's own triangles
    g = sm.grid
    k, j, i = (a.ravel() for a in np.mgrid[0 : g.depth, 0 : g.height, 0 : g.width])
    full = ~g.empty_columns[j, i]
    near, far = g.column_range.astype(np.float64)
    wb = near[j[full], i[full]] + (k[full] + 0.5) * (far - near)[j[full], i[full]] / g.depth
    m = g.grid_to_world
    centres = np.c_[i[full] + 0.5, j[full] + 0.5, wb] @ m[:3, :3].T + m[:3, 3]
    winding = winding_numbers(np.asarray(loaded.vertices), np.asarray(loaded.faces), centres)
    assert np.allclose(winding, sm.to_dense()[k[full], j[full], i[full]], atol=1e-6)


@pytest.mark.parametrize("seed", range(40, 60))
def test_fitted_boxes_every_edge_has_two_faces(seed):
    from slicemap_cli.exchange.fitted_mesh import fitted_boxes

    sm = fitted_slicemap(seed, width=5, height=4, fill=0.5 if seed % 2 else 0.85)
    vertices, faces = fitted_boxes(sm)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    _, counts = np.unique(np.sort(mesh.edges, axis=1), axis=0, return_counts=True)
    assert set(counts.tolist()) <= {2}
    assert mesh.is_winding_consistent
    # base grid coordinates: each voxel of column (i, j) has volume (far - near) / D
    assert mesh.volume == pytest.approx(fitted_volume(sm) / sm.grid.voxel_volume, rel=1e-12)


@pytest.mark.parametrize("ext, fmt", [(".binvox", None), (".vox", None), (".npz", None), (".npy", "dense")])
def test_fitted_lattice_formats_need_resample(tmp_path, ext, fmt):
    sm = fitted_slicemap(32)
    extra = ["-f", fmt] if fmt else []
    result = run("convert", save(sm, tmp_path / "a.exr"), tmp_path / f"b{ext}", *extra)
    assert result.exit_code == 1
    assert len(result.stderr.strip().splitlines()) == 1
    assert "fitted" in result.stderr and "--resample" in result.stderr and ".ply points" in result.stderr
    assert not (tmp_path / f"b{ext}").exists()
    again = run("convert", tmp_path / "a.exr", tmp_path / f"b{ext}", *extra, "--resample")
    assert again.exit_code == 0, again.output
    assert "resampled the fitted grid" in again.stderr


def test_fitted_resampled_into_binvox_is_nearest_fitted_voxel_centre(tmp_path):
    sm = fitted_slicemap(33)
    result = run("convert", save(sm, tmp_path / "a.exr"), tmp_path / "a.binvox", "--resample")
    assert result.exit_code == 0, result.output
    with open(tmp_path / "a.binvox", "rb") as fp:
        header = parse_binvox(fp)
    with open(tmp_path / "a.binvox", "rb") as fp:
        matrix = load_binvox(fp).matrix
    n = matrix.shape[0]
    idx = np.argwhere(np.ones_like(matrix))
    centres = header.translate + header.scale * (idx + 0.5) / n
    assert np.array_equal(matrix[tuple(idx.T)], fitted_occupied(sm, centres))
    assert matrix.any()


def test_fitted_marching_cubes_resamples_with_a_notice(tmp_path):
    pytest.importorskip("skimage")
    sm = fitted_slicemap(34)
    result = run("convert", save(sm, tmp_path / "a.exr"), tmp_path / "a.obj", "--mesh", "marching-cubes")
    assert result.exit_code == 0, result.output
    notices = [line for line in result.stderr.splitlines() if "marching cubes needs one regular lattice" in line]
    assert len(notices) == 1
    loaded = trimesh.load(tmp_path / "a.obj", force="mesh", process=False)
    assert loaded.is_watertight and loaded.volume > 0
