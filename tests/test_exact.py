"""The exact conservative voxelizer against a brute-force separating-axis test and analytic sets.

The reference here is written independently of ``slicemap_cli.voxelize.conservative_cpu``: it tests every voxel of a
small grid against every triangle with Akenine-Moller's 13 axes, vertices translated to the box
centre, in plain numpy. Coordinates are multiples of 1/8 (or 1/64) of small magnitude, so every
product and sum in both implementations is exact and the comparison is voxel for voxel.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from slicemap_cli.errors import GridError
from slicemap_cli.voxelize import conservative_cpu as exact
from slicemap_cli.voxelize.conservative_cpu import conservative_cpu
from slicemap_cli.voxelize.cpu import voxelize_cpu
from slicemap_cli.slicemap import popcount

from scenes import box_triangles

# -- references ----------------------------------------------------------------------------


def dense(words: np.ndarray) -> np.ndarray:
    """(D/32, H, W) uint32 -> (D, H, W) bool."""
    bits = (words[:, None, :, :] >> np.arange(32, dtype=np.uint32)[None, :, None, None]) & 1
    return bits.reshape(-1, words.shape[1], words.shape[2]).astype(bool)


def sat_gap(tris: np.ndarray, width: int, height: int, depth: int) -> np.ndarray:
    """Largest separation over the 13 axes, per voxel and triangle, minimised over triangles.

    Returns (D, H, W) float64: <= 0 where some triangle overlaps the closed voxel box, else the
    (normalised) distance by which the best triangle is separated along its separating axis.
    """
    k, j, i = np.meshgrid(np.arange(depth), np.arange(height), np.arange(width), indexing="ij")
    centres = np.stack([i, j, k], axis=-1).reshape(-1, 3) + 0.5
    best = np.full(len(centres), np.inf)
    unit = np.eye(3)
    for tri in np.asarray(tris, dtype=np.float64):
        edges = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
        axes = [unit[0], unit[1], unit[2], np.cross(edges[0], edges[1])]
        axes += [np.cross(unit[x], e) for x in range(3) for e in edges]
        rel = tri[None, :, :] - centres[:, None, :]  # (N, 3 vertices, 3)
        gap = np.full(len(centres), -np.inf)
        for axis in axes:
            norm = np.abs(axis).sum()
            if norm == 0.0:
                continue  # a zero axis separates nothing
            p = rel @ axis  # (N, 3)
            r = 0.5 * norm
            sep = np.maximum(p.min(axis=1) - r, -r - p.max(axis=1)) / norm
            gap = np.maximum(gap, sep)
        best = np.minimum(best, gap)
    return best.reshape(depth, height, width)


def sat_reference(tris: np.ndarray, width: int, height: int, depth: int) -> np.ndarray:
    """(D, H, W) bool: voxels whose closed box overlaps some triangle (no separating axis)."""
    return sat_gap(tris, width, height, depth) <= 0.0


def box_shell(lo, hi, shape) -> np.ndarray:
    """(D, H, W) bool: voxels whose closed box meets the surface of the box [lo, hi] (u, v, w)."""
    depth, height, width = shape
    k, j, i = np.meshgrid(np.arange(depth), np.arange(height), np.arange(width), indexing="ij")
    meets = np.ones(shape, bool)
    inside = np.ones(shape, bool)
    for idx, a, b in zip((i, j, k), lo, hi):
        meets &= (idx <= b) & (idx + 1 >= a)
        inside &= (idx > a) & (idx + 1 < b)  # strictly inside the open box on this axis
    return meets & ~inside


def run(tris, width, height, depth=32) -> np.ndarray:
    return dense(conservative_cpu(np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3), width, height, depth))


def show_diff(got: np.ndarray, expected: np.ndarray) -> str:
    missed = np.argwhere(expected & ~got)[:5]
    extra = np.argwhere(got & ~expected)[:5]
    return f"missed (k, j, i) {missed.tolist()}, extra {extra.tolist()}"


# -- hypothesis triangles on a 1/8 lattice ---------------------------------------------------

EIGHTH = 8


def lattice(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.integers(int(lo * EIGHTH), int(hi * EIGHTH)).map(lambda n: n / EIGHTH)


@st.composite
def triangles(draw, size: int):
    """One triangle of a kind that stresses the test, in grid coordinates of a size^2 x 32 grid."""
    kind = draw(st.sampled_from(
        ["general", "sliver", "segment", "point", "on_face", "parallel", "small", "spanning", "outside"]
    ))
    inside = lattice(-2, size + 2)
    depth_c = lattice(-2, 34)

    def point():
        return np.array([draw(inside), draw(inside), draw(depth_c)])

    if kind in ("general", "outside"):
        coord = lattice(-size, 2 * size) if kind == "outside" else None
        verts = [point() for _ in range(3)]
        if coord is not None:
            verts[0] = np.array([draw(coord), draw(coord), draw(lattice(-32, 64))])
    elif kind == "spanning":
        big = lattice(-3 * size, 4 * size)
        verts = [np.array([draw(big), draw(big), draw(lattice(-64, 96))]) for _ in range(3)]
    elif kind == "sliver":
        a, b = point(), point()
        t = draw(st.integers(0, 8)) / 8
        offset = np.array([draw(st.sampled_from([-1, 0, 1])) for _ in range(3)]) / EIGHTH
        verts = [a, b, a + t * (b - a) + offset]
    elif kind == "segment":
        a, b = point(), point()
        verts = [a, b, a + draw(st.integers(0, 8)) / 8 * (b - a)]
    elif kind == "point":
        a = point()
        verts = [a, a.copy(), a.copy()]
    elif kind == "small":
        a = point()
        step = lattice(-0.5, 0.5)
        verts = [a, a + [draw(step), draw(step), draw(step)], a + [draw(step), draw(step), draw(step)]]
    else:  # on_face / parallel: constant along one axis; on_face puts it on a voxel boundary
        verts = [point() for _ in range(3)]
        axis = draw(st.integers(0, 2))
        value = float(draw(st.integers(0, size if axis < 2 else 32))) if kind == "on_face" else (
            draw(depth_c) if axis == 2 else draw(inside))
        for v in verts:
            v[axis] = value
    return np.array(verts)


@st.composite
def scenes(draw):
    width = draw(st.integers(1, 20))
    height = draw(st.integers(1, 20))
    size = max(width, height)
    tris = draw(st.lists(triangles(size), min_size=1, max_size=4))
    return np.array(tris), width, height


@settings(max_examples=250, deadline=None)
@given(scene=scenes())
def test_matches_brute_force_separating_axis_test(scene):
    tris, width, height = scene
    got = run(tris, width, height)
    expected = sat_reference(tris, width, height, 32)
    assert np.array_equal(got, expected), show_diff(got, expected)


@settings(max_examples=60, deadline=None)
@given(tri=triangles(12), flat=st.booleans())
def test_runs_across_words_of_a_deep_grid(tri, flat):
    # 96 slices: runs cross word boundaries. Stretch w so steep triangles span many slices.
    tris = tri.copy()[None]
    tris[..., 2] = tris[..., 2] * (1 if flat else 3)
    got = run(tris, 12, 12, 96)
    expected = sat_reference(tris, 12, 12, 96)
    assert np.array_equal(got, expected), show_diff(got, expected)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_arbitrary_floats_differ_only_where_the_triangle_just_touches(seed):
    # Off the lattice both implementations round; they may differ only where the separation is
    # within rounding of zero.
    rng = np.random.default_rng(seed)
    tris = rng.uniform(-4, 20, size=(6, 3, 3)).astype(np.float32).astype(np.float64)
    got = run(tris, 16, 16)
    gap = sat_gap(tris, 16, 16, 32)
    differ = got != (gap <= 0)
    assert np.all(np.abs(gap[differ]) < 1e-9), show_diff(got, gap <= 0)


# -- analytic sets ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "lo, hi",
    [
        ((2, 3, 4), (10, 7, 20)),  # faces on voxel boundaries: both neighbours of each face
        ((0, 0, 0), (16, 12, 32)),  # faces on the grid's near and far faces
        ((2.5, 3.25, 4.75), (9.5, 7.125, 20.5)),  # faces inside voxels
        ((-3, 5, -8), (6, 30, 40)),  # partly outside the grid
        ((4, 4, 4), (5, 5, 5)),  # a unit box
    ],
)
def test_axis_aligned_box_gives_exactly_its_shell(lo, hi):
    got = run(box_triangles(lo, hi), 16, 12)
    expected = box_shell(lo, hi, (32, 12, 16))
    assert np.array_equal(got, expected), show_diff(got, expected)


@pytest.mark.parametrize("delta, touches", [(2.0**-18, False), (2.0**-26, True), (0.0, True), (-(2.0**-26), True)])
def test_a_plane_a_hair_above_a_box_corner(delta, touches):
    # The plane w = 10 + delta + (u - 8) + (v - 8) is lowest over column (8, 8) at its corner
    # (8, 8): voxel (8, 8, 9) is touched at that corner for delta <= 0. A separation within
    # the contact tolerance (1e-9 relative, here ~1e-7) still counts as touching, so exact
    # contacts survive rounding; 2**-18 is well beyond it and misses (all values are exact).
    plane = lambda u, v: 10.0 + delta + (u - 8) + (v - 8)
    tri = np.array([[u, v, plane(u, v)] for u, v in ((5, 5), (14, 6), (6, 14))])
    got = run(tri[None], 16, 16)
    assert got[9, 8, 8] == touches and got[10, 8, 8]
    if delta == 0.0 or not touches:  # hairs within the tolerance differ from exact arithmetic
        expected = sat_reference(tri[None], 16, 16, 32)
        assert np.array_equal(got, expected), show_diff(got, expected)


def test_box_filling_the_grid_keeps_its_far_faces():
    got = run(box_triangles((0, 0, 0), (8, 8, 32)), 8, 8)
    assert got[31].all() and got[:, 7].all() and got[:, :, 7].all()
    assert got[0].all() and not got[1:31, 1:7, 1:7].any()


@st.composite
def lattice_triangles(draw):
    """Triangles with vertices on a 1/8 lattice; sampled points on a 1/64 barycentric lattice."""
    kind = draw(st.sampled_from(["general", "on_face", "small", "sliver"]))
    coord = lattice(-1, 13)
    verts = np.array([[draw(coord), draw(coord), draw(lattice(-1, 33))] for _ in range(3)])
    if kind == "on_face":
        axis = draw(st.integers(0, 2))
        verts[:, axis] = float(draw(st.integers(0, 12 if axis < 2 else 32)))
    elif kind == "small":
        verts[1:] = verts[0] + np.array([[draw(lattice(-0.5, 0.5)) for _ in range(3)] for _ in range(2)])
    elif kind == "sliver":
        verts[2] = (verts[0] + verts[1]) / 2 + 1 / 8
    return verts


@settings(max_examples=80, deadline=None)
@given(tri=lattice_triangles())
def test_every_sampled_point_lies_in_a_set_voxel(tri):
    # Recall 1.0 without the separating axis test: points p = (a v0 + b v1 + c v2) / 64 lie on
    # the triangle exactly; each voxel whose closed box holds p (both neighbours when p is on a
    # boundary) must be set.
    got = run(tri[None], 12, 12)
    n = 64
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    a, b = a[keep], b[keep]
    points = (a[:, None] * tri[0] + b[:, None] * tri[1] + (n - a - b)[:, None] * tri[2]) / n
    shape = np.array([12, 12, 32])
    for offsets in itertools.product((0, 1), repeat=3):
        # voxel floor(p) always, and floor(p) - 1 on axes where p is an integer
        idx = np.floor(points).astype(int) - np.array(offsets)
        valid = np.all((idx >= 0) & (idx < shape), axis=1)
        for o, axis_offset in enumerate(offsets):
            if axis_offset:
                valid &= points[:, o] == np.floor(points[:, o])
        idx = idx[valid]
        assert got[idx[:, 2], idx[:, 1], idx[:, 0]].all(), f"missed a voxel holding a point of {tri.tolist()}"


# -- properties on real-looking geometry ----------------------------------------------------


def test_contains_the_paper_surface_voxels_of_a_sphere():
    # Every surface-mode voxel holds a point of its triangle, so the exact set contains them all,
    # and the exact set is larger (the surface mode's holes on steep triangles).
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    tris = (mesh.vertices[mesh.faces] + [24.0, 24.0, 32.0]).astype(np.float32).astype(np.float64)
    exact = conservative_cpu(tris, 48, 48, 64)
    surface = voxelize_cpu(tris, 48, 48, 64, "surface")
    assert not np.any(surface & ~exact)
    assert popcount(exact).sum() > popcount(surface).sum()


def test_parallel_bands_match_one_band(monkeypatch):
    # Many rows: several bands, triangles crossing band edges set up twice; same bits as one band.

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    tris = mesh.vertices[mesh.faces] + [35.0, 35.0, 40.0]
    banded = conservative_cpu(tris, 70, 70, 96)
    monkeypatch.setattr(exact, "BAND_ROWS", 1000)
    single = conservative_cpu(tris, 70, 70, 96)
    assert np.array_equal(banded, single) and popcount(banded).sum() > 0


def test_skips_non_finite_triangles_and_accepts_none():
    tris = np.array([[[1, 1, 1], [np.nan, 2, 2], [3, 1, 2]], [[1, 1, 1], [2, 1, 1], [1, 2, 1]]], float)
    got = run(tris, 4, 4)
    expected = sat_reference(tris[1:], 4, 4, 32)
    assert np.array_equal(got, expected)
    assert not conservative_cpu(np.zeros((0, 3, 3)), 4, 4, 32).any()


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        conservative_cpu(np.zeros((2, 3)), 4, 4, 32)
    with pytest.raises(GridError, match="multiple of 32"):
        conservative_cpu(np.zeros((1, 3, 3)), 4, 4, 30)


def test_voxelize_cpu_backend_conservative_is_the_exact_set(sample_scenes):
    import importlib

    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene

    vox = importlib.import_module("slicemap_cli.voxelize")
    scene = load_scene(sample_scenes / "tree.glb")
    grid = Grid.for_bounds(scene.bounds(), axis="y", resolution=40)
    slicemap = vox.voxelize(scene, grid, mode="conservative", backend="cpu")
    vertices, faces = vox.grid_triangles(scene, grid)
    expected = conservative_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth)
    assert slicemap.mode == "conservative" and slicemap.meta["backend"] == "cpu"
    assert np.array_equal(slicemap.words, expected) and slicemap.count() > 0


def test_triangle_corners_are_the_indexed_rows():
    """prepare.triangle_corners (np.take of 24-byte vertex items) gives what indexing the rows
    gives, for float32 and float64 vertices, uint32 and int64 faces, no faces, and refuses an
    index past the vertices as indexing does."""
    from slicemap_cli.voxelize.prepare import triangle_corners

    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        vertices = rng.normal(size=(50, 3)).astype(dtype)
        for index in (np.uint32, np.int64):
            faces = rng.integers(0, 50, (70, 3)).astype(index)
            got = triangle_corners(vertices, faces)
            assert got.dtype == np.float64 and got.shape == (70, 3, 3)
            assert np.array_equal(got, vertices.astype(np.float64)[faces])
        assert triangle_corners(vertices, np.zeros((0, 3), np.uint32)).shape == (0, 3, 3)
    with pytest.raises(IndexError):
        triangle_corners(np.zeros((4, 3)), np.array([[0, 1, 4]]))


# -- fitted grids: the clipping method ----------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(scene=scenes())
def test_fitted_method_with_full_ranges_is_the_separating_axis_result(scene):
    """``conservative_fitted_cpu`` (clip each triangle to the column, w range) with every column
    spanning [0, D] is a regular grid: the same voxels as the separating axis test."""
    tris, width, height = scene
    full = np.zeros((2, height, width), np.float32)
    full[1] = 32
    got = dense(exact.conservative_fitted_cpu(tris, width, height, 32, full))
    expected = run(tris, width, height)
    assert np.array_equal(got, expected), show_diff(got, expected)


@st.composite
def fitted_ranges(draw, width: int, height: int):
    near = np.array([[draw(lattice(0, 24)) for _ in range(width)] for _ in range(height)], np.float32)
    span = np.array([[draw(lattice(1, 32)) for _ in range(width)] for _ in range(height)], np.float32)
    ranges = np.stack([near, np.minimum(near + span, 32)]).astype(np.float32)
    empty = np.array([[draw(st.booleans()) and draw(st.booleans()) for _ in range(width)] for _ in range(height)])
    ranges[:, empty] = np.nan
    return ranges


@settings(max_examples=80, deadline=None)
@given(tri=lattice_triangles(), data=st.data())
def test_fitted_voxels_hold_every_sampled_point(tri, data):
    """Recall without either method: every point sampled on the triangle lies in a set fitted
    voxel of its column (both neighbours when it is on a slab boundary)."""
    ranges = data.draw(fitted_ranges(12, 12))
    got = dense(exact.conservative_fitted_cpu(tri[None], 12, 12, 32, ranges))
    n = 48
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    points = (a[keep][:, None] * tri[0] + b[keep][:, None] * tri[1] + (n - a[keep] - b[keep])[:, None] * tri[2]) / n
    for p in points:
        for i in {int(np.floor(p[0])), int(np.ceil(p[0])) - 1}:
            for j in {int(np.floor(p[1])), int(np.ceil(p[1])) - 1}:
                if not (0 <= i < 12 and 0 <= j < 12) or np.isnan(ranges[0, j, i]):
                    continue
                near, far = float(ranges[0, j, i]), float(ranges[1, j, i])
                x = 32 * (p[2] - near) / (far - near)
                if not 0 <= x <= 32:
                    continue
                ks = {min(int(np.floor(x)), 31)} | ({int(x) - 1} if x == np.floor(x) and x > 0 else set())
                for k in ks:
                    assert got[k, j, i], (p.tolist(), i, j, k)


def test_conservative_range_holds_every_regular_voxel(sample_scenes):
    """Fitted to the conservative rule, each column's range holds all of the regular grid's
    conservative voxels of that column, and no column is fitted where nothing is touched."""
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import grid_triangles

    scene = load_scene(sample_scenes / "creature.obj")
    grid = Grid.for_bounds(scene.bounds(), resolution=64)
    vertices, faces = grid_triangles(scene, grid)
    tris = vertices.astype(np.float64)[faces]
    regular = exact.conservative_cpu(tris, grid.width, grid.height, grid.depth)
    voxels = dense(regular)
    ranges = exact.conservative_range_cpu(tris, grid.width, grid.height, grid.depth)
    touched = voxels.any(axis=0)
    assert np.array_equal(~np.isnan(ranges[0]), touched)
    k = np.arange(grid.depth)[:, None, None]
    with np.errstate(invalid="ignore"):
        inside = (k + 1 >= ranges[0][None]) & (k <= ranges[1][None])
    assert not (voxels & ~inside).any()
    assert grid.fitted(ranges).depth_gain() > 2
