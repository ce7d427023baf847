"""The CPU rasterizer against oracles written independently in numpy (never voxelize_cpu itself)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, QhullError

from slicemap_cli.errors import GridError
from slicemap_cli.voxelize.cpu import count_fragments, voxelize_cpu
from slicemap_cli.voxelize.ties import ambiguous_cpu

# -- independent numpy helpers -----------------------------------------------------------------


def dense(words: np.ndarray) -> np.ndarray:
    """(D/32, H, W) uint32 -> (D, H, W) bool, bit k % 32 of word k // 32 is slice k."""
    q, h, w = words.shape
    bits = (words[:, None, :, :] >> np.arange(32, dtype=np.uint32)[None, :, None, None]) & 1
    return bits.reshape(q * 32, h, w).astype(bool)


def tris_of(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]


def box_tris(lo, hi, flip: bool = False) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    tris = tris_of(box)
    return tris[:, ::-1] if flip else tris


def fragments_numpy(tris: np.ndarray, width: int, height: int):
    """Every (triangle, pixel centre) pair in the triangles' bounding boxes, with barycentrics.

    Returns t, i, j, dist (N, 3) signed distance in pixels of the centre from each edge (positive
    inside), w (barycentric interpolation). Zero-area triangles are dropped.
    """
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = area != 0
    tris, area = tris[keep], area[keep]
    uv = tris[:, :, :2]
    i0 = np.clip(np.ceil(uv[:, :, 0].min(1) - 0.5), 0, width).astype(np.int64)
    i1 = np.clip(np.floor(uv[:, :, 0].max(1) - 0.5), -1, width - 1).astype(np.int64)
    j0 = np.clip(np.ceil(uv[:, :, 1].min(1) - 0.5), 0, height).astype(np.int64)
    j1 = np.clip(np.floor(uv[:, :, 1].max(1) - 0.5), -1, height - 1).astype(np.int64)
    ni = np.maximum(i1 - i0 + 1, 0)
    nj = np.maximum(j1 - j0 + 1, 0)
    n = ni * nj
    t = np.repeat(np.arange(len(tris)), n)
    r = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    i = i0[t] + r % np.maximum(ni[t], 1)
    j = j0[t] + r // np.maximum(ni[t], 1)
    p = np.stack([i + 0.5, j + 0.5], axis=1)
    sign = np.sign(area)[t]
    dist = np.empty((len(t), 3))
    lam = np.empty((len(t), 3))
    for e in range(3):
        q0 = uv[t, (e + 1) % 3]
        q1 = uv[t, (e + 2) % 3]
        d = q1 - q0
        cross = d[:, 0] * (p[:, 1] - q0[:, 1]) - d[:, 1] * (p[:, 0] - q0[:, 0])
        dist[:, e] = sign * cross / np.hypot(d[:, 0], d[:, 1])
        lam[:, e] = cross / area[t]  # weight of vertex e: the edge opposite it
    w = (lam * tris[t, :, 2]).sum(axis=1)
    return t, i, j, dist, w


def parity_oracle(tris: np.ndarray, width: int, height: int, depth: int) -> np.ndarray:
    """(D, H, W) bool: voxel centre inside by counting crossings in front of it along w."""
    t, i, j, dist, w = fragments_numpy(tris, width, height)
    hit = (dist > 0).all(axis=1)  # ties are left out: they only matter in ambiguous voxels
    centres = np.arange(depth) + 0.5
    first = np.searchsorted(centres, w[hit], side="right")  # first centre beyond the crossing
    toggles = np.zeros((depth + 1, height, width), np.int32)
    np.add.at(toggles, (first, j[hit], i[hit]), 1)
    return (np.cumsum(toggles, axis=0)[:depth] % 2).astype(bool)


def voxel_centres(width: int, height: int, depth: int) -> np.ndarray:
    k, j, i = np.meshgrid(np.arange(depth), np.arange(height), np.arange(width), indexing="ij")
    return np.stack([i + 0.5, j + 0.5, k + 0.5], axis=-1)


# -- box -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("flip", [False, True])
def test_box_solid_is_exactly_the_box(flip):
    tris = box_tris([2, 3, 4], [10, 7, 20], flip)
    got = dense(voxelize_cpu(tris, 16, 16, 32, "solid"))
    expected = np.zeros((32, 16, 16), bool)
    expected[4:20, 3:7, 2:10] = True
    assert got.sum() == 8 * 4 * 16
    assert np.array_equal(got, expected)
    # Integer faces are half a slice from every voxel centre: nothing is a tie.
    assert not dense(ambiguous_cpu(tris, 16, 16, 32, "solid")).any()


@pytest.mark.parametrize("flip", [False, True])
def test_box_surface_sets_only_the_faces_facing_the_view(flip):
    tris = box_tris([2, 3, 4], [10, 7, 20], flip)
    got = dense(voxelize_cpu(tris, 16, 16, 32, "surface"))
    expected = np.zeros((32, 16, 16), bool)
    expected[4, 3:7, 2:10] = True  # front face w = 4
    expected[20, 3:7, 2:10] = True  # back face w = 20; side faces are edge-on
    assert np.array_equal(got, expected)
    # w == 4 and w == 20 sit on slice boundaries: both neighbours are ties, nothing else.
    amb = dense(ambiguous_cpu(tris, 16, 16, 32, "surface"))
    expected_amb = np.zeros_like(amb)
    expected_amb[[3, 4, 19, 20], 3:7, 2:10] = True
    assert np.array_equal(amb, expected_amb)


def test_box_clipped_by_the_grid_keeps_its_inside():
    # Reaches past every side of a 16 x 8 x 32 grid: the columns and slices inside are full.
    tris = box_tris([-5.2, 2, -3], [9, 20.7, 40])
    got = dense(voxelize_cpu(tris, 16, 8, 32, "solid"))
    expected = np.zeros((32, 8, 16), bool)
    expected[:, 2:, :9] = True
    assert np.array_equal(got, expected)


# -- the far and near faces ------------------------------------------------------------------------


def quad_at(w: float) -> np.ndarray:
    return np.array(
        [[[1, 1, w], [5, 1, w], [5, 5, w]], [[1, 1, w], [5, 5, w], [1, 5, w]]], dtype=np.float64
    )


@pytest.mark.parametrize(
    ("w", "slice_set"),
    [(32.0, 31), (32.0 + 1e-9, None), (0.0, 0), (-1e-12, None), (31.999, 31), (17.0, 17)],
)
def test_surface_near_and_far_faces(w, slice_set):
    got = dense(voxelize_cpu(quad_at(w), 8, 8, 32, "surface"))
    expected = np.zeros((32, 8, 8), bool)
    if slice_set is not None:
        expected[slice_set, 1:5, 1:5] = True
    assert np.array_equal(got, expected)


def test_far_face_is_flagged_ambiguous():
    amb = dense(ambiguous_cpu(quad_at(32.0), 8, 8, 32, "surface"))
    assert amb[31, 1:5, 1:5].all()
    assert amb.sum() == 16


# -- shared edges and vertices -----------------------------------------------------------------------


def fan_slab(rng: np.random.Generator) -> np.ndarray:
    """A closed slab over the square [2.5, 10.5]^2, w in [4, 12]: front and back are fans of 8
    triangles around (6.5, 6.5); every vertex is a pixel centre and every edge runs through
    pixel centres. Each triangle gets a random vertex rotation and winding."""
    ring = [(2.5, 2.5), (6.5, 2.5), (10.5, 2.5), (10.5, 6.5), (10.5, 10.5), (6.5, 10.5), (2.5, 10.5), (2.5, 6.5)]
    tris = []
    for w in (4.0, 12.0):
        for a, b in zip(ring, ring[1:] + ring[:1]):
            tris.append([(6.5, 6.5, w), (*a, w), (*b, w)])
    for a, b in zip(ring, ring[1:] + ring[:1]):  # the side walls, edge-on to the view
        tris.append([(*a, 4.0), (*b, 4.0), (*b, 12.0)])
        tris.append([(*a, 4.0), (*b, 12.0), (*a, 12.0)])
    tris = np.array(tris, dtype=np.float64)
    for n in range(len(tris)):
        tris[n] = np.roll(tris[n], rng.integers(3), axis=0)
        if rng.integers(2):
            tris[n] = tris[n, ::-1]
    return tris


@pytest.mark.parametrize("seed", range(4))
def test_shared_edges_and_vertices_cover_each_centre_once(seed):
    tris = fan_slab(np.random.default_rng(seed))
    front = tris[(tris[:, :, 2] == 4.0).all(axis=1)]
    # Perturbing a centre by (+e, +e^2) puts it inside the square exactly when
    # 2.5 <= u < 10.5 and 2.5 <= v < 10.5: columns 2..9, rows 2..9.
    expected = np.zeros((16, 16), np.int32)
    expected[2:10, 2:10] = 1
    assert np.array_equal(count_fragments(front, 16, 16), expected)
    assert np.array_equal(count_fragments(tris, 16, 16), 2 * expected)
    solid = dense(voxelize_cpu(tris, 16, 16, 32, "solid"))
    slab = np.zeros((32, 16, 16), bool)
    slab[4:12, 2:10, 2:10] = True
    assert np.array_equal(solid, slab)
    surface = dense(voxelize_cpu(tris, 16, 16, 32, "surface"))
    faces = np.zeros((32, 16, 16), bool)
    faces[[4, 12], 2:10, 2:10] = True
    assert np.array_equal(surface, faces)


def test_fan_ties_are_flagged_and_clear_centres_are_not():
    tris = fan_slab(np.random.default_rng(0))
    amb = dense(ambiguous_cpu(tris, 16, 16, 32, "solid"))
    assert amb[4:, 6, 6].all() and not amb[:4, 6, 6].any()  # the fan's centre vertex
    assert amb[4:, 4, 2].all()  # on the square's left edge u = 2.5
    assert not amb[:, 4, 3].any()  # centre (3.5, 4.5) is half a pixel from every edge


# -- sphere ---------------------------------------------------------------------------------------------


def test_sphere_solid_matches_volume_and_parity_oracle():
    n, r = 128, 0.45 * 128
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    sphere.apply_translation([n / 2] * 3)
    tris = tris_of(sphere)
    got = dense(voxelize_cpu(tris, n, n, n, "solid"))
    assert abs(got.sum() - 4 / 3 * math.pi * r**3) < 0.01 * 4 / 3 * math.pi * r**3
    amb = dense(ambiguous_cpu(tris, n, n, n, "solid"))
    assert amb.sum() < 0.1 * got.sum()  # so the comparison below means something
    oracle = parity_oracle(tris, n, n, n)
    assert np.array_equal(got & ~amb, oracle & ~amb)
    # Closed mesh: every column crosses an even number of times.
    assert not (count_fragments(tris, n, n) % 2).any()


def test_sphere_surface_lies_on_the_sphere():
    n, r = 128, 0.45 * 128
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    sphere.apply_translation([n / 2] * 3)
    tris = tris_of(sphere)
    got = dense(voxelize_cpu(tris, n, n, n, "surface"))
    k, j, i = np.nonzero(got)
    # A set voxel holds a point of the mesh at its column centre, and the mesh lies between the
    # sphere and the sphere through its nearest face plane: |w - n/2| is in [dz_in, dz].
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    r_in = np.abs(((tris[:, 0] - n / 2) * normals).sum(1)).min()
    rho2 = ((i + 0.5 - n / 2) ** 2 + (j + 0.5 - n / 2) ** 2).astype(float)
    dz = np.sqrt(np.maximum(r**2 - rho2, 0.0)) + 1e-9
    dz_in = np.sqrt(np.maximum(r_in**2 - rho2, 0.0)) - 1e-9
    front = k < n / 2
    lower = np.where(front, np.floor(n / 2 - dz), np.floor(n / 2 + dz_in))
    upper = np.where(front, np.floor(n / 2 - dz_in), np.floor(n / 2 + dz))
    assert ((k >= lower) & (k <= upper)).all()
    assert got.any(axis=0).sum() > 0.95 * math.pi * r**2


# -- random convex hulls -----------------------------------------------------------------------------------


def random_hull(seed: int, width: int, height: int, depth: int, count: int, snap: bool):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(count, 3))
    # A random affine map: rotation, anisotropic scale, placement that may leave the grid.
    rotation = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    scale = rng.uniform(0.1, 0.5, size=3) * np.array([width, height, depth])
    offset = rng.uniform(-0.1, 1.1, size=3) * np.array([width, height, depth])
    points = points @ rotation.T * scale + offset
    if snap:
        points = np.round(points * 2) / 2  # vertices on pixel centres / corners: many exact ties
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    if hull.volume < 1e-6:
        return None
    return points[hull.simplices], hull.equations


grids = st.tuples(st.integers(4, 40), st.integers(4, 40), st.sampled_from([32, 64]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(grid=grids, seed=st.integers(0, 2**32 - 1), count=st.integers(4, 40), snap=st.booleans())
def test_random_hulls_solid_match_halfspace_test(grid, seed, count, snap):
    width, height, depth = grid
    made = random_hull(seed, width, height, depth, count, snap)
    assume(made is not None)
    tris, equations = made
    got = dense(voxelize_cpu(tris, width, height, depth, "solid"))
    amb = dense(ambiguous_cpu(tris, width, height, depth, "solid"))
    centres = voxel_centres(width, height, depth)
    inside = (centres @ equations[:, :3].T + equations[:, 3] <= 0).all(axis=-1)
    assert np.array_equal(got & ~amb, inside & ~amb)
    # A convex closed mesh: each centre is crossed 0 or 2 times, ties included.
    assert set(np.unique(count_fragments(tris, width, height))) <= {0, 2}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(grid=grids, seed=st.integers(0, 2**32 - 1), count=st.integers(4, 40), snap=st.booleans())
def test_random_hulls_surface_match_barycentric_fragments(grid, seed, count, snap):
    width, height, depth = grid
    made = random_hull(seed, width, height, depth, count, snap)
    assume(made is not None)
    tris, _ = made
    got = dense(voxelize_cpu(tris, width, height, depth, "surface"))
    amb = dense(ambiguous_cpu(tris, width, height, depth, "surface"))
    t, i, j, dist, w = fragments_numpy(tris, width, height)
    tol = 1e-9
    # Depth tolerance grows with the plane's slope: steep faces amplify rounding in w.
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normal = normal[normal[:, 2] != 0]
    slope = (np.abs(normal[:, 0]) * width + np.abs(normal[:, 1]) * height) / np.abs(normal[:, 2])
    wtol = 1e-9 * (1 + depth + slope[t])

    def slices(x):
        return np.minimum(np.floor(x), depth - 1).astype(np.int64)

    # certain: strictly inside, w clear of every slice boundary and of the near/far faces.
    certain = (dist > tol).all(1) & (w - wtol >= 0) & (w + wtol <= depth) & (slices(w - wtol) == slices(w + wtol))
    # possible: inside or on the boundary, any slice w +- tol reaches.
    possible = (dist >= -tol).all(1) & (w + wtol >= 0) & (w - wtol <= depth)
    must = np.zeros_like(got)
    must[slices(w[certain]), j[certain], i[certain]] = True
    may = np.zeros_like(got)
    k_lo = slices(np.clip(w - wtol, 0, depth))[possible]
    k_hi = slices(np.clip(w + wtol, 0, depth))[possible]
    for step in range(int((k_hi - k_lo).max(initial=0)) + 1):
        reach = k_lo + step <= k_hi
        may[(k_lo + step)[reach], j[possible][reach], i[possible][reach]] = True
    assert not (must & ~got).any(), "a covered centre did not set its voxel"
    assert not (got & ~may).any(), "a voxel was set with no triangle over its column centre there"
    assert np.array_equal(got & ~amb, must & ~amb)


# -- plumbing and performance ------------------------------------------------------------------------------


def test_non_finite_and_degenerate_triangles_set_nothing():
    tris = np.array(
        [
            [[1, 1, 1], [9, 1, 1], [np.nan, 9, 1]],
            [[1, 1, 1], [5, 5, 3], [9, 9, 5]],  # collinear in (u, v)
            [[1, 1, 1], [1, 1, 1], [9, 9, 5]],  # repeated vertex
            [[1, 1, 1], [9, 1, 1e300], [9, 9, np.inf]],
        ]
    )
    for mode in ("surface", "solid"):
        assert not voxelize_cpu(tris, 16, 16, 32, mode).any()
    assert not count_fragments(tris, 16, 16).any()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="shape"):
        voxelize_cpu(np.zeros((4, 3)), 8, 8, 32)
    with pytest.raises(GridError, match="multiple of 32"):
        voxelize_cpu(np.zeros((1, 3, 3)), 8, 8, 40)
    with pytest.raises(ValueError, match="unknown mode"):
        voxelize_cpu(np.zeros((1, 3, 3)), 8, 8, 32, "conservative")


def test_many_random_triangles_complete():
    rng = np.random.default_rng(7)
    n = 256
    centres = rng.uniform(-8, n + 8, size=(100_000, 1, 3))
    tris = centres + rng.normal(scale=4.0, size=(100_000, 3, 3))
    surface = voxelize_cpu(tris, n, n, n, "surface")
    solid = voxelize_cpu(tris, n, n, n, "solid")
    assert surface.shape == solid.shape == (n // 32, n, n)
    fragments = count_fragments(tris, n, n)
    set_voxels = int(np.unpackbits(surface.view(np.uint8)).sum())
    assert 0 < set_voxels <= fragments.sum()
