"""Shadow bench (issue 4): the sample tree's light slicemaps at 512 columns and a 1920x1080 shaded
render, per stage, against the same transmittance computed by ray casting on the CPU.

Two CPU references: trimesh's Embree ray module (``embreex``, in the bench venv) casting every
visible pixel's shadow ray with all hits, on the whole image; and a brute-force Moller-Trumbore
caster in numba (every shadow ray against every triangle: the tree has ~7k), on a random sample
of the pixels, scaled to the image. The ratio printed is against Embree when it is installed.

    .venv-bench/bin/python bench/shadow.py [--json] [--sample N]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from slicemap_cli import gl  # noqa: E402
from slicemap_cli.effects import shadow  # noqa: E402
from slicemap_cli.effects.camera import Camera  # noqa: E402
from slicemap_cli.effects.light import Light  # noqa: E402
from slicemap_cli.scene import load_scene  # noqa: E402
from slicemap_cli.timings import Timings  # noqa: E402

TREE = HERE.parent / "sample_scenes" / "tree.glb"


def _caster():
    from numba import njit, prange

    @njit(parallel=True, cache=True)
    def transmittance(origins, direction, tris, alpha, eps):
        out = np.ones(len(origins))
        e1 = tris[:, 1] - tris[:, 0]
        e2 = tris[:, 2] - tris[:, 0]
        for r in prange(len(origins)):
            o = origins[r]
            t_total = 1.0
            for f in range(len(tris)):
                p = np.cross(direction, e2[f])
                det = e1[f] @ p
                if abs(det) < 1e-12:
                    continue
                inv = 1.0 / det
                s = o - tris[f, 0]
                u = (s @ p) * inv
                if u < 0.0 or u > 1.0:
                    continue
                q = np.cross(s, e1[f])
                v = (direction @ q) * inv
                if v < 0.0 or u + v > 1.0:
                    continue
                t = (e2[f] @ q) * inv
                if t > eps:
                    t_total *= 1.0 - alpha[f]
            out[r] = t_total
        return out

    return transmittance


def _embree_transmittance(scene, render, light, alpha):
    """(seconds, T per visible pixel) by trimesh + Embree, every hit of every shadow ray; None
    without embreex."""
    try:
        import trimesh
        from trimesh.ray import ray_pyembree
        ray_pyembree.RayMeshIntersector  # noqa: B018 - raises without embreex
        import embreex  # noqa: F401
    except (ImportError, AttributeError):
        return None
    points = render.position[render.covered]
    normals = render.normal[render.covered].astype(np.float64)
    origins = points + normals * 1e-4
    directions = np.tile(-light.direction, (len(origins), 1))
    start = time.perf_counter()
    mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    caster = ray_pyembree.RayMeshIntersector(mesh)
    faces, rays = caster.intersects_id(origins, directions, multiple_hits=True)
    t = np.ones(len(origins))
    np.multiply.at(t, rays, 1.0 - alpha[faces])
    return time.perf_counter() - start, t


def run(sample: int = 20000, repeats: int = 3) -> dict:
    scene = load_scene(TREE)
    light = Light(np.array([-0.4, -1.0, -0.3]))
    camera = Camera(np.array([-4.5, 4.2, 6.0]), np.array([-0.9, 1.0, -0.6]), fov=45, width=1920, height=1080)
    ctx = gl.create_context()
    out: dict = {"scene": str(TREE.name), "renderer": gl.renderer(ctx), "image": [1920, 1080], "light_resolution": 512}
    try:
        shadow.build_light_maps(scene, light, resolution=512, ctx=ctx)  # warm-up: shaders
        maps_s, render_s, stages = [], [], []
        for _ in range(repeats):
            t = Timings()
            start = time.perf_counter()
            maps = shadow.build_light_maps(scene, light, resolution=512, ctx=ctx, timings=t)
            maps_s.append(time.perf_counter() - start)
            t2 = Timings()
            start = time.perf_counter()
            render = shadow.render_shadows(scene, maps, camera, ctx=ctx, timings=t2)
            render_s.append(time.perf_counter() - start)
            stages.append({**{f"light {k}": v for k, v in t.stages.items()}, **{f"render {k}": v for k, v in t2.stages.items()}})
        out["light_grid"] = maps.grid.describe()
        out["light_maps_s"] = statistics.median(maps_s)
        out["render_s"] = statistics.median(render_s)
        out["stages_ms"] = {k: round(1000 * statistics.median(s[k] for s in stages), 1) for k in stages[0]}
        # CPU reference on a sample of the visible pixels
        covered = np.argwhere(render.covered)
        rng = np.random.default_rng(0)
        pick = covered[rng.choice(len(covered), size=min(sample, len(covered)), replace=False)]
        points = render.position[pick[:, 0], pick[:, 1]]
        normals = render.normal[pick[:, 0], pick[:, 1]].astype(np.float64)
        origins = points + normals * 1e-4
        tris = scene.triangles()
        alpha = np.ones(len(tris))
        for obj in scene.objects:
            alpha[obj.first_face:obj.first_face + obj.face_count] = obj.opacity
        caster = _caster()
        caster(origins[:16], -light.direction, tris, alpha, 1e-6)  # JIT
        start = time.perf_counter()
        t_ray = caster(origins, -light.direction, tris, alpha, 1e-6)
        seconds = time.perf_counter() - start
        out["ray_cast_sample"] = len(origins)
        out["ray_cast_s_sample"] = seconds
        out["ray_cast_s_full_image_estimate"] = seconds * len(covered) / len(origins)
        out["gl_vs_ray_mean_abs_dT"] = float(np.mean(np.abs(render.transmittance[pick[:, 0], pick[:, 1]] - t_ray)))
        out["ratio_numba"] = out["ray_cast_s_full_image_estimate"] / (out["light_maps_s"] + out["render_s"])
        out["ratio"] = out["ratio_numba"]
        embree = _embree_transmittance(scene, render, light, alpha)
        if embree is not None:
            seconds, t_embree = embree
            out["embree_rays"] = int(render.covered.sum())
            out["embree_s"] = seconds
            out["gl_vs_embree_mean_abs_dT"] = float(np.mean(np.abs(render.transmittance[render.covered] - t_embree)))
            out["ratio"] = seconds / (out["light_maps_s"] + out["render_s"])
    finally:
        gl.release_context(ctx)
    return out


def render_text(r: dict) -> str:
    return "\n".join([
        f"shadow: {r['scene']}, light grid {r['light_grid']}, image 1920x1080 ({r['renderer']})",
        f"  light slicemaps {r['light_maps_s'] * 1000:.0f} ms, render {r['render_s'] * 1000:.0f} ms; stages: "
        + ", ".join(f"{k} {v} ms" for k, v in r["stages_ms"].items()),
        f"  CPU ray casting (brute-force numba, {r['ray_cast_sample']} rays timed, scaled to the image): "
        f"{r['ray_cast_s_full_image_estimate']:.1f} s -> slicemap {r['ratio_numba']:.0f}x faster; mean |dT| {r['gl_vs_ray_mean_abs_dT']:.4f}",
        (f"  CPU ray casting (trimesh + Embree, all {r['embree_rays']} visible pixels, every hit): {r['embree_s']:.2f} s "
         f"-> slicemap {r['ratio']:.1f}x faster; mean |dT| {r['gl_vs_embree_mean_abs_dT']:.4f}")
        if "embree_s" in r else "  trimesh + Embree: not installed (embreex), skipped",
    ])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="shadow bench")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--sample", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    result = run(args.sample, args.repeats)
    print(json.dumps(result) if args.json else render_text(result))
