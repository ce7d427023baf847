"""Volume estimates against trimesh's exact mesh volumes, and refraction render times per stage.

    .venv/bin/python bench/volume_refract.py                 # 256, 512, 1024 and a 1024^2 render
    .venv/bin/python bench/volume_refract.py -r 256 512      # other resolutions
    .venv/bin/python bench/volume_refract.py --json out.json # also write the numbers

The volume table covers the sample creature and every watertight mesh of ../shared/scenes
(skipped when that folder is absent). The issue asks for <= 0.5% at 256^3 and <= 0.1% at 1024^3;
the last column says whether the error stays inside the reported bound.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from slicemap_cli import gl  # noqa: E402
from slicemap_cli.effects import refract as rf  # noqa: E402
from slicemap_cli.effects.volume import estimate_volume  # noqa: E402
from slicemap_cli.grid import Grid  # noqa: E402
from slicemap_cli.io.png import write_png  # noqa: E402
from slicemap_cli.scene import load_scene  # noqa: E402
from slicemap_cli.timings import Timings  # noqa: E402
from slicemap_cli.voxelize import voxelize  # noqa: E402

SHARED = REPO.parent / "shared" / "scenes"
MESHES = [
    REPO / "sample_scenes" / "creature.obj",
    SHARED / "classic" / "nefertiti.obj",
    SHARED / "classic" / "igea_tris.ply",
    SHARED / "gltf" / "Duck.glb",
    SHARED / "gltf" / "BoxTextured" / "BoxTextured.gltf",
    SHARED / "gltf" / "BoxTextured-Embedded" / "BoxTextured.gltf",
    SHARED / "gltf" / "BoxInterleaved.glb",
]
LIMITS = {256: 0.005, 1024: 0.001}


def exact_volume(path: Path) -> float:
    mesh = trimesh.load(path, force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    if not mesh.is_watertight:
        raise SystemExit(f"{path} is not watertight; it does not belong in this table")
    return float(mesh.volume)


def volume_table(resolutions: list[int], ctx) -> list[dict]:
    rows = []
    header = f"{'mesh':<44} {'tris':>8} {'res':>5} {'exact':>12} {'estimate':>12} {'rel.err':>9} {'bound':>8} {'limit':>6} {'in bound':>8} {'vox s':>6} {'est s':>6}"
    print(header)
    print("-" * len(header))
    for path in MESHES:
        if not path.exists():
            continue
        exact = exact_volume(path)
        scene = load_scene(path)
        name = str(path.relative_to(REPO.parent)) if REPO.parent in path.parents else path.name
        for res in resolutions:
            grid = Grid.for_bounds(scene.bounds(), resolution=res)
            t0 = time.perf_counter()
            solid = voxelize(scene, grid, mode="solid", backend="gl", ctx=ctx)
            t1 = time.perf_counter()
            est = estimate_volume(solid)
            t2 = time.perf_counter()
            rel = abs(est.volume - exact) / exact
            limit = LIMITS.get(res)
            row = {"mesh": name, "triangles": scene.triangle_count, "resolution": res, "grid": list(grid.shape[::-1]),
                   "exact": exact, "estimate": est.volume, "relative_error": rel,
                   "relative_bound": est.relative_error_bound, "within_limit": None if limit is None else rel <= limit,
                   "error_in_bound": abs(est.volume - exact) <= est.error_bound,
                   "voxelize_s": t1 - t0, "estimate_s": t2 - t1}
            rows.append(row)
            lim = "-" if limit is None else f"{100 * limit:.1f}%"
            flag = "" if limit is None or rel <= limit else "  OVER"
            print(f"{name[-44:]:<44} {scene.triangle_count:>8} {res:>5} {exact:>12.6g} {est.volume:>12.6g} "
                  f"{100 * rel:>8.4f}% {100 * est.relative_error_bound:>7.2f}% {lim:>6} "
                  f"{'yes' if row['error_in_bound'] else 'NO':>8} {t1 - t0:>6.2f} {t2 - t1:>6.2f}{flag}")
            del solid
    return rows


def render_timings(size: int, resolutions: list[int], ctx, out_png: Path | None) -> list[dict]:
    scene = load_scene(REPO / "sample_scenes" / "creature.obj")
    camera = rf.default_camera(scene.bounds(), size, size)
    rows = []
    print()
    print(f"refraction render {size}x{size}, creature ({scene.triangle_count} triangles), seconds per stage")
    stages = ["voxelize", "upload", "gbuffer", "march", "readback"]
    print(f"{'grid':>14} {'layers':>6} " + " ".join(f"{s:>9}" for s in stages) + f" {'total':>8}")
    for res in resolutions:
        grid = Grid.for_bounds(scene.bounds(), resolution=res)
        for layers in (rf.DEFAULT_LAYERS, 0):
            # one warm-up render compiles the shaders; the second is timed
            for attempt in range(2):
                timings = Timings()
                with timings.timed("voxelize"):
                    solid = voxelize(scene, grid, mode="solid", backend="gl", ctx=ctx)
                result = rf.render_refraction(scene, solid, camera, absorb=(0.6, 0.25, 0.08), layers=layers,
                                              ctx=ctx, timings=timings)
            total = sum(timings.stages.values())
            shape = "x".join(map(str, grid.shape[::-1]))
            print(f"{shape:>14} {layers:>6} " + " ".join(f"{timings.stages.get(s, 0):>9.3f}" for s in stages)
                  + f" {total:>8.3f}")
            rows.append({"grid": shape, "layers": layers, "size": size,
                         "seconds": dict(timings.stages), "total": total,
                         "object_pixels": int(result.mask.sum())})
            if out_png is not None and layers == rf.DEFAULT_LAYERS and res == resolutions[-1]:
                write_png(out_png, result.to_uint8())
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-r", "--resolutions", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--render-size", type=int, default=1024)
    parser.add_argument("--render-resolutions", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--png", type=Path, default=None, help="keep the last 1024^2 render here")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    ctx = gl.create_context()
    print(f"GL: {gl.renderer(ctx)}")
    try:
        volumes = volume_table(args.resolutions, ctx)
        renders = render_timings(args.render_size, args.render_resolutions, ctx, args.png)
    finally:
        gl.release_context(ctx)
    if args.json:
        args.json.write_text(json.dumps({"volumes": volumes, "renders": renders}, indent=1))


if __name__ == "__main__":
    main()
