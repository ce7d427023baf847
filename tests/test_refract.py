"""Refraction and thickness against exact answers.

The oracle is an exact ray tracer of the two interfaces written here: Moller-Trumbore against
every triangle (numba, brute force; trimesh's RayMeshIntersector needs rtree for its candidate
search, which is not a dependency, and would hold every ray/candidate pair in memory), with the
mesh's interpolated vertex normals. It follows the documented rules of ``effects.refract``
(Snell, Schlick at the entry, total internal reflection up to ``max_exits`` exits, the backdrop
plane, Beer-Lambert) but shares no code with the GL path: only the camera and backdrop
*parameters* are read from the objects under test.
"""
from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np
import pytest
import trimesh
from PIL import Image

from slicemap_cli.effects import refract as rf
from slicemap_cli.effects.camera import Camera
from slicemap_cli.errors import SlicemapError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.voxelize import voxelize

from raycast import cast

#: Every test here renders on GL; the gl_ctx fixture skips them where no EGL context exists
#: (the CLI tests request it for that alone).
pytestmark = pytest.mark.gl

# -- the exact tracer --------------------------------------------------------------------------


def first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, dirs: np.ndarray, eps: float):
    """Nearest hit beyond ``eps``: t (N,) (inf: none), point (N, 3), smooth normal (N, 3)."""
    tris = np.ascontiguousarray(mesh.vertices[mesh.faces], dtype=np.float64)
    t, f, _, uv = cast(tris, origins, dirs, eps, max_hits=1, nearest_only=True, det_min=1e-20, with_uv=True)
    t, f, uv = t[:, 0], f[:, 0], uv[:, 0]
    weights = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    normals = (np.asarray(mesh.vertex_normals)[mesh.faces[np.maximum(f, 0)]] * weights[:, :, None]).sum(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return t, origins + dirs * np.where(np.isfinite(t), t, 0)[:, None], normals


def snell(d: np.ndarray, n: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Refracted directions for unit d, unit n facing against d; and the TIR mask."""
    cos_i = -(d * n).sum(axis=1)
    k = 1 - eta**2 * (1 - cos_i**2)
    out = eta * d + (eta * cos_i - np.sqrt(np.maximum(k, 0)))[:, None] * n
    return out, k < 0


def camera_rays(camera: Camera) -> np.ndarray:
    """(H*W, 3) unit pixel-centre directions, row 0 at the top, from the camera's definition."""
    eye, target, up = (np.array(v, float) for v in (camera.eye, camera.look_at, camera.up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    tan_half = math.tan(math.radians(camera.fov) / 2)
    x = (np.arange(camera.width) + 0.5) / camera.width * 2 - 1
    y = 1 - (np.arange(camera.height) + 0.5) / camera.height * 2
    d = (forward + x[None, :, None] * tan_half * camera.width / camera.height * right
         + y[:, None, None] * tan_half * true_up)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)


def backdrop_colour(backdrop: rf.Backdrop, camera: Camera, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The documented backdrop lookup (plane, checker or bilinear image, sky)."""
    eye, target, up = (np.array(v, float) for v in (camera.eye, camera.look_at, camera.up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    facing = d @ forward
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((backdrop.center - o) @ forward) / facing
    reach = (facing > 1e-6) & (t >= 0)
    hit = o + d * np.where(reach, t, 0)[:, None] - backdrop.center
    s, tt = hit @ right / backdrop.half_height, hit @ true_up / backdrop.half_height
    if backdrop.image is None:
        odd = (np.floor(s * backdrop.checks / 2) + np.floor(tt * backdrop.checks / 2)) % 2
        colour = np.where(odd[:, None] < 0.5, np.array(backdrop.light), np.array(backdrop.dark))
    else:
        img = backdrop.image[::-1]  # row 0 at the bottom, like v
        h, w = img.shape[:2]
        x = np.clip(((s / camera.aspect) * 0.5 + 0.5) * w - 0.5, 0, w - 1)
        y = np.clip((tt * 0.5 + 0.5) * h - 0.5, 0, h - 1)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        colour = ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
                  + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)
    return np.where(reach[:, None], colour, np.array(backdrop.sky))


def trace_exact(mesh, camera, backdrop, ior=1.5, sigma=(0, 0, 0), fresnel=True, max_exits=4):
    """Exact two-interface (plus internal reflections) render: image (H, W, 3), mask (H, W),
    first exit points (H, W, 3), path length (H, W), exits (H, W)."""
    h, w = camera.height, camera.width
    d0 = camera_rays(camera)
    eye = np.broadcast_to(np.array(camera.eye, float), d0.shape).copy()
    t, p1, n1 = first_hits(mesh, eye, d0, 0.0)
    image = backdrop_colour(backdrop, camera, eye, d0)
    mask = np.isfinite(t)
    idx = np.nonzero(mask)[0]
    dv, p1, n1 = d0[idx], p1[idx], n1[idx]
    n1 = np.where(((n1 * dv).sum(1) > 0)[:, None], -n1, n1)
    d, _ = snell(dv, n1, 1 / ior)
    cos_i = np.clip(-(dv * n1).sum(1), 0, 1)
    f0 = ((ior - 1) / (ior + 1)) ** 2
    F = (f0 + (1 - f0) * (1 - cos_i) ** 5) if fresnel else np.zeros(len(idx))
    reflected = backdrop_colour(backdrop, camera, p1, dv - 2 * (dv * n1).sum(1)[:, None] * n1)
    p, inside = p1.copy(), np.zeros(len(idx))
    first_exit = np.full((len(idx), 3), np.nan)
    exits = np.zeros(len(idx), np.int32)
    d_out = d.copy()
    active = np.ones(len(idx), bool)
    eps = 1e-7 * float(np.linalg.norm(mesh.extents))
    for n in range(max_exits):
        a = np.nonzero(active)[0]
        if len(a) == 0:
            break
        th, q, nq = first_hits(mesh, p[a], d[a], eps)
        exits[a] = n + 1
        missed = ~np.isfinite(th)  # cannot happen inside a closed mesh; leave as is
        th = np.where(missed, 0, th)
        inside[a] += th
        if n == 0:
            first_exit[a] = q
        nq = np.where(((nq * d[a]).sum(1) < 0)[:, None], -nq, nq)  # outward along the ray
        leaving, tir = snell(d[a], -nq, ior)
        p[a] = q
        done = ~tir | missed
        d_out[a[done]] = np.where(missed[done][:, None], d[a[done]], leaving[done])
        reflected_in = d[a] - 2 * (d[a] * -nq).sum(1)[:, None] * -nq
        d[a[~done]] = reflected_in[~done]
        d_out[a[~done]] = reflected_in[~done]
        active[a[done]] = False
    transmitted = backdrop_colour(backdrop, camera, p, d_out) * np.exp(-np.outer(inside, sigma))
    image[idx] = transmitted * (1 - F[:, None]) + reflected * F[:, None]
    exit_points = np.full((h * w, 3), np.nan)
    exit_points[idx] = first_exit
    path = np.full(h * w, np.nan)
    path[idx] = inside
    ex = np.zeros(h * w, np.int32)
    ex[idx] = exits
    return (image.reshape(h, w, 3), mask.reshape(h, w), exit_points.reshape(h, w, 3),
            path.reshape(h, w), ex.reshape(h, w))


def read_thickness_exr(path: str | Path) -> np.ndarray:
    """The 'thickness' channel of a file from ``rf.write_thickness_exr``: (H, W) float32."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as exr:
            channels = exr.channels()
            if "thickness" not in channels:
                raise SlicemapError(f"{path}: no 'thickness' channel (has {', '.join(channels)})")
            return np.asarray(channels["thickness"].pixels, dtype=np.float32)
    except (OSError, RuntimeError) as exc:
        raise SlicemapError(f"{path}: cannot read ({exc})") from None


# -- fixtures --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def creature(sample_scenes) -> trimesh.Trimesh:
    mesh = trimesh.load(sample_scenes / "creature.obj", force="mesh", process=False)
    assert mesh.is_watertight
    return mesh


def smooth_background(width: int = 160, height: int = 120) -> np.ndarray:
    """A smooth colour field (no edges), so that colour differences measure direction errors."""
    x = np.linspace(0, 1, width)[None, :]
    y = np.linspace(0, 1, height)[:, None]
    r = 0.5 + 0.4 * np.sin(2 * np.pi * x) * np.ones_like(y)
    g = 0.2 + 0.7 * y * np.ones_like(x)
    b = 0.5 + 0.4 * np.cos(2 * np.pi * (x + y))
    return np.stack([r, g, b], axis=-1).astype(np.float32)


def _write_difference(path: Path, got: np.ndarray, want: np.ndarray) -> None:
    diff = np.abs(got.astype(np.float64) - want.astype(np.float64))
    strip = np.concatenate([got, want, np.clip(diff * 4, 0, 1)], axis=1)
    Image.fromarray(np.round(np.clip(strip, 0, 1) * 255).astype(np.uint8)).save(path)


# -- tests -----------------------------------------------------------------------------------------


def test_exit_points_and_colours_match_exact_tracing(gl_ctx, creature, tmp_path):
    """The voxel march's exits against exact tracing, and the colours.

    Stated tolerances (colour in [0, 1], max over channels, smooth background): exits within
    two voxels for >= 95% of object pixels; where both leave at the first exit, >= 95% of the
    pixels within 0.06; over all object pixels (internal reflections included, which are
    chaotic near silhouettes and in the thin legs) median <= 0.01 and >= 80% within 0.06.
    """
    scene = Scene.from_arrays(creature.vertices, creature.faces, name="creature")
    grid = Grid.for_bounds(scene.bounds(), axis="z", resolution=192)
    solid = voxelize(scene, grid, mode="solid", backend="gl", ctx=gl_ctx)
    camera = rf.default_camera(scene.bounds(), 96, 72)
    backdrop = rf.Backdrop.behind(camera, scene.bounds(), image=smooth_background())
    sigma = (0.8, 0.3, 0.1)
    got = rf.render_refraction(scene, solid, camera, ior=1.5, absorb=sigma, backdrop=backdrop, ctx=gl_ctx)
    want, mask, exits, path, n_exits = trace_exact(creature, camera, backdrop, 1.5, sigma)

    both = mask & got.mask
    assert mask.sum() > 1000
    assert (mask != got.mask).sum() <= 0.01 * mask.sum(), "coverage differs from the exact first hits"
    voxel = float(grid.voxel_size.max())
    err = np.linalg.norm(got.exit_points - exits, axis=-1)[both] / voxel
    within = float((err <= 2.0).mean())
    colour_err = np.abs(got.image - want).max(axis=-1)
    single = both & (got.exits == 1) & (n_exits == 1)
    single_ok = float((colour_err[single] <= 0.06).mean())
    all_ok = float((colour_err[both] <= 0.06).mean())
    median = float(np.median(colour_err[both]))
    if within < 0.95 or single_ok < 0.95 or all_ok < 0.80 or median > 0.01:
        _write_difference(tmp_path / "refract_difference.png", got.image, want)
    assert within >= 0.95, f"only {within:.1%} of exits within 2 voxels; see {tmp_path}"
    assert single.sum() > 0.5 * both.sum()
    assert single_ok >= 0.95, f"{single_ok:.1%} of single-exit pixels within 0.06; see {tmp_path}"
    assert all_ok >= 0.80 and median <= 0.01, f"{all_ok:.1%} within 0.06, median {median:.4f}; see {tmp_path}"
    # path length inside, where neither reflected internally
    assert np.median(np.abs(got.path_length[single] - path[single])) < voxel

    # voxel normals only (no exact layers): the same march, rougher colours
    rough = rf.render_refraction(scene, solid, camera, ior=1.5, absorb=sigma, backdrop=backdrop,
                                 layers=0, ctx=gl_ctx)
    assert np.allclose(rough.exit_points[both], got.exit_points[both], atol=1e-5)
    rough_err = np.abs(rough.image - want).max(axis=-1)
    assert np.median(rough_err[single & (rough.exits == 1)]) < 0.05


def test_checker_background_matches_off_the_object(gl_ctx, creature):
    scene = Scene.from_arrays(creature.vertices, creature.faces)
    grid = Grid.for_bounds(scene.bounds(), resolution=64)
    solid = voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    camera = rf.default_camera(scene.bounds(), 64, 48, direction=(0.0, 0.2, 1.0))
    backdrop = rf.Backdrop.behind(camera, scene.bounds())
    got = rf.render_refraction(scene, solid, camera, backdrop=backdrop, ctx=gl_ctx)
    d0 = camera_rays(camera)
    want = backdrop_colour(backdrop, camera, np.broadcast_to(np.array(camera.eye), d0.shape), d0)
    off = ~got.mask.reshape(-1)
    assert off.sum() > 1000
    assert np.abs(got.image.reshape(-1, 3)[off] - want[off]).max() < 1e-5


def assert_sphere_chords(thick: np.ndarray, camera: Camera, centre: np.ndarray, radius: float,
                         voxel: float) -> None:
    """A 33 x 33 thickness map of a voxelized sphere against the exact chords."""
    assert abs(thick[16, 16] - 2 * radius) <= voxel, (thick[16, 16], 2 * radius, voxel)
    # every other pixel: the chord 2 sqrt(r^2 - b^2), b the ray's distance from the centre
    d = camera_rays(camera)
    to_centre = centre - np.array(camera.eye)
    b2 = (to_centre @ to_centre) - (d @ to_centre) ** 2
    chord = 2 * np.sqrt(np.maximum(radius**2 - b2, 0)).reshape(33, 33)
    # The voxel boundary lies within half a voxel diagonal of the sphere along the normal, so at
    # each end the length along a ray meeting the surface at cos(theta) is off by at most
    # (sqrt(3) / 2) / cos(theta): |thickness - chord| * cos(theta) <= sqrt(3) voxels.
    cos_theta = chord / (2 * radius)
    away_from_rim = cos_theta > 0.2
    error = np.abs(thick - chord) / voxel
    assert np.all((error * cos_theta)[away_from_rim] <= math.sqrt(3))
    assert np.median(error[away_from_rim]) < 0.5
    assert np.all(thick[chord == 0] == 0)


def test_sphere_thickness_through_the_centre_is_the_diameter(gl_ctx, tmp_path):
    radius = 0.7
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.apply_translation([0.3, -0.2, 0.1])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces, name="sphere")
    grid = Grid.for_bounds(scene.bounds(), axis="y", resolution=100)
    solid = voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    centre = np.array([0.3, -0.2, 0.1])
    camera = Camera(eye=tuple(centre + [1.0, 1.5, 3.0]), look_at=tuple(centre), fov=40, width=33, height=33)
    thick = rf.thickness_map(solid, camera, ctx=gl_ctx)
    assert_sphere_chords(thick, camera, centre, radius, float(grid.voxel_size.max()))
    # the file: one FLOAT channel, read back equal
    path = rf.write_thickness_exr(tmp_path / "t.exr", thick)
    assert np.array_equal(read_thickness_exr(path), thick)
    assert [p.name for p in tmp_path.iterdir()] == ["t.exr"]  # no temporary file left


def test_absorption_darkens_by_beer_lambert(gl_ctx, creature):
    scene = Scene.from_arrays(creature.vertices, creature.faces)
    grid = Grid.for_bounds(scene.bounds(), resolution=96)
    solid = voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    camera = rf.default_camera(scene.bounds(), 48, 36)
    clear = rf.render_refraction(scene, solid, camera, fresnel=False, ctx=gl_ctx)
    sigma = np.array([2.0, 0.5, 0.0])
    tinted = rf.render_refraction(scene, solid, camera, absorb=sigma, fresnel=False, ctx=gl_ctx)
    m = clear.mask
    expected = clear.image[m] * np.exp(-np.outer(clear.path_length[m], sigma))
    assert np.allclose(tinted.image[m], expected, atol=2e-5)
    assert np.array_equal(tinted.image[~m], clear.image[~m])


def test_surface_slicemaps_are_refused(gl_ctx):
    mesh = trimesh.creation.box()
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    grid = Grid.for_bounds(scene.bounds(), resolution=32)
    surface = voxelize(scene, grid, mode="surface", ctx=gl_ctx)
    camera = rf.default_camera(scene.bounds(), 16, 16)
    with pytest.raises(SlicemapError, match="needs? filled voxels|mode solid"):
        rf.render_refraction(scene, surface, camera, ctx=gl_ctx)


def test_camera_rays_match_the_projection():
    camera = Camera(eye=(1.0, 2.0, 3.0), look_at=(0.0, 0.5, 0.0), fov=50, width=40, height=30)
    d = camera.pixel_rays()[::-1]  # the renders' row 0 is at the top, GL's at the bottom
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    assert np.allclose(d.reshape(-1, 3), camera_rays(camera))
    clip = camera.view_projection(0.1, 100) @ np.append(np.array(camera.eye) + 5 * d[3, 7], 1.0)
    ndc = clip[:2] / clip[3]
    assert np.allclose(ndc, [2 * 7.5 / 40 - 1, 1 - 2 * 3.5 / 30])


def test_cli_refract_writes_render_and_thickness(gl_ctx, invoke, sample_scenes, tmp_path):
    out, thick = tmp_path / "render.png", tmp_path / "t.exr"
    result = invoke("refract", sample_scenes / "creature.obj", "-o", out, "--size", 64, 48,
                    "--resolution", 96, "--absorb", 1, 0.5, 0.2, "--thickness", thick, "--json")
    assert result.exit_code == 0, result.output
    import json

    report = json.loads(result.stdout)
    image = np.asarray(Image.open(out))
    assert image.shape == (48, 64, 3)
    t = read_thickness_exr(thick)
    assert t.shape == (48, 64) and t.max() > 0
    assert report["object_pixels"] > 100
    assert set(report["seconds"]) >= {"voxelize", "upload", "gbuffer", "march", "readback"}


def test_cli_refract_refuses_a_surface_slicemap(gl_ctx, invoke, sample_scenes, tmp_path):
    from slicemap_cli import formats

    mesh = trimesh.load(sample_scenes / "creature.obj", force="mesh")
    scene = Scene.from_arrays(mesh.vertices, mesh.faces)
    surface = voxelize(scene, Grid.for_bounds(scene.bounds(), resolution=32), mode="surface", ctx=gl_ctx)
    path = formats.write(surface, tmp_path / "surface.npy")
    result = invoke("refract", sample_scenes / "creature.obj", "--slicemap", path,
                    "-o", tmp_path / "r.png", "--size", 16, 16)
    assert result.exit_code == 1
    assert "surface" in result.stderr and "solid" in result.stderr
    assert not (tmp_path / "r.png").exists()


def test_cli_refract_image_background_and_bad_file(gl_ctx, invoke, sample_scenes, tmp_path):
    bg = tmp_path / "bg.png"
    Image.fromarray((smooth_background() * 255).astype(np.uint8)).save(bg)
    out = tmp_path / "r.png"
    ok = invoke("refract", sample_scenes / "creature.obj", "-o", out, "--size", 32, 24,
                "--resolution", 64, "--background", bg)
    assert ok.exit_code == 0, ok.output
    assert Image.open(out).size == (32, 24)
    bad = invoke("refract", sample_scenes / "creature.obj", "-o", out, "--size", 32, 24,
                 "--background", tmp_path / "missing.png")
    assert bad.exit_code == 1 and "missing.png" in bad.stderr


def test_cli_refract_help(invoke):
    result = invoke("refract", "--help")
    assert result.exit_code == 0 and "--ior" in result.stdout and "--thickness" in result.stdout


# -- fitted grids ----------------------------------------------------------------------------------


def _fitted(scene: Scene, grid: Grid) -> Grid:
    from slicemap_cli.voxelize import fit_grid

    return fit_grid(scene, grid, "solid")


def box_thickness(solid, eye, directions: np.ndarray) -> np.ndarray:
    """Inside length of each ray from ``eye`` through the set voxel boxes, box by box (slab test).

    Independent of the shader's traversal: a fitted grid's voxel (i, j, k) is the box
    [i, i+1] x [j, j+1] x [near + k h, near + (k+1) h] of the base grid (docs/FORMAT.md)."""
    grid = solid.grid
    k, j, i = np.nonzero(solid.to_dense())
    if grid.column_range is not None:
        near, far = grid.column_range.astype(np.float64)
        h = (far - near) / grid.depth
        lo = np.c_[i, j, near[j, i] + k * h[j, i]]
        hi = np.c_[i + 1, j + 1, near[j, i] + (k + 1) * h[j, i]]
    else:
        lo = np.c_[i, j, k].astype(np.float64)
        hi = lo + 1
    m = grid.world_to_grid
    origin = m[:3, :3] @ np.asarray(eye) + m[:3, 3]
    d = directions @ m[:3, :3].T
    d = np.where(np.abs(d) < 1e-20, 1e-20, d)
    return _slab_sums(origin, np.ascontiguousarray(d), np.ascontiguousarray(lo, dtype=np.float64),
                      np.ascontiguousarray(hi, dtype=np.float64))


@numba.njit(cache=True)
def _slab_sums(origin, dirs, lo, hi):  # pragma: no cover - numba
    out = np.zeros(len(dirs))
    for n in range(len(dirs)):
        total = 0.0
        for b in range(len(lo)):
            enter, leave = 0.0, np.inf
            for a in range(3):
                t0 = (lo[b, a] - origin[a]) / dirs[n, a]
                t1 = (hi[b, a] - origin[a]) / dirs[n, a]
                enter = max(enter, min(t0, t1))
                leave = min(leave, max(t0, t1))
            if leave > enter:
                total += leave - enter
        out[n] = total
    return out


def test_fitted_thickness_is_exact_over_the_fitted_boxes(gl_ctx):
    radius = 0.7
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.apply_translation([0.3, -0.2, 0.1])
    scene = Scene.from_arrays(mesh.vertices, mesh.faces, name="sphere")
    base = Grid.for_bounds(scene.bounds(), axis="y", resolution=100)
    grid = _fitted(scene, base)
    solid = voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    centre = np.array([0.3, -0.2, 0.1])
    camera = Camera(eye=tuple(centre + [1.0, 1.5, 3.0]), look_at=tuple(centre), fov=40, width=33, height=33)
    thick = rf.thickness_map(solid, camera, ctx=gl_ctx)
    d = camera_rays(camera)
    exact_boxes = box_thickness(solid, camera.eye, d).reshape(33, 33)
    voxel = float(base.voxel_size.max())
    print(f"fitted thickness vs the boxes: max {np.abs(thick - exact_boxes).max() / voxel:.2e} voxels")
    assert np.abs(thick - exact_boxes).max() <= 1e-2 * voxel
    # and against the sphere, with the regular test's tolerances (fitted boxes are no larger)
    assert_sphere_chords(thick, camera, centre, radius, voxel)


def test_full_ranges_render_like_the_regular_grid(gl_ctx, creature):
    # a fitted grid whose columns all span [0, D] is the regular grid: the FITTED shader path
    # (traversal, density groups, clear samples) gives the regular render
    scene = Scene.from_arrays(creature.vertices, creature.faces)
    grid = Grid.for_bounds(scene.bounds(), resolution=64)
    solid = voxelize(scene, grid, mode="solid", ctx=gl_ctx)
    full = np.stack([np.zeros((grid.height, grid.width)), np.full((grid.height, grid.width), grid.depth)])
    same = type(solid)(solid.words, grid.fitted(full.astype(np.float32)), "solid", dict(solid.meta))
    camera = rf.default_camera(scene.bounds(), 48, 36)
    for layers in (0, rf.DEFAULT_LAYERS):
        a = rf.render_refraction(scene, solid, camera, thickness=True, layers=layers, ctx=gl_ctx)
        b = rf.render_refraction(scene, same, camera, thickness=True, layers=layers, ctx=gl_ctx)
        assert np.array_equal(a.mask, b.mask)
        assert np.allclose(a.thickness, b.thickness, atol=1e-5)
        # the density sums run in another order (float rounding): a refined exit may move a
        # little, and a ray that grazes a checker edge may change colour
        voxel = float(grid.voxel_size.max())
        assert np.abs(a.exit_points[a.mask] - b.exit_points[a.mask]).max() <= 0.05 * voxel
        apart = np.abs(a.image - b.image).max(axis=-1)
        assert (apart > 2e-3).sum() <= 0.01 * a.mask.sum()
        assert (a.exits != b.exits).sum() <= 0.01 * a.mask.sum()


def test_fitted_refraction_matches_exact_tracing_and_the_regular_render(gl_ctx, creature, tmp_path):
    """The stated tolerances of test_exit_points_and_colours_match_exact_tracing, on a fitted grid
    over the same base grid; and the fitted render against the regular one."""
    scene = Scene.from_arrays(creature.vertices, creature.faces, name="creature")
    base = Grid.for_bounds(scene.bounds(), axis="z", resolution=96)
    camera = rf.default_camera(scene.bounds(), 96, 72)
    backdrop = rf.Backdrop.behind(camera, scene.bounds(), image=smooth_background())
    sigma = (0.8, 0.3, 0.1)
    want, mask, exits, path, n_exits = trace_exact(creature, camera, backdrop, 1.5, sigma)
    voxel = float(base.voxel_size.max())
    renders, exit_errors = {}, {}
    for kind, grid in (("regular", base), ("fitted", _fitted(scene, base))):
        solid = voxelize(scene, grid, mode="solid", backend="gl", ctx=gl_ctx)
        got = rf.render_refraction(scene, solid, camera, ior=1.5, absorb=sigma, backdrop=backdrop, ctx=gl_ctx)
        both = mask & got.mask
        assert (mask != got.mask).sum() <= 0.01 * mask.sum()
        err = np.linalg.norm(got.exit_points - exits, axis=-1)[both] / voxel
        colour_err = np.abs(got.image - want).max(axis=-1)
        single = both & (got.exits == 1) & (n_exits == 1)
        within, single_ok = float((err <= 2.0).mean()), float((colour_err[single] <= 0.06).mean())
        all_ok, median = float((colour_err[both] <= 0.06).mean()), float(np.median(colour_err[both]))
        print(f"{kind}: exits within 2 voxels {within:.1%} (median {np.median(err):.3f} voxels), "
              f"single-exit colours {single_ok:.1%}, all {all_ok:.1%}, median {median:.4f}")
        if kind == "fitted" and (within < 0.95 or single_ok < 0.95 or all_ok < 0.80 or median > 0.01):
            _write_difference(tmp_path / "fitted_difference.png", got.image, want)
        assert within >= 0.95 and single_ok >= 0.95, f"{kind}; see {tmp_path}"
        assert all_ok >= 0.80 and median <= 0.01, f"{kind}; see {tmp_path}"
        assert np.median(np.abs(got.path_length[single] - path[single])) < voxel
        rough = rf.render_refraction(scene, solid, camera, ior=1.5, absorb=sigma, backdrop=backdrop,
                                     layers=0, ctx=gl_ctx)
        assert np.allclose(rough.exit_points[both], got.exit_points[both], atol=1e-5)
        rough_err = np.abs(rough.image - want).max(axis=-1)
        print(f"{kind}: voxel normals only, single-exit median {np.median(rough_err[single & (rough.exits == 1)]):.4f}")
        assert np.median(rough_err[single & (rough.exits == 1)]) < 0.05
        renders[kind], exit_errors[kind] = got, float(np.median(err))
    # finer depth: the fitted exits are no worse than the regular ones
    assert exit_errors["fitted"] <= exit_errors["regular"]
    a, b = renders["regular"], renders["fitted"]
    both = a.mask & b.mask
    apart = np.abs(a.image - b.image).max(axis=-1)[both]
    print(f"fitted vs regular render: median {np.median(apart):.5f}, {float((apart <= 0.06).mean()):.1%} within 0.06")
    assert np.median(apart) <= 0.01 and (apart <= 0.06).mean() >= 0.80


def test_cli_refract_a_fitted_slicemap(gl_ctx, invoke, sample_scenes, tmp_path):
    import json

    from slicemap_cli import formats

    solid_path = tmp_path / "fitted.exr"
    made = invoke("-q", "voxelize", sample_scenes / "creature.obj", "--grid", "fitted", "--mode", "solid",
                  "-r", 64, "-o", solid_path)
    assert made.exit_code == 0, made.output
    assert formats.read(solid_path).grid.is_fitted
    for args in (["--slicemap", solid_path], ["--grid", "fitted", "-r", 64]):
        out, thick = tmp_path / "r.png", tmp_path / "t.exr"
        result = invoke("refract", sample_scenes / "creature.obj", *args, "-o", out, "--size", 32, 24,
                        "--thickness", thick, "--json")
        assert result.exit_code == 0, result.output
        report = json.loads(result.stdout)
        assert report["grid"]["fitted"]["mean_depth_gain"] > 1 and report["object_pixels"] > 50
        assert Image.open(out).size == (32, 24) and read_thickness_exr(thick).max() > 0


def speckle_fraction(image: np.ndarray, mask: np.ndarray, jump: float = 0.15) -> float:
    """Fraction of the object's inner pixels (one pixel in from its outline) whose colour differs
    from the median of their 3 x 3 neighbourhood (per channel) by more than ``jump`` in any
    channel: isolated specks count, straight edges between two colours do not."""
    h, w = mask.shape
    pad = np.pad(np.clip(image, 0, 1), ((1, 1), (1, 1), (0, 0)), mode="edge")
    stack = np.stack([pad[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])
    median = np.median(stack, axis=0)
    padded = np.pad(mask, 1)
    inner = np.all(np.stack([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)]), axis=0)
    return float((np.abs(np.clip(image, 0, 1) - median).max(axis=-1)[inner] > jump).mean())


@pytest.mark.slow
def test_refined_supersampling_removes_the_speckle(gl_ctx, creature):
    """The default 4 samples with refinement: the pixels whose samples disagree take 16 rays on
    the 4 x 4 grid of ``samples=16`` (the same ray positions: refined pixels match that render,
    the others the plain 4-sample one), and the speckle of the chaotic internal reflections
    drops below what 4 plain samples leave (measured: 0.224 plain, 0.158 refined, 0.136 at 16
    samples)."""
    scene = Scene.from_arrays(creature.vertices, creature.faces)
    solid = voxelize(scene, Grid.for_bounds(scene.bounds(), axis="z", resolution=128), mode="solid", ctx=gl_ctx)
    camera = rf.default_camera(scene.bounds(), 160, 120)
    kwargs = dict(absorb=(0.6, 0.25, 0.08), ctx=gl_ctx)
    plain = rf.render_refraction(scene, solid, camera, samples=4, refine=False, **kwargs)
    refined = rf.render_refraction(scene, solid, camera, samples=4, **kwargs)
    sixteen = rf.render_refraction(scene, solid, camera, samples=16, refine=False, **kwargs)
    assert np.array_equal(plain.mask, refined.mask)
    changed = np.abs(refined.image - plain.image).max(axis=-1) > 0
    # refined: the disagreeing pixels and their neighbours (render._grown); at 160 x 120 the rim
    # band is most of the object, so up to 90% of it (34% before the growth; far less at 960 x 720)
    assert 0.05 * refined.mask.sum() < changed.sum() < 0.9 * refined.mask.sum()
    # refined pixels: the rays of samples=16 (the jittered G-buffer rasterizes a little
    # differently, which moves a few chaotic paths)
    apart = np.abs(refined.image - sixteen.image).max(axis=-1)
    assert np.median(apart[changed]) < 1e-3 and (apart[changed] <= 0.06).mean() >= 0.6
    speckle = {name: speckle_fraction(r.image, r.mask) for name, r in
               (("plain", plain), ("refined", refined), ("sixteen", sixteen))}
    print("speckle", speckle)
    assert speckle["plain"] > 0.19, speckle      # what the plain 4 samples leave
    assert speckle["refined"] <= 0.18, speckle
    assert speckle["sixteen"] <= speckle["refined"] + 0.01, speckle
