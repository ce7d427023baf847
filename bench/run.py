"""`make bench`: slicemap against the voxelizers people use, side by side in one run.

Every measurement runs in a fresh child process (`bench/run.py --worker ...`) so its peak RSS is
its own. Slicemap is timed on the voxelization call (after one warm-up call in the same process,
which compiles the shaders) with its stage breakdown; the peers on their voxelization call only.
All use the same grid: the mesh's bounds, R voxels on the longest side. Results go to
bench/results.json; a table is printed.

Peers: Open3D `VoxelGrid.create_from_triangle_mesh_within_bounds` (exact surface) and trimesh
`voxelized` (+ `fill` for solid). trimesh needs 5-6 GB and ~40 s at 512^3; it is skipped at
larger grids (the reason is recorded).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SHARED_DRAGON = REPO.parent / "shared" / "scenes" / "classic" / "dragon_vrip.ply"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def load_mesh(path: str):
    import numpy as np
    import trimesh

    if path == "generated":
        # >= 1M triangles when the shared dragon is not there: a bumpy icosphere (8 subdivisions).
        mesh = trimesh.creation.icosphere(subdivisions=8)
        rng = np.random.default_rng(7)
        directions = rng.normal(size=(16, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        bump = np.exp(8 * (mesh.vertices @ directions.T - 1)).sum(axis=1)
        mesh.vertices *= (1 + 0.3 * bump)[:, None]
        return mesh
    return trimesh.load(path, process=False, force="mesh")


def worker(tool: str, mesh_path: str, resolution: int, mode: str, repeats: int) -> dict:
    import numpy as np

    mesh = load_mesh(mesh_path)
    bounds = np.asarray(mesh.bounds, dtype=np.float64)
    pitch = float((bounds[1] - bounds[0]).max()) / resolution
    out: dict = {"tool": tool, "resolution": resolution, "mode": mode, "triangles": int(len(mesh.faces))}
    times = []
    if tool.startswith("slicemap"):
        from slicemap_cli import gl
        from slicemap_cli.grid import Grid
        from slicemap_cli.scene import Scene
        from slicemap_cli.voxelize import Timings, voxelize

        backend = tool.split("-")[1]
        scene = Scene.from_arrays(mesh.vertices, mesh.faces)
        grid = Grid.for_bounds(bounds, resolution=resolution)
        ctx = gl.create_context() if backend == "gl" else None
        if ctx is not None:
            out["renderer"] = gl.renderer(ctx)
        voxelize(scene, grid, mode=mode, backend=backend, ctx=ctx)  # warm-up: shaders, JIT
        stages = []
        for _ in range(repeats):
            timings = Timings()
            start = time.perf_counter()
            result = voxelize(scene, grid, mode=mode, backend=backend, ctx=ctx, timings=timings)
            times.append(time.perf_counter() - start)
            stages.append(timings.stages)
        out["stages"] = {k: statistics.median(s[k] for s in stages) for k in stages[0]}
        out["voxels_set"] = result.count()
    elif tool == "open3d" and mode == "conservative":
        mode = "surface"  # same call: Open3D has one (exact) mode
    if tool == "open3d":
        import open3d as o3d

        o3d_mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
            o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
        )
        for _ in range(repeats):
            start = time.perf_counter()
            grid = o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(
                o3d_mesh, pitch, bounds[0], bounds[1])
            times.append(time.perf_counter() - start)
        out["voxels_set"] = len(grid.get_voxels())
    elif tool == "trimesh":
        for _ in range(repeats):
            start = time.perf_counter()
            vox = mesh.voxelized(pitch)
            if mode == "solid":
                vox = vox.fill()
            times.append(time.perf_counter() - start)
        out["voxels_set"] = int(vox.filled_count)
    out["seconds"] = statistics.median(times)
    out["all_seconds"] = times
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def run_worker(tool, mesh_path, resolution, mode, repeats, timeout=900):
    cmd = [sys.executable, str(Path(__file__)), "--worker", tool, mesh_path, str(resolution), mode, str(repeats)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"tool": tool, "resolution": resolution, "mode": mode, "skipped": f"timed out after {timeout} s"}
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"tool": tool, "resolution": resolution, "mode": mode, "skipped": f"failed: {tail}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def end_to_end(mesh_path: str, resolution: int, out_dir: Path) -> dict:
    """`slicemap voxelize MESH --resolution R -o out.exr`: process start to file on disk."""
    exe = Path(sys.executable).parent / "slicemap"
    target = out_dir / "bench_e2e.exr"
    times = []
    for _ in range(3):
        start = time.perf_counter()
        proc = subprocess.run([str(exe), "-q", "voxelize", mesh_path, "--resolution", str(resolution), "-o", str(target)],
                              capture_output=True, text=True)
        times.append(time.perf_counter() - start)
        if proc.returncode != 0:
            return {"skipped": proc.stderr.strip()}
    verbose = subprocess.run([str(exe), "-v", "voxelize", mesh_path, "--resolution", str(resolution), "-o", str(target)],
                             capture_output=True, text=True)
    stages = [line for line in verbose.stderr.splitlines() if " load " in line]
    return {"resolution": resolution, "seconds": statistics.median(times), "all_seconds": times,
            "stages": stages[-1] if stages else ""}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", nargs=5, metavar=("TOOL", "MESH", "R", "MODE", "REPEATS"))
    parser.add_argument("--resolutions", default="512,1024")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", default=str(HERE / "results.json"))
    args = parser.parse_args()
    if args.worker:
        tool, mesh_path, r, mode, repeats = args.worker
        print(json.dumps(worker(tool, mesh_path, int(r), mode, int(repeats))))
        return

    mesh_path = str(SHARED_DRAGON) if SHARED_DRAGON.exists() else "generated"
    resolutions = [int(r) for r in args.resolutions.split(",")]
    rows = []
    for resolution in resolutions:
        for mode in ("surface", "conservative", "solid"):
            # Open3D's voxelization is exact (triangle/box): the peer of conservative mode; it is
            # listed beside surface mode too, since that is what users compare against.
            plan = ["slicemap-gl", "slicemap-cpu", "open3d" if mode != "solid" else None,
                    "trimesh" if mode != "conservative" else None]
            for tool in filter(None, plan):
                if tool == "trimesh" and resolution > 512:
                    rows.append({"tool": tool, "resolution": resolution, "mode": mode,
                                 "skipped": "trimesh needs 5-6 GB and ~40 s already at 512^3"})
                    continue
                repeats = 1 if tool == "trimesh" else args.repeats
                print(f"bench: {tool} {mode} {resolution}^3 ...", file=sys.stderr, flush=True)
                rows.append(run_worker(tool, mesh_path, resolution, mode, repeats))
    out_dir = REPO / "out"
    out_dir.mkdir(exist_ok=True)
    e2e = end_to_end(mesh_path, 512, out_dir)

    def find(tool, r, mode):
        return next((x for x in rows if x["tool"] == tool and x["resolution"] == r and x["mode"] == mode and "seconds" in x), None)

    print(f"\nmesh: {mesh_path} ({rows[0].get('triangles', '?')} triangles); median of {args.repeats}; "
          f"{os.cpu_count()} CPUs; {platform.processor() or platform.machine()}")
    print(f"{'R':>5} {'mode':8} {'tool':14} {'seconds':>9} {'peak MB':>8} {'set voxels':>11}  vs slicemap-gl")
    for row in rows:
        if "skipped" in row:
            print(f"{row['resolution']:>5} {row['mode']:8} {row['tool']:14} {'-':>9} {'-':>8} {'-':>11}  skipped: {row['skipped']}")
            continue
        ours = find("slicemap-gl", row["resolution"], row["mode"])
        ratio = ""
        if ours and row is not ours:
            factor = row["seconds"] / ours["seconds"]
            ratio = f"{factor:.1f}x slower" if factor >= 1 else f"{1 / factor:.1f}x faster"
        row["ratio_to_slicemap_gl"] = row["seconds"] / ours["seconds"] if ours else None
        print(f"{row['resolution']:>5} {row['mode']:8} {row['tool']:14} {row['seconds']:9.3f} {row['peak_rss_mb']:8.0f} "
              f"{row['voxels_set']:>11}  {ratio}")
        if "stages" in row:
            print("      stages: " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in row["stages"].items()))
    print(f"\nend to end, slicemap voxelize at 512^3 (process start to .exr): {e2e.get('seconds', float('nan')):.2f} s")
    if e2e.get("stages"):
        print("  " + e2e["stages"])
    results = {"mesh": mesh_path, "cpus": os.cpu_count(), "machine": platform.platform(),
               "rows": rows, "end_to_end": e2e, "date": time.strftime("%Y-%m-%d")}
    Path(args.output).write_text(json.dumps(results, indent=2))
    print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
