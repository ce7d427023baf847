"""``slicemap shadow`` as a library call: ``run_shadow`` loads the scene, builds (or reads) the
light maps, renders and writes; ``report`` is what ``--json`` prints."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from ... import gl
from ...io.png import write_picture
from ...scene import Scene, load_scene
from ...timings import Stages, Timings, stages_or_default
from ..camera import Camera
from ..light import Light
from ..supersample import block_gamma_mean, sample_camera, samples_side
from .build import DEFAULT_LIGHT_DIRECTION, build_light_maps
from .framing import framed_points
from .files import load_light_maps, save_light_maps, write_maps_exr
from .layers import META_KEY, LightMaps, opacity_classes
from .render import ShadowRender, render_shadows


log = logging.getLogger(__name__)

Vector = Sequence[float]


@dataclass(eq=False)
class ShadowRun:
    """What ``run_shadow`` did: the light maps and the render, the files it wrote, its timings.

    ``light_fit`` is None when the light maps came from a file; ``seconds`` holds the stages
    (load, light_maps, save_slicemap, render, write) and the total; ``light_timings`` and
    ``render_timings`` the finer stages of building the maps and of the render.
    """

    scene_path: str
    scene: Scene
    maps: LightMaps
    camera: Camera
    render: ShadowRender
    output: str
    maps_path: str | None
    saved: list[Path]
    light_fit: str | None
    bias: float
    receiver_plane: bool
    seconds: dict[str, float]
    light_timings: Timings
    render_timings: Timings
    read: list[Path] = field(default_factory=list)  # the --slicemap files the light maps came from


def shadow_light(scene: Scene, light_dir: Vector | None = None, light_pos: Vector | None = None,
                 light_target: Vector | None = None, light_fov: float | None = None,
                 points: Any = None) -> Light:
    """The light the shadow options describe: a spot at ``light_pos`` (aimed and opened to fit
    the scene, or ``points``, where not given), else directional along ``light_dir`` (default
    ``DEFAULT_LIGHT_DIRECTION``)."""
    if light_pos is not None:
        return Light.spot(light_pos, light_target, light_fov,
                          points=scene.used_vertices() if points is None else points)
    return Light(light_dir if light_dir is not None else DEFAULT_LIGHT_DIRECTION)


def describe_layers(maps: LightMaps) -> str:
    if not maps.layers:
        return "nothing casts a shadow"
    parts = [f"alpha {layer.alpha:.3g} ({len(layer.objects)} objects)" for layer in maps.layers]
    return f"{len(parts)} opacity layer{'s' if len(parts) > 1 else ''}: " + ", ".join(parts)


def run_shadow(
    scene_path: str,
    output: str,
    *,
    light_dir: Vector | None = None,
    light_pos: Vector | None = None,
    light_target: Vector | None = None,
    light_fov: float | None = None,
    light_resolution: int = 512,
    slices: int | None = None,
    light_fit: str = "shadows",
    opacity: float | None = None,
    opacity_for: str = "transparent",
    bias: float = 1.0,
    receiver_plane: bool = True,
    ambient: float = 0.25,
    eye: Vector | None = None,
    look_at: Vector | None = None,
    up: Vector = (0.0, 1.0, 0.0),
    fov: float = 40.0,
    size: tuple[int, int] = (800, 600),
    maps_path: str | None = None,
    slicemap_path: str | None = None,
    save_path: str | None = None,
    stages: Stages | None = None,
    samples: int = 1,
    scene: Scene | None = None,
    light: Light | Callable[[Scene], Light] | None = None,
    cover: Any = None,
    ctx: Any = None,
    voxels: Any = None,
    corners: Any = None,
) -> ShadowRun:
    """Render the scene at ``scene_path`` with transmittance shadows into the PNG ``output``.

    The light maps are read from ``slicemap_path`` (the light then comes from the file), or
    built from the light the ``light_*`` arguments describe (``shadow_light``) on a grid of
    ``light_resolution`` columns (``slices``, ``light_fit``: see ``build_light_maps``).
    ``opacity``/``opacity_for`` override the scene's opacities; ``bias``, ``receiver_plane``
    and ``ambient`` go to ``render_shadows``; the camera frames what casts and receives
    (``framing.framed_points``) where neither ``eye`` nor ``look_at`` is given. ``samples``
    per pixel (a square) smooth the picture's edges: a second render on a camera with s x s the
    pixels, averaged (the other planes and ``maps_path`` stay one sample at each pixel centre). ``maps_path`` also writes T, n and depth (EXR),
    ``save_path`` the light slicemaps. ``stages`` times the stages (and shows progress).

    For an animated frame (``effects.shadow.sequence``): ``scene`` is the posed scene (not read
    from ``scene_path``, which names it), ``light`` the light (instead of the ``light_*``
    arguments; or a function of the loaded scene giving it) and ``cover`` (N, 3) the points the light grid covers instead of the scene's
    vertices, so every frame of a sequence shares one light grid; ``ctx`` a GL context to use
    (kept: the sequence's, where its geometry is resident) and ``voxels`` what voxelizes a
    layer's objects (``build_light_maps``: the frame's resident geometry), ``corners`` what gives
    the camera pass its vertex buffer on ``ctx`` (``render_shadows``).
    """
    start = time.perf_counter()
    timed = stages_or_default(stages)
    light_timings, render_timings = Timings(), Timings()
    scene = timed("load", lambda: load_scene(scene_path)) if scene is None else scene
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    if opacity is not None and opacity_for == "transparent" and all(o.opacity >= 1.0 for o in scene.objects):
        log.warning("%s: every object is opaque, so --opacity %g changes nothing; --opacity-for all "
                    "applies it to every object", scene_path, opacity)

    gl_ctx = gl.create_context() if ctx is None else ctx
    try:
        log.debug("GL renderer: %s", gl.renderer(gl_ctx))
        read: list[Path] = []
        if slicemap_path is not None:
            maps = timed("light_maps", lambda: load_light_maps(slicemap_path, scene, opacity=opacity,
                                                               scope=opacity_for, files=read))
            _warn_single_layer(maps, scene, slicemap_path, opacity, opacity_for)
            log.info("%s: light maps read from %s, not voxelized", scene_path, ", ".join(map(str, read)))
        else:
            if light is None:
                light = shadow_light(scene, light_dir, light_pos, light_target, light_fov, cover)
            elif callable(light):
                light = light(scene)
            maps = timed("light_maps", lambda: build_light_maps(
                scene, light, resolution=light_resolution, slices=slices, opacity=opacity,
                scope=opacity_for, ctx=gl_ctx, timings=light_timings, fit=light_fit, points=cover, voxels=voxels))
        log.info("%s: %s, light grid %s, %s", scene_path, maps.light.describe(), maps.grid.describe(),
                 describe_layers(maps))
        saved: list[Path] = []
        if save_path is not None:
            saved = timed("save_slicemap", lambda: save_light_maps(maps, save_path))
        if eye is None and look_at is None:
            camera = Camera.framing_points(framed_points(scene, maps.light), width=size[0], height=size[1],
                                           fov=fov, up=up)
        else:
            camera = Camera.framing(scene.used_vertices(), width=size[0], height=size[1],
                                    fov=fov, up=up, eye=eye, look_at=look_at)
        side = samples_side(samples)
        result = timed("render", lambda: render_shadows(
            scene, maps, camera, bias=bias, ambient=ambient, receiver_plane=receiver_plane, ctx=gl_ctx,
            timings=render_timings, corners=corners))
        if side > 1:
            fine = timed("supersample", lambda: render_shadows(
                scene, maps, sample_camera(camera, side), bias=bias, ambient=ambient,
                receiver_plane=receiver_plane, ctx=gl_ctx, corners=corners))
            result = replace(result, image=block_gamma_mean(fine.image, side))
    finally:
        if ctx is None:
            gl.release_context(gl_ctx)

    description = {"light": maps.light.to_metadata(), "camera": camera.to_metadata(), "bias": bias,
                   "receiver_plane": receiver_plane,
                   "source": Path(scene_path).name, "source_sha256": scene.sha256}

    def write() -> None:
        write_picture(output, result.image)
        if maps_path is not None:
            write_maps_exr(result, maps_path, description)

    timed("write", write)
    timed.close()
    timed.seconds["total"] = time.perf_counter() - start
    return ShadowRun(scene_path, scene, maps, camera, result, output, maps_path, saved,
                     None if slicemap_path is not None else light_fit, bias, receiver_plane, timed.seconds,
                     light_timings, render_timings, read)


def _warn_single_layer(maps: LightMaps, scene: Scene, slicemap_path: str, opacity: float | None,
                       opacity_for: str) -> None:
    """A plain slicemap is one layer: say so when the scene has several opacity classes."""
    if maps.layers and META_KEY not in maps.layers[0].slicemap.meta:
        classes = opacity_classes(scene, opacity, opacity_for)
        if len(classes) > 1:
            log.warning("%s holds every object in one layer of alpha %g; the scene has %d opacity "
                        "classes (make the slicemap with --save-slicemap to keep them apart)",
                        Path(slicemap_path).name, maps.layers[0].alpha, len(classes))


def report(run: ShadowRun) -> dict[str, Any]:
    """The JSON-ready account of a run (what ``slicemap shadow --json`` prints)."""
    maps, grid = run.maps, run.maps.grid
    stages = {f"light_{k}": v for k, v in run.light_timings.stages.items()}
    stages.update({f"render_{k}": v for k, v in run.render_timings.stages.items()})
    return {
        "input": run.scene_path,
        "output": str(run.output),
        "maps": run.maps_path,
        "slicemaps": [str(p) for p in run.saved],
        "slicemaps_read": [str(p) for p in run.read],
        "light": maps.light.to_metadata(),
        "light_grid": {"width": grid.width, "height": grid.height, "slices": grid.depth,
                       "voxel_size": grid.voxel_size.tolist() if grid.is_affine else None,
                       "fit": run.light_fit,
                       "view": grid.view},
        "layers": [{"alpha": layer.alpha, "objects": layer.objects, "voxels_set": layer.slicemap.count()}
                   for layer in maps.layers],
        "camera": run.camera.to_metadata(),
        "bias": run.bias,
        "receiver_plane": run.receiver_plane,
        "pixels": run.render.fractions(),
        "seconds": {k: round(v, 6) for k, v in run.seconds.items()},
        "stages": {k: round(v, 6) for k, v in stages.items()},
    }
