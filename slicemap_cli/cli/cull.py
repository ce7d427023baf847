"""``slicemap cull``: shadow-volume culling and clamping from a receiver slicemap, measured."""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import click

from .. import formats
from ..effects import cull as effect
from ..effects.camera import Camera
from ..effects.light import Light
from ..errors import SlicemapError
from ..formats.atomic import check_target, write_atomically
from ..scene import load_scene
from ..voxelize import Timings
from . import options

log = logging.getLogger("slicemap")


def _direction(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not any(value):
        raise click.BadParameter("must not be the zero vector")
    return value


def _unit_interval(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if not 0.0 <= value <= 1.0:
        raise click.BadParameter(f"must be between 0 and 1, got {value}")
    return value


def _volume_path(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and Path(value).suffix.lower() not in effect.VOLUME_FORMATS:
        raise click.BadParameter(f"give a .ply or .obj file name, not {value!r}")
    return value


@click.command(short_help="Cull and clamp shadow volumes with a receiver slicemap; measure the fill saved.")
@click.argument("scene_path", metavar="SCENE")
@click.option("--light-dir", type=float, nargs=3, default=None, callback=_direction, metavar="DX DY DZ",
              help="Directional light: the direction its light travels "
                   f"(default {' '.join(f'{x:g}' for x in effect.DEFAULT_LIGHT_DIRECTION)}).")
@click.option("--light-pos", type=float, nargs=3, default=None, metavar="X Y Z",
              help="Point light at this position; its light grid is a perspective frustum fitted to the receivers.")
@click.option("--casters", "caster_globs", multiple=True, metavar="GLOB",
              help="Objects that cast shadows, by name (glob; repeat or comma-separate). Default: all.")
@click.option("--receivers", "receiver_globs", multiple=True, metavar="GLOB",
              help="Objects that receive shadows, by name (glob; repeat or comma-separate). Default: all.")
@click.option("--light-resolution", type=int, default=256, show_default=True, callback=options._positive_int,
              metavar="N", help="Columns on the longest side of the receiver slicemap's light grid.")
@click.option("--receiver-grid", type=click.Choice(effect.RECEIVER_GRIDS), default="regular", show_default=True,
              help="regular: one slice depth for all columns, conservative voxels (orthographic light). "
                   "fitted: each column's slices span just its receivers (surface voxels, padded).")
@click.option("--slicemap", "slicemap_path", default=None, metavar="FILE",
              help="Read the receiver slicemap instead of building it (from --save-slicemap).")
@click.option("--save-slicemap", "save_path", default=None, metavar="FILE",
              help="Write the receiver slicemap built here (.exr, .npy, .u32).")
@click.option("--tiles", type=int, default=1, show_default=True, callback=options._positive_int, metavar="N",
              help="Clamp per N x N tile of each caster's light-space footprint (1: per caster).")
@click.option("--max-intervals", type=int, default=4, show_default=True, callback=options._positive_int,
              metavar="N", help="At most N receiver depth intervals per volume piece (nearest merged).")
@click.option("--report", "report_path", default=None, metavar="JSON", help="Write the report as JSON.")
@click.option("--volumes", "volumes_path", default=None, callback=_volume_path, metavar="MESH",
              help="Write the clamped volumes (.ply or .obj, one object per caster).")
@click.option("--render", "render_path", default=None, callback=options.png_path_callback, metavar="PNG",
              help="Write the camera image with stencil shadows through the culled, clamped volumes.")
@click.option("--render-full", "render_full_path", default=None, callback=options.png_path_callback, metavar="PNG",
              help="Write the same image through the unculled, unclamped volumes.")
@click.option("--ambient", type=float, default=0.3, show_default=True, callback=_unit_interval, metavar="A",
              help="Ambient share of the shading in renders.")
@options.camera_options('framing the receivers from above the front right',
                        "the receivers' centre", fov=40.0, size_help='Camera image size: the resolution fill is measured at.')
@options.json_option
@click.pass_context
def cull(
    ctx: click.Context,
    scene_path: str,
    light_dir: tuple[float, float, float] | None,
    light_pos: tuple[float, float, float] | None,
    caster_globs: tuple[str, ...],
    receiver_globs: tuple[str, ...],
    light_resolution: int,
    receiver_grid: str,
    slicemap_path: str | None,
    save_path: str | None,
    tiles: int,
    max_intervals: int,
    report_path: str | None,
    volumes_path: str | None,
    render_path: str | None,
    render_full_path: str | None,
    ambient: float,
    eye: tuple[float, float, float] | None,
    look_at: tuple[float, float, float] | None,
    up: tuple[float, float, float],
    fov: float,
    size: tuple[int, int],
    as_json: bool,
) -> None:
    """Build the shadow volumes of SCENE's casters (.glb, .gltf, .obj, .ply), cull the ones that
    cannot matter and clamp the rest to where receivers are (CC shadow volumes, Lloyd et al.
    2004), using a slicemap of the receivers seen from the light. Then count both sets of
    volumes at the camera's resolution on GL and report the fill saved.

    \b
    Culling rules (the report names the one that applied):
      a  no receiver voxel lies behind the caster within its light-space footprint
      b  the caster lies entirely in the shadow of other casters
      c  its clamped volume misses the camera's view frustum
    Kept volumes are cut to the light-depth intervals holding receivers behind the caster (per
    N x N footprint tile with --tiles N) and closed with caps. The shadow mask on receiver
    pixels must come out the same with and without culling; the command prints the number of
    pixels that differ (0 unless something is wrong).

    Closed, consistently wound casters get silhouette volumes; others the per-triangle fallback.

    \b
    Examples:
      slicemap cull room.gltf --receivers 'floor,wall_*' --render shadows.png
      slicemap cull room.gltf --receivers 'wall_*' --receivers floor --light-dir 0.3 -1 -0.2 --json
      slicemap cull room.gltf --receivers 'floor,wall_*' --tiles 4 --report cull.json --volumes volumes.ply
      slicemap cull room.gltf --receivers 'floor,wall_*' --light-pos 1.5 6 1 --render spot.png
      slicemap cull room.gltf --receivers 'floor,wall_*' --save-slicemap recv.exr
      slicemap cull room.gltf --receivers 'floor,wall_*' --slicemap recv.exr --render-full full.png
    """
    if light_dir is not None and light_pos is not None:
        raise click.UsageError("give --light-dir (directional) or --light-pos (point), not both")
    if slicemap_path is not None and save_path is not None:
        raise click.UsageError("--save-slicemap writes the slicemap built here; with --slicemap none is built")
    for name, flag in (("light_resolution", "--light-resolution"), ("receiver_grid", "--receiver-grid")):
        if slicemap_path is not None and ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE:
            raise click.UsageError(f"{flag} cannot be combined with --slicemap: the grid comes from the file")
    for target in (report_path, volumes_path, render_path, render_full_path, save_path):
        if target is not None:
            check_target(Path(target))

    start = time.perf_counter()
    timed = options.StageTimer("cull", 5)
    seconds = timed.seconds
    scene = timed("load", lambda: load_scene(scene_path))
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    caster_patterns = effect.split_patterns(caster_globs)
    receiver_patterns = effect.split_patterns(receiver_globs)
    casters = effect.select_objects(scene, caster_patterns, "casters")
    receiver_objects = effect.select_objects(scene, receiver_patterns, "receivers")
    receivers = scene.select([o.name for o in receiver_objects]) if receiver_patterns else scene
    if light_pos is not None:
        light = Light.point(light_pos)
    else:
        light = Light.directional(light_dir if light_dir is not None else effect.DEFAULT_LIGHT_DIRECTION)
    try:
        camera = Camera.framing(receivers.used_vertices(), width=size[0], height=size[1], fov=fov,
                                       up=up, eye=eye, look_at=look_at)
    except SlicemapError as exc:
        raise click.UsageError(str(exc)) from None

    from .. import gl
    from ..effects.cull import gl as cull_gl

    gl_ctx = gl.create_context()
    try:
        log.debug("GL renderer: %s", gl.renderer(gl_ctx))
        if slicemap_path is not None:
            receiver_map = timed("receiver_slicemap",
                                  lambda: _read_receiver_map(slicemap_path, scene, receivers, light))
        else:
            grid = effect.light_grid(light, receivers.used_vertices(), light_resolution)
            timings = Timings()
            receiver_map = timed("receiver_slicemap", lambda: effect.build_receiver_map(
                receivers, grid, ctx=gl_ctx, timings=timings, kind=receiver_grid))
            receiver_map.slicemap.meta["cull"] = {"light": light.to_metadata(),
                                                  "receivers": [o.name for o in receiver_objects]}
        log.info("%s: %s, receivers %s: %s slicemap %s", scene_path, light.describe(),
                 _names(receiver_objects), receiver_map.slicemap.mode, receiver_map.grid.describe())
        result = timed("cull", lambda: effect.cull_casters(
            scene, light, receiver_map, casters, camera, tiles=tiles, max_intervals=max_intervals,
            receivers=[o.name for o in receiver_objects]))
        seconds.update({f"cull.{k}": v for k, v in result.seconds.items()})
        passes = timed("fill", lambda: cull_gl.measure(gl_ctx, scene, result, camera))
        receiver_ids = [o.id for o in receiver_objects]
        if render_path is not None or render_full_path is not None:
            for path, name in ((render_path, "culled"), (render_full_path, "full")):
                if path is not None:
                    image = cull_gl.shade(passes, scene, name, receiver_ids, ambient)
                    timed("write", lambda: effect.write_png(image, path))
    finally:
        gl.release_context(gl_ctx)

    report = effect.report(result, passes, receiver_ids)
    report["scene"] = scene_path
    if volumes_path is not None:
        timed("write", lambda: effect.write_volumes(result, volumes_path))
    if save_path is not None:
        timed("write", lambda: formats.write(receiver_map.slicemap, save_path))
    timed.close()
    seconds["total"] = time.perf_counter() - start
    report["seconds"] = {k: round(v, 6) for k, v in seconds.items()}
    outputs = {"report": report_path, "volumes": volumes_path, "render": render_path,
               "render_full": render_full_path, "slicemap": save_path}
    report["outputs"] = {k: v for k, v in outputs.items() if v is not None}
    if report_path is not None:
        text = (json.dumps(report, indent=2, default=options._json_default) + "\n").encode("utf-8")
        write_atomically(Path(report_path), lambda fp: fp.write(text))

    totals = report["totals"]
    by = ", ".join(f"{rule}: {n}" for rule, n in totals["culled_by"].items())
    ratio = totals["fill_ratio"]
    log.info("%d of %d casters culled (%s); fill %d -> %d fragments (%s less); polygons %d -> %d",
             totals["culled"], totals["casters"], by, totals["fill_before"], totals["fill_after"],
             f"{ratio:.2f}x" if ratio is not None else "nothing", totals["polygons_before"], totals["polygons_after"])
    level = logging.INFO if totals["differing_pixels"] == 0 else logging.WARNING
    log.log(level, "shadow mask on %d receiver pixels: %d differ with culling and clamping",
            totals["receiver_pixels"], totals["differing_pixels"])
    if as_json:
        options.emit_json(report)


def _names(objects: list[Any]) -> str:
    names = [o.name for o in objects]
    return ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")


def _read_receiver_map(path: str, scene: Any, receivers: Any, light: Light) -> effect.ReceiverMap:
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
    return effect.wrap_receiver_map(slicemap, receivers)
