"""``slicemap voxelize --time/--frames`` as a library call.

``sequence_bounds`` poses every frame (numba, reduced to its box) and gives the union of their bounds, which the
one grid of the sequence is built on (so frames compare voxel for voxel). ``run_sequence``
voxelizes each frame through ``voxelize.sequence.FrameVoxelizer`` (geometry resident, per frame
only matrices and weights) and writes it to ``pattern.format(frame=n)`` in any format voxelize
writes, atomically, rewriting the manifest (``formats.manifest``) after every frame: an
interrupted run leaves whole frames and a manifest that lists exactly those.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from ...formats.manifest import SEQUENCE_FORMAT, VERSION, write_manifest
from ...grid import Grid
from ...scene.rig import Rig
from ...slicemap import Slicemap
from ...timings import Progress, Timings

log = logging.getLogger(__name__)


class FrameTime(NamedTuple):
    frame: int
    time: float


def clamp_times(rig: Rig, animation: int, frames: list[FrameTime]) -> list[FrameTime]:
    """Times outside the animation's clip clamped into it, with one warning saying so."""
    anim = rig.animations[animation]
    out, clamped = [], []
    for f in frames:
        t, moved = anim.clamp(f.time)
        out.append(FrameTime(f.frame, t))
        if moved:
            clamped.append(f.time)
    if clamped:
        shown = ", ".join(f"{t:g}" for t in clamped[:3]) + (" ..." if len(clamped) > 3 else "")
        log.warning("time %s s is outside animation '%s' (%g to %g s): clamped", shown, anim.name,
                    anim.start, anim.end)
    return out


def sequence_bounds(rig: Rig, animation: int, frames: list[FrameTime],
                    ctx: Any = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """(union (2, 3), per-frame (2, 3)) world bounds of the vertices the faces use, posed.
    Each frame's box comes from the numba kernel ``scene.posing.pose_bounds`` (posed and
    reduced in one pass, nothing stored); with a GL context (4.3) on a hardware GPU the pose
    pass finds them there instead (``voxelize.sequence.posed_bounds``: the same values,
    exactly). On a software rasterizer (llvmpipe) the GPU route is 5-7x slower than numba."""
    from ...scene.posing import pose_bounds
    from ...voxelize.sequence import posed_bounds

    extents = None
    if ctx is not None:
        from ... import gl

        if not gl.is_software(ctx):
            extents = posed_bounds(rig, [rig.pose(f.time, animation) for f in frames], ctx)
    if extents is None:
        used = np.zeros(len(rig.rest), dtype=bool)
        used[rig.faces.ravel()] = True
        rows = np.flatnonzero(used)
        extents = []
        for f in frames:
            pose = rig.pose(f.time, animation)
            box = pose_bounds(rig, pose.matrices, pose.weights, rows)
            if box is None:
                from ...errors import SceneError

                raise SceneError(f"{rig.source}: posed vertices are not finite at t={f.time:g} s")
            extents.append(box)
    stacked = np.stack(extents)
    return np.stack([stacked[:, 0].min(axis=0), stacked[:, 1].max(axis=0)]), extents


def fit_sequence_grid(rig: Rig, animation: int, frames: list[FrameTime], grid: Grid, mode: str) -> Grid:
    """``grid`` (regular, orthographic) fitted to every frame at once: each column's range is
    the union of the ranges ``voxelize.fit_grid`` gives each posed frame (the nearest near, the
    farthest far; empty where every frame's is), so one fitted grid serves the whole sequence
    and holds every voxel each frame's own fit would."""
    from ...voxelize import fit_grid

    near = far = None
    for f in frames:
        ranges = fit_grid(rig.scene_at(rig.pose(f.time, animation)), grid, mode).column_range
        near = ranges[0] if near is None else np.fmin(near, ranges[0])
        far = ranges[1] if far is None else np.fmax(far, ranges[1])
    assert near is not None and far is not None
    return grid.fitted(np.ascontiguousarray(np.stack([near, far]), dtype=np.float32))


@dataclass
class SequenceRun:
    manifest: Path | None
    frames: list[dict[str, Any]]
    grid: Grid
    seconds: list[float] = field(default_factory=list)
    bytes_per_frame: int = 0
    bytes_once: int = 0
    resident_frames: int = 0
    timings: Timings = field(default_factory=Timings)


Writer = Callable[[Slicemap, str], Any]


def run_sequence(rig: Rig, animation: int, frames: list[FrameTime], grid: Grid, mode: str, backend: str,
                 pattern: str, write: Writer, *, ctx: Any = None, extents: list[np.ndarray] | None = None,
                 fps: float = 24.0, progress: Progress | None = None, manifest: Path | None = None) -> SequenceRun:
    """Voxelize and write every frame (see the module doc); returns what was written. ``manifest``:
    where the manifest goes (None: no manifest, a single pose)."""
    from ...voxelize.sequence import FrameVoxelizer

    timings = Timings()
    target = Path(manifest) if manifest is not None else None
    anim = rig.animations[animation]
    doc: dict[str, Any] = {
        "format": SEQUENCE_FORMAT, "version": VERSION,
        "source": Path(rig.source).name, "source_sha256": rig.sha256,
        "animation": {"index": animation, "name": anim.name, "start": anim.start, "end": anim.end},
        "mode": mode, "fps": fps, "pattern": Path(pattern).name, "grid": grid.to_metadata(),
        "planned": len(frames), "complete": False, "frames": [],
    }
    run = SequenceRun(target, doc["frames"], grid, timings=timings)
    voxelizer = FrameVoxelizer(rig, grid, mode, backend, ctx, timings)
    try:
        if target is not None:
            write_manifest(target, doc)
        for k, f in enumerate(frames):
            start = time.perf_counter()
            pose = rig.pose(f.time, animation)
            slicemap = voxelizer.frame(pose, extents[k] if extents is not None else None)
            run.seconds.append(time.perf_counter() - start)
            name = pattern.format(frame=f.frame)
            with timings.timed("write"):
                write(slicemap, name)
            folder = target.parent if target is not None else Path(name).parent
            doc["frames"].append({"frame": f.frame, "time": f.time, "file": _relative(Path(name), folder),
                                  "voxels": slicemap.count()})
            doc["complete"] = k + 1 == len(frames)
            if target is not None:
                with timings.timed("manifest"):
                    write_manifest(target, doc)
            if progress:
                progress(k + 1, len(frames))
    finally:
        run.bytes_per_frame, run.bytes_once = voxelizer.bytes_per_frame, voxelizer.bytes_once
        run.resident_frames = voxelizer.resident_frames
        voxelizer.release()
    return run


def _relative(path: Path, folder: Path) -> str:
    import os

    return os.path.relpath(path.resolve(), folder.resolve())


def report(run: SequenceRun) -> dict[str, Any]:
    """What ``--json`` prints for a sequence."""
    seconds = run.seconds
    return {
        "manifest": str(run.manifest) if run.manifest else None,
        "frames": run.frames,
        "width": run.grid.width, "height": run.grid.height, "slices": run.grid.depth,
        "seconds_per_frame": {"mean": float(np.mean(seconds)) if seconds else 0.0,
                              "min": float(np.min(seconds)) if seconds else 0.0},
        "resident_frames": run.resident_frames,
        "bytes_uploaded_once": run.bytes_once,
        "bytes_uploaded_per_frame": run.bytes_per_frame,
    }
