"""voxelize --attributes (issue 19): surface + colour against surface only, and against trimesh.

    python bench/attributes.py             # CesiumMilkTruck and Duck at 512^3, a 1.3M-triangle sphere at 256^3
    python bench/attributes.py --quick     # at 256^3, the sphere of 82k triangles at 128^3, trimesh at 128^3
    (bench/run.py --parts attributes runs the same and writes results.json; the trimesh way needs
    rtree, in BENCH_PACKAGES)

In-process, best of --repeats, numba kernels compiled and shaders built before timing:

* surface only: ``voxelize(scene, grid, 'surface', backend)``, the scene already loaded, on the
  CPU (what ``--backend auto`` runs on llvmpipe) and on both GL paths;
* surface + colour: the same plus ``voxel_attributes(color, material, normal)`` on the same
  backend (the decoded texture is cached per process by its bytes' SHA-1, so the warm-up call
  decodes it); the target is <= 2x surface only;
* conservative only and conservative + colour, on the CPU (the voxels a triangle touches);
* whole process: ``slicemap voxelize SCENE -r N --attributes color -o out.npy`` against the same
  without ``--attributes``, median of --whole-runs subprocess runs each (spawn to exit: Python,
  imports, scene load, GL context or none, the pass, the write), with the default backend
  (``gl``) and with ``--backend auto`` (the CPU backend on llvmpipe), stale .pyc files written
  first (``startup.compile_bytecode``); the target is <= 2x too;
* the usual way today: trimesh ``mesh.voxelized(pitch)`` (surface voxels), then
  ``visual.to_color()`` (trimesh samples the texture at each vertex's UV) and, per voxel centre,
  the colour of the nearest face (``trimesh.proximity.closest_point``, face colour = mean of its
  vertex colours), at the same voxel size, in a child process stopped after --peer-limit
  seconds (then reported as a lower bound). Slower than linear: run at the peer resolution,
  against ours (CPU, surface + colour) at that resolution.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
SCENES = next((p / "shared" / "scenes" for p in REPO.parents if (p / "shared" / "scenes").is_dir()),
              REPO.parent / "shared" / "scenes")
ASSETS = ("CesiumMilkTruck.glb", "Duck.glb")


def _best(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def ours(path: Path, resolution: int, repeats: int, backend: str = "cpu", scan: str | None = None,
         mode: str = "surface") -> dict:
    """``mode`` only and ``mode`` + colour on one backend ('gl' with ``scan`` 'raster' or
    'compute': the GL path's words, then its attribute pass)."""
    import contextlib

    from slicemap_cli import gl
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import GLVoxelizer, voxelize
    from slicemap_cli.voxelize.attributes import voxel_attributes

    scene = load_scene(path, attributes=True)
    grid = Grid.for_bounds(scene.bounds(), axis="z", resolution=resolution)
    names = ("color", "material", "normal")
    with (gl.context() if backend == "gl" else contextlib.nullcontext()) as ctx:
        if ctx is not None:
            GLVoxelizer.of(ctx).scan = scan

        def surface_only():
            return voxelize(scene, grid, mode, backend, ctx=ctx)

        def both():
            out = voxelize(scene, grid, mode, backend, ctx=ctx)
            out.attributes = voxel_attributes(scene, out, names, backend=backend, ctx=ctx)
            return out

        both()  # compile / warm (numba, shaders; the decoded texture stays cached)
        surface, _ = _best(surface_only, repeats)
        colour, out = _best(both, repeats)
    return {"backend": (backend if scan is None else f"gl-{scan}") + ("" if mode == "surface" else f"-{mode}"),
            "triangles": scene.triangle_count,
            "grid": f"{grid.width}x{grid.height}x{grid.depth}", "voxels": out.count(), "surface_s": surface,
            "surface_colour_s": colour, "ratio": colour / surface, "pitch": float(grid.voxel_size[0])}


def generated_scene(folder: Path, subdivisions: int = 8) -> Path:
    """A textured sphere of 20 * 4^subdivisions triangles (8: 1.3M) as .glb: spherical UVs on
    a generated 1024^2 checker-and-gradient texture."""
    import numpy as np
    import trimesh
    from PIL import Image

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = mesh.vertices
    uv = np.column_stack([0.5 + np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(np.clip(v[:, 2], -1, 1)) / np.pi])
    y, x = np.mgrid[0:1024, 0:1024]
    rgba = np.stack([x // 4, y // 4, ((x // 64 + y // 64) % 2) * 255, np.full_like(x, 255)], axis=-1).astype(np.uint8)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(rgba))
    path = folder / f"sphere{len(mesh.faces)}.glb"
    mesh.export(path)
    return path


def whole_process(path: Path, resolution: int, runs: int, backend: str | None = None) -> dict:
    """Median wall time of ``slicemap voxelize`` without and with ``--attributes color``, the
    two alternating, each to a new .npy (startup.slicemap_exe: $SLICEMAP_EXE names another)."""
    import statistics
    import subprocess
    import tempfile

    from startup import compile_bytecode, slicemap_exe

    exe = str(slicemap_exe())
    compile_bytecode(Path(sys.executable))  # else an edited checkout times its own compilation
    extra = ["--backend", backend] if backend else []
    times: dict[str, list[float]] = {"surface": [], "colour": []}
    with tempfile.TemporaryDirectory() as folder:
        for run in range(runs):
            for key, more in (("surface", []), ("colour", ["--attributes", "color"])):
                cmd = [exe, "voxelize", str(path), "-r", str(resolution), *extra, *more, "-o",
                       str(Path(folder) / f"{key}{run}.npy")]
                start = time.perf_counter()
                done = subprocess.run(cmd, capture_output=True, text=True)
                times[key].append(time.perf_counter() - start)
                if done.returncode != 0:
                    return {"skipped": (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]}
    surface, colour = statistics.median(times["surface"]), statistics.median(times["colour"])
    return {"backend": backend or "default (gl)", "runs": runs, "surface_s": surface, "surface_colour_s": colour,
            "ratio": colour / surface, "all_surface_s": times["surface"], "all_colour_s": times["colour"]}


def _whole_rows(path: Path, resolution: int, runs: int) -> dict:
    """Whole-process rows: the default backend and --backend auto."""
    if runs <= 0:
        return {}
    return {"default": whole_process(path, resolution, runs), "auto": whole_process(path, resolution, runs, "auto")}


def _rows(path: Path, resolution: int, repeats: int) -> dict:
    """The CPU backend and both GL paths, side by side (GL skipped where no context)."""
    rows = {"cpu": ours(path, resolution, repeats)}
    for scan in ("raster", "compute"):
        try:
            rows[f"gl-{scan}"] = ours(path, resolution, repeats, "gl", scan)
        except Exception as exc:  # noqa: BLE001 - no GL here: reported, not fatal
            rows[f"gl-{scan}"] = {"skipped": f"{type(exc).__name__}: {exc}"}
    # conservative mode (its own voxels: every voxel a triangle touches), conservative + colour
    rows["cpu-conservative"] = ours(path, resolution, repeats, mode="conservative")
    return rows


def _trimesh_way(path: str, pitch: float) -> None:
    """The usual way, in a child process (so that a time limit can stop it); prints its JSON."""
    import numpy as np
    import trimesh

    t = time.perf_counter()
    mesh = trimesh.load(path, force="mesh")
    voxels = mesh.voxelized(pitch)
    centres = voxels.points
    colors = mesh.visual.to_color().vertex_colors
    face_color = colors[mesh.faces].mean(axis=1)
    _, _, face = trimesh.proximity.closest_point(mesh, centres)
    rgba = face_color[face].astype(np.uint8)
    print(json.dumps({"seconds": time.perf_counter() - t, "voxels": int(len(rgba)), "pitch": pitch}))


def trimesh_peer(path: Path, pitch: float, limit: float = 600.0) -> dict:
    """trimesh ``voxelized`` then the nearest face's colour per voxel centre, at ``pitch``; a
    run past ``limit`` seconds is stopped and reported as a lower bound."""
    import subprocess

    code = f"import sys; sys.path.insert(0, {str(HERE)!r}); import attributes; attributes._trimesh_way({str(path)!r}, {pitch!r})"
    t = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        return {"seconds": time.perf_counter() - t, "timed_out": True, "voxels": None, "pitch": pitch}
    if done.returncode != 0:
        raise RuntimeError(done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"exit {done.returncode}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _peer_row(path: Path, peer_resolution: int, limit: float) -> dict:
    """The trimesh way against ours (surface + colour on the CPU) at the peer's resolution."""
    coarse = ours(path, peer_resolution, 1)
    shell = ours(path, peer_resolution, 1, mode="conservative")  # a shell like trimesh's voxels
    try:
        peer = trimesh_peer(path, coarse["pitch"], limit)
        peer["ours_surface_colour_s"] = coarse["surface_colour_s"]
        peer["ours_voxels"] = coarse["voxels"]
        peer["ratio_trimesh_over_ours"] = peer["seconds"] / coarse["surface_colour_s"]
        peer["ours_conservative_colour_s"] = shell["surface_colour_s"]
        peer["ours_conservative_voxels"] = shell["voxels"]
        peer["ratio_trimesh_over_conservative"] = peer["seconds"] / shell["surface_colour_s"]
    except Exception as exc:  # noqa: BLE001 - a peer that fails is reported, not fatal
        peer = {"skipped": f"{type(exc).__name__}: {exc}"}
    return peer


def measure(resolution: int = 512, peer_resolution: int = 256, repeats: int = 3, generated: int = 256,
            subdivisions: int = 8, peer_limit: float = 600.0, whole_runs: int = 5, peers: bool = True) -> dict:
    import os
    import tempfile

    out = {"resolution": resolution, "peer_resolution": peer_resolution, "scenes": {}, "load1": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as folder:
        path = generated_scene(Path(folder), subdivisions)
        out["generated"] = {"resolution": generated, "name": path.stem, "backends": _rows(path, generated, repeats),
                            "whole": _whole_rows(path, generated, whole_runs)}
        if peers:
            out["generated"]["trimesh"] = _peer_row(path, peer_resolution, peer_limit)
    for name in ASSETS:
        path = SCENES / "gltf" / name
        if not path.exists():
            out["scenes"][name] = {"skipped": f"{path} not found"}
            continue
        rows = _rows(path, resolution, repeats)
        row = dict(rows["cpu"], backends=rows, whole=_whole_rows(path, resolution, whole_runs))
        if peers:
            row["trimesh"] = _peer_row(path, peer_resolution, peer_limit)
        out["scenes"][name] = row
    out["load1_after"] = os.getloadavg()[0]
    return out


def _backend_lines(rows: dict) -> list[str]:
    lines = []
    for key, row in rows.items():
        if "skipped" in row:
            lines.append(f"    {key}: skipped ({row['skipped']})")
        else:
            what = "conservative" if key.endswith("conservative") else "surface"
            lines.append(f"    kernel {key}: {what} {row['surface_s']:.3f} s, {what} + colour {row['surface_colour_s']:.3f} s"
                         f" = {row['ratio']:.2f}x ({'PASS' if row['ratio'] <= 2 else 'FAIL'} <= 2x)")
    return lines


def _whole_lines(rows: dict) -> list[str]:
    lines = []
    for row in rows.values():
        if "skipped" in row:
            lines.append(f"    whole process: skipped ({row['skipped']})")
            continue
        lines.append(f"    whole process, {row['backend']}: surface {row['surface_s']:.2f} s, surface + colour "
                     f"{row['surface_colour_s']:.2f} s = {row['ratio']:.2f}x ({'PASS' if row['ratio'] <= 2 else 'FAIL'}"
                     f" <= 2x; median of {row['runs']})")
    return lines


def report(result: dict) -> list[str]:
    load = f"load average {result['load1']:.2f} -> {result['load1_after']:.2f}" if "load1_after" in result else ""
    lines = [f"voxelize --attributes color,material,normal (kernel: in-process, best of repeats; whole process: "
             f"--attributes color), {result['resolution']} on the longest side; {load}:"]
    gen = result.get("generated")
    if gen:
        lines.append(f"  generated {gen['name']} at {gen['resolution']}:")
        lines += _backend_lines(gen["backends"])
        lines += _whole_lines(gen.get("whole", {}))
        if "trimesh" in gen:
            lines.append(_peer_line(gen["trimesh"], result["peer_resolution"]))
    for name, row in result["scenes"].items():
        if "skipped" in row:
            lines.append(f"  {name}: skipped ({row['skipped']})")
            continue
        lines.append(f"  {name} ({row['triangles']} triangles, {row['grid']}, {row['voxels']} voxels):")
        lines += _backend_lines(row.get("backends", {}))
        lines += _whole_lines(row.get("whole", {}))
        if "trimesh" in row:
            lines.append(_peer_line(row["trimesh"], result["peer_resolution"]))
    return lines


def _peer_line(peer: dict, resolution: int) -> str:
    if "skipped" in peer:
        return f"    trimesh: skipped ({peer['skipped']})"
    bound = "> " if peer.get("timed_out") else ""
    voxels = "stopped" if peer.get("timed_out") else f"{peer['voxels']} voxels"
    return (f"    at {resolution}: trimesh voxelized + nearest-face colour {bound}{peer['seconds']:.2f} s ({voxels}) "
            f"vs ours surface + colour {peer['ours_surface_colour_s']:.3f} s ({peer['ours_voxels']} voxels) = "
            f"{bound}{peer['ratio_trimesh_over_ours']:.0f}x, conservative + colour "
            f"{peer['ours_conservative_colour_s']:.3f} s ({peer['ours_conservative_voxels']} voxels) = "
            f"{bound}{peer['ratio_trimesh_over_conservative']:.0f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    parser.add_argument("--peer-limit", type=float, default=600.0, help="seconds before a trimesh run is stopped")
    parser.add_argument("--whole-runs", type=int, default=5, help="subprocess runs per whole-process time (0: none)")
    parser.add_argument("--no-peers", action="store_true", help="skip the trimesh way")
    args = parser.parse_args()
    result = measure(256 if args.quick else 512, 128 if args.quick else 256, args.repeats,
                     128 if args.quick else 256, 6 if args.quick else 8, args.peer_limit, args.whole_runs,
                     not args.no_peers)
    print("\n".join(report(result)))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
