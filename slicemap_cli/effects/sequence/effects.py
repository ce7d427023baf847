"""Animated effects: ``shadow`` and ``refract`` of an animated glTF, one picture per frame.

``shadow_frames`` and ``refract_frames`` pose the rig at every frame's time (``Rig.scene_at``)
and run the static effect on that posed scene (``run_shadow`` / ``run_refract`` with ``scene=``),
so each frame's picture is the picture of its posed mesh rendered as a static scene with the
same framing. What the frames share is fixed once for the sequence, from the union of the
frames' bounds (``sequence_bounds``):

- shadow: the light grid covers that box (``cover``: its 8 corners; ``--light-fit scene``, one
  grid for every frame of a fixed light), the camera frames every frame's casters and shadows
  (the box round each frame's ``framed_points``); with ``light_from_scene`` the glTF's first
  ``KHR_lights_punctual`` light at its node's world transform at each frame's time;
- refract (rigid motion only: node TRS, no skins or morph targets): the solid grid, the default
  camera and the backdrop are made for that box.

The voxels of every frame come from the rig's resident geometry (``voxelize.sequence.
FrameVoxelizer``, one per opacity layer or selection, on one GL context for the whole sequence):
the rig goes up once, and per frame only its matrix table and morph weights, on both GL paths
(compute and raster scans), orthographic or perspective (a spot light's) light grids; a grid the
resident path does not cover (``--grid fitted``), or a frame that leaves the grid, takes the
static route for that frame.
A shadow sequence's camera pass gets its vertex buffer from the same rig (``ResidentCorners``:
the pose pass and ``corners.comp.glsl``), not from corners built and uploaded per frame; the
posed ``Scene`` (numba, ``Rig.scene_at``) still gives the framing, the light and the depth range.
A refract sequence's camera pass likewise (``ResidentSurface``: the pose pass into world space
and ``surface.comp.glsl``: smooth normals by trimesh's rule, then position and normal per corner).

A sequence writes ``STEM_{frame:04d}.png`` beside ``output`` and the animated picture (an APNG
for .png, a GIF for .gif) to ``output`` itself, as ``view`` does for a manifest; one pose (``--time``)
writes ``output`` alone.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ...errors import SceneError
from ...io.png import write_animation
from ...scene.rig import Pose, Rig
from .pictures import frame_pictures, sequence_fps
from .run import FrameTime, sequence_bounds

log = logging.getLogger(__name__)


@dataclass
class PictureSequence:
    """What ``shadow_frames`` / ``refract_frames`` wrote: ``output`` (the animated picture of a
    sequence, or the one picture of a pose), each frame's picture, the union ``bounds`` and the
    per-frame effect runs."""

    output: str
    frames: list[dict[str, Any]]
    bounds: np.ndarray
    fps: float
    sequence: bool
    runs: list[Any] = field(default_factory=list)
    resident: dict[str, int] = field(default_factory=dict)

    def report(self, frame_report: Callable[[Any], dict[str, Any]]) -> dict[str, Any]:
        return {"output": self.output, "animated": self.sequence, "fps": self.fps,
                "bounds": self.bounds.tolist(), "resident": self.resident, "frames": [
                    dict(f, **{"run": frame_report(run)}) for f, run in zip(self.frames, self.runs)]}


class ResidentVoxels:
    """The voxelizations of a sequence's frames from the rig's resident geometry: one
    ``FrameVoxelizer`` per (objects, mode), made on first use, posed at ``pose`` (set per frame)."""

    def __init__(self, rig: Rig, backend: str, ctx: Any) -> None:
        self.rig, self.backend, self.ctx = rig, backend, ctx
        self.rows = {o.id: k for k, o in enumerate(rig.objects)}
        self.pool: dict[tuple, Any] = {}
        self.pose: Pose | None = None
        self.extent: np.ndarray | None = None  # the frame's world bounds (the CPU backend's resident route)
        self.grid: Any = None  # the last grid voxelized on

    def voxels(self, objects: list[Any], grid: Any, mode: str = "surface") -> Any:
        assert self.pose is not None
        self.grid = grid
        return self.voxelizer(tuple(self.rows[o.id] for o in objects), mode, grid).frame(self.pose, self.extent, grid)

    def voxelizer(self, rows: tuple[int, ...], mode: str, grid: Any) -> Any:
        """The pool's ``FrameVoxelizer`` of these rig objects and mode (made on first use)."""
        from ...voxelize.sequence import FrameVoxelizer

        voxelizer = self.pool.get((rows, mode))
        if voxelizer is None:
            whole = rows == tuple(range(len(self.rig.objects)))
            voxelizer = FrameVoxelizer(self.rig, grid, mode, self.backend, self.ctx, objects=None if whole else rows)
            self.pool[(rows, mode)] = voxelizer
        return voxelizer

    def summary(self) -> dict[str, int]:
        """Frames voxelized resident (per voxelization), bytes uploaded once and per frame."""
        pool = self.pool.values()
        return {"frames": sum(v.resident_frames for v in pool), "bytes_once": sum(v.bytes_once for v in pool),
                "bytes_per_frame": sum(v.bytes_per_frame for v in pool)}

    def release(self) -> None:
        for voxelizer in self.pool.values():
            voxelizer.release()
        self.pool = {}


class ResidentCorners:
    """The camera pass's vertex buffer of each frame, built on the GPU from the resident rig
    (``corners.comp.glsl``): the pose pass poses every vertex relative to the frame's centre
    (``FrameVoxelizer.pose_world``, the faces in the frame's winding) and a compute pass writes
    the (F*3, 9) corners ``scene_pass.corner_attributes`` gives, in float32 arithmetic (normals
    may differ from float64's in the last bits); the faces' colours go up once. Built once per
    frame, for the render and its supersampled render (``render_shadows``' ``corners``)."""

    def __init__(self, resident: ResidentVoxels) -> None:
        self.resident = resident
        self.gl: dict[str, Any] = {}
        self.built: tuple[Any, Any] | None = None  # (pose, origin) the corners buffer holds
        self.frames = 0

    def __call__(self, ctx: Any, scene: Any) -> tuple[Any, np.ndarray]:
        from .. import scene_pass

        pose, resident = self.resident.pose, self.resident
        if self.built is not None and self.built[0] is pose:
            return self.gl["corners"], self.built[1]
        bounds = scene.bounds()
        origin = (bounds[0] + bounds[1]) / 2
        shift = np.eye(4)
        shift[:3, 3] = -origin
        whole = tuple(range(len(resident.rig.objects)))
        got = None
        if resident.grid is not None and ctx is resident.ctx and len(scene.faces) == len(resident.rig.faces):
            got = resident.voxelizer(whole, "surface", resident.grid).pose_world(pose, shift)
        if got is None:  # no resident geometry: the corners from the posed scene
            return scene_pass.corner_attributes(scene)
        if not self.gl:
            from ... import gl

            colors = np.ascontiguousarray(scene_pass.face_colors(scene), dtype=np.float32)
            self.gl = {"colors": ctx.buffer(colors), "corners": ctx.buffer(reserve=max(108 * len(colors), 36)),
                       "program": ctx.compute_shader(gl.shader_source(Path(__file__).parent, "corners.comp.glsl"))}
        posed, faces = got
        for binding, buffer in enumerate((posed, faces, self.gl["colors"], self.gl["corners"])):
            buffer.bind_to_storage_buffer(binding)
        program = self.gl["program"]
        program["u_faces"].value = len(scene.faces)
        groups = -(-len(scene.faces) // 64)
        program.run(min(groups, 65535), -(-groups // 65535))
        ctx.memory_barrier()
        self.built = (pose, origin)
        self.frames += 1
        return self.gl["corners"], origin

    def release(self) -> None:
        for value in self.gl.values():
            value.release()
        self.gl = {}


class ResidentSurface:
    """A refract sequence's camera-pass vertex buffer of each frame, built on the GPU from the
    resident rig (``surface.comp.glsl``): the pose pass poses every vertex into world space
    (``FrameVoxelizer.pose_world``, the faces in the frame's winding; the solid's voxelizer,
    or one of its own on GL where the solid is voxelized on the CPU), one compute pass gives each
    vertex its angle-weighted smooth normal (trimesh's rule, ``refract.render.vertex_normals``)
    and one writes the (F*3, 6) float32 corners (position, normal) the static render uploads.
    Each vertex's faces (which never change: rigid motion keeps the topology) go up once; per
    frame only the pose pass's matrix table. float32 arithmetic: normals may differ from
    float64's in the last bits. Built once per frame, for every pass of its render."""

    def __init__(self, resident: ResidentVoxels) -> None:
        self.resident = resident
        self.gl: dict[str, Any] = {}
        self.own: Any = None  # a GL FrameVoxelizer where the solid's backend is the CPU
        self.built: Any = None  # the pose the corners buffer holds
        self.frames = 0
        self.bytes_once = 0

    def _rig_voxelizer(self, ctx: Any) -> Any:
        from ...voxelize.sequence import FrameVoxelizer

        resident = self.resident
        whole = tuple(range(len(resident.rig.objects)))
        if resident.backend == "gl":
            return resident.voxelizer(whole, "solid", resident.grid)
        if self.own is None:
            self.own = FrameVoxelizer(resident.rig, resident.grid, "solid", "gl", ctx)
        return self.own

    def __call__(self, ctx: Any, scene: Any) -> Any:
        """The corners buffer on ``ctx`` (the caller must not release it), or None where the
        rig is not resident on it (the caller uploads the posed scene's corners)."""
        resident, pose = self.resident, self.resident.pose
        if resident.grid is None or ctx is not resident.ctx or len(scene.faces) != len(resident.rig.faces):
            return None
        if self.built is not None and self.built is pose:
            return self.gl["corners"]
        voxelizer = self._rig_voxelizer(ctx)
        if voxelizer is self.own:  # its bytes are this frame's pose pass alone
            voxelizer.bytes_per_frame = 0
        got = voxelizer.pose_world(pose, np.eye(4))
        if got is None:
            return None
        if not self.gl:
            self._upload(ctx)
        posed, faces = got
        for binding, buffer in enumerate((posed, faces, self.gl["start"], self.gl["incident"], self.gl["normals"],
                                          self.gl["corners"])):
            buffer.bind_to_storage_buffer(binding)
        for stage, count in ((0, len(resident.rig.rest)), (1, len(resident.rig.faces))):
            program = self.gl[f"stage{stage}"]
            program["u_count"].value = count
            groups = max(-(-count // 64), 1)
            program.run(min(groups, 65535), -(-groups // 65535))
            ctx.memory_barrier()
        self.built = pose
        self.frames += 1
        return self.gl["corners"]

    def _upload(self, ctx: Any) -> None:
        from ... import gl

        rig = self.resident.rig
        corners = np.asarray(rig.faces, dtype=np.int64).reshape(-1)
        order = np.argsort(corners, kind="stable")
        incident = np.ascontiguousarray(order // 3, dtype=np.uint32)  # each vertex's faces, in face order
        start = np.zeros(len(rig.rest) + 1, dtype=np.uint32)
        start[1:] = np.cumsum(np.bincount(corners, minlength=len(rig.rest)))
        source = Path(__file__).parent
        self.gl = {"start": ctx.buffer(start), "incident": ctx.buffer(incident if len(incident) else start[:1]),
                   "normals": ctx.buffer(reserve=max(12 * len(rig.rest), 12)),
                   "corners": ctx.buffer(reserve=max(72 * len(rig.faces), 72))}
        for stage in (0, 1):
            self.gl[f"stage{stage}"] = ctx.compute_shader(gl.shader_source(source, "surface.comp.glsl",
                                                                           {"STAGE": stage}))
        self.bytes_once = start.nbytes + incident.nbytes

    def summary(self) -> dict[str, int]:
        """What the camera pass adds to ``ResidentVoxels.summary``: its frames, and its own
        uploads (the incidences; a GL rig of its own where the solid is voxelized on the CPU)."""
        own = self.own
        return {"camera_frames": self.frames,
                "bytes_once": self.bytes_once + (own.bytes_once if own is not None else 0),
                "bytes_per_frame": own.bytes_per_frame if own is not None else 0}

    def release(self) -> None:
        for value in self.gl.values():
            value.release()
        self.gl = {}
        if self.own is not None:
            self.own.release()
            self.own = None


def box_corners(bounds: np.ndarray) -> np.ndarray:
    lo, hi = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def scene_light(rig: Rig, pose: Pose, points: np.ndarray):
    """The rig's first punctual light at ``pose`` as an effects ``Light`` (one-line SceneError
    naming the file when there is none)."""
    from ...scene.lights import first_light
    from ..light import Light

    try:
        return Light.from_punctual(first_light(rig.header, pose.node_world), points)
    except SceneError as exc:
        raise SceneError(f"{rig.source}: {exc}") from None


def _render(rig: Rig, animation: int, frames: list[FrameTime], output: str, sequence: bool,
            fps: float, draw: Callable[[Any, Pose, str], Any], progress: Any,
            resident: ResidentVoxels | None = None,
            extents: list[np.ndarray] | None = None) -> tuple[list[Any], list[dict]]:
    names = frame_pictures(output, [f.frame for f in frames]) if sequence else [output]
    runs, written = [], []
    for k, (f, name) in enumerate(zip(frames, names)):
        pose = rig.pose(f.time, animation)
        if resident is not None:
            resident.pose, resident.extent = pose, (extents[k] if extents is not None else None)
        scene = rig.scene_at(pose)
        scene.warnings = []  # said once, when the rig was loaded
        runs.append(draw(scene, pose, name))
        written.append({"frame": f.frame, "time": f.time, "file": name})
        if progress:
            progress(k + 1, len(frames))
    return runs, written


def _finish(output: str, frames: list[FrameTime], runs: list[Any], written: list[dict], bounds: np.ndarray,
            sequence: bool, fps: float, image: Callable[[Any], np.ndarray],
            resident: ResidentVoxels) -> PictureSequence:
    rate = sequence_fps([f.time for f in frames], fps)
    if sequence:
        write_animation(output, [image(run) for run in runs], rate)
    return PictureSequence(output, written, bounds, rate, sequence, runs, resident.summary())





def shadow_frames(rig: Rig, animation: int, frames: list[FrameTime], output: str, *, sequence: bool,
                  fps: float = 24.0, light_from_scene: bool = False, progress: Any = None,
                  **shadow: Any) -> PictureSequence:
    """``run_shadow`` of every frame (see the module doc); ``shadow`` holds its other options."""
    from ..camera import Camera
    from ..shadow import run_shadow, shadow_light
    from ..shadow.framing import framed_points

    union, extents = sequence_bounds(rig, animation, frames)
    cover = box_corners(union)
    light_args = {k: shadow.pop(k, None) for k in ("light_dir", "light_pos", "light_target", "light_fov")}
    shadow["light_fit"] = "scene"

    def light_at(scene: Any, pose: Pose):
        if light_from_scene:
            return scene_light(rig, pose, cover)
        return shadow_light(scene, points=cover, **light_args)

    eye, look_at = shadow.pop("eye", None), shadow.pop("look_at", None)
    if eye is None and look_at is None:  # frame what casts and receives in every frame
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for f in frames:
            pose = rig.pose(f.time, animation)
            scene = rig.scene_at(pose)
            points = framed_points(scene, light_at(scene, pose))
            lo, hi = np.minimum(lo, points.min(axis=0)), np.maximum(hi, points.max(axis=0))
        size = shadow.get("size", (800, 600))
        camera = Camera.framing_points(box_corners(np.stack([lo, hi])), width=size[0], height=size[1],
                                       fov=shadow.get("fov", 40.0), up=shadow.get("up", (0.0, 1.0, 0.0)))
        eye, look_at = camera.eye.tolist(), camera.look_at.tolist()

    from ... import gl

    ctx = gl.create_context()
    resident = ResidentVoxels(rig, "gl", ctx)
    corners = ResidentCorners(resident)  # a sequence's camera pass; one pose renders as a static scene

    def draw(scene: Any, pose: Pose, name: str) -> Any:
        return run_shadow(rig.source, name, scene=scene, light=light_at(scene, pose), cover=cover, eye=eye,
                          look_at=look_at, ctx=ctx, voxels=resident.voxels, corners=corners if sequence else None,
                          **shadow)

    try:
        runs, written = _render(rig, animation, frames, output, sequence, fps, draw, progress, resident, extents)
        done = _finish(output, frames, runs, written, union, sequence, fps, lambda run: run.render.image, resident)
        done.resident["camera_frames"] = corners.frames
        return done
    finally:
        corners.release()
        resident.release()
        gl.release_context(ctx)


def refract_frames(rig: Rig, animation: int, frames: list[FrameTime], output: str, *, sequence: bool,
                   fps: float = 24.0, progress: Any = None, **refract: Any) -> PictureSequence:
    """``run_refract`` of every frame (see the module doc); rigid motion only."""
    from ...scene.checks import is_watertight
    from ..refract import run_refract

    if rig.skins or rig.morph_target_count:
        raise SceneError(f"{rig.source}: refract takes rigid motion only (node transforms); this scene "
                         f"has {'skins' if rig.skins else 'morph targets'}")
    union, extents = sequence_bounds(rig, animation, frames)
    # Rigid motion keeps a closed object closed: test it once, on the first frame's pose.
    first = rig.scene_at(rig.pose(frames[0].time, animation))
    objects = [replace(o, watertight=is_watertight(first.vertices, first.faces[o.first_face:o.first_face + o.face_count]))
               for o in rig.objects]
    rig = replace(rig, objects=objects)

    from ... import gl

    ctx = gl.create_context()
    resident = ResidentVoxels(rig, refract.get("backend", "gl"), ctx)

    surface = ResidentSurface(resident)  # a sequence's camera pass; one pose renders as a static scene

    def draw(scene: Any, pose: Pose, name: str) -> Any:
        return run_refract(rig.source, name, scene=scene, bounds=union, ctx=ctx,
                           voxels=lambda part, grid: resident.voxels(part.objects, grid, "solid"),
                           corners=surface if sequence else None, **refract)

    try:
        runs, written = _render(rig, animation, frames, output, sequence, fps, draw, progress, resident, extents)
        done = _finish(output, frames, runs, written, union, sequence, fps, lambda run: run.result.to_uint8(),
                       resident)
        camera = surface.summary()
        done.resident["camera_frames"] = camera["camera_frames"]
        done.resident["bytes_once"] += camera["bytes_once"]
        done.resident["bytes_per_frame"] += camera["bytes_per_frame"]
        return done
    finally:
        surface.release()
        resident.release()
        gl.release_context(ctx)


def names_written(output: str, frames: list[FrameTime], sequence: bool) -> list[str]:
    """Every picture a run writes (for the overwrite check before any work)."""
    return ([output] + frame_pictures(output, [f.frame for f in frames])) if sequence else [output]


