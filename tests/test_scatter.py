"""slicemap scatter: the optical depths it marches and counts, against exact ray casting.

The oracles share no code with the library: a closed-form sphere, and the tests' brute-force ray
caster (``raycast.cast``) against the mesh. ``--maps`` gives, per pixel whose view ray enters
the object, the exit point q of the voxel march, ``d_cam`` (inside length of the view ray from
the exact entry to q) and ``d_light`` (inside length of the light ray reaching q, from the
solid slicemap seen from the light). The EXR is read with OpenEXR; the camera and light come
from its header, the light grid from the saved light slicemap's header (docs/FORMAT.md).

The bounds, with h the voxel edge of the grid concerned:

* ``d_light`` (popcount of q's light column): exactly the inside length along the column's
  centre line, up to h/2 at each crossing of that line before q (voxels are set where their
  centres are inside) and h/2 for q's own voxel. So, per point, |d_light - L(q')| <=
  h (crossings(q') + 1) / 2, q' = q moved to its column's centre line at the same depth and L
  the exact inside length from q' towards the light. Against L(q) itself the difference also
  holds the surface's depth change across half a column.
* ``d_cam`` (march from the exact entry): the first crossing is exact; every later one lies in
  the band of half a voxel diagonal about the surface, so at most (sqrt(3)/2) h / |cos| away
  along the ray (|cos| the ray's angle to the surface normal). Checked on rays whose crossings
  all have |cos| >= COS_MIN.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from raycast import cast

OpenEXR = pytest.importorskip("OpenEXR")

COS_MIN = 0.3
SIZE = ("96", "72")
LIGHT = (-0.4, -1.0, -0.3)


def read_exr(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    with OpenEXR.File(str(path)) as exr:
        header = dict(exr.header())
        channels = {name: np.array(ch.pixels) for name, ch in exr.channels().items()}
    return channels, header


def pixel_rays(camera: dict) -> np.ndarray:
    """(H, W, 3) unit directions through pixel centres, row 0 at the top (the documented camera)."""
    eye, target, up = (np.array(camera[k], dtype=np.float64) for k in ("eye", "look_at", "up"))
    w, h = camera["width"], camera["height"]
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    t = math.tan(math.radians(camera["fov"]) / 2)
    sx = (2 * (np.arange(w) + 0.5) / w - 1) * t * w / h
    sy = (1 - 2 * (np.arange(h) + 0.5) / h) * t
    d = f + sx[None, :, None] * r + sy[:, None, None] * u
    return d / np.linalg.norm(d, axis=2, keepdims=True)


def inside_length(hits: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Inside length from each ray's origin on, from its sorted hit distances (N, K) (inf
    padded): inside at the origin when the count is odd."""
    total = np.zeros(len(hits))
    for n, (t, c) in enumerate(zip(hits, counts)):
        t = t[:c]
        if c % 2:
            t = np.r_[0.0, t]
        total[n] = float(np.sum(t[1::2] - t[0::2]))
    return total


def sphere_hits(origins: np.ndarray, dirs: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (N, 2), counts, |cos| (N, 2)) of rays against the sphere at the origin, t > 0."""
    b = np.sum(origins * dirs, axis=1)
    c = np.sum(origins * origins, axis=1) - radius * radius
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0))
    t = np.stack([-b - root, -b + root], axis=1)
    t = np.where((disc[:, None] > 0) & (t > 1e-9), t, np.inf)
    t.sort(axis=1)
    points = origins[:, None, :] + t[..., None] * dirs[:, None, :]
    finite = np.where(np.isfinite(points), points, 0.0)  # misses: replaced by 1.0 below
    cos = np.abs(np.sum(finite * dirs[:, None, :], axis=2)) / radius
    return t, np.isfinite(t).sum(axis=1), np.where(np.isfinite(t), cos, 1.0)


class MeshOracle:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.tris = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        n = np.cross(self.tris[:, 1] - self.tris[:, 0], self.tris[:, 2] - self.tris[:, 0])
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def hits(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t, f, counts = cast(self.tris, origins, dirs, 1e-9, max_hits=64)
        cos = np.where(f >= 0, np.abs(np.sum(self.normals[np.maximum(f, 0)] * dirs[:, None, :], axis=2)), 1.0)
        return t, counts, cos


def light_grid_of(path: Path) -> tuple[np.ndarray, int, int]:
    """(grid_to_world (4, 4), W, H) from a slicemap EXR's header (docs/FORMAT.md)."""
    _, header = read_exr(path)
    matrix = np.array(header["slicemapGridToWorld"], dtype=np.float64).reshape(4, 4)
    return matrix, int(header["slicemapWidth"]), int(header["slicemapHeight"])


def render_maps(invoke, tmp_path: Path, scene: Path, resolution: int, extra: tuple[str, ...] = (),
                light: tuple[str, ...] = ("--light-dir", *map(str, LIGHT))):
    """Run the command; (maps channels, their metadata, the light grid, the object grid's voxel
    edge, the light grid's slice length)."""
    maps, light_path, solid = tmp_path / "maps.exr", tmp_path / "light.exr", tmp_path / "solid.exr"
    result = invoke("scatter", str(scene), "-o", str(tmp_path / "s.png"), "--maps", str(maps), "-r", str(resolution),
                    "--light-resolution", str(resolution), "--size", *SIZE, "--no-floor",
                    *light, "--save-light-slicemap", str(light_path),
                    "--save-slicemap", str(solid), *extra)
    assert result.exit_code == 0, result.output
    channels, header = read_exr(maps)
    meta = json.loads(header["slicemapScatter"])
    grid = light_grid_of(light_path)
    object_matrix = light_grid_of(solid)[0]
    voxel = float(np.max(np.linalg.norm(object_matrix[:3, :3], axis=0)))
    return channels, meta, grid, voxel, float(np.linalg.norm(grid[0][:3, 2]))


def centre_lines(points: np.ndarray, grid: tuple[np.ndarray, int, int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``points`` moved to the centre lines of the 4 light columns nearest them, same depth
    (grid coordinate w; a spot's grid is projective: homogeneous, divided), each with its
    bilinear weight (the weights of a point sum to 1)."""
    matrix = grid[0]
    uvw = np.c_[points, np.ones(len(points))] @ np.linalg.inv(matrix).T
    uvw = uvw / uvw[:, 3:4]
    s = uvw[:, :2] - 0.5
    base = np.floor(s)
    f = s - base
    out = []
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
        moved = uvw.copy()
        moved[:, :2] = base + [du, dv] + 0.5
        weight = (f[:, 0] if du else 1 - f[:, 0]) * (f[:, 1] if dv else 1 - f[:, 1])
        world = moved @ matrix.T
        out.append((world[:, :3] / world[:, 3:4], weight))
    return out


def interval_error(estimate: np.ndarray, exact: np.ndarray, span: list) -> np.ndarray:
    """|estimate - exact|, or its distance to the interval ``span[0]`` = (lo, hi) when the oracle
    brackets the exact length instead."""
    if not span:
        return np.abs(estimate - exact)
    lo, hi = span[0]
    return np.maximum(np.maximum(lo - estimate, estimate - hi), 0.0)


def check(channels, meta, grid, hits_of, voxel: float, light_voxel: float, rng_seed: int = 0,
          max_bad_fraction: float = 0.0) -> dict[str, float]:
    """Compare d_cam and d_light with the oracle on sampled object pixels; returns the measured
    errors in voxels."""
    d_cam, d_light = channels["d_cam"], channels["d_light"]
    exit_points = np.stack([channels["exit.x"], channels["exit.y"], channels["exit.z"]], axis=-1)
    on = np.isfinite(d_cam) & (d_cam > 0)
    assert on.sum() > 300, "too few object pixels"
    rows, cols = np.nonzero(on)
    pick = np.random.default_rng(rng_seed).choice(len(rows), size=min(400, len(rows)), replace=False)
    rows, cols = rows[pick], cols[pick]
    rays = pixel_rays(meta["camera"])[rows, cols]
    eye = np.broadcast_to(np.array(meta["camera"]["eye"], dtype=np.float64), rays.shape)
    t, counts, cos, *span = hits_of(np.ascontiguousarray(eye), np.ascontiguousarray(rays))
    true_cam = inside_length(t, counts)
    steep = np.all(cos >= COS_MIN, axis=1)
    cam_bound = (math.sqrt(3) / 2) * voxel * np.sum(np.where(np.isfinite(t), 1 / np.maximum(cos, COS_MIN), 0),
                                                    axis=1)
    cam_error = interval_error(d_cam[rows, cols], true_cam, span)
    assert steep.sum() > 100
    bad_cam = (cam_error > cam_bound + 1e-4)[steep]

    to_light = -np.array(meta["light"]["direction"], dtype=np.float64)
    q = exit_points[rows, cols].astype(np.float64)
    dirs = np.ascontiguousarray(np.broadcast_to(to_light, q.shape))
    # d_light is interpolated bilinearly between the 4 nearest columns' counts at q's depth: the
    # exact lengths along those centre lines, weighted alike, and their bounds weighted alike.
    exact_c, lo_c, hi_c, light_bound = (np.zeros(len(q)) for _ in range(4))
    for qc, weight in centre_lines(q, grid):
        t_c, counts_c, _, *span_c = hits_of(np.ascontiguousarray(qc), dirs)
        exact_c += weight * inside_length(t_c, counts_c)
        if span_c:
            lo_c += weight * span_c[0][0]
            hi_c += weight * span_c[0][1]
        light_bound += weight * 0.5 * light_voxel * (counts_c + 1)
    light_bound += 1e-4
    span_c = [(lo_c, hi_c)] if span_c else []
    t_q, counts_q, _, *span_q = hits_of(np.ascontiguousarray(q), dirs)
    light_error_c = interval_error(d_light[rows, cols], exact_c, span_c)
    bad_light = light_error_c > light_bound
    light_error_q = interval_error(d_light[rows, cols], inside_length(t_q, counts_q), span_q)
    assert bad_light.mean() <= max_bad_fraction, (bad_light.mean(), light_error_c[bad_light][:10] / light_voxel)
    assert bad_cam.mean() <= max_bad_fraction, (bad_cam.mean(), cam_error[steep][bad_cam][:10] / voxel)
    return {"cam_median": float(np.median(cam_error[steep]) / voxel),
            "cam_p99": float(np.percentile(cam_error[steep], 99) / voxel),
            "light_centre_max": float(light_error_c.max() / light_voxel),
            "light_median": float(np.median(light_error_q) / light_voxel),
            "light_p95": float(np.percentile(light_error_q, 95) / light_voxel),
            "over_bound": (float(bad_cam.mean()), float(bad_light.mean()))}


def write_sphere(path: Path, radius: float) -> float:
    """Write an icosphere of ``radius``; returns the radius of the sphere inscribed in it (its
    faces' least distance from the centre): the mesh lies between the two spheres."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.export(path)
    tris = mesh.vertices[mesh.faces]
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return float(np.min(np.abs(np.sum(n / np.linalg.norm(n, axis=1, keepdims=True) * tris[:, 0], axis=1))))


def between_spheres(inner: float, outer: float):
    """An oracle for a mesh that lies between two concentric spheres: hit distances and |cos|
    of the outer sphere, and the inside lengths of both (the mesh's lies between them)."""
    def hits(origins: np.ndarray, dirs: np.ndarray):
        t, counts, cos = sphere_hits(origins, dirs, outer)
        t_in, counts_in, _ = sphere_hits(origins, dirs, inner)
        return t, counts, cos, (inside_length(t_in, counts_in), inside_length(t, counts))
    return hits


@pytest.mark.parametrize("resolution", [128, pytest.param(256, marks=pytest.mark.slow)])
def test_sphere_depths_match_the_closed_form(invoke, tmp_path: Path, resolution: int) -> None:
    radius = 1.0
    scene = tmp_path / "sphere.obj"
    inner = write_sphere(scene, radius)
    channels, meta, grid, voxel, light_voxel = render_maps(invoke, tmp_path, scene, resolution)
    errors = check(channels, meta, grid, between_spheres(inner, radius), voxel, light_voxel)
    print("sphere", resolution, errors)
    # measured (voxels): see docs/scatter.md; the median shows the estimate is not biased
    assert errors["cam_median"] < 0.5 and errors["light_median"] < 0.5, errors


def mesh_oracle(path: Path) -> MeshOracle:
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    return MeshOracle(mesh.vertices, mesh.faces)


#: Sampled rays whose estimate may exceed the bound on a detailed mesh: where the mesh has parts
#: thinner than a voxel (ears, nostrils, the tail), voxels are missing or extra and the
#: per-crossing bound does not apply. Measured: see docs/scatter.md.
MESH_BAD_FRACTION = 0.03


@pytest.mark.parametrize("resolution", [128, pytest.param(256, marks=pytest.mark.slow)])
def test_creature_depths_match_ray_casting(invoke, tmp_path: Path, sample_scenes: Path, resolution: int) -> None:
    scene = sample_scenes / "creature.obj"
    channels, meta, grid, voxel, light_voxel = render_maps(invoke, tmp_path, scene, resolution)
    errors = check(channels, meta, grid, mesh_oracle(scene).hits, voxel, light_voxel,
                   max_bad_fraction=MESH_BAD_FRACTION)
    print("creature", resolution, errors)
    assert errors["cam_median"] < 0.5 and errors["light_median"] < 0.5, errors


@pytest.mark.slow
@pytest.mark.parametrize("resolution", [128, 256])
def test_igea_depths_match_ray_casting(invoke, tmp_path: Path, shared_scenes: Path, resolution: int) -> None:
    scene = shared_scenes / "classic" / "igea_tris.ply"
    channels, meta, grid, voxel, light_voxel = render_maps(invoke, tmp_path, scene, resolution)
    errors = check(channels, meta, grid, mesh_oracle(scene).hits, voxel, light_voxel,
                   max_bad_fraction=MESH_BAD_FRACTION)
    print("igea", resolution, errors)
    assert errors["cam_median"] < 0.5 and errors["light_median"] < 0.5, errors


def test_slicemaps_from_files_give_the_same_picture(invoke, tmp_path: Path, sample_scenes: Path) -> None:
    scene = sample_scenes / "creature.obj"
    first = tmp_path / "a.png"
    common = ("--size", "80", "60", "-r", "48", "--medium", "jade")
    result = invoke("scatter", str(scene), "-o", str(first), "--light-resolution", "48", "--save-slicemap",
                    str(tmp_path / "solid.exr"), "--save-light-slicemap", str(tmp_path / "light.exr"), *common)
    assert result.exit_code == 0, result.output
    again = tmp_path / "b.png"
    result = invoke("scatter", str(scene), "-o", str(again), "--slicemap", str(tmp_path / "solid.exr"),
                    "--light-slicemap", str(tmp_path / "light.exr"), *common)
    assert result.exit_code == 0, result.output
    assert first.read_bytes() == again.read_bytes()


@pytest.mark.parametrize("args, code, phrase", [
    (("--sigma-s", "-1", "1", "1"), 2, "finite numbers >= 0"),
    (("--sigma-a", "1", "nan", "1"), 2, "finite numbers >= 0"),
    (("--g", "1"), 2, "between -0.99 and 0.99"),
    (("--intensity", "-2"), 2, ">= 0"),
    (("--maps", "m.png"), 2, "OpenEXR"),
    (("--light-slicemap", "x.exr", "--light-dir", "0", "-1", "0"), 2, "cannot be combined"),
    (("--light-target", "0", "0", "0"), 2, "need --light-pos"),
    (("--object", "nothing*"), 1, "no object matches"),
])
def test_bad_options_are_one_line(invoke, tmp_path: Path, sample_scenes: Path, args, code, phrase) -> None:
    result = invoke("scatter", str(sample_scenes / "creature.obj"), "-o", str(tmp_path / "x.png"), *args)
    assert result.exit_code == code, result.output
    assert phrase in result.stderr and "Traceback" not in result.output


def test_open_meshes_and_wrong_slicemaps_are_refused(invoke, tmp_path: Path, sample_scenes: Path) -> None:
    result = invoke("scatter", str(sample_scenes / "tree.glb"), "-o", str(tmp_path / "t.png"))
    assert result.exit_code == 1 and "not closed" in result.stderr, result.output
    assert len(result.stderr.strip().splitlines()) == 1
    surface = tmp_path / "surface.exr"
    assert invoke("voxelize", str(sample_scenes / "creature.obj"), "-r", "32", "-o", str(surface)).exit_code == 0
    for option in ("--slicemap", "--light-slicemap"):
        result = invoke("scatter", str(sample_scenes / "creature.obj"), "-o", str(tmp_path / "c.png"), option,
                        str(surface), "--size", "40", "30")
        assert result.exit_code == 1 and "solid" in result.stderr, result.output
    other = tmp_path / "other.exr"
    box = tmp_path / "box.obj"
    import trimesh

    trimesh.creation.box().export(box)
    assert invoke("voxelize", str(box), "--mode", "solid", "-r", "32", "--view-dir", "0", "-1", "0",
                  "-o", str(other)).exit_code == 0
    result = invoke("scatter", str(sample_scenes / "creature.obj"), "-o", str(tmp_path / "c.png"),
                    "--light-slicemap", str(other), "--size", "40", "30")
    assert result.exit_code == 1 and "box.obj" in result.stderr, result.output


def box_hit(origins: np.ndarray, direction: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether the rays origins + t direction (t > 0) cross the axis-aligned box [lo, hi] (slabs)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - origins) / direction
        b = (hi - origins) / direction
    near = np.max(np.minimum(a, b), axis=1)
    far = np.min(np.maximum(a, b), axis=1)
    return (far >= np.maximum(near, 0.0))


def test_an_opaque_box_shadows_the_inside_of_the_medium(invoke, tmp_path: Path) -> None:
    """A closed sphere lit from above, once alone and once with an opaque box (not scattering:
    ``--object ball``) between it and the light. The oracle (closed-form sphere, slab test) marks
    the pixels whose view ray enters the sphere at points whose light rays all cross the box
    shrunk by a margin (shadowed), and those whose light rays all miss it grown by one (lit),
    checked at the entry and 0.03, 0.1 further in (where jade's light is scattered)."""
    import trimesh

    to_light = -np.array(LIGHT) / np.linalg.norm(LIGHT)
    ball = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    half = np.array([0.45, 0.05, 0.45])
    centre = 2.0 * to_light
    box = trimesh.creation.box(extents=2 * half)
    box.apply_translation(centre)
    alone, both = tmp_path / "ball.obj", tmp_path / "both.obj"
    ball.export(alone)
    scene = trimesh.Scene()
    scene.add_geometry(ball, geom_name="ball")
    scene.add_geometry(box, geom_name="box")
    scene.export(both)
    common = ("--no-floor", "--light-dir", *map(str, LIGHT), "--eye", "0", "0.6", "4.5", "--look-at", "0", "0.3", "0",
              "--size", *SIZE, "-r", "64", "--light-resolution", "64", "--ambient", "0", "--medium", "jade")
    radiance = []
    for name, path, extra in (("a", alone, ()), ("b", both, ("--object", "ball*"))):
        result = invoke("scatter", str(path), "-o", str(tmp_path / f"{name}.png"), "--maps",
                        str(tmp_path / f"{name}.exr"), *common, *extra)
        assert result.exit_code == 0, result.output
        from PIL import Image

        radiance.append((np.asarray(Image.open(tmp_path / f"{name}.png"), dtype=np.float64) / 255) ** 2.2)
    channels, header = read_exr(tmp_path / "b.exr")
    on = np.isfinite(channels["d_cam"]) & np.isfinite(read_exr(tmp_path / "a.exr")[0]["d_cam"])
    meta = json.loads(header["slicemapScatter"])
    rays = pixel_rays(meta["camera"])[on]
    eye = np.broadcast_to(np.array(meta["camera"]["eye"], dtype=np.float64), rays.shape)
    t, counts, _ = sphere_hits(np.ascontiguousarray(eye), np.ascontiguousarray(rays), 1.0)
    entered = counts == 2
    margin = 0.1
    blocked, missed = np.ones(len(rays), bool), np.ones(len(rays), bool)
    for depth in (0.0, 0.03, 0.1):
        x = eye + (np.where(entered, t[:, 0], 0.0) + depth)[:, None] * rays
        blocked &= box_hit(x, to_light, centre - half + margin, centre + half - margin)
        missed &= ~box_hit(x, to_light, centre - half - margin, centre + half + margin)
    shadowed, lit = entered & blocked, entered & missed
    assert shadowed.sum() > 20 and lit.sum() > 200, (shadowed.sum(), lit.sum())
    alone_rgb, with_box = radiance[0][on].sum(axis=1), radiance[1][on].sum(axis=1)
    drop = with_box[shadowed].sum() / alone_rgb[shadowed].sum()
    kept = with_box[lit].sum() / alone_rgb[lit].sum()
    print("shadowed", int(shadowed.sum()), "drop", drop, "lit", int(lit.sum()), "kept", kept)
    # measured (64^3, 96x72): 55 shadowed pixels keep 0.1% of their light (jade scatters within
    # ~3 cm of the entry), 1263 lit ones all of it (ratio 1.000); without the box's layers in the
    # march the shadowed ones kept 100%
    assert drop < 0.15, drop
    assert abs(kept - 1.0) < 0.02, kept


def high_frequency(image: np.ndarray, on: np.ndarray) -> float:
    """RMS of the 5-point Laplacian of the linear luminance over ``on`` pixels at least 3 pixels
    inside it (no silhouette), over their mean luminance."""
    y = ((image / 255.0) ** 2.2) @ np.array([0.2126, 0.7152, 0.0722])
    inner = on.copy()
    for _ in range(3):
        inner[1:-1, 1:-1] &= inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
        inner[[0, -1], :] = False
        inner[:, [0, -1]] = False
    lap = 4 * y[1:-1, 1:-1] - y[:-2, 1:-1] - y[2:, 1:-1] - y[1:-1, :-2] - y[1:-1, 2:]
    keep = inner[1:-1, 1:-1]
    return float(np.sqrt(np.mean(lap[keep] ** 2)) / np.mean(y[1:-1, 1:-1][keep]))


def test_d_light_has_no_column_pattern(invoke, tmp_path: Path) -> None:
    """A sphere of jade lit from above at 128^3: d_light interpolated between the light columns
    leaves no fine pattern of the columns in the picture. Measured (RMS Laplacian / mean, linear
    luminance, 240x180): 0.29 with the nearest column's count, 0.105 interpolated."""
    from PIL import Image

    scene = tmp_path / "sphere.obj"
    write_sphere(scene, 1.0)
    result = invoke("scatter", str(scene), "-o", str(tmp_path / "s.png"), "--maps", str(tmp_path / "m.exr"),
                    "-r", "128", "--light-resolution", "128", "--size", "240", "180", "--medium", "jade",
                    "--light-dir", *map(str, LIGHT))
    assert result.exit_code == 0, result.output
    on = np.isfinite(read_exr(tmp_path / "m.exr")[0]["d_cam"])
    energy = high_frequency(np.asarray(Image.open(tmp_path / "s.png"), dtype=np.float64), on)
    print("high frequency", energy)
    assert energy < 0.17, energy  # between the two


def test_spot_light_depths_match_the_closed_form(invoke, tmp_path: Path) -> None:
    """d_light from a spot's perspective light grid (eye-linear slices), against the exact inside
    length along the spot's rays (closed-form sphere): the ray from the light through each of the
    4 nearest columns' centres at the exit point's depth, weighted as the interpolation weights
    them, within h_c (crossings + 1) / 2 where h_c is the slice's length along that ray (the
    slice along the axis over the cosine to it)."""
    radius, position, target = 1.0, np.array([1.5, 3.0, 1.0]), np.zeros(3)
    scene = tmp_path / "sphere.obj"
    inner = write_sphere(scene, radius)
    light = ("--light-pos", *map(str, position), "--light-target", "0", "0", "0", "--light-fov", "50")
    channels, meta, grid, _, _ = render_maps(invoke, tmp_path, scene, 128, light=light)
    assert meta["light"]["kind"] == "spot"
    axis = (target - position) / np.linalg.norm(target - position)
    d_light = channels["d_light"]
    q_all = np.stack([channels["exit.x"], channels["exit.y"], channels["exit.z"]], axis=-1)
    on = np.isfinite(d_light) & (channels["d_cam"] > 0)
    rows, cols = np.nonzero(on)
    pick = np.random.default_rng(1).choice(len(rows), size=min(400, len(rows)), replace=False)
    q = q_all[rows[pick], cols[pick]].astype(np.float64)
    hits = between_spheres(inner, radius)
    _, header = read_exr(tmp_path / "light.exr")
    slice_axis = slice_along_axis(grid, int(header["slicemapSlices"]), axis)
    exact, lo, hi, bound = (np.zeros(len(q)) for _ in range(4))
    for qc, weight in centre_lines(q, grid):
        to_light = position - qc
        distance = np.linalg.norm(to_light, axis=1)
        dirs = to_light / distance[:, None]
        t, counts, _, (lo_c, hi_c) = hits(np.ascontiguousarray(qc), np.ascontiguousarray(dirs))
        exact += weight * inside_length(t, counts)
        lo += weight * lo_c
        hi += weight * hi_c
        along = slice_axis / np.abs(dirs @ axis)
        bound += weight * 0.5 * along * (counts + 1)
    error = interval_error(d_light[rows[pick], cols[pick]], exact, [(lo, hi)])
    over = error > bound + 1e-4
    t_q, counts_q, _, (lo_q, hi_q) = hits(np.ascontiguousarray(q), np.ascontiguousarray(
        (position - q) / np.linalg.norm(position - q, axis=1, keepdims=True)))
    at_point = interval_error(d_light[rows[pick], cols[pick]], inside_length(t_q, counts_q), [(lo_q, hi_q)])
    print("spot: centre lines max", float(np.max(error / slice_axis)), "at the point median / p95",
          float(np.median(at_point) / slice_axis), float(np.percentile(at_point, 95) / slice_axis),
          "over", float(over.mean()))
    assert not over.any(), (error[over][:10] / slice_axis, bound[over][:10] / slice_axis)
    assert np.median(at_point) / slice_axis < 0.5


def slice_along_axis(grid: tuple[np.ndarray, int, int], slices: int, axis: np.ndarray) -> float:
    """World length along the spot's axis of one eye-linear slice: the centre column's ends
    (w = 0 and w = D, the near and far planes, through the homogeneous grid-to-world matrix)
    along the axis, over the slice count."""
    matrix, width, height = grid
    ends = np.array([[width / 2, height / 2, 0.0, 1.0], [width / 2, height / 2, float(slices), 1.0]]) @ matrix.T
    ends = ends[:, :3] / ends[:, 3:4]
    return float((ends[1] - ends[0]) @ axis) / slices
