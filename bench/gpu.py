"""The GL voxelizer on whatever EGL driver this machine has, pass by pass (issue 9's GPU part).

    .venv/bin/python bench/gpu.py                                  # the dragon (or a generated mesh)
    .venv/bin/python bench/gpu.py --mesh dragon_vrip.ply --resolution 512 --check --json out/gpu.json

For each mode (solid, conservative, surface) and each GL path that applies (surface and solid:
the rasterizer with logic-op blending, and the compute-shader scan; conservative: its compute
shader, then the rasterizer's point-sprite and geometry-shader passes), after one untimed
warm-up: the median of ``--repeats`` voxelization calls, their stages (upload, raster, readback),
and the GPU time of every pass from GL timer queries (GL_TIME_ELAPSED: what the GPU spent on the
draw or dispatch, not the wall clock around it). Results are checked against the CPU backend
where it is affordable (``--check``: surface and solid outside the tie mask, conservative
against the exact set).

Needs only the test environment (slicemap, numpy, moderngl, trimesh): it is meant to run on a
machine lent for a few minutes, from a copy of the repository. Writes nothing unless ``--json``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

from slicemap_cli import gl  # noqa: E402
from slicemap_cli.grid import Grid  # noqa: E402
from slicemap_cli.scene import Scene, load_scene  # noqa: E402
from slicemap_cli.slicemap import popcount  # noqa: E402
from slicemap_cli.timings import Timings  # noqa: E402

from run import bumpy_icosphere, unit_box  # noqa: E402  (bench/run.py: the same meshes, normalised alike)

# The module, not the function ``slicemap_cli.voxelize`` that the package re-exports.
vox = importlib.import_module("slicemap_cli.voxelize")

DEFAULT_MESHES = (HERE.parent.parent / "shared" / "scenes" / "classic" / "dragon_vrip.ply",)


def unit_mesh(path: Path | None) -> tuple[np.ndarray, np.ndarray, str]:
    """(vertices, faces, name) with the bounding box at 0 and the longest side 1 (bench/run.py's
    normalisation); a 1.3M-triangle bumpy icosphere when no mesh is found."""
    candidates = [path] if path else list(DEFAULT_MESHES)
    for candidate in candidates:
        if candidate is None or not candidate.exists():
            continue
        if candidate.suffix == ".npz":
            data = np.load(candidate)
            vertices, faces = data["vertices"], np.asarray(data["faces"], np.int64)
        else:
            scene = load_scene(candidate)
            vertices, faces = scene.vertices, scene.faces
        return unit_box(vertices), faces, candidate.stem
    if path is not None:
        raise SystemExit(f"gpu.py: no mesh at {path}")
    vertices, faces = bumpy_icosphere(8)
    return unit_box(vertices), faces, "icosphere8"


def voxelizer_for(ctx, mode: str, path: str):
    """A fresh voxelizer on ``ctx`` set to one path."""
    voxelizer = vox.GLVoxelizer(ctx)
    if path == "raster":
        voxelizer.scan = "raster"
        voxelizer.compute = False
    elif path == "compute":
        if not voxelizer.compute:
            return None
        voxelizer.scan = "compute"
    elif path == "points+geometry":  # conservative on the rasterizer
        voxelizer.compute = False
    return voxelizer


def measure(ctx, vertices, faces, grid, mode: str, path: str, repeats: int) -> dict:
    voxelizer = voxelizer_for(ctx, mode, path)
    if voxelizer is None:
        return {"mode": mode, "path": path, "skipped": "no compute shaders (GL < 4.3)"}
    voxelizer.run(vertices, faces, grid, mode, Timings())  # warm-up: programs, targets
    walls, runs, words = [], [], None
    for _ in range(repeats):
        timings = Timings(gpu=True)
        start = time.perf_counter()
        words = voxelizer.run(vertices, faces, grid, mode, timings)
        walls.append(time.perf_counter() - start)
        runs.append(timings)
    middle = runs[walls.index(statistics.median_low(walls))]
    return {"mode": mode, "path": path, "seconds": statistics.median(walls), "all_seconds": walls,
            "stages": middle.stages, "gpu_passes": middle.gpu_passes,
            "gpu_seconds": sum(p["seconds"] for p in middle.gpu_passes),
            "voxels_set": int(popcount(words).sum(dtype=np.int64)), "words": words}


def check(row: dict, vertices, faces, grid) -> str:
    """The row's words against the CPU backend: same rules outside the ties, or exact set."""
    from slicemap_cli.voxelize.conservative_cpu import conservative_cpu
    from slicemap_cli.voxelize.cpu import voxelize_cpu
    from slicemap_cli.voxelize.ties import ambiguous_cpu

    tris = vertices.astype(np.float64)[faces]
    words = row["words"]
    if row["mode"] == "conservative":
        exact = conservative_cpu(tris, grid.width, grid.height, grid.depth)
        missed = int(popcount(exact & ~words).sum(dtype=np.int64))
        extra = int(popcount(words & ~exact).sum(dtype=np.int64))
        return f"vs exact conservative: {missed} missed, {extra} extra"
    cpu = voxelize_cpu(tris, grid.width, grid.height, grid.depth, row["mode"])
    ties = ambiguous_cpu(tris, grid.width, grid.height, grid.depth, row["mode"])
    differ = int(popcount((words ^ cpu) & ~ties).sum(dtype=np.int64))
    return f"vs cpu {row['mode']}: {differ} voxels differ outside the tie mask"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mesh", type=Path, help="a scene file, or an .npz of vertices and faces (default: "
                        "../shared's dragon, else a generated 1.3M-triangle icosphere)")
    parser.add_argument("--resolution", type=int, default=1024)
    parser.add_argument("--modes", default="solid,conservative,surface")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--check", action="store_true", help="compare with the CPU backend (slow at 1024^3 on few cores)")
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()

    unit, faces, name = unit_mesh(args.mesh)
    r = args.resolution
    scene = Scene.from_arrays(unit * r, faces)
    grid = Grid.for_bounds([[0, 0, 0], [r, r, r]], resolution=r)
    start = time.perf_counter()
    ctx = gl.create_context()
    context_s = time.perf_counter() - start
    vertices, faces = vox.grid_triangles(scene, grid)
    renderer = gl.renderer(ctx)
    print(f"{name}: {len(faces)} triangles at {r}^3 on {renderer} ({platform.node()}); "
          f"context {context_s * 1000:.0f} ms; default surface/solid path here: {vox.scan_path(ctx)}")
    if gl.is_software(ctx):
        print("  (a software rasterizer: its timer queries leave out compute dispatches and most of the "
              "rasterizer threads' work, so read the wall times and stages here, not the GPU column)")
    paths = {"solid": ("raster", "compute"), "surface": ("raster", "compute"),
             "conservative": ("compute", "points+geometry")}
    rows = []
    for mode in args.modes.split(","):
        for path in paths[mode]:
            row = measure(ctx, vertices, faces, grid, mode, path, args.repeats)
            if "skipped" in row:
                print(f"  {mode:12} {path:16} skipped: {row['skipped']}")
                rows.append(row)
                continue
            if args.check:
                row["check"] = check(row, vertices, faces, grid)
            del row["words"]
            passes = ", ".join(f"{p['what']} {p['seconds'] * 1000:.2f} ms" for p in row["gpu_passes"])
            print(f"  {mode:12} {path:16} {row['seconds'] * 1000:8.1f} ms wall (median of {len(row['all_seconds'])}), "
                  f"GPU {row['gpu_seconds'] * 1000:.2f} ms; {row['voxels_set']} voxels")
            print(f"  {'':29}stages: " + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in row["stages"].items()))
            print(f"  {'':29}GPU per pass: {passes}")
            if row.get("check"):
                print(f"  {'':29}{row['check']}")
            rows.append(row)
    gl.release_context(ctx)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"mesh": name, "triangles": int(len(faces)), "resolution": r,
                                         "renderer": renderer, "host": platform.node(),
                                         "context_seconds": context_s, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
