"""slicemap scatter: one 800x600 frame of igea at 256^3 on GL, against the same pixels from an
exact ray-marched reference (trimesh's ray caster with rtree against the mesh).

    .venv-bench/bin/python bench/scatter.py [--quick] [--json out.json]

Both sides get the same object, light (-0.4, -1, -0.3), camera, medium (jade, intensity 4,
ambient 0.15) and no floor. slicemap: ``render_scatter`` from the two solid slicemaps
(voxelized once, not timed per frame), median of 3 frames. Reference: per pixel, the exact
inside intervals of the view ray (all hits), SAMPLES midpoints along them, and at each the exact
inside length towards the light (all hits again); the same sum as the shader's. It runs on a
random subset of the object's pixels; its time per frame is that subset's time scaled to every
object pixel (said so in the output). The picture error is over that subset, in 8-bit levels.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SCENES = next((p / "shared" / "scenes" for p in REPO.parents if (p / "shared" / "scenes").is_dir()),
              REPO.parent / "shared" / "scenes")
IGEA = SCENES / "classic" / "igea_tris.ply"
LIGHT = (-0.4, -1.0, -0.3)


def inside_intervals(t: np.ndarray) -> list[tuple[float, float]]:
    t = np.sort(t)
    return [(float(t[k]), float(t[k + 1])) for k in range(0, len(t) - 1, 2)]


def all_hits(intersector, origins: np.ndarray, dirs: np.ndarray, chunk: int = 64) -> list[np.ndarray]:
    """Sorted distances of every hit of each ray, in chunks (trimesh's broad phase pairs every
    ray with every box it crosses: memory grows with rays x triangles)."""
    out: list[list[float]] = [[] for _ in range(len(origins))]
    for first in range(0, len(origins), chunk):
        o, d = origins[first:first + chunk], dirs[first:first + chunk]
        locations, index_ray, _ = intersector.intersects_location(o, d, multiple_hits=True)
        dist = np.einsum("ij,ij->i", locations - o[index_ray], d[index_ray])
        for r, t in zip(index_ray, dist):
            if t > 1e-7:
                out[first + r].append(float(t))
    return [np.sort(np.array(v)) for v in out]


def reference(mesh, camera, light_dir, medium, background, pixels, samples: int):
    """Linear colour (N, 3) of the exact single-scattering sum at ``pixels`` (N, 2) (x, y)."""
    import trimesh

    intersector = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    right, up, forward = camera.frame()
    w, h = camera.width, camera.height
    t = math.tan(math.radians(camera.fov) / 2)
    sx = (2 * (pixels[:, 0] + 0.5) / w - 1) * t * w / h
    sy = (1 - 2 * (pixels[:, 1] + 0.5) / h) * t
    dirs = forward + sx[:, None] * right + sy[:, None] * up
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    eye = np.broadcast_to(camera.eye, dirs.shape).copy()
    hits = all_hits(intersector, eye, dirs)
    sigma_s, sigma_t = np.array(medium.sigma_s), np.array(medium.sigma_t)
    g = medium.g
    points, owner, ds_all, dcam_all = [], [], [], []
    total_cam = np.zeros(len(pixels))
    for n, ts in enumerate(hits):
        walked = 0.0
        for a, b in inside_intervals(ts):
            ds = (b - a) / samples
            for k in range(samples):
                points.append(eye[n] + dirs[n] * (a + (k + 0.5) * ds))
                owner.append(n)
                ds_all.append(ds)
                dcam_all.append(walked + k * ds)
            walked += b - a
        total_cam[n] = walked
    points = np.array(points)
    owner = np.array(owner)
    to_light = -np.asarray(light_dir) / np.linalg.norm(light_dir)
    light_hits = all_hits(intersector, points, np.broadcast_to(to_light, points.shape).copy())
    d_light = np.array([sum(b - a for a, b in inside_intervals(np.r_[0.0, ts])) if len(ts) % 2 else
                        sum(b - a for a, b in inside_intervals(ts)) for ts in light_hits])
    travel = np.asarray(light_dir) / np.linalg.norm(light_dir)
    cos = -(dirs[owner] @ travel)
    phase = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos) ** 1.5)
    lit = (math.pi * medium.intensity * phase)[:, None] * np.exp(-sigma_t * d_light[:, None]) + medium_ambient
    ds = np.array(ds_all)[:, None]
    weight = (1 - np.exp(-sigma_t * ds)) / sigma_t
    contribution = sigma_s * lit * np.exp(-sigma_t * np.array(dcam_all)[:, None]) * weight
    colour = np.zeros((len(pixels), 3))
    np.add.at(colour, owner, contribution)
    colour += np.exp(-sigma_t * total_cam[:, None]) * background
    return colour, total_cam


medium_ambient = 0.15


def measure(quick: bool = False) -> dict:
    import trimesh

    from slicemap_cli import gl
    from slicemap_cli.effects.camera import Camera
    from slicemap_cli.effects.light import Light
    from slicemap_cli.effects.scatter import Medium, render_scatter
    from slicemap_cli.effects.shadow import BACKGROUND, light_grid
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import voxelize

    scene = load_scene(IGEA)
    light = Light(LIGHT)
    medium = Medium.preset("jade", intensity=4.0)
    ctx = gl.create_context()
    try:
        solid = voxelize(scene, Grid.for_bounds(scene.bounds(), axis="z", resolution=256), mode="solid", ctx=ctx)
        light_solid = voxelize(scene, light_grid(scene, light, 256), mode="solid", ctx=ctx)
        camera = Camera.framing(scene.used_vertices(), 800, 600, fov=40.0)
        frames = []
        for _ in range(1 if quick else 3):
            start = time.perf_counter()
            result = render_scatter(scene, solid, light_solid, light, camera, medium, ambient=medium_ambient, ctx=ctx)
            frames.append(time.perf_counter() - start)
        renderer = gl.renderer(ctx)
    finally:
        gl.release_context(ctx)
    ys, xs = np.nonzero(result.mask)
    count = 40 if quick else 150  # the reference costs ~1-2 s a pixel here: a sample, scaled to the frame
    pick = np.random.default_rng(0).choice(len(xs), size=min(count, len(xs)), replace=False)
    pixels = np.c_[xs[pick], ys[pick]]
    mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    samples = 32
    start = time.perf_counter()
    background = np.asarray(BACKGROUND) ** 1.0
    colour, _ = reference(mesh, camera, light.direction, medium, background, pixels.astype(np.float64), samples)
    ref_seconds = time.perf_counter() - start
    ref_8bit = np.round(255 * np.clip(colour, 0, 1) ** (1 / 2.2))
    gl_8bit = result.image[pixels[:, 1], pixels[:, 0]].astype(np.float64)
    error = np.abs(ref_8bit - gl_8bit)
    return {
        "renderer": renderer, "size": [800, 600], "resolution": 256, "object_pixels": int(result.mask.sum()),
        "gl_frame_seconds": statistics.median(frames), "gl_frames": frames,
        "gl_stages": {k: round(v, 4) for k, v in result.timings.stages.items()},
        "reference_pixels": int(len(pixels)), "reference_samples": samples,
        "reference_seconds_subset": ref_seconds,
        "reference_frame_seconds_scaled": ref_seconds * result.mask.sum() / len(pixels),
        "error_8bit_mean": float(error.mean()), "error_8bit_p99": float(np.percentile(error, 99)),
    }


def report(results: dict) -> list[str]:
    ratio = results["reference_frame_seconds_scaled"] / results["gl_frame_seconds"]
    return [
        f"scatter: igea 800x600 at 256^3 on {results['renderer']}",
        f"  slicemap GL frame          {results['gl_frame_seconds']:8.2f} s  (median of {len(results['gl_frames'])})",
        f"  exact ray-marched reference {results['reference_frame_seconds_scaled']:8.1f} s per frame "
        f"(scaled from {results['reference_pixels']} of {results['object_pixels']} pixels, "
        f"{results['reference_samples']} samples per ray)",
        f"  ratio reference / slicemap {ratio:8.1f}x",
        f"  picture difference on those pixels: mean {results['error_8bit_mean']:.2f}, "
        f"p99 {results['error_8bit_p99']:.1f} (8-bit levels)",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    results = measure(args.quick)
    print("\n".join(report(results)))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
