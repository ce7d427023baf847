"""OpenVDB / NanoVDB output and .vdb input, read back by independent code: Debian's
python3-openvdb (OpenVDB's own bindings, run with the system python3, tests/vdb_reader.py) for
every .vdb; for .nvdb a header and leaf parser written here from NanoVDB's GridData / TreeData /
LeafData layout
(Debian's nanovdb_print 10.0 predates the NanoVDB2 file magic lagrange writes and refuses it)."""
from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import Slicemap, record_voxels

from scenes import icosphere_scene

SYSTEM_PYTHON = "/usr/bin/python3"
READER = Path(__file__).with_name("vdb_reader.py")


def _has_pyopenvdb() -> bool:
    if not shutil.which(SYSTEM_PYTHON):
        return False
    return subprocess.run([SYSTEM_PYTHON, "-c", "import pyopenvdb"], capture_output=True).returncode == 0


needs_openvdb = pytest.mark.skipif(not _has_pyopenvdb(), reason="python3-openvdb (system python3) not installed: "
                                   "scripts/bootstrap.sh --dev installs it")


def read_vdb(path: Path, probe: np.ndarray) -> list[dict]:
    done = subprocess.run([SYSTEM_PYTHON, str(READER), str(path), json.dumps({"probe": probe.tolist()})],
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def sample_voxels(shape: tuple[int, int, int], n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) int (i, j, k) voxel indices of a (D, H, W) grid."""
    rng = np.random.default_rng(seed)
    d, h, w = shape
    return np.stack([rng.integers(0, w, n), rng.integers(0, h, n), rng.integers(0, d, n)], axis=1)


def centres(grid: Grid, ijk: np.ndarray) -> np.ndarray:
    uvw = np.c_[ijk + 0.5, np.ones(len(ijk))]
    return (uvw @ grid.grid_to_world.T)[:, :3]


def rotated_sphere_slicemap(tmp_path: Path, invoke, mode: str = "solid") -> tuple[Path, Slicemap]:
    scene, mesh = icosphere_scene(2, 1.0)
    obj = tmp_path / "sphere.obj"
    mesh.export(obj)
    out = tmp_path / "sphere.exr"
    result = invoke("voxelize", obj, "--mode", mode, "-r", "40", "--view-dir", "0.3", "-1", "0.4",
                    "--backend", "cpu", "-o", out)
    assert result.exit_code == 0, result.output
    return out, Slicemap.read(out)


@needs_openvdb
def test_fog_vdb_read_by_openvdb_keeps_rotation_count_and_values(tmp_path, invoke):
    source, sm = rotated_sphere_slicemap(tmp_path, invoke)
    out = tmp_path / "fog.vdb"
    assert invoke("convert", source, out).exit_code == 0
    ijk = sample_voxels(sm.grid.shape, 300)
    dense = sm.to_dense()
    set_ = np.argwhere(dense)[::97][:, ::-1]  # some set voxels for sure
    ijk = np.concatenate([ijk, set_])
    (grid,) = read_vdb(out, ijk)
    assert (grid["name"], grid["class"], grid["type"]) == ("density", "fog volume", "float")
    assert grid["background"] == 0.0
    assert grid["active"] == sm.count()
    np.testing.assert_allclose(grid["world"], centres(sm.grid, ijk), rtol=0, atol=1e-12)
    expected = dense[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
    values = np.array([v for v, _ in grid["values"]])
    active = np.array([a for _, a in grid["values"]])
    assert np.array_equal(active, expected) and np.array_equal(values, expected.astype(float))


@needs_openvdb
def test_full_solid_is_tiles_and_the_file_stays_small(tmp_path):
    grid = Grid(256, 256, 256, np.diag([0.01, 0.01, 0.01, 1.0]))
    dense = np.zeros(grid.shape, bool)
    dense[:, :200, 8:248] = True  # 128^3 and 8^3 tiles only
    dense[5, 210, 3] = True        # and one leaf
    sm = Slicemap.from_dense(dense, grid, "solid", {})
    out = tmp_path / "block.vdb"
    from slicemap_cli import exchange

    exchange.write(sm, out)
    assert out.stat().st_size < 32 * 1024  # 10.5M voxels; a dense bool grid is 16 MiB
    probe = np.array([[8, 0, 0], [7, 0, 0], [247, 199, 255], [248, 199, 255], [100, 200, 3], [3, 210, 5]])
    (read,) = read_vdb(out, probe)
    assert read["active"] == int(dense.sum())
    assert [a for _, a in read["values"]] == [True, False, True, False, False, True]


@needs_openvdb
def test_level_set_from_voxelize_is_the_exact_sdf_with_a_signed_inside(tmp_path, invoke):
    scene, mesh = icosphere_scene(2, 1.0)
    obj = tmp_path / "sphere.obj"
    mesh.export(obj)
    out, npy = tmp_path / "ls.vdb", tmp_path / "ls.npy"
    assert invoke("voxelize", obj, "--mode", "solid", "-r", "40", "--backend", "cpu", "--bounds",
                  "-1.3", "-1.3", "-1.3", "1.3", "1.3", "1.3", "--vdb", "level-set", "-o", out).exit_code == 0
    assert invoke("sdf", obj, "-r", "40", "--backend", "cpu", "--bounds", "-1.3", "-1.3", "-1.3", "1.3", "1.3",
                  "1.3", "-o", npy).exit_code == 0
    sdf = np.load(npy)  # (W, H, D)
    meta = json.loads(Path(str(npy) + ".json").read_text())
    width = meta["band_width"]
    grid = Grid.from_metadata(meta["grid"])
    band = np.argwhere(np.abs(sdf) < width)
    ijk = np.concatenate([band[::23], [[20, 20, 16], [0, 0, 0]]])
    (read,) = read_vdb(out, ijk)
    assert (read["name"], read["class"]) == ("surface", "level set")
    assert read["background"] == pytest.approx(width, rel=1e-6)
    assert read["active"] == len(band)
    np.testing.assert_allclose(read["world"], centres(grid, ijk), atol=1e-12)
    values = np.array([v for v, _ in read["values"]], dtype=np.float32)
    assert np.array_equal(values[:-2], sdf[ijk[:-2, 0], ijk[:-2, 1], ijk[:-2, 2]])
    # the centre is deep inside (an inactive -background tile), the corner outside
    assert read["values"][-2][1] is False and values[-2] == np.float32(-width)
    assert read["values"][-1][1] is False and values[-1] == np.float32(width)


@needs_openvdb
def test_vdb_written_by_openvdb_reads_into_a_slicemap(tmp_path):
    out = tmp_path / "sphere.vdb"
    script = ("import pyopenvdb as v; g = v.createLevelSetSphere(radius=10.0, center=(1, 2, 3), voxelSize=0.5, "
              "halfWidth=3.0); g.name = 'ball'; v.write(%r, grids=[g])" % str(out))
    subprocess.run([SYSTEM_PYTHON, "-c", script], check=True, capture_output=True)
    from slicemap_cli import exchange

    sm = exchange.read(out)
    ijk = np.argwhere(np.ones(sm.grid.shape, bool))[:, ::-1]
    world = centres(sm.grid, ijk)
    inside = np.linalg.norm(world - [1, 2, 3], axis=1) < 10.0
    dense = sm.to_dense()
    got = dense[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
    near = np.abs(np.linalg.norm(world - [1, 2, 3], axis=1) - 10.0) < 0.5  # OpenVDB's own sphere is approximate
    assert np.array_equal(got[~near], inside[~near])
    assert sm.mode == "solid" and "ball" in sm.meta["imported_from"]


def test_round_trip_through_vdb_gives_the_same_slicemap(tmp_path, invoke):
    pytest.importorskip("lagrange.volume")
    source, sm = rotated_sphere_slicemap(tmp_path, invoke)
    for kind in ("fog", "level-set"):
        out, back = tmp_path / f"{kind}.vdb", tmp_path / f"{kind}.exr"
        assert invoke("convert", source, out, "--vdb", kind).exit_code == 0
        assert invoke("convert", out, back).exit_code == 0
        again = Slicemap.read(back)
        assert again.grid.same_as(sm.grid)
        assert np.array_equal(again.words, sm.words), kind


def test_vdb_bytes_are_deterministic_and_perspective_is_refused(tmp_path, invoke):
    source, _ = rotated_sphere_slicemap(tmp_path, invoke)
    a, b = tmp_path / "a.vdb", tmp_path / "b.vdb"
    assert invoke("convert", source, a).exit_code == 0
    assert invoke("convert", source, b).exit_code == 0
    assert a.read_bytes() == b.read_bytes()
    scene, mesh = icosphere_scene(1, 1.0)
    obj = tmp_path / "s.obj"
    mesh.export(obj)
    persp = tmp_path / "p.exr"
    assert invoke("voxelize", obj, "--eye", "0", "0", "5", "--look-at", "0", "0", "0", "-r", "32", "--backend",
                  "cpu", "-o", persp).exit_code == 0
    result = invoke("convert", persp, tmp_path / "p.vdb")
    assert result.exit_code == 1 and "--resample" in result.stderr and not (tmp_path / "p.vdb").exists()
    assert invoke("convert", persp, tmp_path / "p.vdb", "--resample").exit_code == 0


def test_bad_vdb_input_is_one_line(tmp_path, invoke):
    bad = tmp_path / "bad.vdb"
    bad.write_bytes(b" BDV" + b"\x00" * 40)
    result = invoke("convert", bad, tmp_path / "x.exr")
    assert result.exit_code == 1 and result.stderr.count("\n") == 1 and "bad.vdb" in result.stderr
    bad.write_bytes(b"hello")
    result = invoke("convert", bad, tmp_path / "x.exr")
    assert result.exit_code == 1 and "not an OpenVDB file" in result.stderr


def parse_nvdb(data: bytes) -> dict:
    """NanoVDB file: FileHeader (magic, version, grid count, codec), FileMetaData, the grid name,
    then the grid buffer: GridData (672 bytes: magic, checksum, version, flags, index, count,
    size, name[256], Map (float and double 3x3, inverse, translation, taper), world bbox,
    voxel size, class, type, blind data) and TreeData (node offsets, node and tile counts,
    active voxel count)."""
    assert data[:7] == b"NanoVDB"
    grid_count, codec = struct.unpack_from("<HH", data, 12)
    name_size = struct.unpack_from("<I", data, 16 + 136)[0]
    start = 16 + 176 + name_size
    assert data[start:start + 7] == b"NanoVDB"
    name = data[start + 40:start + 296].split(b"\0")[0].decode()
    mat = np.frombuffer(data, "<f8", 9, start + 296 + 88).reshape(3, 3)
    vec = np.frombuffer(data, "<f8", 3, start + 296 + 88 + 144)
    grid_class, grid_type = struct.unpack_from("<II", data, start + 632)
    voxels = struct.unpack_from("<Q", data, start + 672 + 56)[0]
    return {"grids": grid_count, "codec": codec, "name": name, "mat": mat, "vec": vec, "class": grid_class,
            "type": grid_type, "voxels": voxels}


def test_nvdb_header_names_the_grid_its_transform_and_voxels(tmp_path, invoke):
    pytest.importorskip("lagrange.volume")
    source, sm = rotated_sphere_slicemap(tmp_path, invoke)
    for kind, name, cls in (("fog", "density", 2), ("level-set", "surface", 1)):
        out = tmp_path / f"{kind}.nvdb"
        assert invoke("convert", source, out, "--vdb", kind).exit_code == 0
        head = parse_nvdb(out.read_bytes())
        assert (head["grids"], head["codec"], head["name"], head["class"], head["type"]) == (1, 0, name, cls, 1)
        index_to_world = sm.grid.grid_to_world @ np.r_[np.c_[np.eye(3), [0.5, 0.5, 0.5]], [[0, 0, 0, 1]]]
        # NanoVDB's Map (unlike OpenVDB's Mat4d) is stored for column vectors: world = mat @ index + vec
        np.testing.assert_allclose(head["mat"], index_to_world[:3, :3], atol=1e-12)
        np.testing.assert_allclose(head["vec"], index_to_world[:3, 3], atol=1e-12)
        if kind == "fog":
            assert head["voxels"] == sm.count()


def _linear(srgb8: np.ndarray) -> np.ndarray:
    """sRGB 8-bit -> linear, written from IEC 61966-2-1 (no library code)."""
    c = srgb8 / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@needs_openvdb
def test_colour_grid_holds_the_attribute_colours_in_fog_and_level_set(tmp_path, invoke, shared_scenes):
    source = tmp_path / "duck.exr"
    assert invoke("voxelize", shared_scenes / "gltf" / "Duck.glb", "--attributes", "color", "-r", "32",
                  "--backend", "cpu", "-o", source).exit_code == 0
    sm = Slicemap.read(source)
    ijk = record_voxels(sm.words)  # record order, the order of the attribute arrays
    colours = sm.attributes.color[:, :3]
    assert len(np.unique(colours, axis=0)) > 4  # a textured duck, not one colour
    pick = np.r_[np.arange(0, len(ijk), max(1, len(ijk) // 150)), len(ijk) - 1]
    empty = sample_voxels(sm.grid.shape, 200, seed=3)
    empty = empty[~sm.to_dense()[empty[:, 2], empty[:, 1], empty[:, 0]]]
    probe = np.concatenate([ijk[pick], empty])
    for kind, first in (("fog", "density"), ("level-set", "surface")):
        out = tmp_path / f"{kind}.vdb"
        assert invoke("convert", source, out, "--vdb", kind).exit_code == 0
        grids = {g["name"]: g for g in read_vdb(out, probe)}
        assert set(grids) == {first, "color"}
        colour = grids["color"]
        assert (colour["type"], colour["active"], colour["background"]) == ("vec3s", sm.count(), [0.0, 0.0, 0.0])
        assert colour["metadata"]["vector_type"] == "invariant"
        np.testing.assert_allclose(colour["world"], grids[first]["world"], rtol=0, atol=0)
        got = np.array([v for v, _ in colour["values"]], dtype=np.float32)
        active = np.array([a for _, a in colour["values"]])
        assert active[:len(pick)].all() and not active[len(pick):].any()
        np.testing.assert_allclose(got[:len(pick)], _linear(colours[pick].astype(np.float64)), rtol=0, atol=1e-6)
        assert not got[len(pick):].any()
        # the reader (lagrange, one grid per file) still reads the first grid back
        back = tmp_path / f"{kind}.back.exr"
        assert invoke("convert", out, back).exit_code == 0
        assert np.array_equal(Slicemap.read(back).words, sm.words) or kind == "level-set"


NANO_LEAF_BYTES = 2144  # LeafData<float>: bbox min (3 int32), bbox dif (3 uint8), flags, mask (64), 4 stats, values


def nvdb_leaves(data: bytes) -> dict:
    """Every leaf of a float NanoVDB grid, from NanoVDB's TreeData / LeafData layout: TreeData
    (after the 672-byte GridData) holds the byte offsets of the leaf, lower, upper and root
    arrays (relative to the tree), the node counts and the active tile counts per level; a leaf
    is its bbox min (the origin & ~7), mask (bit n of uint64 word n // 64, n = x*64 + y*8 + z
    local) and 512 float32 values at byte 96. Returns the active voxels' (i, j, k), their values,
    the tile counts and the header's active voxel count."""
    name_size = struct.unpack_from("<I", data, 16 + 136)[0]
    tree = 16 + 176 + name_size + 672
    leaf_at = struct.unpack_from("<Q", data, tree)[0]
    leaves = struct.unpack_from("<I", data, tree + 32)[0]
    tiles = struct.unpack_from("<3I", data, tree + 44)
    voxels = struct.unpack_from("<Q", data, tree + 56)[0]
    ijk, values = [], []
    local = np.stack(np.unravel_index(np.arange(512), (8, 8, 8)), axis=1)
    for n in range(leaves):
        at = tree + leaf_at + n * NANO_LEAF_BYTES
        origin = np.array(struct.unpack_from("<3i", data, at)) & ~7
        bits = np.unpackbits(np.frombuffer(data, np.uint8, 64, at + 16), bitorder="little").astype(bool)
        ijk.append(origin + local[bits])
        values.append(np.frombuffer(data, "<f4", 512, at + 96)[bits])
    return {"ijk": np.concatenate(ijk), "values": np.concatenate(values), "tiles": tiles, "voxels": voxels}


@needs_openvdb
def test_nvdb_leaves_hold_the_voxels_and_values_of_the_vdb(tmp_path, invoke):
    pytest.importorskip("lagrange.volume")
    source, sm = rotated_sphere_slicemap(tmp_path, invoke)
    dense = sm.to_dense()
    # fog: leaf voxels are set voxels of value 1; the rest of the set voxels are whole 8^3 tiles
    assert invoke("convert", source, tmp_path / "fog.nvdb").exit_code == 0
    fog = nvdb_leaves((tmp_path / "fog.nvdb").read_bytes())
    leaf_ijk = fog["ijk"]
    assert np.all(fog["values"] == 1.0) and dense[leaf_ijk[:, 2], leaf_ijk[:, 1], leaf_ijk[:, 0]].all()
    assert fog["tiles"][1:] == (0, 0) and fog["tiles"][0] > 0
    assert len(leaf_ijk) + 512 * fog["tiles"][0] == fog["voxels"] == sm.count()
    leaf_blocks = {tuple(b) for b in leaf_ijk // 8}
    rest = np.argwhere(dense)[:, ::-1]
    rest = rest[[tuple(b) not in leaf_blocks for b in rest // 8]]
    assert len(rest) == 512 * fog["tiles"][0]  # they fill whole blocks
    # level set: the same active voxels and float32 values as OpenVDB reads from the .vdb
    assert invoke("convert", source, tmp_path / "ls.vdb", "--vdb", "level-set").exit_code == 0
    assert invoke("convert", source, tmp_path / "ls.nvdb", "--vdb", "level-set").exit_code == 0
    ls = nvdb_leaves((tmp_path / "ls.nvdb").read_bytes())
    assert ls["tiles"] == (0, 0, 0)
    pick = np.arange(0, len(ls["ijk"]), max(1, len(ls["ijk"]) // 300))
    (read,) = read_vdb(tmp_path / "ls.vdb", ls["ijk"][pick])
    assert read["active"] == len(ls["ijk"]) == ls["voxels"]
    assert all(active for _, active in read["values"])
    assert np.array_equal(np.array([v for v, _ in read["values"]], np.float32), ls["values"][pick])
