"""``slicemap view`` as a library call: ``run_view`` draws a scene, a slicemap's voxels or a
montage of its slices into a PNG; ``report`` is what ``--json`` prints."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np

from ... import formats
from ...grid import Grid
from ...io.png import write_picture
from ...timings import Stages, Timings, stages_or_default
from ..camera import Camera
from ..supersample import block_gamma_mean, sample_camera, samples_side
from .montage import Montage, montage, parse_slices
from .render import default_camera, occupied_points_world, render_scene, render_slicemap


log = logging.getLogger(__name__)

Vector = Sequence[float]


@dataclass(eq=False)
class ViewRun:
    """What ``run_view`` drew: ``kind`` 'scene', 'render' (a slicemap's voxels) or 'montage'; the
    picture; what it shows (camera and coverage, or the montage's tiles; the grid and its set
    voxels for a slicemap); ``seconds`` per stage and ``timings`` of the GL render."""

    path: str
    output: str
    kind: str
    image: np.ndarray
    seconds: dict[str, float]
    timings: Timings
    camera: Camera | None = None
    coverage: float | None = None
    triangles: int | None = None
    grid: Grid | None = None
    voxels_set: int | None = None
    color_by: str | None = None
    tiles: Montage | None = None

    def summary(self) -> str:
        """What the picture shows, in a few words (the command's log line)."""
        if self.kind == "scene":
            return f"{self.triangles} triangles, {100 * self.coverage:.1f}% of the pixels covered"
        assert self.grid is not None
        if self.kind == "montage":
            assert self.tiles is not None
            return f"{len(self.tiles.slices)} slices of {self.grid.describe()}"
        return f"{self.grid.describe()}, {100 * self.coverage:.1f}% of the pixels covered"


def run_view(
    path: str,
    output: str,
    *,
    is_scene: bool,
    eye: Vector | None = None,
    look_at: Vector | None = None,
    up: Vector = (0.0, 1.0, 0.0),
    fov: float = 40.0,
    size: tuple[int, int] = (800, 600),
    color_by: str | None = None,
    color: Vector | None = None,
    as_montage: bool = False,
    slices: str | None = None,
    tile: int = 128,
    columns: int | None = None,
    fmt: str | None = None,
    allow_external_uris: bool = False,
    stages: Stages | None = None,
    samples: int = 1,
) -> ViewRun:
    """Draw ``path`` into the PNG ``output``: a scene (``is_scene``) rasterized from a camera
    framing it, or a slicemap file ('-': stdin; ``fmt`` when the extension does not say) as its
    shaded voxels (``color_by`` 'depth' or 'fixed', ``color``) or, ``as_montage``, as a montage
    of ``slices`` (a ``parse_slices`` spec; default: the slices holding voxels) in tiles of
    ``tile`` pixels, ``columns`` to a row. ``eye``, ``look_at``, ``up``, ``fov``, ``size``: the
    camera of renders. ``samples`` per pixel (a square) smooth a render's edges: a second
    render on a camera with s x s the pixels, averaged (coverage and the other planes stay one
    sample at each pixel centre). ``stages`` shows progress.
    """
    side = samples_side(samples)
    start = time.perf_counter()
    bar = stages_or_default(stages)
    seconds: dict[str, float] = {}
    if is_scene:
        run = _view_scene(path, output, eye, look_at, up, fov, size, allow_external_uris, seconds, bar, side)
    else:
        run = _view_slicemap(path, output, eye, look_at, up, fov, size, color_by, color, as_montage, slices,
                             tile, columns, fmt, seconds, bar, side)
    bar.step("draw")
    begin = time.perf_counter()
    bar("write", lambda: write_picture(output, run.image))
    bar.close()
    seconds["write"] = time.perf_counter() - begin
    seconds["total"] = time.perf_counter() - start
    return run


def _view_scene(path: str, output: str, eye: Vector | None, look_at: Vector | None, up: Vector, fov: float,
                size: tuple[int, int], allow_external_uris: bool, seconds: dict[str, float], bar: Stages,
                side: int = 1) -> ViewRun:
    from ...scene import load_scene

    begin = time.perf_counter()
    scene = load_scene(path, allow_external_uris=allow_external_uris)
    seconds["load"] = time.perf_counter() - begin
    bar.step("load")
    for warning in scene.warnings:
        log.warning("%s: %s", path, warning)
    if eye is None and look_at is None:
        camera = Camera.framing_points(scene.used_vertices(), width=size[0], height=size[1], fov=fov, up=up)
    else:
        camera = Camera.framing(scene.used_vertices(), width=size[0], height=size[1], fov=fov, up=up,
                                eye=eye, look_at=look_at)
    timings = Timings()
    result = render_scene(scene, camera, timings=timings)
    if side > 1:
        fine = render_scene(scene, sample_camera(camera, side))
        result = replace(result, image=block_gamma_mean(fine.image, side))
    return ViewRun(path, output, "scene", result.image, seconds, timings, camera=camera,
                   coverage=result.coverage(), triangles=scene.triangle_count)


def _view_slicemap(path: str, output: str, eye: Vector | None, look_at: Vector | None, up: Vector, fov: float,
                   size: tuple[int, int], color_by: str | None, color: Vector | None, as_montage: bool,
                   slices: str | None, tile: int, columns: int | None, fmt: str | None,
                   seconds: dict[str, float], bar: Stages, side: int = 1) -> ViewRun:
    begin = time.perf_counter()
    slicemap = formats.read(path, format=fmt)
    seconds["read"] = time.perf_counter() - begin
    bar.step("read")
    grid = slicemap.grid
    count = slicemap.count()
    if count == 0:
        log.warning("%s: no voxel is set; the picture is blank", path)
    timings = Timings()
    if as_montage:
        chosen = None if slices is None else parse_slices(slices, grid.depth)
        begin = time.perf_counter()
        tiles = montage(slicemap, chosen, tile_size=tile, columns=columns)
        seconds["montage"] = time.perf_counter() - begin
        return ViewRun(path, output, "montage", tiles.image, seconds, timings, grid=grid, voxels_set=count,
                       tiles=tiles)
    camera = default_camera(grid, size[0], size[1], fov=fov, eye=eye, look_at=look_at, up=up,
                            points=occupied_points_world(slicemap))
    mode = color_by or ("fixed" if color is not None else "voxel" if _has_colors(slicemap) else "depth")
    result = render_slicemap(slicemap, camera, color_by=mode, color=color, timings=timings)
    if side > 1:
        fine = render_slicemap(slicemap, sample_camera(camera, side), color_by=mode, color=color)
        result = replace(result, image=block_gamma_mean(fine.image, side))
    return ViewRun(path, output, "render", result.image, seconds, timings, camera=camera,
                   coverage=result.coverage(), grid=grid, voxels_set=count, color_by=mode)


def _has_colors(slicemap: Any) -> bool:
    """True when the slicemap holds colour attributes: ``view`` then shows them by default."""
    return slicemap.attributes is not None and slicemap.attributes.color is not None


def report(run: ViewRun) -> dict[str, Any]:
    """The JSON-ready account of a run (what ``slicemap view --json`` prints)."""
    out: dict[str, Any] = {"input": run.path, "output": run.output}
    if run.kind == "scene":
        assert run.camera is not None
        out.update(kind="scene", camera=run.camera.to_metadata(), triangles=run.triangles,
                   pixels={"covered": run.coverage})
    else:
        assert run.grid is not None
        out.update(grid=run.grid.describe(), voxels_set=run.voxels_set)
        if run.kind == "montage":
            tiles = run.tiles
            assert tiles is not None
            out.update(kind="montage", slices=tiles.slices, columns=tiles.columns,
                       tile={"width": tiles.tile[0], "height": tiles.tile[1], "scale": tiles.scale,
                             "reduce": tiles.reduce})
        else:
            assert run.camera is not None
            out.update(kind="render", camera=run.camera.to_metadata(), color_by=run.color_by,
                       pixels={"covered": run.coverage})
    out["size"] = [int(run.image.shape[1]), int(run.image.shape[0])]
    out["seconds"] = {k: round(v, 6) for k, v in run.seconds.items()}
    out["stages"] = {k: round(v, 6) for k, v in run.timings.stages.items()}
    return out
