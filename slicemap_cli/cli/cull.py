"""``slicemap cull``: shadow-volume culling and clamping from a receiver slicemap, measured."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from ..effects import defaults
from . import options

log = logging.getLogger("slicemap")


@click.command(short_help="Cull and clamp shadow volumes with a receiver slicemap; measure the fill saved.")
@click.argument("scene_path", metavar="SCENE")
@options.light_options(
    direction_help="Directional light: the direction its light travels "
                   f"(default {' '.join(f'{x:g}' for x in defaults.CULL_LIGHT_DIRECTION)}).",
    position_help="Point light at this position; its light grid is a perspective frustum fitted to the receivers.")
@click.option("--casters", "caster_globs", multiple=True, metavar="GLOB",
              help="Objects that cast shadows, by name (glob; repeat or comma-separate). Default: all.")
@click.option("--receivers", "receiver_globs", multiple=True, metavar="GLOB",
              help="Objects that receive shadows, by name (glob; repeat or comma-separate). Default: all.")
@options.light_resolution_option(256, "Columns on the longest side of the receiver slicemap's light grid.")
@click.option("--receiver-grid", type=click.Choice(defaults.CULL_RECEIVER_GRIDS), default="regular", show_default=True,
              help="regular: one slice depth for all columns, conservative voxels (orthographic light). "
                   "fitted: each column's slices span just its receivers (surface voxels, padded).")
@click.option("--slicemap", "slicemap_path", default=None, metavar="FILE",
              help="Read the receiver slicemap instead of building it (from --save-slicemap).")
@click.option("--save-slicemap", "save_path", default=None, metavar="FILE", callback=options.file_only,
              help="Write the receiver slicemap built here (.exr, .npy, .u32).")
@click.option("--tiles", type=int, default=1, show_default=True, callback=options.positive_int, metavar="N",
              help="Clamp per N x N tile of each caster's light-space footprint (1: per caster).")
@click.option("--max-intervals", type=int, default=4, show_default=True, callback=options.positive_int,
              metavar="N", help="At most N receiver depth intervals per volume piece (nearest merged).")
@click.option("--report", "report_path", default=None, metavar="JSON", callback=options.file_only, help="Write the report as JSON.")
@click.option("--volumes", "volumes_path", default=None, callback=options.volume_mesh_path, metavar="MESH",
              help="Write the clamped volumes (.ply or .obj, one object per caster).")
@click.option("--render", "render_path", default=None, callback=options.picture_path, metavar="PICTURE",
              help="Write the camera image with stencil shadows through the culled, clamped volumes.")
@click.option("--render-full", "render_full_path", default=None, callback=options.picture_path, metavar="PICTURE",
              help="Write the same image through the unculled, unclamped volumes.")
@click.option("--ambient", type=float, default=0.3, show_default=True, callback=options.unit_interval, metavar="A",
              help="Ambient share of the shading in renders.")
@options.camera_options('framing the receivers from above the front right',
                        "the receivers' centre", fov=40.0, size_help='Camera image size: the resolution fill is measured at.')
@options.json_option
@options.force_tty_option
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
    from ..effects import cull as effect
    from ..io.atomic import check_target, write_atomically

    options.one_light(light_dir, light_pos, "point")
    if slicemap_path is not None and save_path is not None:
        raise click.UsageError("--save-slicemap writes the slicemap built here; with --slicemap none is built")
    for name, flag in (("light_resolution", "--light-resolution"), ("receiver_grid", "--receiver-grid")):
        if slicemap_path is not None and ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE:
            raise click.UsageError(f"{flag} cannot be combined with --slicemap: the grid comes from the file")
    options.no_overwrite({"SCENE": scene_path, "--slicemap": slicemap_path},
                         {"--report": report_path, "--volumes": volumes_path, "--render": render_path,
                          "--render-full": render_full_path, "--save-slicemap": save_path})
    for target in (report_path, volumes_path, render_path, render_full_path, save_path):
        if target is not None:
            check_target(Path(target))

    try:
        run = effect.run_cull(
            scene_path, light_dir=light_dir, light_pos=light_pos, caster_globs=caster_globs,
            receiver_globs=receiver_globs, light_resolution=light_resolution, receiver_grid=receiver_grid,
            slicemap_path=slicemap_path, save_path=save_path, tiles=tiles, max_intervals=max_intervals,
            report_path=report_path, volumes_path=volumes_path, render_path=render_path,
            render_full_path=render_full_path, ambient=ambient, eye=eye, look_at=look_at, up=up, fov=fov,
            size=size, stages=options.StageTimer("cull", 5))
    except effect.CameraOptionsError as exc:
        raise click.UsageError(str(exc)) from None
    report = effect.run_report(run)
    if report_path is not None:
        text = options.report_bytes(report)
        write_atomically(Path(report_path), lambda fp: fp.write(text))

    _log_totals(report["totals"])
    if as_json:
        options.emit_json(report)


def _log_totals(totals: dict[str, Any]) -> None:
    """What culling and clamping saved, and whether the shadow mask stayed the same."""
    by = ", ".join(f"{rule}: {n}" for rule, n in totals["culled_by"].items())
    ratio = totals["fill_ratio"]
    log.info("%d of %d casters culled (%s); fill %d -> %d fragments (%s less); polygons %d -> %d",
             totals["culled"], totals["casters"], by, totals["fill_before"], totals["fill_after"],
             f"{ratio:.2f}x" if ratio is not None else "nothing", totals["polygons_before"], totals["polygons_after"])
    level = logging.INFO if totals["differing_pixels"] == 0 else logging.WARNING
    log.log(level, "shadow mask on %d receiver pixels: %d differ with culling and clamping",
            totals["receiver_pixels"], totals["differing_pixels"])
