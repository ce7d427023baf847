"""Animated scenes (issue 17): the dragon skinned to a few generated joints, a walk-like cycle.

    .venv/bin/python bench/anim.py --frames 120        # the issue's setting; --frames 8 is quick

Rows: per-frame voxelize time of a sequence at 256^3 (geometry resident, per frame matrices
only) against (a) exporting each posed frame as an OBJ and running ``slicemap voxelize`` on it,
the way a user scripts it today (``--peer-frames`` frames spread over the sequence, seconds
each, median), and (b) one static voxelization of the same pose in-process (interleaved with
the resident frame of that pose, best of 5); the stages of a frame; the whole ``run_sequence``
loop as the CLI runs it (bounds, voxelize, write .exr, manifest rewrite), per frame; the dragon
rigidly animated at 512^3; bytes uploaded per frame; the load average before and after.
Nothing here is asserted.
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from startup import slicemap_exe  # noqa: E402 - the user's slicemap, as the start-up rows run it
DRAGON = next(p for p in (REPO.parent / "shared/scenes/classic/dragon_vrip.ply",
                          REPO.parent.parent / "shared/scenes/classic/dragon_vrip.ply") if p.exists())


def skinned_dragon(path: Path, joints: int = 4, rigid: bool = False) -> Path:
    """The dragon bound to ``joints`` joints along x (weights by distance), each swinging about z."""
    from slicemap_cli.scene import load_scene

    scene = load_scene(DRAGON, compute_watertight=False)
    v, f = scene.vertices.astype(np.float32), scene.faces.astype(np.uint32)
    lo, hi = v.min(0), v.max(0)
    centres = np.linspace(lo[0], hi[0], joints)
    d = np.abs(v[:, 0:1] - centres[None, :]) / ((hi[0] - lo[0]) / (joints - 1))
    w = np.clip(1 - d, 0, 1)
    order = np.argsort(-w, axis=1)[:, :4]
    wj = np.take_along_axis(w, order, 1)
    wj /= wj.sum(1, keepdims=True)
    blobs, views, accs = [], [], []

    def add(a, ctype, kind):
        data = np.ascontiguousarray(a).tobytes()
        off = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(data)})
        accs.append({"bufferView": len(views) - 1, "componentType": ctype, "count": len(a), "type": kind})
        return len(accs) - 1

    pos = add(v, 5126, "VEC3")
    idx = add(f.ravel(), 5125, "SCALAR")
    times = np.linspace(0, 2, 9).astype(np.float32)
    t_acc = add(times, 5126, "SCALAR")
    nodes = [{"mesh": 0, "name": "dragon"}]
    channels, samplers = [], []
    if rigid:
        rot = np.array([[0, np.sin(a / 2), 0, np.cos(a / 2)] for a in np.linspace(0, np.pi, 9)], np.float32)
        samplers.append({"input": t_acc, "output": add(rot, 5126, "VEC4")})
        channels.append({"sampler": 0, "target": {"node": 0, "path": "rotation"}})
        prim = {"attributes": {"POSITION": pos}, "indices": idx}
    else:
        prim = {"attributes": {"POSITION": pos, "JOINTS_0": add(order.astype(np.uint16), 5123, "VEC4"),
                               "WEIGHTS_0": add(wj.astype(np.float32), 5126, "VEC4")}, "indices": idx}
        nodes[0]["skin"] = 0
        ibm = []
        for k, c in enumerate(centres):
            m = np.eye(4)
            m[0, 3] = -c
            ibm.append(m.T.ravel())
            nodes.append({"name": f"joint{k}", "translation": [float(c), 0, 0]})
            phase = k * np.pi / 2
            rot = np.array([[0, 0, np.sin(0.15 * np.sin(2 * np.pi * t / 2 + phase)),
                             np.cos(0.15 * np.sin(2 * np.pi * t / 2 + phase))] for t in times], np.float32)
            samplers.append({"input": t_acc, "output": add(rot, 5126, "VEC4")})
            channels.append({"sampler": k, "target": {"node": k + 1, "path": "rotation"}})
        ibm_acc = add(np.array(ibm, np.float32), 5126, "MAT4")
    blob = b"".join(blobs)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": list(range(len(nodes)))}],
           "nodes": nodes, "meshes": [{"primitives": [prim]}], "accessors": accs, "bufferViews": views,
           "animations": [{"name": "walk", "channels": channels, "samplers": samplers}],
           "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    if not rigid:
        doc["skins"] = [{"joints": list(range(1, joints + 1)), "inverseBindMatrices": ibm_acc}]
    path.write_text(json.dumps(doc))
    return path


def _load() -> str:
    return "%.2f %.2f %.2f" % os.getloadavg()


def _sequence_grid(path: Path, frames: int, resolution: int, ctx) -> tuple:
    """(rig, frame times over the 2 s clip, per-frame extents, the sequence's grid, seconds per
    frame of the up-front bounds)."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(path)
    times = [FrameTime(k, 2.0 * k / frames) for k in range(frames)]
    start = time.perf_counter()
    union, extents = sequence_bounds(rig, 0, times, ctx)
    bounds_s = (time.perf_counter() - start) / frames
    return rig, times, extents, Grid.for_bounds(union, resolution=resolution), bounds_s


def sequence_seconds(path: Path, resolution: int, frames: int, ctx, static_runs: int = 5) -> tuple[dict, object, list]:
    """Per-frame seconds of ``FrameVoxelizer.frame`` over ``frames`` frames (the first, which
    compiles, left out), the stages of a frame (pose pass, upload, scan, readback), and one static
    in-process voxelization of a middle frame's pose (posed mesh given, as a static scene is),
    best of ``static_runs``, interleaved with resident frames of that same pose."""
    from slicemap_cli.timings import Timings
    from slicemap_cli.voxelize import voxelize
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    rig, times, extents, grid, bounds_s = _sequence_grid(path, frames, resolution, ctx)
    stages = Timings()
    vox = FrameVoxelizer(rig, grid, "surface", "gl", ctx, stages)
    per = []
    for f, e in zip(times, extents):
        start = time.perf_counter()
        vox.frame(rig.pose(f.time), e)
        per.append(time.perf_counter() - start)
    middle = rig.pose(times[frames // 2].time)
    scene = rig.scene_at(middle)
    static, same_pose = [], []
    for _ in range(static_runs):  # interleaved: the same load for both
        start = time.perf_counter()
        voxelize(scene, grid, "surface", "gl", ctx)
        static.append(time.perf_counter() - start)
        start = time.perf_counter()
        vox.frame(middle, extents[frames // 2])
        same_pose.append(time.perf_counter() - start)
    counted = len(times)
    result = {"frames": frames, "grid": [grid.width, grid.height, grid.depth],
              "per_frame_s": float(np.median(per[1:] or per)), "per_frame_min_s": float(np.min(per)),
              "same_pose_resident_s": float(min(same_pose)), "static_s": float(min(static)),
              "bounds_per_frame_s": bounds_s,
              "stages_per_frame_s": {k: v / (counted + static_runs) for k, v in stages.stages.items()},
              "bytes_per_frame": vox.bytes_per_frame, "bytes_once": vox.bytes_once, "resident": vox.resident_frames,
              "vertices": len(rig.rest), "triangles": len(rig.faces)}
    vox.release()
    return result, rig, times


def sequence_end_to_end(path: Path, resolution: int, frames: int, ctx, folder: Path) -> dict:
    """``run_sequence`` as the CLI runs it: every frame voxelized and written (.exr, atomic) and the
    manifest rewritten after each; seconds per frame of the whole loop and of its stages."""
    from slicemap_cli import formats
    from slicemap_cli.effects.sequence import run_sequence

    rig, times, extents, grid, bounds_s = _sequence_grid(path, frames, resolution, ctx)
    start = time.perf_counter()
    run = run_sequence(rig, 0, times, grid, "surface", "gl", str(folder / "f_{frame:04d}.exr"),
                       lambda sm, name: formats.write(sm, name), ctx=ctx, extents=extents,
                       manifest=folder / "f.json")
    total = time.perf_counter() - start + bounds_s * frames  # the up-front bounds included
    stages = {k: v / frames for k, v in run.timings.stages.items()}
    stages["bounds (up front)"] = bounds_s
    return {"frames": frames, "per_frame_s": total / frames, "voxelize_per_frame_s": float(np.median(run.seconds[1:])),
            "stages_per_frame_s": stages, "resident": run.resident_frames}


def shadow_sequence(path: Path, frames: int, folder: Path) -> dict:
    """``shadow --frames`` in-process (light maps voxelized from the resident rig, the camera
    pass's corners built on the GPU) against ``run_shadow`` of each posed frame as a static
    scene with the same light grid box and camera (the route every frame took before), per
    frame, 400x300, light resolution 256, 2x2 samples (the CLI's default)."""
    from slicemap_cli.effects.sequence import FrameTime
    from slicemap_cli.effects.sequence.effects import box_corners, shadow_frames
    from slicemap_cli.effects.shadow import run_shadow
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(path)
    times = [FrameTime(k, 2.0 * k / frames) for k in range(frames)]
    start = time.perf_counter()
    done = shadow_frames(rig, 0, times, str(folder / "shadow.png"), sequence=True, light_resolution=256,
                         size=(400, 300), samples=4)
    resident_s = (time.perf_counter() - start) / frames
    run = done.runs[0]
    camera = run.camera
    static = []
    for f in times:
        scene = rig.scene_at(rig.pose(f.time))
        start = time.perf_counter()
        run_shadow(str(path), str(folder / f"static_{f.frame}.png"), scene=scene, light_resolution=256,
                   size=(400, 300), light_fit="scene", cover=box_corners(done.bounds), eye=camera.eye.tolist(),
                   look_at=camera.look_at.tolist(), light_dir=run.maps.light.direction.tolist(), samples=4)
        static.append(time.perf_counter() - start)
    return {"frames": frames, "per_frame_s": resident_s, "static_per_frame_s": float(np.median(static)),
            "resident": done.resident}


def obj_per_frame(rig, times, resolution: int, count: int = 3) -> dict:
    """The peer: each posed frame exported as an OBJ (trimesh) and voxelized by its own
    ``slicemap voxelize`` process, the way a user scripts it today; ``count`` frames spread over
    the sequence (each takes seconds), median."""
    import trimesh

    per = []
    picked = [times[k] for k in np.linspace(0, len(times) - 1, count).round().astype(int)]
    with tempfile.TemporaryDirectory() as tmp:
        for f in picked:
            start = time.perf_counter()
            v = rig.posed_vertices(rig.pose(f.time))
            obj = Path(tmp) / f"f{f.frame}.obj"
            trimesh.Trimesh(v, rig.faces, process=False).export(obj)
            subprocess.run([str(slicemap_exe()), "-q", "voxelize", str(obj), "-r", str(resolution), "-o", str(obj.with_suffix(".exr"))],
                           check=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
            per.append(time.perf_counter() - start)
    return {"per_frame_s": float(np.median(per)), "frames_timed": [f.frame for f in picked],
            "all_s": [round(x, 3) for x in per]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--peer-frames", type=int, default=5, help="frames of the OBJ peer timed (seconds each)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    from slicemap_cli import gl

    ctx = gl.create_context()
    out = {"machine": f"{os.cpu_count()} CPUs (shared), GL {gl.renderer(ctx)}", "load_start": _load()}
    with tempfile.TemporaryDirectory() as tmp:
        skinned = skinned_dragon(Path(tmp) / "dragon_skinned.gltf")
        seq, rig, times = sequence_seconds(skinned, 256, args.frames, ctx)
        seq["obj_peer"] = obj_per_frame(rig, times, 256, args.peer_frames)
        seq["obj_per_frame_s"] = seq["obj_peer"]["per_frame_s"]
        (Path(tmp) / "seq").mkdir()
        seq["end_to_end"] = sequence_end_to_end(skinned, 256, args.frames, ctx, Path(tmp) / "seq")
        out["skinned_256"] = seq
        rigid = skinned_dragon(Path(tmp) / "dragon_rigid.gltf", rigid=True)
        out["rigid_512"], _, _ = sequence_seconds(rigid, 512, max(4, args.frames // 10), ctx, static_runs=3)
        out["shadow_400x300"] = shadow_sequence(skinned, max(3, min(args.frames // 20, 6)), Path(tmp))
    out["load_end"] = _load()
    s = out["skinned_256"]
    e = s["end_to_end"]
    print(f"load average {out['load_start']} -> {out['load_end']}; {out['machine']}")
    print(f"skinned dragon 256^3 ({s['triangles']} triangles), {args.frames} frames: {s['per_frame_s']:.3f} s/frame "
          f"(median; min {s['per_frame_min_s']:.3f}); OBJ + slicemap voxelize {s['obj_per_frame_s']:.2f} s/frame "
          f"({len(s['obj_peer']['frames_timed'])} frames timed; {s['obj_per_frame_s'] / s['per_frame_s']:.1f}x, "
          f"target >= 20x); static {s['static_s']:.3f} s against the same pose resident {s['same_pose_resident_s']:.3f} s "
          f"({s['same_pose_resident_s'] / s['static_s']:.2f}x; median frame {s['per_frame_s'] / s['static_s']:.2f}x; "
          f"target <= 1.5x); {s['bytes_per_frame']} bytes uploaded per frame ({s['bytes_once']} once)")
    print("  stages per frame: " + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in s["stages_per_frame_s"].items())
          + f"; sequence bounds (numba, up front) {s['bounds_per_frame_s'] * 1000:.1f} ms")
    print(f"  end to end (run_sequence: voxelize, write .exr, rewrite manifest; bounds included): "
          f"{e['per_frame_s']:.3f} s/frame (" + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in e["stages_per_frame_s"].items())
          + f"); {s['obj_per_frame_s'] / e['per_frame_s']:.1f}x faster than the OBJ peer")
    r = out["rigid_512"]
    print(f"rigid dragon 512^3, {r['frames']} frames: {r['per_frame_s']:.3f} s/frame, static {r['static_s']:.3f} s "
          f"(same pose resident {r['same_pose_resident_s']:.3f} s: {r['same_pose_resident_s'] / r['static_s']:.2f}x), "
          f"{r['bytes_per_frame']} bytes per frame")
    h = out["shadow_400x300"]
    print(f"shadow of the skinned dragon, {h['frames']} frames at 400x300 (light 256, 2x2 samples): "
          f"{h['per_frame_s']:.2f} s/frame as a sequence (whole loop: posing, framing, light maps, render, "
          f"write), {h['static_per_frame_s']:.2f} s/frame rendering each posed frame as a static scene")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


def measure(frames: int = 120, peer_frames: int = 5) -> dict:
    """bench/run.py's part 'anim': prints the rows and returns them."""
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "anim.json"
        sys.argv = [sys.argv[0], "--frames", str(frames), "--peer-frames", str(peer_frames), "--json", str(target)]
        main()
        return json.loads(target.read_text())


if __name__ == "__main__":
    main()
