"""``slicemap cull`` as a library call: ``run_cull`` loads the scene, picks casters and
receivers, builds (or reads) the receiver slicemap, culls and clamps, measures the fill on GL and
writes the renders and files; ``run_report`` is the report it prints and writes."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Sequence

from ... import formats
from ...errors import SlicemapError
from ...io.png import write_picture
from ...scene import Scene, SceneObject, load_scene
from ...timings import Stages, Timings, stages_or_default
from ..camera import Camera
from ..light import Light
from .clamp import cull_casters
from .lightspace import DEFAULT_LIGHT_DIRECTION, light_grid
from .objects import select_objects, split_patterns
from .receivers import ReceiverMap, build_receiver_map, wrap_receiver_map
from .report import report, write_volumes
from .results import CullResult


log = logging.getLogger(__name__)

Vector = Sequence[float]


class CameraOptionsError(SlicemapError):
    """The camera the options describe cannot frame the receivers (a usage error)."""


@dataclass(eq=False)
class CullRun:
    """What ``run_cull`` did: the verdicts and volumes, the GL passes that measured them, the
    files it wrote (``outputs``: name -> path) and the seconds per stage (and total)."""

    scene_path: str
    scene: Scene
    light: Light
    receiver_objects: list[SceneObject]
    receiver_map: ReceiverMap
    camera: Camera
    result: CullResult
    passes: Any  # cull.gl.Passes
    outputs: dict[str, str]
    seconds: dict[str, float]

    @property
    def receiver_ids(self) -> list[int]:
        return [o.id for o in self.receiver_objects]


def cull_light(light_dir: Vector | None = None, light_pos: Vector | None = None) -> Light:
    """A point light at ``light_pos``, else directional along ``light_dir`` (default
    ``DEFAULT_LIGHT_DIRECTION``)."""
    if light_pos is not None:
        return Light.point(light_pos)
    return Light.directional(light_dir if light_dir is not None else DEFAULT_LIGHT_DIRECTION)


def run_cull(
    scene_path: str,
    *,
    light_dir: Vector | None = None,
    light_pos: Vector | None = None,
    caster_globs: Sequence[str] = (),
    receiver_globs: Sequence[str] = (),
    light_resolution: int = 256,
    receiver_grid: str = "regular",
    slicemap_path: str | None = None,
    save_path: str | None = None,
    tiles: int = 1,
    max_intervals: int = 4,
    report_path: str | None = None,
    volumes_path: str | None = None,
    render_path: str | None = None,
    render_full_path: str | None = None,
    ambient: float = 0.3,
    eye: Vector | None = None,
    look_at: Vector | None = None,
    up: Vector = (0.0, 1.0, 0.0),
    fov: float = 40.0,
    size: tuple[int, int] = (800, 600),
    stages: Stages | None = None,
) -> CullRun:
    """Cull and clamp the shadow volumes of the scene at ``scene_path`` and measure them.

    Casters and receivers are objects by name (globs; default: all). The light is
    ``cull_light(light_dir, light_pos)``. The receiver slicemap is read from ``slicemap_path``
    (refused when made from another scene, other receivers or another light) or built on a light
    grid of ``light_resolution`` columns (``receiver_grid``: see ``build_receiver_map``) and
    written to ``save_path``. ``tiles`` and ``max_intervals`` go to ``cull_casters``; the camera
    frames the receivers where ``eye``/``look_at`` are not given (``CameraOptionsError`` when it
    cannot). Writes the renders through the culled and the full volumes (``render_path``,
    ``render_full_path``; shaded with ``ambient``) and the clamped volumes (``volumes_path``);
    ``report_path`` is only recorded in ``outputs``: the caller writes the report there.
    """
    start = time.perf_counter()
    timed = stages_or_default(stages)
    seconds = timed.seconds
    scene = timed("load", lambda: load_scene(scene_path))
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    casters, receiver_objects, receivers = pick_objects(scene, caster_globs, receiver_globs)
    light = cull_light(light_dir, light_pos)
    try:
        camera = Camera.framing(receivers.used_vertices(), width=size[0], height=size[1], fov=fov,
                                up=up, eye=eye, look_at=look_at)
    except SlicemapError as exc:
        raise CameraOptionsError(str(exc)) from None

    from ... import gl
    from . import gl as cull_gl

    gl_ctx = gl.create_context()
    try:
        log.debug("GL renderer: %s", gl.renderer(gl_ctx))
        receiver_map = _receiver_map(scene, receivers, receiver_objects, light, slicemap_path, light_resolution,
                                     receiver_grid, gl_ctx, timed)
        log.info("%s: %s, receivers %s: %s slicemap %s", scene_path, light.describe(),
                 names(receiver_objects), receiver_map.slicemap.mode, receiver_map.grid.describe())
        result = timed("cull", lambda: cull_casters(
            scene, light, receiver_map, casters, camera, tiles=tiles, max_intervals=max_intervals,
            receivers=[o.name for o in receiver_objects]))
        seconds.update({f"cull.{k}": v for k, v in result.seconds.items()})
        passes = timed("fill", lambda: cull_gl.measure(gl_ctx, scene, result, camera))
        receiver_ids = [o.id for o in receiver_objects]
        for path, name in ((render_path, "culled"), (render_full_path, "full")):
            if path is not None:
                image = cull_gl.shade(passes, scene, name, receiver_ids, ambient)
                timed("write", lambda: write_picture(path, image))
    finally:
        gl.release_context(gl_ctx)

    if volumes_path is not None:
        timed("write", lambda: write_volumes(result, volumes_path))
    if save_path is not None:
        timed("write", lambda: formats.write(receiver_map.slicemap, save_path))
    timed.close()
    seconds["total"] = time.perf_counter() - start
    outputs = {"report": report_path, "volumes": volumes_path, "render": render_path,
               "render_full": render_full_path, "slicemap": save_path}
    return CullRun(scene_path, scene, light, receiver_objects, receiver_map, camera, result, passes,
                   {k: v for k, v in outputs.items() if v is not None}, seconds)


def pick_objects(scene: Scene, caster_globs: Sequence[str], receiver_globs: Sequence[str]
                 ) -> tuple[list[SceneObject], list[SceneObject], Scene]:
    """The casters, the receivers and the scene of the receivers alone (the whole scene when no
    receiver globs are given)."""
    casters = select_objects(scene, split_patterns(caster_globs), "casters")
    receiver_patterns = split_patterns(receiver_globs)
    receiver_objects = select_objects(scene, receiver_patterns, "receivers")
    receivers = scene.select([o.name for o in receiver_objects]) if receiver_patterns else scene
    return casters, receiver_objects, receivers


def _receiver_map(scene: Scene, receivers: Scene, receiver_objects: list[SceneObject], light: Light,
                  slicemap_path: str | None, light_resolution: int, receiver_grid: str, gl_ctx: Any,
                  timed: Stages) -> ReceiverMap:
    """The receiver map: read from ``slicemap_path``, or built on the light's grid (its
    slicemap's metadata says which light and receivers it was made for)."""
    if slicemap_path is not None:
        receiver_map = timed("receiver_slicemap",
                             lambda: read_receiver_map(slicemap_path, scene, receivers, light))
    else:
        grid = light_grid(light, receivers.used_vertices(), light_resolution)
        timings = Timings()
        receiver_map = timed("receiver_slicemap", lambda: build_receiver_map(
            receivers, grid, ctx=gl_ctx, timings=timings, kind=receiver_grid))
        receiver_map.slicemap.meta["cull"] = {"light": light.to_metadata(),
                                              "receivers": [o.name for o in receiver_objects]}
    return receiver_map


def run_report(run: CullRun) -> dict[str, Any]:
    """The command's report: ``report`` of the result and its passes, with the scene, the
    seconds per stage and the files written."""
    out = report(run.result, run.passes, run.receiver_ids)
    out["scene"] = run.scene_path
    out["seconds"] = {k: round(v, 6) for k, v in run.seconds.items()}
    out["outputs"] = dict(run.outputs)
    return out


def names(objects: Sequence[SceneObject]) -> str:
    """Up to six object names, and how many more."""
    shown = [o.name for o in objects]
    return ", ".join(shown[:6]) + (f" and {len(shown) - 6} more" if len(shown) > 6 else "")


def read_receiver_map(path: str, scene: Scene, receivers: Scene, light: Light) -> ReceiverMap:
    """A receiver slicemap from a file, refused when it was made from another scene, other
    receivers or another light."""
    slicemap = formats.read(path)
    meta = slicemap.meta
    if meta.get("source_sha256") and scene.sha256 and meta["source_sha256"] != scene.sha256:
        raise SlicemapError(f"{path}: made from another scene file (its source_sha256 differs from {scene.source})")
    objects = meta.get("objects")
    if objects is not None and list(objects) != receivers.object_names():
        raise SlicemapError(f"{path}: holds objects {', '.join(map(str, objects[:6]))}, not the receivers "
                            f"{', '.join(receivers.object_names()[:6])}; pass the same --receivers")
    if not light.matches(slicemap.grid):
        raise SlicemapError(f"{path}: its grid was not made from this light ({light.describe()}); "
                            "pass the same --light-dir/--light-pos")
    return wrap_receiver_map(slicemap, receivers)
