"""``slicemap scatter`` as a library call: ``run_scatter`` loads the scene, splits it into the
scattering object and the rest, reads or voxelizes the object's two solid slicemaps (one for the
march, one from the light), builds the rest's shadow layers, renders and writes; ``report`` is
what ``--json`` prints."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import formats, gl
from ...errors import SlicemapError
from ...grid import fitted_summary
from ...io.png import write_picture
from ...scene import Scene, SceneObject, load_scene
from ...slicemap import Slicemap
from ...timings import Stages, Timings, stages_or_default
from ...voxelize import voxelize
from ..camera import Camera
from ..light import Light
from ..refract import object_solid, write_channels_exr
from ..shadow import build_light_maps, check_belongs, light_grid, shadow_light, sub_scene
from ..shadow.framing import framed_points
from ..volume import require_solid
from .medium import Medium
from .render import ScatterResult, render_scatter

log = logging.getLogger(__name__)

Vector = Sequence[float]

#: Key of the description in a light slicemap written by ``--save-light-slicemap``.
META_KEY = "scatter"

#: The floor added under an object alone: this many times the object's size on each side.
FLOOR_SCALE = 2.5

#: Its colour (linear RGB): a light warm grey.
FLOOR_COLOR = (0.78, 0.76, 0.72, 1.0)


@dataclass(eq=False)
class ScatterRun:
    """What ``run_scatter`` did: the two slicemaps, the light, the camera, the render, the files
    written and read, and the seconds per stage (``seconds``, with ``total``)."""

    scene_path: str
    output: str
    objects: list[str]
    rest: list[str]
    solid: Slicemap
    light_solid: Slicemap
    light: Light
    camera: Camera
    medium: Medium
    result: ScatterResult
    maps_path: str | None
    written: list[str]
    read: list[str]
    seconds: dict[str, float]
    timings: Timings = field(default_factory=Timings)


def split_scene(scene: Scene, patterns: Sequence[str]) -> tuple[Scene, Scene | None]:
    """(the scattering objects: those matching ``patterns``, default all; the rest or None).
    Refuses open objects among the first: a solid voxelization needs closed meshes."""
    obj = scene.select(list(patterns) or None)
    open_objects = [o.name for o in obj.objects if not o.watertight and o.face_count]
    if open_objects:
        names = ", ".join(open_objects[:5]) + (" ..." if len(open_objects) > 5 else "")
        raise SlicemapError(f"{Path(scene.source).name or 'scene'}: {names} not closed (watertight); scattering "
                            "needs closed objects (pick them with --object)")
    chosen = {o.id for o in obj.objects}
    others = [o for o in scene.objects if o.id not in chosen and o.face_count]
    return obj, (sub_scene(scene, others) if others else None)


def floor_scene(bounds: np.ndarray, up: Vector) -> Scene:
    """A square floor (two triangles, object 'floor') just under ``bounds`` (2, 3) across ``up``,
    ``FLOOR_SCALE`` times the box's size on each side of its centre."""
    box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    n = np.asarray(up, dtype=np.float64)
    n = n / np.linalg.norm(n)
    centre = box.mean(axis=0)
    corners = np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    base = centre + n * (float((corners @ n).min()) - float(centre @ n))
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    half = FLOOR_SCALE * float(np.linalg.norm(box[1] - box[0]))
    vertices = np.array([base + half * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    faces = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int64)
    if np.cross(vertices[2] - vertices[0], vertices[1] - vertices[0]) @ n < 0:
        faces = faces[:, ::-1].copy()
    return Scene(vertices, faces, np.zeros(2, np.int32), [SceneObject(0, "floor", 0, 2, FLOOR_COLOR)])


def light_solid_slicemap(obj: Scene, light: Light | None, path: str | None, light_resolution: int,
                         slices: int | None, backend: str, ctx: Any, scene: Scene) -> tuple[Slicemap, Light]:
    """The object's solid slicemap from the light and that light: read from ``path`` (the light
    then comes from its grid; it must come from ``scene``'s file) or voxelized on
    ``light_grid(obj, light, light_resolution, slices)``."""
    if path is not None:
        sm = formats.read(path)
        require_solid(sm, what=path)
        check_belongs(sm, scene, path)
        return sm, Light.from_grid(sm.grid)
    assert light is not None
    sm = voxelize(obj, light_grid(obj, light, light_resolution, slices), mode="solid", backend=backend, ctx=ctx)
    sm.meta[META_KEY] = {"light": light.to_metadata(), "objects": obj.object_names()}
    return sm, light


def run_scatter(
    scene_path: str,
    output: str,
    *,
    medium: Medium,
    patterns: Sequence[str] = (),
    slicemap_path: str | None = None,
    light_slicemap_path: str | None = None,
    resolution: int = 256,
    grid_kind: str = "regular",
    backend: str = "gl",
    light_dir: Vector | None = None,
    light_pos: Vector | None = None,
    light_target: Vector | None = None,
    light_fov: float | None = None,
    light_resolution: int = 256,
    slices: int | None = None,
    ambient: float = 0.25,
    bias: float = 1.0,
    receiver_plane: bool = True,
    floor: bool | None = None,
    eye: Vector | None = None,
    look_at: Vector | None = None,
    up: Vector = (0.0, 1.0, 0.0),
    fov: float = 40.0,
    size: tuple[int, int] = (800, 600),
    maps_path: str | None = None,
    save_slicemap: str | None = None,
    save_light_slicemap: str | None = None,
    fmt: str | None = None,
    samples: int = 1,
    stages: Stages | None = None,
) -> ScatterRun:
    """Render the closed objects of ``scene_path`` matching ``patterns`` (default all) as a
    scattering ``medium`` into the picture ``output``, the other objects drawn as ``shadow``
    draws them (``floor``: a floor under the object; None: only when nothing else is there).

    The object's solid slicemap for the march is read from ``slicemap_path`` or voxelized at
    ``resolution`` (``grid_kind``, ``backend``); the one from the light is read from
    ``light_slicemap_path`` (the light comes from its grid) or voxelized from the light the
    ``light_*`` arguments give (``shadow_light``) at ``light_resolution`` (``slices``).
    ``maps_path`` also writes d_light, d_cam and the exit point per pixel (EXR);
    ``save_slicemap`` / ``save_light_slicemap`` the two slicemaps.
    """
    start = time.perf_counter()
    timed = stages_or_default(stages)
    timings = Timings()
    scene = timed("load", lambda: load_scene(scene_path))
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    obj, rest = split_scene(scene, patterns)
    if floor or (floor is None and rest is None):
        rest = floor_scene(obj.bounds(), up) if rest is None else _joined(rest, floor_scene(obj.bounds(), up))
    read = [p for p in (slicemap_path, light_slicemap_path) if p is not None]
    gl_ctx = gl.create_context()
    try:
        light = None
        if light_slicemap_path is None:
            light = shadow_light(obj if rest is None else _joined(obj, rest), light_dir, light_pos, light_target,
                                 light_fov)
        light_solid, light = timed("light_slicemap", lambda: light_solid_slicemap(
            obj, light, light_slicemap_path, light_resolution, slices, backend, gl_ctx, scene))
        solid = timed("slicemap", lambda: object_solid(obj, slicemap_path, fmt, resolution, grid_kind, backend,
                                                       gl_ctx, timings))
        rest_maps = None if rest is None else timed("rest_light_maps", lambda: build_light_maps(
            rest, light, resolution=max(light_resolution, 512), slices=slices, ctx=gl_ctx))
        camera = scatter_camera(obj, rest, light, size, fov, up, eye, look_at)
        result = timed("render", lambda: render_scatter(
            obj, solid, light_solid, light, camera, medium, rest, rest_maps, ambient=ambient, bias=bias,
            receiver_plane=receiver_plane, ctx=gl_ctx, timings=timings, samples=samples))
    except BaseException:
        timed.close()
        raise
    finally:
        gl.release_context(gl_ctx)
    written = timed("write", lambda: _write(result, output, maps_path, save_slicemap, save_light_slicemap, solid,
                                            light_solid, camera, light, medium, scene_path))
    timed.close()
    timed.seconds["total"] = time.perf_counter() - start
    return ScatterRun(scene_path, output, obj.object_names(), [] if rest is None else rest.object_names(), solid,
                      light_solid, light, camera, medium, result, maps_path, written, read, timed.seconds, timings)


def scatter_camera(obj: Scene, rest: Scene | None, light: Light, size: tuple[int, int], fov: float, up: Vector,
                   eye: Vector | None, look_at: Vector | None) -> Camera:
    """The given camera, or one framing the object and its shadow on the flat parts of the rest
    (``shadow``'s ``framed_points``)."""
    everything = obj if rest is None else _joined(obj, rest)
    if eye is None and look_at is None:
        return Camera.framing_points(framed_points(everything, light), width=size[0], height=size[1], fov=fov, up=up)
    return Camera.framing(obj.used_vertices(), width=size[0], height=size[1], fov=fov, up=up, eye=eye,
                          look_at=look_at)


def _joined(a: Scene, b: Scene) -> Scene:
    """The objects of ``a`` then those of ``b`` in one scene (``a``'s file and hash)."""
    offset, first, next_id = len(a.vertices), len(a.faces), max((o.id for o in a.objects), default=-1) + 1
    objects = list(a.objects) + [SceneObject(next_id + k, o.name, first + o.first_face, o.face_count, o.base_color,
                                             o.opacity, o.alpha_mode, o.watertight) for k, o in enumerate(b.objects)]
    ids = {o.id: next_id + k for k, o in enumerate(b.objects)}
    face_object = np.concatenate([a.face_object, np.array([ids[int(i)] for i in b.face_object], np.int32)])
    return Scene(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + offset]), face_object,
                 objects, a.source, a.sha256, list(a.warnings))


def _write(result: ScatterResult, output: str, maps_path: str | None, save_slicemap: str | None,
           save_light_slicemap: str | None, solid: Slicemap, light_solid: Slicemap, camera: Camera, light: Light,
           medium: Medium, scene_path: str) -> list[str]:
    write_picture(output, result.image)
    written = [output]
    if maps_path is not None:
        channels = {"d_light": result.d_light, "d_cam": result.d_cam, "exit.x": result.exit_points[..., 0],
                    "exit.y": result.exit_points[..., 1], "exit.z": result.exit_points[..., 2]}
        meta = {"slicemapScatter": _json({"camera": camera.to_metadata(), "light": light.to_metadata(),
                                          "medium": medium.to_metadata(), "source": Path(scene_path).name,
                                          "units": "world units"})}
        write_channels_exr(maps_path, channels, meta)
        written.append(maps_path)
    for sm, target in ((solid, save_slicemap), (light_solid, save_light_slicemap)):
        if target is not None:
            formats.write(sm, target)
            written.append(target)
    return written


def _json(value: Any) -> str:
    import json

    return json.dumps(value, sort_keys=True)


def report(run: ScatterRun) -> dict[str, Any]:
    """The JSON-ready account of a run (what ``slicemap scatter --json`` prints)."""
    mask = run.result.mask
    on = bool(mask.any())

    def grid_of(sm: Slicemap) -> dict[str, Any]:
        grid = sm.grid
        return {"width": grid.width, "height": grid.height, "slices": grid.depth,
                "voxel_size": grid.voxel_size.tolist() if grid.is_affine else None,
                "fitted": fitted_summary(grid), "voxels_set": sm.count()}

    return {
        "input": run.scene_path,
        "output": run.output,
        "maps": run.maps_path,
        "written": run.written,
        "slicemaps_read": run.read,
        "objects": run.objects,
        "rest": run.rest,
        "light": run.light.to_metadata(),
        "grid": grid_of(run.solid),
        "light_grid": grid_of(run.light_solid),
        "medium": run.medium.to_metadata(),
        "camera": run.camera.to_metadata(),
        "object_pixels": int(mask.sum()),
        "mean_d_cam": float(np.nanmean(run.result.d_cam)) if on else None,
        "mean_d_light_at_exit": float(np.nanmean(run.result.d_light)) if on else None,
        "seconds": {k: round(v, 6) for k, v in run.seconds.items()},
        "stages": {k: round(v, 6) for k, v in run.timings.stages.items()},
    }
