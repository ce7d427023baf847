"""voxelize --attributes on GL (issue 19): both GL paths against the CPU backend, the oracle.

Outside the tie mask (``ties.ambiguous_cpu``: voxels a fragment may or may not reach on a GPU)
every set voxel gets the same samples on both backends, so: the same sample count and the same
majority material; the colour within one 8-bit step per channel (GL sums colours in fixed point
of 1/65536, so a mean at an 8-bit rounding boundary may round the other way; with NEAREST
filtering a UV on a texel edge may also pick the neighbour in float32: at most 0.5 % of records
differ by more); normals within 0.02 except where samples facing opposite ways nearly cancel
(0.5 % of records at most). ``SLICEMAP_GL_SCAN`` picks the path from the CLI; the library test
sets the context's voxelizer's ``scan``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_attributes import SHARED, checker, png_bytes, write_gltf

SCENES = {"BoxTextured": "BoxTextured/BoxTextured.gltf", "CesiumMilkTruck": "CesiumMilkTruck.glb",
          "Duck": "Duck.glb"}


def checker_box(folder):
    """The unit cube, each face mapped to the whole 8 x 8 checkerboard (NEAREST)."""
    (folder / "checker.png").write_bytes(png_bytes(checker()))
    quad = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], np.float64)
    positions, uvs = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            face = np.insert(quad, axis, side, axis=1)
            positions.append(face if side else face[[0, 2, 1, 3, 5, 4]])
            uvs.append(np.column_stack([quad[:, 0], 1 - quad[:, 1]])[[0, 1, 2, 3, 4, 5] if side else [0, 2, 1, 3, 5, 4]])
    return write_gltf(folder, np.vstack(positions), uvs=np.vstack(uvs), image="checker.png", nearest=True)


def _grid(scene, resolution):
    from slicemap_cli.grid import Grid

    low, high = np.asarray(scene.bounds(), np.float64)
    pad = (high - low).max() * 0.0371  # faces off the voxel boundaries: most voxels are not ties
    return Grid.for_bounds([low - pad, high + 1.3 * pad], resolution=resolution)


def _table(words):
    from slicemap_cli.slicemap import record_voxels

    return {tuple(v): r for r, v in enumerate(record_voxels(words).tolist())}


def compare(scene, grid, mode, ctx, path, monkeypatch):
    from slicemap_cli.voxelize import GLVoxelizer, grid_triangles, voxelize
    from slicemap_cli.voxelize.attributes import voxel_attributes
    from slicemap_cli.voxelize.ties import ambiguous_cpu

    names = ["color", "normal", "material"]
    voxelizer = GLVoxelizer.of(ctx)
    monkeypatch.setattr(voxelizer, "scan", path)
    gl_map = voxelize(scene, grid, mode, "gl", ctx=ctx)
    assert voxelizer.last_path == path
    gl_attrs = voxel_attributes(scene, gl_map, names, backend="gl", ctx=ctx)
    cpu_map = voxelize(scene, grid, mode, "cpu")
    cpu_attrs = voxel_attributes(scene, cpu_map, names, backend="cpu")
    vertices, faces = grid_triangles(scene, grid)
    ties = ambiguous_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth, mode)
    on_gl, on_cpu = _table(gl_map.words), _table(cpu_map.words)
    keep = [v for v in on_cpu if v in on_gl and not (int(ties[v[2] // 32, v[1], v[0]]) >> (v[2] % 32)) & 1]
    assert len(keep) > 0.8 * len(on_cpu) and len(keep) > 500
    g = np.array([on_gl[v] for v in keep])
    c = np.array([on_cpu[v] for v in keep])
    assert np.array_equal(gl_attrs.coverage[g], cpu_attrs.coverage[c])
    assert (cpu_attrs.coverage[c] > 0).sum() > 500  # solid: the interior has no samples
    assert np.array_equal(gl_attrs.material[g], cpu_attrs.material[c])
    step = np.abs(gl_attrs.color[g].astype(int) - cpu_attrs.color[c].astype(int)).max(axis=1)
    assert np.mean(step > 1) <= 0.005, np.bincount(step)
    turn = np.abs(gl_attrs.normal[g] - cpu_attrs.normal[c]).max(axis=1)
    assert np.mean(turn > 0.02) <= 0.005, turn.max()
    return len(set(cpu_attrs.color[c].view(np.uint32).ravel().tolist()))


@pytest.mark.slow
@pytest.mark.parametrize("path", ["raster", "compute"])
@pytest.mark.parametrize("name", list(SCENES))
def test_gl_equals_cpu_outside_the_ties(gl_ctx, monkeypatch, name, path):
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    from slicemap_cli.scene import load_scene

    scene = load_scene(SHARED / "gltf" / SCENES[name], attributes=True)
    mode = "solid" if name == "CesiumMilkTruck" else "surface"
    colours = compare(scene, _grid(scene, 48), mode, gl_ctx, path, monkeypatch)
    assert colours > 10  # textured: the comparison is about the sampling, not a flat colour


@pytest.mark.parametrize("path", ["raster", "compute"])
def test_gl_equals_cpu_on_the_checkerboard_box(gl_ctx, monkeypatch, tmp_path, path):
    from slicemap_cli.scene import load_scene

    scene = load_scene(checker_box(tmp_path), attributes=True)
    assert compare(scene, _grid(scene, 40), "surface", gl_ctx, path, monkeypatch) == 2  # red and blue


def painted_ball(folder):
    """A ball of 1280 triangles with random corner colours (COLOR_0) over a smooth texture."""
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3)
    corners = ball.vertices[ball.faces].reshape(-1, 3)
    rng = np.random.default_rng(7)
    colors = rng.uniform(0.2, 1.0, (len(corners), 4))
    uv = 0.5 + 0.45 * corners[:, :2]
    y, x = np.mgrid[0:16, 0:16]
    (folder / "smooth.png").write_bytes(png_bytes(np.stack([x * 16, y * 16, 255 - x * 8, np.full_like(x, 255)], -1)))
    return write_gltf(folder, corners, uvs=uv, colors=colors, image="smooth.png", name="ball.gltf")


@pytest.mark.parametrize("path", ["raster", "compute"])
@pytest.mark.parametrize("clipped", [False, True])
def test_gl_equals_cpu_with_vertex_colours_clipped_or_not(gl_ctx, monkeypatch, tmp_path, path, clipped):
    """Vertex colours (the face table's colour columns) and the triangles' carry from their
    faces (clipped by the grid box) or the identity (nothing clipped)."""
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import grid_triangles

    scene = load_scene(painted_ball(tmp_path), attributes=True)
    assert scene.surface.has_vertex_color
    grid = Grid.for_bounds([[-0.71, -1.13, -0.43], [1.17, 1.11, 1.19]], resolution=56) if clipped \
        else _grid(scene, 48)
    assert (grid_triangles(scene, grid, lambda: np.zeros((len(scene.faces), 3, 1)))[2] is None) != clipped
    assert compare(scene, grid, "surface", gl_ctx, path, monkeypatch) > 100


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_compute_path_sample_list_reruns_or_falls_back_with_the_same_records(gl_ctx, monkeypatch, tmp_path, mode):
    """The compute path lists its samples for a second pass: a list too short runs the scan
    again with room for all, one that cannot fit a storage block adds the samples in the scan;
    the records are the same each way (integer sums: the order of the atomics does not matter)."""
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import GLVoxelizer, voxelize
    from slicemap_cli.voxelize import attributes_gl
    from slicemap_cli.voxelize.attributes import voxel_attributes

    scene = load_scene(painted_ball(tmp_path), attributes=True)
    grid = _grid(scene, 40)
    monkeypatch.setattr(GLVoxelizer.of(gl_ctx), "scan", "compute")
    words = voxelize(scene, grid, mode, "gl", ctx=gl_ctx)
    names = ["color", "normal", "material"]
    scans = []
    real_scan = attributes_gl._scan
    monkeypatch.setattr(attributes_gl, "_scan", lambda *a: scans.append(a[-1]) or real_scan(*a))

    def records():
        scans.clear()
        got = voxel_attributes(scene, words, names, backend="gl", ctx=gl_ctx)
        return [getattr(got, n).tobytes() for n in ("coverage", *names)], list(scans)

    listed, first = records()
    assert len(first) == 1 and first[0] >= attributes_gl.MIN_SAMPLES
    monkeypatch.setattr(attributes_gl, "MIN_SAMPLES", 1)
    monkeypatch.setattr(attributes_gl, "SAMPLES_PER_RECORD", 0)
    again, runs = records()
    assert runs[0] == 1 and len(runs) == 2 and runs[1] > 1 and again == listed
    monkeypatch.setattr(attributes_gl, "SAMPLES_PER_RECORD", 10**9)  # no storage block holds that
    scan_added, runs = records()
    assert runs == [0] and scan_added == listed


@pytest.mark.parametrize("path", ["raster", "compute"])
def test_cli_gl_attributes_follow_the_scan_path(tmp_path, invoke, monkeypatch, path):
    """From the CLI: --backend gl gives the checker box its red and blue on either path."""
    from slicemap_cli.formats import read
    from slicemap_cli.voxelize import SCAN_ENV

    monkeypatch.setenv(SCAN_ENV, path)
    scene = checker_box(tmp_path)
    out = tmp_path / f"box-{path}.npy"
    result = invoke("voxelize", scene, "-o", out, "--backend", "gl", "-r", "24", "--attributes", "color,material",
                    "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.output.strip().splitlines()[-1])["gl_path"] == path
    attrs = read(out).attributes
    colours = {tuple(c) for c in attrs.color[attrs.coverage > 0].tolist()}
    assert colours <= {(255, 0, 0, 255), (0, 0, 255, 255)} | {c for c in colours if c[1] == 0 and c[3] == 255}
    assert (255, 0, 0, 255) in colours and (0, 0, 255, 255) in colours


def test_view_paints_voxels_in_their_colours(gl_ctx, tmp_path, invoke):
    """A box of one known colour: every pixel of its picture is that colour under the shading,
    i.e. the white render of the same voxels times the colour (gamma 2.2, as view encodes)."""
    from PIL import Image

    from test_attributes import srgb8

    linear = np.array([0.8, 0.2, 0.05])
    box = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 4, 7, 3)]
    tris = np.array([box[[a, b, c]] for a, b, c, d in quads] + [box[[a, c, d]] for a, b, c, d in quads])
    scene = write_gltf(tmp_path, tris.reshape(-1, 3) * 0.9 + 0.05, factor=(*linear, 1.0))
    slicemap = tmp_path / "box.npy"
    result = invoke("voxelize", scene, "-o", slicemap, "--backend", "cpu", "-r", "24", "--attributes", "color")
    assert result.exit_code == 0, result.output
    pictures = {}
    for name, extra in (("voxel", ()), ("white", ("--color-by", "fixed", "--color", "1", "1", "1"))):
        out = tmp_path / f"{name}.png"
        result = invoke("view", slicemap, "-o", out, "--size", "96", "72", "--samples", "1", *extra, "--json")
        assert result.exit_code == 0, result.output
        pictures[name] = np.asarray(Image.open(out).convert("RGB")).astype(float)
        chosen = json.loads(result.output.strip().splitlines()[-1])["color_by"]
        assert chosen == ("voxel" if name == "voxel" else "fixed")  # colours are view's default
    shade = pictures["white"]
    background = shade[0, 0]
    covered = np.abs(shade - background).max(axis=2) > 0
    assert covered.mean() > 0.1
    stored = srgb8(linear) / 255.0  # the voxel's stored colour, back to linear, then gamma 2.2
    base = np.where(stored <= 0.04045, stored / 12.92, ((stored + 0.055) / 1.055) ** 2.4) ** (1 / 2.2)
    expected = shade[covered] * base
    assert np.abs(pictures["voxel"][covered] - expected).max() <= 1.5
    # three different shades on the box's visible faces, each in the box's hue
    assert len(np.unique(shade[covered][:, 0])) >= 3
