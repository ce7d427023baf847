"""``slicemap view``: renders of slicemaps and scenes against CPU ray casters, montages, the CLI.

Oracles are written here and share no code with the GL path: pixel rays from the documented
pinhole rule, a world-space slab test against axis-aligned boxes, and a brute-force caster that
intersects every ray with every set voxel (a box in the grid's homogeneous coordinates, so it
also serves perspective and fitted grids). Only the grids' matrices (the input) are read from
the library. Montages are read back by finding their tiles as connected regions of the picture.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from slicemap_cli.effects import view
from slicemap_cli.effects.camera import Camera
from slicemap_cli.errors import SlicemapError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import Slicemap

BACKGROUND_U8 = np.round(255 * np.asarray(view.BACKGROUND) ** (1 / 2.2)).astype(np.uint8)


# -- oracles -----------------------------------------------------------------------------------


def pixel_rays(eye, look_at, up, fov, width, height):
    """(H, W, 3) unit directions of the pixel centres, row 0 at the top (the documented rule)."""
    eye, look_at, up = (np.asarray(v, dtype=np.float64) for v in (eye, look_at, up))
    f = (look_at - eye) / np.linalg.norm(look_at - eye)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    tan = math.tan(math.radians(fov) / 2)
    sx = (2 * (np.arange(width) + 0.5) / width - 1) * tan * width / height
    sy = (1 - 2 * (np.arange(height) + 0.5) / height) * tan
    d = f + sx[None, :, None] * r + sy[:, None, None] * u
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def slab(eye, dirs, lo, hi):
    """Rays from ``eye`` (outside the box) along ``dirs`` (N, 3) against the world box [lo, hi]:
    (hit (N,), t (N,), outward normal of the face entered (N, 3))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1, t2 = (np.asarray(lo) - eye) * inv, (np.asarray(hi) - eye) * inv
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    t_in, t_out = near.max(axis=1), far.min(axis=1)
    axis = near.argmax(axis=1)
    hit = (t_in <= t_out) & (t_in > 0)
    normal = np.zeros_like(dirs)
    normal[np.arange(len(dirs)), axis] = -np.sign(dirs[np.arange(len(dirs)), axis])
    return hit, np.where(hit, t_in, np.inf), normal


def cast_voxels(world_to_grid, eye, dirs, boxes, chunk=64):
    """First voxel box hit by each ray. ``boxes`` (V, 2, 3) are [lo, hi] in the coordinates
    ``world_to_grid`` maps to (homogeneous: a perspective grid's (u, v, s)). Returns (index of
    the box hit or -1 (N,), t (N,))."""
    h0 = world_to_grid @ np.append(eye, 1.0)
    h1 = dirs @ world_to_grid[:, :3].T  # (N, 4)
    best_t = np.full(len(dirs), np.inf)
    best = np.full(len(dirs), -1)
    for start in range(0, len(boxes), chunk):
        part = boxes[start:start + chunk]
        t_lo = np.zeros((len(dirs), len(part)))
        t_hi = np.full((len(dirs), len(part)), np.inf)
        for a in range(3):
            for bound, sign in ((part[:, 0, a], 1.0), (part[:, 1, a], -1.0)):
                # sign * (H_a - bound H_w) >= 0, linear in t: A + B t >= 0
                a0 = sign * (h0[a] - bound * h0[3])[None, :]
                b = sign * (h1[:, a:a + 1] - bound[None, :] * h1[:, 3:4])
                with np.errstate(divide="ignore", invalid="ignore"):
                    root = -a0 / b
                t_lo = np.where(b > 0, np.maximum(t_lo, root), t_lo)
                t_hi = np.where(b < 0, np.minimum(t_hi, root), t_hi)
                t_hi = np.where((b == 0) & (a0 < 0), -np.inf, t_hi)
        t = np.where(t_lo < t_hi, t_lo, np.inf)
        k = t.argmin(axis=1)
        tk = t[np.arange(len(dirs)), k]
        better = tk < best_t
        best_t[better] = tk[better]
        best[better] = start + k[better]
    return best, best_t


def voxel_boxes(dense, column_range=None, depth_of=lambda w: w):
    """(V, 2, 3) boxes of the set voxels of ``dense`` (D, H, W) in (u, v, s), and (V, 3) ijk.

    ``column_range`` (2, H, W): a fitted grid's per-column slices in base slices; ``depth_of``
    maps slice coordinates to the projective depth a perspective grid's matrix takes."""
    k, j, i = np.nonzero(dense)
    d = dense.shape[0]
    w_lo, w_hi = k.astype(np.float64), k + 1.0
    if column_range is not None:
        near, far = column_range[0, j, i].astype(np.float64), column_range[1, j, i].astype(np.float64)
        w_lo, w_hi = near + w_lo * (far - near) / d, near + w_hi * (far - near) / d
    lo = np.stack([i, j, depth_of(w_lo)], axis=1).astype(np.float64)
    hi = np.stack([i + 1.0, j + 1.0, depth_of(w_hi)], axis=1)
    return np.stack([lo, hi], axis=1), np.stack([i, j, k], axis=1)


def agree(a, b):
    return float(np.mean(a == b))


# -- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def box_case():
    """An axis-aligned world box made of voxels of an x-axis grid with non-cubic voxels."""
    lo_world, hi_world = np.array([-1.0, -0.5, -2.0]), np.array([2.0, 1.5, 1.0])
    grid = Grid.for_bounds([lo_world, hi_world], axis="x", size=(40, 24, 64))
    # axis x: u along world y (40 columns), v along z (24 rows), w along x (64 slices)
    dense = np.zeros(grid.shape, dtype=bool)
    (k0, k1), (j0, j1), (i0, i1) = (10, 50), (5, 19), (8, 30)
    dense[k0:k1, j0:j1, i0:i1] = True
    step = (hi_world - lo_world) / np.array([64, 40, 24])  # world x, y, z per voxel
    box_lo = lo_world + np.array([k0, i0, j0]) * step
    box_hi = lo_world + np.array([k1, i1, j1]) * step
    return Slicemap.from_dense(dense, grid, mode="solid"), box_lo, box_hi


# -- slicemap renders --------------------------------------------------------------------------


@pytest.mark.gl
def test_box_render_matches_a_ray_box_intersection(box_case, gl_ctx):
    slicemap, box_lo, box_hi = box_case
    eye, look_at, up, fov, w, h = (4.0, 3.0, 3.5), (box_lo + box_hi) / 2, (0.0, 1.0, 0.0), 40.0, 200, 150
    camera = Camera(np.array(eye), look_at, np.array(up), fov, w, h)
    result = view.render_slicemap(slicemap, camera, color_by="fixed", ctx=gl_ctx)
    dirs = pixel_rays(eye, look_at, up, fov, w, h).reshape(-1, 3)
    hit, t, normal = slab(np.array(eye), dirs, box_lo, box_hi)
    covered = result.covered.reshape(-1)
    assert hit.mean() > 0.1  # the box fills a good part of the view
    assert agree(covered, hit) >= 0.995
    both = covered & hit
    depth = result.depth.reshape(-1)[both]
    assert np.mean(np.abs(depth - t[both]) <= 1e-3 * t[both]) >= 0.995
    gl_normal = result.normal.reshape(-1, 3)[both]
    assert np.mean(np.sum(gl_normal * normal[both], axis=1) > 0.999) >= 0.99
    # background pixels are the plain background colour
    image = result.image.reshape(-1, 3)
    assert np.all(image[~covered] == BACKGROUND_U8)
    # three faces in view, each flat (one colour) and each shaded differently
    means = []
    faces = {tuple(n) for n in normal[both].astype(int)}
    assert len(faces) == 3
    for face in faces:
        on_face = both & np.all(normal == face, axis=1)
        colours = image[on_face].astype(int)
        typical = np.median(colours, axis=0)
        assert np.mean(np.all(np.abs(colours - typical) <= 1, axis=1)) >= 0.99
        means.append(typical)
    for a in range(3):
        for b in range(a + 1, 3):
            assert np.abs(means[a] - means[b]).sum() >= 15


@pytest.mark.gl
def test_sphere_silhouette_is_the_analytic_disc(gl_ctx):
    centre, radius = np.array([0.3, -0.2, 0.5]), 1.0
    corners = centre + 1.1 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    # a rotated grid with non-cubic voxels: a general affine grid_to_world
    grid = Grid.for_view(corners, direction=(1.0, 2.0, -0.5), size=(48, 40, 64))
    ijk = np.stack(np.meshgrid(np.arange(48), np.arange(40), np.arange(64), indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.linalg.norm(grid.to_world(ijk + 0.5) - centre, axis=1) <= radius
    dense = np.zeros(grid.shape, dtype=bool)
    dense[ijk[inside, 2], ijk[inside, 1], ijk[inside, 0]] = True
    slicemap = Slicemap.from_dense(dense, grid, mode="solid")
    offset = np.array([0.3, 0.5, 1.0])
    eye = centre + 4.0 * offset / np.linalg.norm(offset)
    camera = Camera(eye, centre, np.array([0.0, 1.0, 0.0]), 40.0, 160, 120)
    result = view.render_slicemap(slicemap, camera, ctx=gl_ctx)
    dirs = pixel_rays(eye, centre, (0, 1, 0), 40.0, 160, 120)
    to_centre = centre - eye
    # distance of each ray's line from the centre
    miss = np.linalg.norm(np.cross(dirs, to_centre), axis=-1)
    # the voxels' union holds the ball of radius R - h and lies in the ball of radius R + h
    h = 0.5 * float(np.linalg.norm(grid.voxel_size))
    sure_in, sure_out = miss < radius - h, miss > radius + h
    assert sure_in.sum() > 1000
    assert result.covered[sure_in].all()
    assert not result.covered[sure_out].any()
    distance = np.linalg.norm(result.position[result.covered] - centre, axis=1)
    assert distance.min() >= radius - h - 1e-4 and distance.max() <= radius + h + 1e-4


def _random_voxels(grid, density, seed, columns=None):
    rng = np.random.default_rng(seed)
    dense = rng.random(grid.shape) < density
    if columns is not None:
        dense &= columns[None]
    return dense


#: Cameras for the perspective grid below (its eye at (0, 3, 0.5), near 1.5, far 4.5): outside
#: the frustum; just in front of the grid's eye, before its near plane (where u = H.x / H.w
#: tends to a limit along a ray instead of crossing every column); behind the grid's eye.
PERSPECTIVE_CAMERAS = {
    "outside": ((3.5, 2.5, 3.0), (0.0, 0.2, 0.3), 45.0),
    "at_the_light": ((0.05, 2.9, 0.45), (0.0, 0.0, 0.0), 60.0),
    "behind_the_light": ((0.3, 4.5, 1.0), (0.0, 0.0, 0.0), 40.0),
}


@pytest.mark.gl
@pytest.mark.parametrize("spacing, where", [("linear", "outside"), ("ndc", "outside"), ("ndc", "at_the_light"),
                                            ("linear", "behind_the_light")])
def test_perspective_grid_matches_a_voxel_caster(spacing, where, gl_ctx):
    grid = Grid.for_perspective((0.0, 3.0, 0.5), (0.0, 0.0, 0.0), 50.0, up=(0.0, 0.0, 1.0), near=1.5, far=4.5,
                                size=(16, 12, 32), spacing=spacing)
    assert not grid.is_affine
    dense = _random_voxels(grid, 0.04, seed=7)
    slicemap = Slicemap.from_dense(dense, grid)
    eye, look_at, fov = (np.array(v, dtype=np.float64) for v in PERSPECTIVE_CAMERAS[where])
    camera = Camera(eye, look_at, np.array([0.0, 1.0, 0.0]), float(fov), 96, 72)
    result = view.render_slicemap(slicemap, camera, ctx=gl_ctx)
    d = grid.depth

    def depth_of(w):  # slice coordinate -> projective depth (docs/FORMAT.md, "Slice mapping")
        if grid.slice_mapping == "linear":
            return w
        r = grid.view["near"] / grid.view["far"]
        x = w / d
        return d * x / (r + x * (1 - r))

    boxes, ijk = voxel_boxes(dense, depth_of=depth_of)
    dirs = pixel_rays(eye, look_at, (0, 1, 0), float(fov), 96, 72).reshape(-1, 3)
    index, t = cast_voxels(grid.world_to_grid, eye, dirs, boxes)
    hit = index >= 0
    covered = result.covered.reshape(-1)
    assert 0.05 < hit.mean() < 0.95
    assert agree(covered, hit) >= 0.995
    both = covered & hit
    assert agree(result.voxel.reshape(-1, 3)[both], ijk[index[both]]) >= 0.99
    assert np.mean(np.abs(result.depth.reshape(-1)[both] - t[both]) <= 1e-3 * t[both]) >= 0.99


@pytest.mark.gl
def test_fitted_grid_matches_a_voxel_caster(gl_ctx):
    base = Grid.for_bounds([[0.0, 0.0, 0.0], [1.2, 1.0, 1.6]], size=(12, 10, 32))
    rng = np.random.default_rng(3)
    near = rng.uniform(0, 12, size=(10, 12))
    far = near + rng.uniform(6, 20, size=(10, 12))
    empty = rng.random((10, 12)) < 0.1
    near[empty] = far[empty] = np.nan
    grid = base.fitted(np.stack([near, far]).astype(np.float32))
    dense = _random_voxels(grid, 0.05, seed=4, columns=~empty)
    slicemap = Slicemap.from_dense(dense, grid, mode="solid")
    eye, look_at = np.array([2.8, 2.2, -1.5]), np.array([0.6, 0.5, 0.8])
    camera = Camera(eye, look_at, np.array([0.0, 1.0, 0.0]), 45.0, 96, 72)
    result = view.render_slicemap(slicemap, camera, ctx=gl_ctx)
    boxes, ijk = voxel_boxes(dense, column_range=grid.column_range)
    dirs = pixel_rays(eye, look_at, (0, 1, 0), 45.0, 96, 72).reshape(-1, 3)
    index, t = cast_voxels(base.world_to_grid, eye, dirs, boxes)
    hit = index >= 0
    covered = result.covered.reshape(-1)
    assert 0.05 < hit.mean() < 0.95
    assert agree(covered, hit) >= 0.995
    both = covered & hit
    assert agree(result.voxel.reshape(-1, 3)[both], ijk[index[both]]) >= 0.99


def test_empty_slicemap_renders_the_background_without_gl():
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=32)
    camera = view.default_camera(grid, 40, 30)
    result = view.render_slicemap(Slicemap.empty(grid), camera, ctx=object())  # no GL calls made
    assert not result.covered.any() and np.all(result.image == BACKGROUND_U8)


def test_default_camera_sees_every_corner_of_the_grid():
    grid = Grid.for_view(np.array([[0, 0, 0], [3, 1, 2]]), direction=(1, -1, 0.3), resolution=64)
    camera = view.default_camera(grid, 120, 80)
    right, up, forward = view.camera_frame(camera)
    rel = grid.corners_world() - camera.eye
    depth = rel @ forward
    tan = math.tan(math.radians(camera.fov) / 2)
    assert np.all(depth > 0)
    assert np.all(np.abs(rel @ right) / depth <= tan * 120 / 80)
    assert np.all(np.abs(rel @ up) / depth <= tan)


# -- scene renders -----------------------------------------------------------------------------


@pytest.mark.gl
def test_scene_render_covers_the_box_in_its_base_colour(gl_ctx):
    import trimesh

    lo, hi = np.array([-0.5, 0.0, -1.0]), np.array([1.0, 0.8, 0.4])
    mesh = trimesh.creation.box(bounds=[lo, hi])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces, name="box")
    scene.objects[0].base_color = (0.9, 0.15, 0.1, 1.0)
    eye, look_at = np.array([2.5, 2.0, 2.2]), (lo + hi) / 2
    camera = Camera(eye, look_at, np.array([0.0, 1.0, 0.0]), 40.0, 120, 90)
    result = view.render_scene(scene, camera, ctx=gl_ctx)
    dirs = pixel_rays(eye, look_at, (0, 1, 0), 40.0, 120, 90).reshape(-1, 3)
    hit, t, normal = slab(eye, dirs, lo, hi)
    covered = result.covered.reshape(-1)
    assert hit.mean() > 0.1 and agree(covered, hit) >= 0.995
    both = covered & hit
    assert np.mean(np.sum(result.normal.reshape(-1, 3)[both] * normal[both], axis=1) > 0.999) >= 0.99
    assert np.mean(np.abs(result.depth.reshape(-1)[both] - t[both]) <= 1e-3 * t[both]) >= 0.99
    rgb = result.image.reshape(-1, 3)[both].astype(int)
    assert np.all(rgb[:, 0] > rgb[:, 1]) and np.all(rgb[:, 0] > rgb[:, 2])


# -- montage -----------------------------------------------------------------------------------


def tiles_of(image):
    """Bounding boxes (top, left, bottom, right; inclusive) of the montage's blocks, row-major."""
    blocks = np.any(image != np.asarray(view.MONTAGE_PAGE, np.uint8), axis=-1)
    labels, count = ndimage.label(blocks)
    boxes = [(s[0].start, s[1].start, s[0].stop - 1, s[1].stop - 1) for s in ndimage.find_objects(labels)]
    return sorted(boxes), count


def test_montage_has_one_tile_per_slice_and_shows_set_voxels():
    grid = Grid.for_bounds([[0, 0, 0], [1.2, 0.8, 1.0]], size=(12, 8, 32))
    dense = np.zeros(grid.shape, dtype=bool)
    for k in (4, 12, 20):
        dense[k, 5, 3] = True  # voxel (3, 5, k)
    dense[12, 1, 10] = True
    picture = view.montage(Slicemap.from_dense(dense, grid), view.parse_slices("0..31:4", grid.depth))
    assert picture.slices == [0, 4, 8, 12, 16, 20, 24, 28]
    boxes, count = tiles_of(picture.image)
    assert count == 8
    # rows of tiles: tops repeat, ordered left to right
    top, left, bottom, right = boxes[0]
    scale = (right - left + 1 - 2) // grid.width
    assert (right - left + 1 - 2) == grid.width * scale and scale >= 2
    assert bottom - top + 1 == view.MONTAGE_LABEL + grid.height * scale + 2

    def pixel(box, i, j):  # centre of voxel (i, j): u to the right, v up, inside a 1 px border
        top, left, bottom, right = box
        return picture.image[bottom - 1 - (j * scale + scale // 2), left + 1 + i * scale + scale // 2]

    by_slice = dict(zip(picture.slices, sorted(boxes, key=lambda b: (b[0], b[1]))))
    black, white = np.zeros(3), np.full(3, 255)
    for k in (4, 12, 20):
        assert np.array_equal(pixel(by_slice[k], 3, 5), black)
    for k in (0, 8, 16, 24, 28):
        assert np.array_equal(pixel(by_slice[k], 3, 5), white)
    assert np.array_equal(pixel(by_slice[12], 10, 1), black)
    assert np.array_equal(pixel(by_slice[4], 10, 1), white)
    # slice 12 holds exactly two voxels: 2 scale^2 black pixels in its tile
    t, l, b, r = by_slice[12]
    inner = picture.image[b - grid.height * scale:b, l + 1:l + 1 + grid.width * scale]
    assert int(np.all(inner == 0, axis=-1).sum()) == 2 * scale * scale


def test_montage_reduces_large_slices_keeping_every_voxel():
    grid = Grid.for_bounds([[0, 0, 0], [3.0, 0.08, 0.32]], size=(300, 8, 32))
    dense = np.zeros(grid.shape, dtype=bool)
    dense[7, 0, 299] = True  # the last column, bottom row
    picture = view.montage(Slicemap.from_dense(dense, grid), [7], tile_size=128)
    assert picture.reduce == 3 and picture.tile == (100, 3)
    (top, left, bottom, right), = tiles_of(picture.image)[0]
    assert np.array_equal(picture.image[bottom - 1, left + 1 + 99], [0, 0, 0])
    assert int(np.all(picture.image == 0, axis=-1).sum()) == 1


def test_default_slices_span_the_occupied_slices():
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4, 4, 256))
    dense = np.zeros(grid.shape, dtype=bool)
    dense[40:48, 1, 1] = True
    assert view.default_slices(Slicemap.from_dense(dense, grid)) == list(range(40, 48))
    dense[200, 2, 2] = True
    chosen = view.default_slices(Slicemap.from_dense(dense, grid))
    assert chosen[0] == 40 and len(chosen) <= view.MONTAGE_DEFAULT_TILES and chosen[-1] <= 200
    assert view.default_slices(Slicemap.empty(grid)) == list(range(0, 256, 4))


def test_parse_slices():
    assert view.parse_slices("3") == [3]
    assert view.parse_slices("0..9:3", 64) == [0, 3, 6, 9]
    assert view.parse_slices("60..", 64) == [60, 61, 62, 63]
    assert view.parse_slices("..2,5,1,5", 64) == [0, 1, 2, 5]
    for bad, phrase in (("a", "cannot read"), ("5..2", "backwards"), ("0..9:0", "at least 1"), ("", "no slices")):
        with pytest.raises(SlicemapError, match=phrase):
            view.parse_slices(bad, 64)
    with pytest.raises(SlicemapError, match="out of range"):
        view.parse_slices("10,64", 64)


# -- CLI ---------------------------------------------------------------------------------------


def _write(slicemap, path):
    slicemap.write(path)
    return path


@pytest.mark.gl
def test_cli_renders_a_slicemap_with_json(invoke, box_case, tmp_path, gl_ctx):
    slicemap, box_lo, box_hi = box_case
    source = _write(slicemap, tmp_path / "box.npy")
    out = tmp_path / "box.png"
    result = invoke("view", source, "-o", out, "--size", 160, 120, "--eye", 4, 3, 3.5, "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["kind"] == "render" and report["size"] == [160, 120] and report["color_by"] == "depth"
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (120, 160, 3)
    covered = np.any(image != BACKGROUND_U8, axis=-1)
    assert abs(covered.mean() - report["pixels"]["covered"]) < 0.01
    # the camera looks at the grid's centre by default: compare with the slab oracle
    centre = slicemap.grid.world_bounds().mean(axis=0)
    hit, _, _ = slab(np.array([4.0, 3.0, 3.5]), pixel_rays((4, 3, 3.5), centre, (0, 1, 0), 40.0, 160, 120).reshape(-1, 3),
                     box_lo, box_hi)
    assert agree(covered.reshape(-1), hit) >= 0.995
    again = tmp_path / "again.png"
    assert invoke("view", source, "-o", again, "--size", 160, 120, "--eye", 4, 3, 3.5).exit_code == 0
    assert again.read_bytes() == out.read_bytes()  # deterministic bytes: make and caches work


@pytest.mark.gl
def test_cli_reads_a_slicemap_from_stdin(invoke, box_case, tmp_path, gl_ctx):
    source = _write(box_case[0], tmp_path / "box.exr")
    out = tmp_path / "piped.png"
    result = invoke("view", "-", "-o", out, "--size", 64, 48, "--color", 0.2, 0.6, 0.3, input=source.read_bytes())
    assert result.exit_code == 0, result.stderr
    image = np.asarray(Image.open(out).convert("RGB")).reshape(-1, 3).astype(int)
    shaded = image[np.any(image != BACKGROUND_U8, axis=-1)]
    assert len(shaded) > 0 and np.all(shaded[:, 1] > shaded[:, 0])  # green dominates


@pytest.mark.gl
def test_cli_renders_a_scene_file(invoke, tmp_path, gl_ctx):
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.5, 0.8])
    corners = [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = ["mtllib box.mtl", "o box", "usemtl paint"] + [f"v {x} {y} {z}" for x, y, z in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1} {d + 1}" for a, b, c, d in quads]
    (tmp_path / "box.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "box.mtl").write_text("newmtl paint\nKd 0.1 0.2 0.9\n")
    out = tmp_path / "scene.png"
    eye, look_at = (2.0, 1.5, 2.4), (0.5, 0.25, 0.4)
    result = invoke("view", tmp_path / "box.obj", "-o", out, "--eye", *eye, "--look-at", *look_at,
                    "--size", 120, 90, "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["kind"] == "scene"
    image = np.asarray(Image.open(out).convert("RGB")).reshape(-1, 3).astype(int)
    covered = np.any(image != BACKGROUND_U8, axis=-1)
    hit, _, _ = slab(np.array(eye), pixel_rays(eye, look_at, (0, 1, 0), 40.0, 120, 90).reshape(-1, 3), lo, hi)
    assert agree(covered, hit) >= 0.995
    assert np.all(image[covered & hit, 2] > image[covered & hit, 0])  # blue from the .mtl


def test_cli_montage_writes_tiles_and_json(invoke, tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(16, 16, 64))
    dense = np.zeros(grid.shape, dtype=bool)
    dense[10:20, 4:12, 4:12] = True
    source = _write(Slicemap.from_dense(dense, grid), tmp_path / "cube.u32")
    out = tmp_path / "montage.png"
    result = invoke("view", source, "--montage", "--slices", "8..23", "--columns", 4, "-o", out, "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["kind"] == "montage" and report["slices"] == list(range(8, 24)) and report["columns"] == 4
    image = np.asarray(Image.open(out).convert("RGB"))
    boxes, count = tiles_of(image)
    assert count == 16 and len({b[0] for b in boxes}) == 4  # 4 rows of 4
    black_tiles = sum(bool(np.any(np.all(image[t:b + 1, l:r + 1] == 0, axis=-1))) for t, l, b, r in boxes)
    assert black_tiles == 10  # slices 10..19 hold voxels


def test_cli_help(invoke):
    text = invoke("view", "--help").output
    for flag in ("--eye", "--look-at", "--fov", "--size", "--montage", "--slices", "--color-by", "--json"):
        assert flag in text
    assert "view" in invoke("--help").output


def test_cli_errors(invoke, tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr file at all")
    result = invoke("view", bad, "-o", tmp_path / "x.png")
    assert result.exit_code == 1 and "bad.exr" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and result.stderr.startswith("Error:")
    missing = invoke("view", tmp_path / "nothing.npy", "-o", tmp_path / "x.png")
    assert missing.exit_code == 1 and "nothing.npy" in missing.stderr
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4, 4, 32))
    source = _write(Slicemap.empty(grid), tmp_path / "empty.npy")
    assert invoke("view", source, "-o", tmp_path / "x.bmp").exit_code == 2  # .jpg is a picture too (issue 15)
    lonely = invoke("view", source, "-o", tmp_path / "x.png", "--slices", "0..3")
    assert lonely.exit_code == 2 and "--montage" in lonely.stderr
    syntax = invoke("view", source, "-o", tmp_path / "x.png", "--montage", "--slices", "3-5")
    assert syntax.exit_code == 2 and "cannot read slices" in syntax.stderr
    out_of_range = invoke("view", source, "-o", tmp_path / "x.png", "--montage", "--slices", "40")
    assert out_of_range.exit_code == 1 and "out of range" in out_of_range.stderr
    mixed = invoke("view", source, "-o", tmp_path / "x.png", "--montage", "--eye", 1, 2, 3)
    assert mixed.exit_code == 2 and "--eye" in mixed.stderr
    scene = tmp_path / "tri.obj"
    scene.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert invoke("view", scene, "--montage", "-o", tmp_path / "x.png").exit_code == 2
    nowhere = invoke("view", source, "-o", tmp_path / "nowhere" / "x.png")
    assert nowhere.exit_code == 1 and "does not exist" in nowhere.stderr
    assert not (tmp_path / "x.png").exists()


# -- sample_scenes/Makefile --------------------------------------------------------------------


@pytest.mark.gl
def test_sample_scenes_makefile_builds_in_parallel_and_then_has_nothing_to_do(sample_scenes, tmp_path, gl_ctx):
    import os
    import shutil
    import subprocess
    import sys

    tool = Path(sys.executable).parent / "slicemap"
    if shutil.which("make") is None or not tool.exists():
        pytest.skip("needs GNU make and the slicemap console script")
    build = tmp_path / "build"
    args = ["make", "-C", str(sample_scenes), f"SLICEMAP={tool}", f"BUILD={build}", "RESOLUTION=32", "TOOL=",
            "SURFACE=creature tree", "SOLID=", "SHADOW=", "CULL="]
    targets = ["all", str(build / "creature.surface.montage.png")]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    run = subprocess.run(args + ["-j4"] + targets, capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    made = sorted(p.name for p in build.iterdir())
    assert made == ["creature.surface.exr", "creature.surface.montage.png", "creature.surface.view.png",
                    "tree.surface.exr", "tree.surface.view.png"]  # no temporary files left behind
    for name in made:
        if name.endswith(".png"):
            assert Image.open(build / name).size[0] > 0
    assert subprocess.run(args + ["-q"] + targets, env=env).returncode == 0
    # a newer slicemap makes its pictures out of date again
    stamp = (build / "creature.surface.view.png").stat().st_mtime
    os.utime(build / "creature.surface.exr", (stamp + 10, stamp + 10))
    assert subprocess.run(args + ["-q"] + targets, env=env).returncode == 1
