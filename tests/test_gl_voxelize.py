"""The GL backend against the CPU backend (same rules, independent code) and analytic counts."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import importlib

from slicemap_cli.errors import GridError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import popcount
from slicemap_cli.timings import Timings
from slicemap_cli.voxelize import gl_compute, gl_raster
from slicemap_cli.voxelize.cpu import voxelize_cpu
from slicemap_cli.voxelize.ties import ambiguous_cpu

from scenes import box_scene, gl_cpu_disagreement, icosphere_scene, random_meshes

# The module, not the function ``slicemap_cli.voxelize`` that the package re-exports.
vox = importlib.import_module("slicemap_cli.voxelize")

pytestmark = pytest.mark.gl


@pytest.mark.parametrize("mode", ["surface", "solid"])
@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_gl_matches_cpu_on_a_sphere(gl_ctx, scan, mode, axis):
    scene, _ = icosphere_scene(4)
    grid = Grid.for_bounds(scene.bounds(), axis=axis, resolution=96)
    differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert total > 0
    assert differ == 0, f"{differ} voxels differ outside {ties} tie voxels"


@pytest.mark.parametrize("name", ["tree.glb", "creature.obj", "room.gltf"])
@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_gl_matches_cpu_on_sample_scenes(gl_ctx, scan, sample_scenes, name, mode):
    from slicemap_cli.scene import load_scene

    scene = load_scene(sample_scenes / name)
    grid = Grid.for_bounds(scene.bounds(), resolution=128)
    differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert total > 0
    assert differ == 0, f"{name} {mode} {scan}: {differ} voxels differ outside {ties} tie voxels"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene=random_meshes(), mode=st.sampled_from(["surface", "solid"]),
       axis=st.sampled_from(["x", "y", "z"]), resolution=st.integers(8, 80))
def test_gl_matches_cpu_on_random_meshes(gl_ctx, scan, scene, mode, axis, resolution):
    grid = Grid.for_bounds(scene.bounds(), axis=axis, resolution=resolution)
    differ, ties, _ = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
    assert differ == 0, f"{differ} voxels differ outside {ties} tie voxels"


def _backend(gl_ctx, name: str, monkeypatch) -> str:
    """'cpu', or 'gl' with the context's voxelizer set to the path after 'gl-'."""
    if name.startswith("gl-"):
        voxelizer = vox.GLVoxelizer.of(gl_ctx)
        if name == "gl-compute" and not voxelizer.compute:
            pytest.skip("no compute shaders on this GL")
        monkeypatch.setattr(voxelizer, "scan", name[3:])
        return "gl"
    return name


@pytest.mark.parametrize("backend", ["gl-raster", "gl-compute", "cpu"])
def test_axis_aligned_box_counts_are_exact(gl_ctx, backend, monkeypatch):
    backend = _backend(gl_ctx, backend, monkeypatch)
    # Box faces on integer grid coordinates: no centre lies on a face, so counts are exact.
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    scene = box_scene([2, 3, 4], [10, 7, 20])
    solid = vox.voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)
    expected = np.zeros(grid.shape, bool)
    expected[4:20, 3:7, 2:10] = True
    assert np.array_equal(solid.to_dense(), expected)
    surface = vox.voxelize(scene, grid, mode="surface", backend=backend, ctx=gl_ctx)
    # Only the two faces facing the view are sampled; side faces are edge-on (the paper's holes).
    expected = np.zeros(grid.shape, bool)
    expected[4, 3:7, 2:10] = expected[20, 3:7, 2:10] = True
    assert np.array_equal(surface.to_dense(), expected)


@pytest.mark.parametrize("backend", ["gl-raster", "gl-compute", "cpu"])
def test_box_on_the_grid_bounds_keeps_its_far_face(gl_ctx, backend, monkeypatch):
    backend = _backend(gl_ctx, backend, monkeypatch)
    # The peers' trap: with --bounds equal to the mesh bounds the far face lies on w == D and
    # belongs to the last slice (closed-box rule); the solid fills the whole grid.
    scene = box_scene([0, 0, 0], [1, 1, 1])
    grid = Grid.for_bounds(scene.bounds(), resolution=32)
    assert grid.shape == (32, 32, 32)
    surface = vox.voxelize(scene, grid, mode="surface", backend=backend, ctx=gl_ctx).to_dense()
    assert surface[0].all() and surface[31].all() and surface.sum() == 2 * 32 * 32
    solid = vox.voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)
    assert solid.count() == 32**3


def test_sphere_solid_volume_within_one_percent_at_128(gl_ctx, scan):
    radius = 1.0
    mesh = trimesh.creation.uv_sphere(radius=radius, count=[128, 128])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds([[-1, -1, -1], [1, 1, 1]], resolution=128)
    solid = vox.voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    volume = solid.count() * grid.voxel_volume
    assert abs(volume - 4 / 3 * np.pi * radius**3) / (4 / 3 * np.pi * radius**3) < 0.01


def test_multi_pass_and_tiles_give_the_same_bits(gl_ctx, monkeypatch):
    # 1120 slices need two passes (1024 + 96); a 40-pixel tile forces tiling. Compare with the CPU.
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.vertices[:, 2] *= 4
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), size=(70, 50, 1100))
    assert grid.depth == 1120
    monkeypatch.setattr(gl_raster, "MAX_TILE", 40)
    for mode in ("surface", "solid"):
        differ, ties, total = gl_cpu_disagreement(scene, grid, mode, gl_ctx)
        assert total > 0 and differ == 0, f"{mode}: {differ} differ outside {ties} ties"


def test_deep_grid_of_4096_slices(gl_ctx):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), size=(8, 8, 4096))
    differ, ties, total = gl_cpu_disagreement(scene, grid, "solid", gl_ctx)
    assert total > 0 and differ == 0


# -- conservative mode against the exact triangle/box test (voxelize.conservative_cpu) -----------


def _recall_precision(scene: Scene, grid: Grid, gl_ctx) -> tuple[float, float]:
    from slicemap_cli.voxelize.conservative_cpu import conservative_cpu

    gl_words = vox.voxelize(scene, grid, mode="conservative", ctx=gl_ctx).words
    vertices, faces = vox.grid_triangles(scene, grid)
    exact = conservative_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth)
    hit = int(popcount(gl_words & exact).sum())
    n_exact, n_gl = int(popcount(exact).sum()), int(popcount(gl_words).sum())
    return (hit / n_exact if n_exact else 1.0), (hit / n_gl if n_gl else float(n_exact == 0))


@pytest.mark.parametrize("name", ["tree.glb", "creature.obj", "room.gltf"])
def test_conservative_gl_misses_nothing_on_sample_scenes(gl_ctx, sample_scenes, name):
    from slicemap_cli.scene import load_scene

    scene = load_scene(sample_scenes / name)
    recall, precision = _recall_precision(scene, Grid.for_bounds(scene.bounds(), resolution=128), gl_ctx)
    assert recall == 1.0 and precision >= 0.98, (recall, precision)


@st.composite
def hard_triangles(draw):
    """Slivers, axis-parallel triangles (some on voxel faces), sub-voxel and grid-spanning ones."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    kind = draw(st.sampled_from(["sliver", "parallel", "on_face", "tiny", "huge", "random"]))
    n = draw(st.integers(1, 30))
    if kind == "sliver":
        a = rng.uniform(0, 16, (n, 3)); d = rng.normal(size=(n, 3)) * 10
        tris = np.stack([a, a + d, a + d * 0.5 + rng.normal(size=(n, 3)) * 1e-3], axis=1)
    elif kind in ("parallel", "on_face"):
        tris = rng.uniform(0, 16, (n, 3, 3))
        axis = rng.integers(0, 3, n)
        level = rng.integers(0, 17, n).astype(float) if kind == "on_face" else rng.uniform(0, 16, n)
        tris[np.arange(n), :, axis] = level[:, None]
    elif kind == "tiny":
        a = rng.uniform(0, 16, (n, 1, 3))
        tris = a + rng.uniform(-0.2, 0.2, (n, 3, 3))
    elif kind == "huge":
        tris = rng.uniform(-8, 24, (n, 3, 3))
    else:
        tris = rng.uniform(0, 16, (n, 3, 3))
    return Scene.from_arrays(tris.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3))


#: How far outside a voxel's box a triangle may pass and still have the GL path set the voxel, in
#: voxels. The conservative shaders (conservative.common.glsl) widen the column's square by
#: MARGIN * max(|i|, |j|, 1) and the triangle's depth range by MARGIN * max(|w|, 1), MARGIN =
#: 1e-5, so that float32 rounding never drops an exact contact. On the 16 x 16 x 32 grid below
#: (triangles up to 24 voxels out) that widening moves a separating plane by at most
#: 1e-5 * (24 * sqrt(2) + 32) < 7e-4 voxels: a voxel the exact rule leaves out and GL sets is a
#: near tie, within this of a triangle. A ratio bound (precision >= 0.9) is not the geometry: one
#: tie beside a sub-voxel triangle that touches 2 voxels is a precision of 2/3.
TIE_DISTANCE = 1e-3


def _separation(tri: np.ndarray, voxel: np.ndarray) -> float:
    """The largest gap between the unit box at ``voxel`` (i, j, k) and triangle ``tri`` (3, 3) over
    the 13 separating axes (unit length), in voxels; <= 0 when they touch."""
    v = tri - (voxel + 0.5)
    edges = [v[1] - v[0], v[2] - v[1], v[0] - v[2]]
    axes = [*np.eye(3), np.cross(edges[0], edges[1]), *(np.cross(a, e) for a in np.eye(3) for e in edges)]
    gap = -np.inf
    for axis in axes:
        length = np.linalg.norm(axis)
        if length == 0:
            continue
        axis = axis / length
        p, r = v @ axis, 0.5 * np.abs(axis).sum()
        gap = max(gap, p.min() - r, -p.max() - r)
    return gap


def _gl_extra_voxels_are_ties(scene: Scene, grid: Grid, gl_ctx) -> int:
    """Asserts GL sets every voxel the exact rule sets, and only near ties besides; returns the
    number of ties."""
    from slicemap_cli.slicemap import Slicemap
    from slicemap_cli.voxelize.conservative_cpu import conservative_cpu

    gl_map = vox.voxelize(scene, grid, mode="conservative", ctx=gl_ctx)
    vertices, faces = vox.grid_triangles(scene, grid)
    tris = vertices.astype(np.float64)[faces]
    exact = conservative_cpu(tris, grid.width, grid.height, grid.depth)
    assert not np.any(exact & ~gl_map.words), "GL missed a voxel the exact rule sets"
    extra = np.argwhere(Slicemap(gl_map.words & ~exact, grid, "conservative", {}).to_dense())[:, ::-1]
    for voxel in extra:  # (i, j, k)
        gap = min(_separation(t, voxel) for t in tris)
        assert gap <= TIE_DISTANCE, f"GL set voxel {voxel.tolist()}, {gap:.3g} voxels from every triangle"
    return len(extra)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene=hard_triangles())
def test_conservative_gl_recall_on_hard_triangles(gl_ctx, scene):
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    _gl_extra_voxels_are_ties(scene, grid, gl_ctx)


@pytest.mark.parametrize("seed, exact_voxels", [(1246, 2), (1647, 3)])
def test_conservative_gl_ties_beside_a_tiny_triangle(gl_ctx, seed, exact_voxels):
    """Two sub-voxel triangles ('tiny' of hard_triangles, found by a search over seeds) that the
    old precision >= 0.9 bound failed: GL adds one voxel to the 2 or 3 the exact rule sets, the
    triangle passing within 5e-5 voxels of it (a tie), so precision is 2/3 or 3/4 by geometry."""
    rng = np.random.default_rng(seed)
    tris = rng.uniform(0, 16, (1, 1, 3)) + rng.uniform(-0.2, 0.2, (1, 3, 3))
    scene = Scene.from_arrays(tris.reshape(-1, 3), np.arange(3).reshape(-1, 3))
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    recall, precision = _recall_precision(scene, grid, gl_ctx)
    assert recall == 1.0 and precision == exact_voxels / (exact_voxels + 1)
    assert _gl_extra_voxels_are_ties(scene, grid, gl_ctx) == 1


# -- robust solid ---------------------------------------------------------------------------


def test_robust_solid_repairs_a_small_hole(gl_ctx):
    mesh = trimesh.creation.icosphere(subdivisions=4)
    keep = np.ones(len(mesh.faces), bool)
    keep[:8] = False  # punch a hole
    scene = Scene.from_arrays(mesh.vertices, mesh.faces[keep])
    grid = Grid.for_bounds([[-1, -1, -1], [1, 1, 1]], size=(64, 48, 96))
    k, j, i = np.meshgrid(*(np.arange(n) + 0.5 for n in grid.shape), indexing="ij")
    radius = np.linalg.norm(grid.to_world(np.stack([i.ravel(), j.ravel(), k.ravel()], 1)), axis=1).reshape(grid.shape)
    plain = vox.voxelize(scene, grid, mode="solid", ctx=gl_ctx).to_dense()
    robust, report = vox.voxelize_robust(scene, grid, ctx=gl_ctx)
    wrong = lambda dense: int(np.count_nonzero(dense & (radius > 1)) + np.count_nonzero(~dense & (radius < 0.99)))
    assert wrong(plain) > 50
    assert wrong(robust.to_dense()) < wrong(plain) / 10
    assert sum(report.odd_columns.values()) > 0 and report.changed_voxels > 0


def test_robust_solid_equals_plain_solid_on_a_closed_mesh(gl_ctx):
    mesh = trimesh.creation.icosphere(subdivisions=3)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), size=(40, 50, 64))
    robust, report = vox.voxelize_robust(scene, grid, ctx=gl_ctx)
    assert report.odd_columns == {"w": 0, "u": 0, "v": 0}
    assert robust.equals(vox.voxelize(scene, grid, mode="solid", ctx=gl_ctx))


# -- the GL paths agree bit for bit ------------------------------------------------------------


def _gl_paths(gl_ctx, scene: Scene, grid: Grid, mode: str) -> list[np.ndarray]:
    """words from: the context's voxelizer as configured (compute shaders on GL 4.3+: always
    for conservative, on software rasterizers for surface and solid; restricted depth passes); rasterizer with point sprites; geometry shader only; every
    word rendered (no depth restriction)."""
    vertices, faces = vox.grid_triangles(scene, grid)
    out = [vox.GLVoxelizer.of(gl_ctx).run(vertices, faces, grid, mode, Timings())]
    points = vox.GLVoxelizer(gl_ctx)
    points.compute = False
    out.append(points.run(vertices, faces, grid, mode, Timings()))
    triangles = vox.GLVoxelizer(gl_ctx)
    triangles.compute, triangles.raster_path.max_point = False, 0
    out.append(triangles.run(vertices, faces, grid, mode, Timings()))
    every = vox.GLVoxelizer(gl_ctx)
    every.compute, every.word_span = False, lambda *args: None
    out.append(every.run(vertices, faces, grid, mode, Timings()))
    return out


@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
def test_gl_paths_agree_on_a_mesh_in_part_of_the_depth(gl_ctx, mode):
    mesh = trimesh.creation.icosphere(subdivisions=3)
    # big triangles too: some rectangles wider than a point sprite (and than LARGE_PIXELS)
    scene = Scene.from_arrays(np.vstack([mesh.vertices * 30 + [40, 40, 300], [[0, 0, 250], [300, 5, 260], [5, 290, 270]]]),
                              np.vstack([mesh.faces, [[len(mesh.vertices), len(mesh.vertices) + 1, len(mesh.vertices) + 2]]]))
    grid = Grid.for_bounds([[0, 0, 0], [300, 300, 1024]], size=(300, 300, 1024))
    first, *others = _gl_paths(gl_ctx, scene, grid, mode)
    assert first.any()
    if mode != "conservative":
        # The context's voxelizer scans with the compute shader here (llvmpipe): the same rules
        # in other arithmetic, so it may differ from the rasterizer in tie voxels only.
        assert vox.GLVoxelizer.of(gl_ctx).scan == "compute"
        vertices, faces = vox.grid_triangles(scene, grid)
        tris = vertices.astype(np.float64)[faces]
        cpu = voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode)
        ties = ambiguous_cpu(tris, grid.width, grid.height, grid.depth, mode)
        for words in (first, *others):
            assert not ((words ^ cpu) & ~ties).any()
        first, *others = others
    for other in others:
        assert np.array_equal(first, other)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene=hard_triangles())
def test_gl_conservative_paths_agree_on_hard_triangles(gl_ctx, scene):
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    first, *others = _gl_paths(gl_ctx, scene, grid, "conservative")
    for other in others:
        assert np.array_equal(first, other)


def test_gl_depth_restriction_falls_back_when_a_fragment_overshoots(gl_ctx):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    scene = Scene.from_arrays(mesh.vertices * 20 + [32, 32, 100], mesh.faces)
    grid = Grid.for_bounds([[0, 0, 0], [64, 64, 256]], size=(64, 64, 256))
    vertices, faces = vox.grid_triangles(scene, grid)
    for mode in ("surface", "solid", "conservative"):
        expected = vox.GLVoxelizer(gl_ctx).run(vertices, faces, grid, mode, Timings())
        narrow = vox.GLVoxelizer(gl_ctx)
        narrow.compute = False
        narrow.word_span = lambda *args: [gl_raster.Pass(3, 1, overflow=True)]  # words 3..6: too few
        assert np.array_equal(narrow.run(vertices, faces, grid, mode, Timings()), expected), mode


@pytest.mark.gl
def test_a_second_context_leaves_the_first_one_working(gl_ctx, sample_scenes, invoke, tmp_path):
    """A context made and released (gl.context(), a command run in this process) hands the
    thread back to the one that was current: the voxelizer's objects kept with the first
    context still work, and give the same words."""
    from slicemap_cli import gl
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import voxelize

    scene = load_scene(sample_scenes / "creature.obj")
    small = Grid.for_bounds(scene.bounds(), resolution=48)
    big = Grid.for_bounds(scene.bounds(), resolution=96)
    before = voxelize(scene, small, mode="surface", ctx=gl_ctx)
    voxelize(scene, big, mode="conservative", ctx=gl_ctx)  # targets and programs kept with gl_ctx
    with gl.context() as other:
        voxelize(scene, big, mode="solid", ctx=other)
    assert invoke("voxelize", sample_scenes / "creature.obj", "-r", 32, "-o", tmp_path / "c.exr").exit_code == 0
    after = voxelize(scene, small, mode="surface", ctx=gl_ctx)
    assert gl_ctx.error == "GL_NO_ERROR"
    assert np.array_equal(before.words, after.words)


@pytest.mark.gl
@pytest.mark.parametrize("name", ["creature.obj", "tree.glb", "room.gltf"])
def test_fitted_conservative_gl_against_the_exact_fitted_set(gl_ctx, sample_scenes, name, capsys):
    """--grid fitted --mode conservative: each column fitted to the triangles' depths within it
    (conservative_cpu.conservative_range_cpu), GL sets every voxel the exact clipping method sets (recall
    1.0) and few more (precision >= 0.98), by every GL path alike."""
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize.conservative_cpu import conservative_fitted_cpu

    scene = load_scene(sample_scenes / name)
    for resolution in (64, 128):
        grid = vox.fit_grid(scene, Grid.for_bounds(scene.bounds(), resolution=resolution), mode="conservative")
        assert grid.is_fitted and grid.depth_gain() > 2
        vertices, faces = vox.grid_triangles(scene, grid)
        exact = conservative_fitted_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth,
                                        grid.column_range)
        first, *others = _gl_paths(gl_ctx, scene, grid, "conservative")
        for other in others:
            assert np.array_equal(first, other)
        hit = int(popcount(first & exact).sum())
        recall, precision = hit / int(popcount(exact).sum()), hit / int(popcount(first).sum())
        with capsys.disabled():
            print(f"\n[fitted conservative] {name} {resolution}: gain {grid.depth_gain():.1f}, "
                  f"recall {recall:.6f} precision {precision:.6f}")
        assert recall == 1.0 and precision >= 0.98
        assert np.array_equal(vox.voxelize(scene, grid, mode="conservative", backend="cpu").words, exact)
    assert gl_ctx.error == "GL_NO_ERROR"


def test_what_a_context_caches_is_its_gl_session_and_goes_with_it(gl_ctx):
    """The voxelizer, its render targets and the GPU timer query live in ``gl.session(ctx)``, not
    on moderngl's context object; ``release_context`` drops the session."""
    from slicemap_cli import gl

    mesh = trimesh.creation.icosphere(subdivisions=1)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), resolution=16)
    with gl.context() as ctx:
        voxelizer = vox.GLVoxelizer.of(ctx)
        assert vox.GLVoxelizer.of(ctx) is voxelizer is gl.session(ctx).voxelizer
        voxelizer.scan = "raster"
        timings = Timings(gpu=True)
        words = vox.voxelize(scene, grid, mode="surface", ctx=ctx, timings=timings).words
        session = gl.session(ctx)
        assert session.targets is not None and session.timer is not None and timings.gpu_passes
        assert not [name for name in vars(ctx) if name.startswith("_slicemap")]
    assert ctx not in gl._sessions
    assert gl.session(gl_ctx) is not session and words.any()


@pytest.mark.gl
def test_the_named_library_context_is_what_moderngl_makes(gl_ctx):
    """gl.create_context hands glcontext's EGL context, made with the sonames, to moderngl: the
    Context must carry the same attributes as moderngl.create_standalone_context's (a moderngl
    release that adds one fails here), draw, and leave ctypes.util unimported."""
    import subprocess
    import sys

    import moderngl

    from slicemap_cli import gl

    previous = gl._current_egl()  # made current by moderngl: put back after, as release_context does
    theirs = moderngl.create_standalone_context(backend="egl", require=330)
    gl.session(theirs).previous = previous
    try:
        with gl.context() as ours:
            assert sorted(vars(ours)) == sorted(vars(theirs))
            assert ours.version_code == theirs.version_code
            assert ours.info["GL_RENDERER"] == theirs.info["GL_RENDERER"]
            buffer = ours.buffer(reserve=16)
            program = ours.compute_shader("#version 430\nlayout(local_size_x=4) in;\n"
                                          "layout(std430, binding=0) buffer B { uint v[]; };\n"
                                          "void main() { v[gl_GlobalInvocationID.x] = gl_GlobalInvocationID.x * 3u; }")
            buffer.bind_to_storage_buffer(0)
            program.run(1)
            assert np.frombuffer(buffer.read(), dtype=np.uint32).tolist() == [0, 3, 6, 9]
            assert ours.error == "GL_NO_ERROR"
    finally:
        gl.release_context(theirs)
    assert gl_ctx.error == "GL_NO_ERROR"
    code = ("import sys; from slicemap_cli import gl; ctx = gl.create_context(); "
            "print('ctypes.util' in sys.modules, 'subprocess' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_gl_py_is_the_only_module_that_imports_moderngl():
    """The GL boundary stays narrow: other modules take GL constants from the context."""
    import re
    from pathlib import Path

    package = Path(importlib.import_module("slicemap_cli").__file__).parent
    importers = sorted(str(path.relative_to(package)) for path in package.rglob("*.py")
                       if re.search(r"^\s*(import moderngl|from moderngl)", path.read_text(), re.M))
    assert importers == ["gl.py"], importers


def test_scan_path_follows_the_environment(gl_ctx, monkeypatch):
    monkeypatch.delenv(vox.SCAN_ENV, raising=False)
    assert vox.scan_path(gl_ctx) == "compute"  # llvmpipe: a software rasterizer
    for value in ("raster", "compute", " Raster "):
        monkeypatch.setenv(vox.SCAN_ENV, value)
        assert vox.scan_path(gl_ctx) == value.strip().lower()
    monkeypatch.setenv(vox.SCAN_ENV, "fast")
    with pytest.raises(GridError, match="SLICEMAP_GL_SCAN"):
        vox.scan_path(gl_ctx)


def test_bad_scan_path_is_one_line_from_the_cli(sample_scenes, invoke, tmp_path, monkeypatch):
    monkeypatch.setenv(vox.SCAN_ENV, "fast")
    result = invoke("voxelize", sample_scenes / "creature.obj", "--resolution", "16", "-o", tmp_path / "c.exr")
    assert result.exit_code != 0
    assert "SLICEMAP_GL_SCAN" in result.output and "Traceback" not in result.output
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_compute_scan_falls_back_when_a_bit_lands_outside_the_layers(gl_ctx, mode):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    scene = Scene.from_arrays(mesh.vertices * 20 + [32, 32, 100], mesh.faces)
    grid = Grid.for_bounds([[0, 0, 0], [64, 64, 256]], size=(64, 64, 256))
    vertices, faces = vox.grid_triangles(scene, grid)
    raster = vox.GLVoxelizer(gl_ctx)
    raster.scan = "raster"
    expected = raster.run(vertices, faces, grid, mode, Timings())
    narrow = vox.GLVoxelizer(gl_ctx)
    narrow.scan = "compute"
    narrow.depth_words = lambda *args: (3, 4)  # one word: most bits land outside it
    calls = []
    original = narrow._render
    narrow._render = lambda *args: calls.append(1) or original(*args)
    assert np.array_equal(narrow.run(vertices, faces, grid, mode, Timings()), expected)
    assert calls, "the rasterizer path did not run"


def test_compute_scan_is_tried_per_mode(gl_ctx):
    voxelizer = vox.GLVoxelizer(gl_ctx)
    voxelizer.scan = "compute"
    assert all(voxelizer.uses_compute(mode) for mode in ("surface", "solid", "conservative"))
    voxelizer.scan = "raster"
    assert voxelizer.uses_compute("conservative") and not voxelizer.uses_compute("solid")
    voxelizer.compute = False
    assert not voxelizer.uses_compute("conservative")


@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
def test_compute_scan_in_bands_of_rows_gives_the_same_bits(gl_ctx, sample_scenes, mode, monkeypatch):
    from slicemap_cli.scene import load_scene

    scene = load_scene(sample_scenes / "creature.obj")
    grid = Grid.for_bounds(scene.bounds(), resolution=96)
    vertices, faces = vox.grid_triangles(scene, grid)
    voxelizer = vox.GLVoxelizer(gl_ctx)
    voxelizer.scan = "compute"
    whole = voxelizer.run(vertices, faces, grid, mode, Timings())
    words = vox.GLVoxelizer.depth_words(vertices, grid)
    width = np.subtract(*vox.GLVoxelizer.footprint(vertices, grid)[2::-2])
    monkeypatch.setattr(gl_compute, "COMPUTE_IMAGE_BYTES", 7 * width * (words[1] - words[0]) * 4)  # 7 rows a band
    calls = []
    voxelizer._render = lambda *args: calls.append(1)
    timings = Timings(gpu=True)
    banded = voxelizer.run(vertices, faces, grid, mode, timings)
    bands = {p["what"].split(",")[0] for p in timings.gpu_passes if " compute rows " in p["what"]}
    assert not calls and whole.any() and len(bands) > 5
    assert np.array_equal(banded, whole)


@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
@pytest.mark.parametrize("path", ["raster", "compute"])
def test_gpu_timings_name_every_pass(gl_ctx, mode, path):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), size=(40, 30, 300))  # 10 words: 3 raster targets
    vertices, faces = vox.grid_triangles(scene, grid)
    voxelizer = vox.GLVoxelizer(gl_ctx)
    voxelizer.scan = path
    voxelizer.compute = voxelizer.compute and path == "compute"
    timings = Timings(gpu=True)
    words = voxelizer.run(vertices, faces, grid, mode, timings)
    assert words.any() and timings.gpu_passes
    expected = ("compute rows", "prefix rows") if path == "compute" else ("words",)
    assert all(any(e in p["what"] for e in expected) and p["seconds"] >= 0 for p in timings.gpu_passes), \
        timings.gpu_passes
    if path == "compute" and mode == "solid":
        assert any(p["what"].startswith("prefix") for p in timings.gpu_passes)
    assert not Timings().gpu_passes  # off by default: no query, no wait


@pytest.mark.parametrize("seed", range(3))
def test_gl_covers_shared_edges_and_fan_vertices_once(gl_ctx, scan, seed):
    # Not compared through the tie mask (which flags these very columns): on this slab every
    # vertex is a pixel centre and every edge runs through centres, so a centre counted twice
    # or not at all would flip its whole column. Both GL paths must give the exact slab.
    from test_raster_cpu import fan_slab

    tris = fan_slab(np.random.default_rng(seed))
    scene = Scene.from_arrays(tris.reshape(-1, 3), np.arange(len(tris) * 3).reshape(-1, 3))
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))  # grid = world units
    solid = vox.voxelize(scene, grid, mode="solid", ctx=gl_ctx).to_dense()
    slab = np.zeros((32, 16, 16), bool)
    slab[4:12, 2:10, 2:10] = True
    assert np.array_equal(solid, slab)
    surface = vox.voxelize(scene, grid, mode="surface", ctx=gl_ctx).to_dense()
    faces = np.zeros((32, 16, 16), bool)
    faces[[4, 12], 2:10, 2:10] = True
    assert np.array_equal(surface, faces)
