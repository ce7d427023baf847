"""``slicemap refract`` as a library call: ``run_refract`` loads the object, reads or voxelizes its
solid slicemap, renders and writes; ``report`` is what ``--json`` prints."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import formats, gl
from ...grid import Grid, fitted_summary
from ...io.atomic import check_target
from ...io.png import write_picture
from ...scene import Scene, load_scene
from ...slicemap import Slicemap
from ...timings import Stages, Timings, stages_or_default
from ...voxelize import fit_grid, voxelize
from ..camera import Camera
from ..volume import require_solid
from .backdrop import DEFAULT_FOV, Backdrop, default_camera, load_background
from .files import write_thickness_exr
from .render import DEFAULT_KERNEL_RADIUS, DEFAULT_LAYERS, RefractResult, render_refraction


log = logging.getLogger(__name__)

Vector = Sequence[float]


@dataclass(eq=False)
class RefractRun:
    """What ``run_refract`` did: the solid slicemap it used, the camera, the render, the files it
    wrote and its timings (``timings.stages`` and ``total`` seconds)."""

    scene_path: str
    output: str
    thickness_path: str | None
    slicemap_path: str | None
    solid: Slicemap
    camera: Camera
    result: RefractResult
    ior: float
    absorb: tuple[float, float, float]
    timings: Timings
    total: float

    @property
    def object_pixels(self) -> int:
        return int(self.result.mask.sum())


def run_refract(
    scene_path: str,
    output: str,
    *,
    slicemap_path: str | None = None,
    resolution: int = 256,
    grid_kind: str = "regular",
    backend: str = "gl",
    patterns: Sequence[str] = (),
    ior: float = 1.5,
    absorb: tuple[float, float, float] = (0.0, 0.0, 0.0),
    eye: Vector | None = None,
    look_at: Vector | None = None,
    up: Vector = (0.0, 1.0, 0.0),
    fov: float = DEFAULT_FOV,
    size: tuple[int, int] = (800, 600),
    background: str = "checker",
    checks: float = 8.0,
    thickness_path: str | None = None,
    smoothing: float = DEFAULT_KERNEL_RADIUS,
    layers: int = DEFAULT_LAYERS,
    fresnel: bool = True,
    fmt: str | None = None,
    stages: Stages | None = None,
    samples: int = 1,
    scene: Scene | None = None,
    bounds: np.ndarray | None = None,
    ctx: Any = None,
    voxels: Any = None,
    corners: Any = None,
) -> RefractRun:
    """Render the objects of ``scene_path`` (those matching ``patterns``; default all) as glass
    into the PNG ``output``.

    The solid slicemap is read from ``slicemap_path`` (``fmt`` when its extension does not say)
    or voxelized here: ``resolution`` voxels on the longest side, ``grid_kind`` regular or
    fitted, on ``backend``. The camera defaults to ``default_camera`` of the object's bounds, a
    given ``look_at`` keeping its direction and distance. ``background`` is 'checker' (squares:
    ``checks``) or an image file. ``thickness_path`` also writes the thickness map. ``ior``,
    ``absorb``, ``smoothing`` (kernel radius), ``layers``, ``fresnel`` and ``samples`` (rays per
    pixel) go to ``render_refraction``. An output that cannot be written (its folder missing) is
    refused (``check_target``) after the object is loaded, before any GL work. ``stages`` shows
    progress.

    For an animated frame (``effects.sequence.effects``): ``scene`` is the posed scene (not read
    from ``scene_path``, which names it) and ``bounds`` (2, 3) the box the grid, the default
    camera and the backdrop are made for instead of the object's own (every frame's box, so the
    frames of a sequence share them); ``ctx`` a GL context to use (kept), ``voxels``
    (callable(scene, grid) -> Slicemap) what voxelizes the solid on its grid (regular or fitted)
    instead of ``voxelize`` (the frame's resident geometry), ``corners`` what gives the camera
    pass its vertex buffer on ``ctx`` (``render_refraction``).
    """
    start = time.perf_counter()
    timings = Timings()
    bar = stages_or_default(stages)
    with timings.timed("load"):
        scene = (load_scene(scene_path) if scene is None else scene).select(list(patterns) or None)
    bar.step("load")
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    open_objects = [o.name for o in scene.objects if not o.watertight]
    if open_objects:
        log.warning("%s: not watertight (%s); the inside of the voxels may be wrong", scene_path,
                    ", ".join(open_objects[:5]) + (" ..." if len(open_objects) > 5 else ""))
    bounds = scene.bounds() if bounds is None else np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    backdrop_image = None if background == "checker" else load_background(background)
    # Fail on unwritable outputs before any work (the writes themselves are atomic).
    for target in (output, thickness_path):
        if target is not None:
            check_target(Path(target))

    gl_ctx = gl.create_context() if ctx is None else ctx
    try:
        solid = object_solid(scene, slicemap_path, fmt, resolution, grid_kind, backend, gl_ctx, timings, bounds,
                             voxels)
        bar.step("voxels")
        camera = refract_camera(bounds, size, fov, up, eye, look_at)
        backdrop = Backdrop.behind(camera, bounds, checks=checks, image=backdrop_image)
        result = bar("render", lambda: render_refraction(
            scene, solid, camera, ior=ior, absorb=absorb, backdrop=backdrop,
            thickness=thickness_path is not None, fresnel=fresnel, kernel_radius=smoothing,
            layers=layers, ctx=gl_ctx, timings=timings, samples=samples, corners=corners,
        ))
    except BaseException:
        bar.close()
        raise
    finally:
        if ctx is None:
            gl.release_context(gl_ctx)
    with timings.timed("write"):
        write_picture(output, result.to_uint8())
        if thickness_path is not None:
            assert result.thickness is not None
            write_thickness_exr(thickness_path, result.thickness, {
                "slicemap_camera": camera.to_metadata(), "slicemap_units": "world units along the view ray"})
    bar.step("write")
    bar.close()
    return RefractRun(scene_path, output, thickness_path, slicemap_path, solid, camera, result, ior, absorb,
                      timings, time.perf_counter() - start)


def refract_camera(bounds: np.ndarray, size: tuple[int, int], fov: float, up: Vector, eye: Vector | None,
                   look_at: Vector | None) -> Camera:
    """``default_camera`` of ``bounds``, or the given eye and point looked at; a ``look_at``
    alone keeps the default direction and distance about that point."""
    defaults = default_camera(bounds, size[0], size[1], fov=fov, up=up)
    target_point = defaults.look_at if look_at is None else np.asarray(look_at, dtype=np.float64)
    if eye is not None:
        camera_eye = np.asarray(eye, dtype=np.float64)
    else:  # keep the default distance and direction, about the chosen point
        camera_eye = defaults.eye - defaults.look_at + target_point
    return Camera(camera_eye, target_point, up, fov, size[0], size[1])


def object_solid(scene: Scene, slicemap_path: str | None, fmt: str | None, resolution: int, grid_kind: str,
                 backend: str, gl_ctx: Any, timings: Timings, bounds: np.ndarray | None = None,
                 voxels: Any = None) -> Slicemap:
    """The object's solid slicemap: read from ``slicemap_path`` (``fmt``; checked against the
    scene), or voxelized here on ``grid_kind`` (regular or fitted) with ``resolution`` voxels on
    the longest side, over ``bounds`` (default: the scene's). ``slicemap scatter`` marches the same one."""
    if slicemap_path is not None:
        with timings.timed("read"):
            solid = formats.read(slicemap_path, format=fmt)
        require_solid(solid, what=slicemap_path)
        check_match(solid, scene, slicemap_path)
        return solid
    grid = Grid.for_bounds(scene.bounds() if bounds is None else bounds, axis="z", resolution=resolution)
    with timings.timed("voxelize"):
        if grid_kind == "fitted":
            grid = fit_grid(scene, grid, "solid")
        if voxels is not None:
            return voxels(scene, grid)
        return voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)


def check_match(solid: Slicemap, scene: Scene, path: str) -> None:
    """Warn when the slicemap was made from another file or does not cover the object."""
    source_sha = solid.meta.get("source_sha256", "")
    if source_sha and scene.sha256 and source_sha != scene.sha256:
        log.warning("%s was voxelized from another file (%s), not from %s", path,
                    solid.meta.get("source", "?"), Path(scene.source).name or "this scene")
    box = solid.grid.world_bounds()
    scene_box = scene.bounds()
    slack = float(solid.grid.voxel_size.max())
    if np.any(scene_box[0] < box[0] - slack) or np.any(scene_box[1] > box[1] + slack):
        log.warning("%s does not cover the whole object; light paths outside its grid see no inside", path)


def report(run: RefractRun) -> dict[str, Any]:
    """The JSON-ready account of a run (what ``slicemap refract --json`` prints)."""
    grid, result, object_pixels = run.solid.grid, run.result, run.object_pixels
    return {
        "input": run.scene_path,
        "output": run.output,
        "thickness": run.thickness_path,
        "slicemap": run.slicemap_path,
        "grid": {"width": grid.width, "height": grid.height, "slices": grid.depth,
                 "voxel_size": grid.voxel_size.tolist(),
                 "fitted": fitted_summary(grid)},
        "camera": run.camera.to_metadata(),
        "ior": run.ior,
        "absorb": list(run.absorb),
        "object_pixels": object_pixels,
        "internal_reflection_pixels": int((result.exits > 1).sum()),
        "thin_pixels": int(result.thin.sum()),
        "matched_exits": float(np.nanmean(result.matched)) if object_pixels else None,
        "mean_path_length": float(np.nanmean(result.path_length)) if object_pixels else None,
        "seconds": {k: round(v, 6) for k, v in run.timings.stages.items()} | {"total": round(run.total, 6)},
    }
