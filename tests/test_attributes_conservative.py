"""voxelize --mode conservative --attributes (issue 19): every voxel a triangle touches gets a record.

The oracles share no code with the library: the triangle/box overlap (the separating-axis test,
Akenine-Moller 2001) is written here again in numpy, and gives the voxel set, each voxel's
contact count (its coverage) and, with the box grown and shrunk by a hair, the tie mask (voxels a
float32 GPU may find touched or not); the checkerboard's expected texel is the texel under the
orthogonal projection of the voxel centre onto its face (docs/FORMAT.md section 7: each contact
is sampled at the triangle's point nearest the voxel centre).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_attributes import CHECKER, SHARED, checker
from test_attributes_gl import SCENES, _grid, checker_box

#: Half the tie band, in voxels (the GL test widens the square and the depth range by 1e-5
#: relative to the coordinates, plus float32 rounding).
TIE = 2e-3


def contacts(tris: np.ndarray, shape: tuple[int, int, int], half: float = 0.5) -> list[tuple[int, np.ndarray]]:
    """Per triangle (grid coordinates, (F, 3, 3)): (t, (n, 3) voxels (i, j, k) whose box of
    half size ``half`` about the centre meets it), by the separating-axis test."""
    return [(t, found[0]) for t, found in _contacts(tris, shape, (half,))]


def _contacts(tris, shape, halves):
    """``contacts`` for several half sizes at once: (t, [voxels per half size])."""
    out = []
    size = np.array(shape)
    big = max(halves)
    for t, tri in enumerate(tris):
        lo = np.maximum(np.floor(tri.min(axis=0) - big + 0.5).astype(int) - 1, 0)
        hi = np.minimum(np.ceil(tri.max(axis=0) + big - 0.5).astype(int) + 1, size - 1)
        if np.any(hi < lo):
            continue
        axes = [np.arange(lo[a], hi[a] + 1) for a in range(3)]
        ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        rel = tri[None, :, :] - (ijk[:, None, :] + 0.5)  # (n, 3 corners, 3)
        edges = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
        tests = np.array(list(np.eye(3)) + [np.cross(edges[0], edges[1])]
                         + [np.cross(np.eye(3)[a], e) for a in range(3) for e in edges])  # (13, 3)
        p = rel @ tests.T  # (n, 3 corners, 13 axes)
        low, high = p.min(axis=1), p.max(axis=1)
        reach = np.abs(tests).sum(axis=1)
        out.append((t, [ijk[~((low > h * reach) | (high < -h * reach)).any(axis=1)] for h in halves]))
    return out


def fitted_counts(tris, grid, halves) -> list[dict[tuple[int, int, int], int]]:
    """``_counts`` on a fitted grid: voxel (i, j, k) is the box [i, i+1] x [j, j+1] x
    [near + k s, near + (k+1) s] in base slices (s = (far - near) / D, the column's range);
    ``halves``: how much each half size grows (negative: shrinks)."""
    ranges = np.asarray(grid.column_range, np.float64)
    depth = grid.depth
    counts: list[dict[tuple[int, int, int], int]] = [{} for _ in halves]
    for tri in tris:
        lo = np.maximum(np.floor(tri[:, :2].min(axis=0)).astype(int) - 1, 0)
        hi = np.minimum(np.ceil(tri[:, :2].max(axis=0)).astype(int), [grid.width - 1, grid.height - 1])
        if np.any(hi < lo):
            continue
        i, j, k = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), np.arange(depth),
                              indexing="ij")
        i, j, k = i.ravel(), j.ravel(), k.ravel()
        near, far = ranges[0, j, i], ranges[1, j, i]
        full = far > near  # empty columns are NaN
        i, j, k, near, far = i[full], j[full], k[full], near[full], far[full]
        step = (far - near) / depth
        centre = np.stack([i + 0.5, j + 0.5, near + (k + 0.5) * step], -1)
        size = np.stack([np.full_like(step, 0.5), np.full_like(step, 0.5), step / 2], -1)
        rel = tri[None, :, :] - centre[:, None, :]
        edges = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
        tests = np.array(list(np.eye(3)) + [np.cross(edges[0], edges[1])]
                         + [np.cross(np.eye(3)[a], e) for a in range(3) for e in edges])
        p = rel @ tests.T
        low, high = p.min(axis=1), p.max(axis=1)
        for n, grow in enumerate(halves):
            reach = (size + grow) @ np.abs(tests).T  # (n, 13)
            meets = ~((low > reach) | (high < -reach)).any(axis=1)
            for v in zip(i[meets].tolist(), j[meets].tolist(), k[meets].tolist()):
                counts[n][v] = counts[n].get(v, 0) + 1
    return counts


def contact_counts(tris, shape, half=0.5) -> dict[tuple[int, int, int], int]:
    return _counts(tris, shape, (half,))[0]


def _counts(tris, shape, halves) -> list[dict[tuple[int, int, int], int]]:
    counts: list[dict[tuple[int, int, int], int]] = [{} for _ in halves]
    for _, found in _contacts(tris, shape, halves):
        for n, ijk in enumerate(found):
            for v in map(tuple, ijk.tolist()):
                counts[n][v] = counts[n].get(v, 0) + 1
    return counts


def in_record_order(voxels) -> np.ndarray:
    """(N, 3) (i, j, k) in the documented record order: rows j, then columns i, then slices k."""
    ijk = np.array(sorted(voxels), int).reshape(-1, 3)
    return ijk[np.lexsort((ijk[:, 2], ijk[:, 0], ijk[:, 1]))]


def SIZE(grid) -> tuple[int, int, int]:  # noqa: N802 - (W, H, D), the (i, j, k) bounds
    return grid.width, grid.height, grid.depth


def grid_tris(scene, grid) -> np.ndarray:
    """The triangles in grid coordinates (a fitted grid's: in its base grid's, w in base slices)."""
    tri = np.asarray(scene.vertices, np.float64)[np.asarray(scene.faces)]
    return grid.base().to_grid(tri.reshape(-1, 3)).reshape(-1, 3, 3)


def test_checkerboard_box_conservative(tmp_path, invoke):
    """Every voxel the box's faces touch has a record (the exact voxel set), its coverage is the
    number of triangles touching it, and a voxel touching one face only gets the checker texel
    under its centre's projection wherever that lies well inside one texel."""
    from slicemap_cli.formats import read
    from slicemap_cli.scene import load_scene

    scene_path = checker_box(tmp_path)
    out = tmp_path / "box.npy"
    result = invoke("voxelize", scene_path, "-o", out, "--backend", "cpu", "--mode", "conservative",
                    "--bounds", "-0.1", "-0.1", "-0.1", "1.1", "1.1", "1.1", "-r", "40",
                    "--attributes", "color,material,normal", "--json")
    assert result.exit_code == 0, result.output
    sm = read(out)
    attrs = sm.attributes
    scene = load_scene(scene_path)
    tris = grid_tris(scene, sm.grid)
    counts = contact_counts(tris, SIZE(sm.grid))
    ijk = in_record_order(counts)
    words = np.zeros_like(sm.words)
    np.bitwise_or.at(words, (ijk[:, 2] // 32, ijk[:, 1], ijk[:, 0]), (1 << (ijk[:, 2] % 32)).astype(np.uint32))
    assert np.array_equal(sm.words, words)  # the conservative set, exactly
    # coverage: the contacts, except where a contact is exact (the quads' diagonals pass through
    # voxel corners), which rounding decides either way in this oracle (the library counts them)
    exact = ties(tris, SIZE(sm.grid), 1e-6)
    counted = np.array([v not in exact for v in map(tuple, ijk.tolist())])
    assert counted.mean() > 0.9
    assert np.array_equal(attrs.coverage[counted], [counts[tuple(v)] for v in ijk[counted].tolist()])
    assert np.all(attrs.material == 0)
    # which faces (axis, side) each voxel touches: triangles 2f and 2f + 1 make face f
    faces: dict[tuple[int, int, int], set[int]] = {}
    for t, vox in contacts(tris, SIZE(sm.grid)):
        for v in map(tuple, vox.tolist()):
            faces.setdefault(v, set()).add(t // 2)
    centre = sm.grid.to_world(ijk + 0.5)
    voxel = float(np.max(sm.grid.voxel_size))
    checked = 0
    expected_colors = checker()
    for r, v in enumerate(map(tuple, ijk.tolist())):
        if len(faces[v]) != 1:
            continue
        face = next(iter(faces[v]))
        axis = face // 2
        a, b = [c for c in range(3) if c != axis]
        u, w = centre[r, a], 1.0 - centre[r, b]  # the face's UV at the projection
        tu, tv = u * CHECKER, w * CHECKER
        margin = 0.9 * voxel * CHECKER  # the nearest point lies within sqrt(3)/2 voxel in the plane
        if min(tu - np.floor(tu), np.ceil(tu) - tu, tv - np.floor(tv), np.ceil(tv) - tv) < margin:
            continue
        if not (0 < u < 1 and 0 < w < 1):
            continue
        assert tuple(attrs.color[r]) == tuple(expected_colors[int(tv), int(tu)]), (v, u, w)
        checked += 1
    assert checked > 1000
    colours = {tuple(c) for c in attrs.color.tolist()}
    assert all(c[1] == 0 and c[3] == 255 for c in colours)  # red, blue and their means only
    # normals: a voxel touching one face has its face's normal, pointing out of the box
    one = np.array([len(faces[v]) == 1 for v in map(tuple, ijk.tolist())])
    assert np.allclose(np.abs(attrs.normal[one]).max(axis=1), 1.0, atol=1e-6)
    record = json.loads(result.output.strip().splitlines()[-1])
    assert record["mode"] == "conservative"


def test_cli_conservative_attributes_on_a_fitted_grid(tmp_path, invoke):
    from slicemap_cli.formats import read

    out = tmp_path / "fitted.npy"
    result = invoke("voxelize", checker_box(tmp_path), "-o", out, "--backend", "cpu", "--mode", "conservative",
                    "--grid", "fitted", "-r", "16", "--attributes", "color,material")
    assert result.exit_code == 0, result.output
    sm = read(out)
    assert sm.grid.is_fitted and sm.count() == sm.attributes.count > 0
    assert np.all(sm.attributes.coverage > 0) and np.all(sm.attributes.material == 0)


def _table(words):
    from slicemap_cli.slicemap import record_voxels

    return {tuple(v): r for r, v in enumerate(record_voxels(words).tolist())}


def ties(tris, shape, band=TIE) -> set[tuple[int, int, int]]:
    """Voxels whose contact count changes when the box grows or shrinks by ``band``."""
    grown, shrunk = _counts(tris, shape, (0.5 + band, 0.5 - band))
    return {v for v, n in grown.items() if shrunk.get(v, 0) != n}


def compare_conservative(scene, grid, ctx, path, monkeypatch, mask) -> int:
    from slicemap_cli.voxelize import GLVoxelizer, voxelize
    from slicemap_cli.voxelize.attributes import voxel_attributes

    names = ["color", "normal", "material"]
    voxelizer = GLVoxelizer.of(ctx)
    # conservative mode takes the compute shaders where it can; without them, the rasterizer
    monkeypatch.setattr(voxelizer, "compute", path == "compute")
    gl_map = voxelize(scene, grid, "conservative", "gl", ctx=ctx)
    assert voxelizer.last_path == path
    gl_attrs = voxel_attributes(scene, gl_map, names, backend="gl", ctx=ctx)
    assert np.all(gl_attrs.coverage > 0)  # every voxel the GL words set got its contacts
    cpu_map = voxelize(scene, grid, "conservative", "cpu")
    cpu_attrs = voxel_attributes(scene, cpu_map, names, backend="cpu")
    assert np.all(cpu_attrs.coverage > 0)
    on_gl, on_cpu = _table(gl_map.words), _table(cpu_map.words)
    assert set(on_gl) ^ set(on_cpu) <= mask  # the voxel sets differ by ties at most
    keep = [v for v in on_cpu if v in on_gl and v not in mask]
    assert len(keep) > 0.9 * len(on_cpu) and len(keep) > 500
    g = np.array([on_gl[v] for v in keep])
    c = np.array([on_cpu[v] for v in keep])
    assert np.array_equal(gl_attrs.coverage[g], cpu_attrs.coverage[c])
    assert np.array_equal(gl_attrs.material[g], cpu_attrs.material[c])
    step = np.abs(gl_attrs.color[g].astype(int) - cpu_attrs.color[c].astype(int)).max(axis=1)
    assert np.mean(step > 1) <= 0.005, np.bincount(step)
    turn = np.abs(gl_attrs.normal[g] - cpu_attrs.normal[c]).max(axis=1)
    assert np.mean(turn > 0.02) <= 0.005, turn.max()
    return len(set(cpu_attrs.color[c].view(np.uint32).ravel().tolist()))


@pytest.mark.parametrize("path", ["raster", "compute"])
def test_gl_conservative_equals_cpu_on_the_checkerboard_box(gl_ctx, monkeypatch, tmp_path, path):
    from slicemap_cli.scene import load_scene

    scene = load_scene(checker_box(tmp_path), attributes=True)
    grid = _grid(scene, 32)
    mask = ties(grid_tris(scene, grid), SIZE(grid))
    assert compare_conservative(scene, grid, gl_ctx, path, monkeypatch, mask) > 2  # red, blue, means


@pytest.mark.slow
@pytest.mark.parametrize("name", ["BoxTextured", "Duck"])
def test_gl_conservative_equals_cpu_outside_the_ties(gl_ctx, monkeypatch, name):
    """Both GL paths (one tie mask: the numpy oracle is the slow part)."""
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    from slicemap_cli.scene import load_scene

    scene = load_scene(SHARED / "gltf" / SCENES[name], attributes=True)
    grid = _grid(scene, 40 if name == "BoxTextured" else 32)
    mask = ties(grid_tris(scene, grid), SIZE(grid))
    for path in ("raster", "compute"):
        assert compare_conservative(scene, grid, gl_ctx, path, monkeypatch, mask) > 10


@pytest.mark.slow
def test_fitted_grid_conservative_attributes(gl_ctx, monkeypatch):
    """A fitted grid (each column its own slabs): every set voxel has a record with its contacts
    (the CPU's counts are the oracle's outside ties), and both GL paths equal the CPU there."""
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import fit_grid, voxelize
    from slicemap_cli.voxelize.attributes import voxel_attributes

    scene = load_scene(SHARED / "gltf" / SCENES["Duck"], attributes=True)
    grid = fit_grid(scene, _grid(scene, 24), "conservative")
    assert grid.is_fitted
    exact, grown, shrunk = fitted_counts(grid_tris(scene, grid), grid, (0.0, TIE, -TIE))
    mask = {v for v, n in grown.items() if shrunk.get(v, 0) != n}
    cpu_map = voxelize(scene, grid, "conservative", "cpu")
    cpu_attrs = voxel_attributes(scene, cpu_map, ["color"], backend="cpu")
    table = _table(cpu_map.words)
    assert np.all(cpu_attrs.coverage > 0)
    assert (set(table) ^ set(exact)) <= mask  # the voxel set is the oracle's, up to ties
    checked = [v for v in table if v not in mask]
    assert len(checked) > 0.9 * len(table)
    assert [int(cpu_attrs.coverage[table[v]]) for v in checked] == [exact.get(v, 0) for v in checked]
    for path in ("raster", "compute"):
        assert compare_conservative(scene, grid, gl_ctx, path, monkeypatch, mask) > 10
