"""Fitted grids (``--grid fitted``): per-column depth ranges, both backends, files and commands.

Oracles are independent of the code under test: GL against the CPU backend (outside the tie
mask), a convex polyhedron's half-spaces for inside/outside and first/last crossings, the
analytic sphere volume, the docs/FORMAT.md mapping re-implemented here from the raw file
bytes, OpenEXR's own reader and the ``exrheader`` tool.
"""
from __future__ import annotations

import importlib
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slicemap_cli import formats
from slicemap_cli.errors import FormatError, GridError
from slicemap_cli.grid import Grid
from slicemap_cli.voxelize.cpu import MIN_SPAN, depth_range_cpu
from slicemap_cli.scene import Scene, load_scene
from slicemap_cli.slicemap import Slicemap, popcount
from slicemap_cli.voxelize import gl_raster

from scenes import gl_cpu_disagreement, icosphere_scene, random_meshes

vox = importlib.import_module("slicemap_cli.voxelize")


def _planes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (F, 3) and offsets (F,) of a convex mesh's faces: n.x <= d inside."""
    normals = mesh.face_normals
    return normals, np.einsum("ij,ij->i", normals, mesh.vertices[mesh.faces[:, 0]])


# -- the pre-pass ----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_column_ranges_are_the_first_and_last_crossings_of_a_convex_mesh(mode):
    scene, mesh = icosphere_scene(3)
    base = Grid.for_bounds(scene.bounds(), size=(40, 40, 64))
    grid = vox.fit_grid(scene, base, mode)
    assert grid.is_fitted and grid.base().same_as(base) and not grid.base().is_fitted
    near, far = grid.column_range.astype(np.float64)
    # Independent: the centre line of column (i, j), p(w) = origin + w * axis, enters the
    # convex polyhedron at max over front faces and leaves at min over back faces.
    normals, offsets = _planes(mesh)
    j, i = np.mgrid[0 : base.height, 0 : base.width]
    origin = base.to_world(np.c_[i.ravel() + 0.5, j.ravel() + 0.5, np.zeros(i.size)])
    axis = base.grid_to_world[:3, 2]
    rate = normals @ axis  # (F,): d(n.p)/dw
    gap = offsets[None, :] - origin @ normals.T  # >= 0 where the line's start is inside face f
    with np.errstate(divide="ignore", invalid="ignore"):
        t = gap / rate[None, :]
    enter = np.where(rate < 0, t, -np.inf).max(axis=1).reshape(base.height, base.width)
    leave = np.where(rate > 0, t, np.inf).min(axis=1).reshape(base.height, base.width)
    # a face parallel to the line (edge-on) that the line lies outside of: no crossing at all
    missed = ((rate == 0)[None, :] & (gap < 0)).any(axis=1).reshape(base.height, base.width)
    chord = np.where(missed, -np.inf, leave - enter)
    hit = chord > 1e-6
    clear = (chord < -1e-6) | (chord > 1e-3)  # columns not grazing an edge or vertex
    assert np.array_equal(~np.isnan(near)[clear], hit[clear])
    full = hit & clear
    assert full.sum() > 900
    # first/last crossing, raised to one regular slice (vertices are float32 in grid units, so
    # the crossings move by up to ~1e-5 slices)
    want_far = np.maximum(leave, enter + MIN_SPAN)
    want_near = np.where(want_far > base.depth, np.minimum(enter, base.depth - MIN_SPAN), enter)
    want_far = np.minimum(want_far, base.depth)
    assert np.allclose(near[full], want_near[full], rtol=0, atol=1e-4)
    assert np.allclose(far[full], want_far[full], rtol=0, atol=1e-4)
    assert np.any(np.abs(far[full] - near[full] - MIN_SPAN) < 1e-4)  # short chords near the rim were raised
    assert np.all((0 <= near[full]) & (far[full] <= base.depth) & (far[full] - near[full] >= MIN_SPAN))


def test_flat_geometry_gets_one_regular_slice_and_the_full_gain():
    # A quad at constant w = 10.25: every covered column spans [10.25, 11.25], gain D.
    quad = np.array([[2, 2, 10.25], [14, 2, 10.25], [14, 14, 10.25], [2, 14, 10.25]], float)
    scene = Scene.from_arrays(quad, np.array([[0, 1, 2], [0, 2, 3]]))
    base = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    grid = vox.fit_grid(scene, base, "surface")
    covered = ~grid.empty_columns
    assert covered.sum() == 12 * 12 and covered[2:14, 2:14].all()
    assert np.all(grid.column_range[0][covered] == np.float32(10.25))
    assert np.all(grid.column_range[1][covered] == np.float32(11.25))
    assert grid.depth_gain() == pytest.approx(32.0)
    for backend in ("cpu", "gl"):
        dense = vox.voxelize(scene, grid, mode="surface", backend=backend).to_dense()
        assert dense[0][covered].all() and dense.sum() == covered.sum(), backend  # w = 0: slice 0


def test_range_reaching_past_the_far_face_moves_near_down():
    # A quad on the far face w == D: near is lowered to D - 1 so that far stays D.
    quad = np.array([[0, 0, 32], [4, 0, 32], [4, 4, 32], [0, 4, 32]], float)
    tris = quad[[[0, 1, 2], [0, 2, 3]]]
    ranges = depth_range_cpu(tris, 4, 4, 32, "surface")
    assert np.all(ranges[0] == 31) and np.all(ranges[1] == 32)


def test_solid_open_column_runs_to_the_far_face():
    # One triangle: one crossing per covered column, so parity leaves the rest of it inside.
    tri = np.array([[[0, 0, 5.5], [8, 0, 5.5], [0, 8, 5.5]]], float)
    ranges = depth_range_cpu(tri, 8, 8, 32, "solid")
    full = ~np.isnan(ranges[0])
    assert full.any() and np.all(ranges[0][full] == 5.5) and np.all(ranges[1][full] == 32)
    assert np.isnan(ranges[1][~full]).all()


def test_fit_grid_for_conservative_and_the_robust_refusal():
    scene, _ = icosphere_scene(1)
    base = Grid.for_bounds(scene.bounds(), resolution=16)
    fitted = vox.fit_grid(scene, base, "conservative")
    words = vox.voxelize(scene, fitted, mode="conservative", backend="cpu").words
    assert fitted.is_fitted and popcount(words).sum() > 0
    perspective = Grid.for_perspective((0, 0, 5), (0, 0, 0), 40, points=scene.vertices, resolution=16)
    with pytest.raises(GridError, match="orthographic"):
        vox.fit_grid(scene, perspective, "conservative")
    grid = vox.fit_grid(scene, base, "surface")
    with pytest.raises(GridError, match="regular"):
        vox.voxelize_robust(scene, grid, backend="cpu")


# -- GL against the CPU backend --------------------------------------------------------------


@pytest.mark.gl
@pytest.mark.parametrize("mode", ["surface", "solid"])
@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_gl_matches_cpu_on_a_fitted_sphere(gl_ctx, scan, mode, axis):
    scene, _ = icosphere_scene(4)
    grid = vox.fit_grid(scene, Grid.for_bounds(scene.bounds(), axis=axis, resolution=96), mode)
    differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert total > 0
    assert differ == 0, f"{differ} voxels differ outside {ties} tie voxels"


@pytest.mark.gl
@pytest.mark.parametrize("name", ["tree.glb", "creature.obj", "room.gltf"])
@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_gl_matches_cpu_on_fitted_sample_scenes(gl_ctx, scan, sample_scenes, name, mode):
    scene = load_scene(sample_scenes / name)
    grid = vox.fit_grid(scene, Grid.for_bounds(scene.bounds(), resolution=128), mode)
    assert grid.depth_gain() > 1
    differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert total > 0
    assert differ == 0, f"{name} {mode}: {differ} voxels differ outside {ties} tie voxels"


@pytest.mark.gl
@pytest.mark.parametrize("spacing", ["linear", "ndc"])
@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_gl_matches_cpu_on_a_fitted_perspective_grid(gl_ctx, scan, sample_scenes, spacing, mode):
    scene = load_scene(sample_scenes / "creature.obj")
    points = scene.used_vertices()
    centre, reach = points.mean(axis=0), np.ptp(points, axis=0).max()
    base = Grid.for_perspective(centre + reach * np.array([1.0, 1.3, 0.7]), centre, 50, points=points,
                                resolution=96, spacing=spacing)
    grid = vox.fit_grid(scene, base, mode)
    assert grid.depth_gain() > 2
    differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert total > 0 and differ == 0, f"{differ} voxels differ outside {ties} tie voxels"


@pytest.mark.gl
def test_fitted_ranges_follow_passes_and_tiles(gl_ctx, monkeypatch):
    # 1120 slices need two passes; a 40-pixel tile makes the range texture move between tiles
    # (the rasterizer path's passes and tiles: the context's voxelizer is set to it here).
    monkeypatch.setattr(vox.GLVoxelizer.of(gl_ctx), "scan", "raster")
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.vertices[:, 2] *= 4
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    base = Grid.for_bounds(scene.bounds(), size=(70, 50, 1100))
    monkeypatch.setattr(gl_raster, "MAX_TILE", 40)
    for mode in ("surface", "solid"):
        grid = vox.fit_grid(scene, base, mode)
        differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
        assert total > 0 and differ == 0, f"{mode}: {differ} differ outside {ties} ties"


@pytest.mark.gl
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene=random_meshes(kinds=("hull", "soup", "flat")), mode=st.sampled_from(["surface", "solid"]),
       axis=st.sampled_from(["x", "y", "z"]), resolution=st.integers(8, 80))
def test_gl_matches_cpu_on_fitted_random_meshes(gl_ctx, scan, scene, mode, axis, resolution):
    grid = vox.fit_grid(scene, Grid.for_bounds(scene.bounds(), axis=axis, resolution=resolution), mode)
    differ, ties, _ = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert differ == 0, f"{differ} voxels differ outside {ties} tie voxels"


# -- solids: inside iff set, and the volume ----------------------------------------------------


@pytest.mark.parametrize("backend", ["gl", "cpu"])
def test_fitted_solid_voxel_centres_are_inside_iff_set(gl_ctx, backend):
    scene, mesh = icosphere_scene(3)
    base = Grid.for_bounds([[-1, -1, -1], [1, 1, 1]], size=(64, 64, 32))
    grid = vox.fit_grid(scene, base, "solid")
    dense = vox.voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx).to_dense()
    normals, offsets = _planes(mesh)
    k, j, i = (a.ravel() for a in np.mgrid[0 : grid.depth, 0 : grid.height, 0 : grid.width])
    full = ~grid.empty_columns[j, i]
    centres = grid.to_world(np.c_[i[full] + 0.5, j[full] + 0.5, k[full] + 0.5])
    distance = (centres @ normals.T - offsets).max(axis=1)  # > 0 outside the convex polyhedron
    assert np.abs(distance).min() > 1e-9  # no centre on a face: no ties here
    inside = distance < 0
    assert np.array_equal(dense[k[full], j[full], i[full]], inside)
    assert inside.sum() > 0.5 * full.sum()  # the fitted columns are mostly inside
    # empty columns: nothing set, and their centre line misses the solid
    assert not dense[:, grid.empty_columns].any()
    je, ie = np.nonzero(grid.empty_columns)
    w = np.linspace(0, grid.depth, 97)
    line = base.to_world(np.c_[np.repeat(ie + 0.5, len(w)), np.repeat(je + 0.5, len(w)), np.tile(w, len(ie))])
    assert ((line @ normals.T - offsets).max(axis=1) > 0).all()


@pytest.mark.parametrize("backend", ["gl", "cpu"])
def test_fitted_solid_volume_within_one_percent_at_64(gl_ctx, backend):
    radius = 1.0
    mesh = trimesh.creation.uv_sphere(radius=radius, count=[128, 128])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    base = Grid.for_bounds([[-1, -1, -1], [1, 1, 1]], size=(64, 64, 32))
    grid = vox.fit_grid(scene, base, "solid")
    solid = vox.voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)
    # voxel volume of column (i, j): the base voxel's, times (far - near) / D
    per_column = grid.voxel_volume * (grid.column_range[1] - grid.column_range[0]).astype(np.float64) / grid.depth
    volume = float(np.nansum(solid.column_counts() * per_column))
    exact = 4 / 3 * np.pi * radius**3
    assert abs(volume - exact) / exact < 0.01
    assert np.allclose(grid.depth_scale(), per_column / grid.voxel_volume, equal_nan=True)


# -- the Grid type -----------------------------------------------------------------------------


def _small_fitted() -> Grid:
    base = Grid.for_bounds([[1, 2, 3], [2, 2.5, 19]], size=(2, 1, 32))
    return base.fitted(np.array([[[4.0, np.nan]], [[12.0, np.nan]]], dtype=np.float32))


def test_fitted_grid_maps_points_through_the_column_range():
    grid = _small_fitted()  # the worked example of docs/FORMAT.md
    uvw = grid.to_grid([[1.3, 2.2, 6.0], [1.3, 2.2, 6.1], [1.3, 2.2, 4.1], [1.8, 2.2, 6.0], [2.5, 2.2, 6.0]])
    assert np.allclose(uvw[:3], [[0.6, 0.4, 8.0], [0.6, 0.4, 8.8], [0.6, 0.4, -7.2]])
    assert np.isnan(uvw[3:, 2]).all()  # empty column, outside the columns
    ijk, inside = grid.voxel_of([[1.3, 2.2, 6.0], [1.3, 2.2, 6.1], [1.3, 2.2, 4.1], [1.8, 2.2, 6.0]])
    assert inside.tolist() == [True, True, False, False] and ijk[:2].tolist() == [[0, 0, 8], [0, 0, 8]]
    back = grid.to_world([[0.6, 0.4, 8.0], [0.0, 0.0, 32.0]])
    assert np.allclose(back, [[1.3, 2.2, 6.0], [1.0, 2.0, 9.0]])
    assert np.isnan(grid.to_world([[1.5, 0.5, 3.0]])).all()
    assert np.allclose(grid.world_bounds(), grid.base().world_bounds())
    assert grid.empty_columns.tolist() == [[False, True]]
    assert grid.depth_gain() == pytest.approx(4.0)
    assert "fitted" in grid.describe()


def test_fitted_perspective_round_trip():
    base = Grid.for_perspective((0.5, 0.3, -4.0), (0, 0, 0), fov=40, near=1.0, far=9.0, resolution=32)
    rng = np.random.default_rng(3)
    near = rng.uniform(0, 20, (32, 32)).astype(np.float32)
    ranges = np.stack([near, near + rng.uniform(1, 12, (32, 32)).astype(np.float32)])
    grid = base.fitted(ranges)
    uvw = rng.uniform(0, 32, size=(300, 3))
    assert np.allclose(grid.to_grid(grid.to_world(uvw)), uvw, atol=1e-7)


@pytest.mark.parametrize("change, phrase", [
    (lambda r: r.astype(np.float64), "float32"),
    (lambda r: r[:, :, :1], "shape"),
    (lambda r: np.where(np.arange(2)[:, None, None] == 0, np.float32(np.inf), r).astype(np.float32), "infinite"),
    (lambda r: np.stack([np.full_like(r[0], np.nan), r[1]]), "one NaN"),
    (lambda r: r[::-1].copy(), "near"),
    (lambda r: np.stack([r[0], r[0]]), "near"),
])
def test_grid_refuses_inconsistent_column_ranges(change, phrase):
    base = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(3, 2, 32))
    ranges = np.stack([np.full((2, 3), 2.0), np.full((2, 3), 5.0)]).astype(np.float32)
    with pytest.raises(GridError, match=phrase):
        base.fitted(change(ranges))


def test_same_as_and_metadata():
    grid = _small_fitted()
    again = grid.base().fitted(grid.column_range.copy())
    assert grid.same_as(again) and not grid.same_as(grid.base())
    other = grid.column_range.copy()
    other[1, 0, 0] = 13
    assert not grid.same_as(grid.base().fitted(other))
    meta = grid.to_metadata()
    assert meta["fitted"] is True and "fitted" not in grid.base().to_metadata()
    json.dumps(meta)  # stays JSON-ready
    assert Grid.from_metadata(meta, grid.column_range).same_as(grid)
    with pytest.raises(GridError, match="fitted"):
        Grid.from_metadata(meta)
    assert not grid.column_range.flags.writeable


# -- files -------------------------------------------------------------------------------------


def _fitted_slicemap(mode: str = "solid", perspective: bool = False) -> Slicemap:
    scene, _ = icosphere_scene(3)
    if perspective:
        base = Grid.for_perspective((0.3, -0.2, -5.0), (0, 0, 0), 40, points=scene.vertices, size=(24, 20, 64))
    else:
        base = Grid.for_bounds(scene.bounds(), size=(24, 20, 64))
    return vox.voxelize(scene, vox.fit_grid(scene, base, mode), mode=mode, backend="cpu")


def _docs_lookup(words: np.ndarray, ranges: np.ndarray, md: dict[str, Any], points: np.ndarray) -> np.ndarray:
    """docs/FORMAT.md's fitted lookup, from a file's raw words, ranges and metadata: (N,) int
    flat voxel index k * H * W + j * W + i, or -1 for no voxel, plus the bit."""
    width, height, depth = md["width"], md["height"], md["slices"]
    inv = np.linalg.inv(np.array(md["grid_to_world"], dtype=np.float64))
    out = np.full(len(points), -1, dtype=np.int64)
    bits = np.zeros(len(points), dtype=np.int64)
    for n, (x, y, z) in enumerate(points):
        g = [inv[r, 0] * x + inv[r, 1] * y + inv[r, 2] * z + inv[r, 3] for r in range(4)]
        u, v, wb = g[0] / g[3], g[1] / g[3], g[2] / g[3]
        if md.get("slice_mapping") == "eye_linear":
            r = md["view"]["near"] / md["view"]["far"]
            t = wb / depth
            den = 1 - t * (1 - r)
            if not den > 0:
                continue
            wb = depth * r * t / den
        if not (0 <= u <= width and 0 <= v <= height):
            continue
        i, j = min(int(np.floor(u)), width - 1), min(int(np.floor(v)), height - 1)
        near, far = float(ranges[0, j, i]), float(ranges[1, j, i])
        if np.isnan(near):
            continue
        w = depth * (wb - near) / (far - near)
        if not (0 <= w <= depth):
            continue
        k = min(int(np.floor(w)), depth - 1)
        out[n] = (k * height + j) * width + i
        bits[n] = (int(words[k // 32, j, i]) >> (k % 32)) & 1
    return np.stack([out, bits], axis=1)


def _points_in(grid: Grid, count: int = 4000, seed: int = 5) -> np.ndarray:
    """Points around the voxels: uniform in the grid's columns and fitted ranges (widened by a
    quarter on each side, so some fall outside), plus uniform ones in the world box."""
    rng = np.random.default_rng(seed)
    base = grid.base()
    full = np.argwhere(~grid.empty_columns)
    pick = full[rng.integers(0, len(full), count)]
    near, far = grid.column_range[:, pick[:, 0], pick[:, 1]].astype(np.float64)
    span = far - near
    wb = rng.uniform(near - 0.25 * span, far + 0.25 * span)
    uv = pick[:, ::-1] + rng.uniform(0, 1, (count, 2))
    w = base.projective_depth(wb)
    columns = base.to_world(np.c_[uv, w])
    lo, hi = grid.world_bounds()
    box = rng.uniform(lo, hi, size=(count // 4, 3))
    return np.vstack([columns, box])


@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
@pytest.mark.parametrize("perspective", [False, True])
def test_fitted_grids_round_trip_and_points_map_the_same(tmp_path: Path, ext: str, perspective: bool):
    sm = _fitted_slicemap(perspective=perspective)
    path = formats.write(sm, tmp_path / f"m.{ext}")
    back = formats.read(path)
    assert back.grid.is_fitted and back.equals(sm) and back.mode == sm.mode
    assert np.array_equal(back.grid.column_range, sm.grid.column_range, equal_nan=True)
    points = _points_in(sm.grid)
    before, inside_before = sm.grid.voxel_of(points)
    after, inside_after = back.grid.voxel_of(points)
    assert inside_before.sum() > 2000 and (~inside_before).sum() > 500
    assert np.array_equal(inside_before, inside_after) and np.array_equal(before[inside_before], after[inside_after])
    assert np.array_equal(sm.occupied_at(points), back.occupied_at(points))
    # the documented mapping, from the file alone, agrees with the grid object
    if ext == "exr":
        import OpenEXR

        channels = OpenEXR.File(str(path), separate_channels=True).channels()
        ranges = np.stack([channels["near"].pixels[::-1], channels["far"].pixels[::-1]])
        md = formats.read_metadata(path)
        words = back.words
    else:
        md = json.loads(Path(f"{path}.json").read_text())
        ranges = np.fromfile(f"{path}.range", dtype="<f4").reshape(2, md["height"], md["width"])
        words = back.words
    assert ranges.dtype == np.float32
    docs = _docs_lookup(words, ranges, md, points)
    ijk, inside = back.grid.voxel_of(points)
    flat = np.where(inside, (ijk[:, 2] * back.grid.height + ijk[:, 1]) * back.grid.width + ijk[:, 0], -1)
    assert np.array_equal(docs[:, 0], flat)
    assert np.array_equal(docs[:, 1].astype(bool), back.occupied_at(points))


@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
def test_fitted_files_are_byte_identical_and_regular_files_unchanged(tmp_path: Path, ext: str):
    sm = _fitted_slicemap("surface")
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    formats.write(sm, a / f"m.{ext}")
    formats.write(_fitted_slicemap("surface"), b / f"m.{ext}")
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    assert names == ([f"m.{ext}"] if ext == "exr" else [f"m.{ext}", f"m.{ext}.json", f"m.{ext}.range"])
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    regular = Slicemap(sm.words, sm.grid.base(), sm.mode, dict(sm.meta))
    formats.write(regular, tmp_path / f"r.{ext}")
    assert not (tmp_path / f"r.{ext}.range").exists()
    if ext != "exr":
        assert "column_range" not in json.loads((tmp_path / f"r.{ext}.json").read_text())
    assert not formats.read(tmp_path / f"r.{ext}").grid.is_fitted


def test_fitted_worked_example_bytes(tmp_path: Path):
    grid = _small_fitted()
    words = np.zeros((1, 1, 2), np.uint32)
    words[0, 0, 0] = 1 << 8
    formats.write(Slicemap(words, grid), tmp_path / "tiny.u32")
    assert (tmp_path / "tiny.u32.range").read_bytes().hex(" ") == "00 00 80 40 00 00 c0 7f 00 00 40 41 00 00 c0 7f"
    sidecar = json.loads((tmp_path / "tiny.u32.json").read_text())
    assert sidecar["column_range"] == {"data": "tiny.u32.range", "dtype": "<f4", "shape": [2, 1, 2], "order": "near, far"}
    assert list(sidecar).index("column_range") == list(sidecar).index("slice_mapping") + 1
    back = formats.read(tmp_path / "tiny.u32")
    assert back.occupied_at([[1.3, 2.2, 6.0], [1.3, 2.2, 6.1], [1.3, 2.2, 4.1], [1.8, 2.2, 6.0]]).tolist() == [
        True, True, False, False]


@pytest.mark.skipif(shutil.which("exrheader") is None, reason="exrheader (Debian package openexr) not installed")
def test_exrheader_lists_the_near_and_far_float_channels(tmp_path: Path):
    formats.write(_fitted_slicemap(), tmp_path / "m.exr")
    out = subprocess.run(["exrheader", str(tmp_path / "m.exr")], capture_output=True, text=True, check=True).stdout
    assert "far, 32-bit floating-point" in out and "near, 32-bit floating-point" in out
    assert "s000.R, 32-bit unsigned integer" in out
    assert "slicemapFitted (type int): 1" in out


def test_fitted_exr_recompressed_by_openexr_still_reads(tmp_path: Path):
    import OpenEXR

    sm = _fitted_slicemap()
    formats.write(sm, tmp_path / "m.exr")
    with OpenEXR.File(str(tmp_path / "m.exr"), separate_channels=True) as image:
        header = dict(image.header())
        channels = {name: np.array(c.pixels) for name, c in image.channels().items()}
    header["compression"] = OpenEXR.PIZ_COMPRESSION
    OpenEXR.File(header, channels).write(str(tmp_path / "piz.exr"))
    back = formats.read(tmp_path / "piz.exr")
    assert back.equals(sm)


# -- readers refuse inconsistent range data ------------------------------------------------------


@pytest.fixture
def fitted_u32(tmp_path: Path) -> Path:
    return formats.write(_fitted_slicemap(), tmp_path / "m.u32")


def _edit_sidecar(path: Path, **changes: Any) -> None:
    side = Path(f"{path}.json")
    md = json.loads(side.read_text())
    md["column_range"].update(changes)
    side.write_text(json.dumps(md))


def _edit_range(path: Path, edit: Any) -> None:
    side = Path(f"{path}.range")
    values = np.fromfile(side, dtype="<f4").reshape(2, -1)
    edit(values)
    values.astype("<f4").tofile(side)


@pytest.mark.parametrize("damage, phrase", [
    (lambda p: Path(f"{p}.range").unlink(), "column range file m.u32.range is missing"),
    (lambda p: Path(f"{p}.range").write_bytes(Path(f"{p}.range").read_bytes()[:-4]), "bytes, the sidecar's 2 x 20 x 24"),
    (lambda p: _edit_sidecar(p, shape=[2, 24, 20]), "column_range shape"),
    (lambda p: _edit_sidecar(p, dtype=">f4"), "column_range dtype"),
    (lambda p: _edit_sidecar(p, order="far, near"), "column_range order"),
    (lambda p: _edit_range(p, lambda v: v.__setitem__((0, 200), 99.0)), "near 99 >= far"),
    (lambda p: _edit_range(p, lambda v: v.__setitem__((1, 200), np.nan)), "one NaN"),
    (lambda p: _edit_range(p, lambda v: v.__setitem__((1, 200), np.inf)), "infinite"),
])
def test_sidecar_readers_refuse_inconsistent_ranges(fitted_u32: Path, damage: Any, phrase: str):
    formats.read(fitted_u32)
    damage(fitted_u32)
    with pytest.raises(FormatError, match=phrase) as info:
        formats.read(fitted_u32)
    assert "\n" not in str(info.value) and "m.u32" in str(info.value)


def test_read_metadata_checks_the_range_file_too(fitted_u32: Path):
    assert formats.read_metadata(fitted_u32)["column_range"]["shape"] == [2, 20, 24]
    Path(f"{fitted_u32}.range").unlink()
    with pytest.raises(FormatError, match="missing"):
        formats.read_metadata(fitted_u32)


def _write_exr(path: Path, sm: Slicemap, attributes: dict[str, Any], extra: dict[str, np.ndarray],
               drop: tuple[str, ...] = ()) -> Path:
    """An EXR like ours, with header attributes and channels changed."""
    import OpenEXR

    from slicemap_cli.formats import exr

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update(exr.header_attributes(sm, str(path)))
    header.update(attributes)
    for name in drop:
        header.pop(name, None)
    channels = {exr.channel_name(q): np.ascontiguousarray(sm.words[q, ::-1]) for q in range(sm.grid.words)}
    channels.update(extra)
    OpenEXR.File(header, channels).write(str(path))
    return path


def test_exr_readers_refuse_inconsistent_ranges(tmp_path: Path):
    from slicemap_cli.formats import exr

    sm = _fitted_slicemap()
    near = np.ascontiguousarray(sm.grid.column_range[0, ::-1])
    far = np.ascontiguousarray(sm.grid.column_range[1, ::-1])
    ok = _write_exr(tmp_path / "ok.exr", sm, {}, {"near": near, "far": far})
    assert formats.read(ok).equals(sm)
    cases = [
        ({}, {"near": near, "far": far}, ("slicemapFitted",), "unexpected far, near"),
        ({}, {"near": near}, (), "missing far"),
        ({"slicemapFitted": 2}, {"near": near, "far": far}, (), "slicemapFitted is 2"),
        ({}, {"near": near.view(np.uint32).copy(), "far": far}, (), "channel near is UINT"),
        ({}, {"near": far, "far": near}, (), "bad fitted grid"),
        ({}, {"near": np.where(np.isnan(near), np.float32(1), near), "far": far}, (), "one NaN"),
    ]
    for index, (attributes, extra, drop, phrase) in enumerate(cases):
        path = _write_exr(tmp_path / f"bad{index}.exr", sm, attributes, extra, drop)
        with pytest.raises(FormatError, match=phrase) as info:
            formats.read(path)
        assert "\n" not in str(info.value) and f"bad{index}.exr" in str(info.value)
        with pytest.raises(FormatError, match=phrase):  # the stdin path decodes the same way
            exr.read_bytes(path.read_bytes(), str(path))


# -- commands ------------------------------------------------------------------------------------


@pytest.mark.gl
def test_voxelize_fitted_and_info_report_the_gain(invoke, tmp_path: Path, sample_scenes: Path):
    out = tmp_path / "creature.exr"
    result = invoke("-q", "voxelize", sample_scenes / "creature.obj", "--grid", "fitted", "--mode", "solid",
                    "-r", "64", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["grid"] == "fitted" and report["fitted"]["mean_depth_gain"] > 1
    info = invoke("info", out, "--json")
    assert info.exit_code == 0
    fitted = json.loads(info.stdout)["fitted"]
    assert fitted["columns"] == 64 * 45 and 0 < fitted["empty_columns"] < fitted["columns"]
    # independent: the mean over non-empty columns of D / (far - near), from the file's channels
    import OpenEXR

    channels = OpenEXR.File(str(out), separate_channels=True).channels()
    span = (channels["far"].pixels - channels["near"].pixels).astype(np.float64)
    full = ~np.isnan(span)
    assert fitted["empty_columns"] == int((~full).sum())
    assert fitted["mean_depth_gain"] == pytest.approx(float(np.mean(32 / span[full])), rel=1e-6)
    assert fitted["mean_depth_gain"] > 1
    text = invoke("info", out)
    assert "mean depth resolution gain" in text.output and "columns empty" in text.output
    regular = tmp_path / "regular.npy"
    assert invoke("voxelize", sample_scenes / "creature.obj", "-r", "64", "-o", regular).exit_code == 0
    assert json.loads(invoke("info", regular, "--json").stdout)["fitted"] is None


@pytest.mark.parametrize("extra, phrase", [
    (["--mode", "solid", "--robust"], "--robust needs --grid regular"),
])
def test_voxelize_fitted_refusals(invoke, tmp_path: Path, sample_scenes: Path, extra: list[str], phrase: str):
    result = invoke("voxelize", sample_scenes / "creature.obj", "--grid", "fitted", *extra, "-o", tmp_path / "x.exr")
    assert result.exit_code == 2
    assert phrase in result.output
    assert not (tmp_path / "x.exr").exists()


def test_voxelize_fitted_conservative_from_the_command_line(invoke, tmp_path: Path, sample_scenes: Path):
    out = tmp_path / "c.exr"
    result = invoke("voxelize", sample_scenes / "creature.obj", "--grid", "fitted", "--mode", "conservative",
                    "-r", 64, "-o", out, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["grid"] == "fitted" and report["fitted"]["mean_depth_gain"] > 2
    sm = formats.read(out)
    assert sm.grid.is_fitted and sm.mode == "conservative" and sm.count() > 0


def test_voxelize_help_documents_the_grid_option(invoke):
    result = invoke("voxelize", "--help")
    assert result.exit_code == 0 and "--grid [regular|fitted]" in result.output
