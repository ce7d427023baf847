"""``slicemap view``: a picture of a slicemap (shaded voxels or a montage of slices) or a scene."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from . import options

log = logging.getLogger("slicemap")


@click.command(short_help="Picture of a slicemap (shaded voxels or a montage of slices) or of a scene.")
@click.argument("path", metavar="IN", callback=options.stdin_input)
@click.option("-o", "--output", required=True, callback=options.sequence_picture_path, metavar="PICTURE",
              help="The picture: .png, .jpg or .jpeg by its extension, or '-' for PNG on stdout; for a "
                   "sequence manifest the animated picture, .png (APNG) or .gif.")
@options.camera_options("in front, above right, every set voxel (or the scene) in view",
                        "the centre of the set voxels' box or the scene's bounds", fov=40.0, size_help='Image size in pixels (renders; a montage sizes itself).')
@click.option("--color-by", type=click.Choice(["depth", "fixed", "voxel"]), default=None,
              help="Voxel colour: a ramp by distance from the camera, one colour (--color), or each voxel's "
                   "own (voxelize --attributes color; the default when the slicemap has colours, else depth).")
@click.option("--color", type=float, nargs=3, default=None, callback=options.rgb_color, metavar="R G B",
              help="The colour of --color-by fixed, linear RGB in 0..1 [default: 0.8 0.8 0.8]; "
                   "implies --color-by fixed.")
@click.option("--montage", is_flag=True, help="A grid of slice images instead of a 3D render (no GL needed).")
@click.option("--slices", default=None, callback=options.montage_slices, metavar="SPEC",
              help="With --montage: slices to show, e.g. 0,5,9 or 0..63 or 0..255:8 (inclusive; "
                   "'A..' to the last) [default: the slices holding voxels, at most 64 evenly spaced].")
@click.option("--tile", type=int, default=128, show_default=True, callback=options.positive_int, metavar="PX",
              help="With --montage: longest side of a tile; slices are enlarged or reduced by whole factors.")
@click.option("--columns", type=int, default=None, callback=options.positive_int, metavar="N",
              help="With --montage: tiles per row [default: a near 4:3 picture].")
@options.samples_option(4, "Renders only.")
@options.format_option
@options.allow_external_uris_option
@options.json_option
@options.force_tty_option
@click.pass_context
def view(
    ctx: click.Context,
    path: str,
    output: str,
    eye: tuple[float, float, float] | None,
    look_at: tuple[float, float, float] | None,
    up: tuple[float, float, float],
    fov: float,
    size: tuple[int, int],
    color_by: str | None,
    color: tuple[float, float, float] | None,
    montage: bool,
    slices: str | None,
    tile: int,
    columns: int | None,
    samples: int,
    fmt: str | None,
    allow_external_uris: bool,
    as_json: bool,
) -> None:
    """Draw IN, a slicemap (.exr, .npy, .u32, or '-' for stdin) or a scene (.glb, .gltf, .obj,
    .ply), into a PNG.

    A slicemap is drawn as its set voxels, shaded: every camera ray walks the grid's columns on
    GL and finds the first set bit of the slices it crosses in each (orthographic, perspective
    and fitted grids alike). Faces are lit by a light above left of the camera; colour by
    distance from the camera, or one colour. The default camera frames the grid's whole box.

    --montage draws slices side by side instead: one tile per slice with its index, set voxels
    black, u to the right and v up. For a scene, view rasterizes its triangles, flat-shaded by
    face normal in each object's base colour.

    \b
    Examples:
      slicemap view creature.exr -o creature.png
      slicemap view creature.exr -o side.png --eye 3 1 0 --size 640 480 --color-by fixed
      slicemap view creature.exr --montage --slices 0..255:8 -o slices.png
      slicemap view duck.exr -o duck.png   (voxelize --attributes color: voxels in their colours)
      slicemap voxelize tree.glb -f exr -o - | slicemap view - -o tree.png
      slicemap view room.gltf -o room.png --json
      slicemap view walk.json -o walk.png   (a sequence: walk_0000.png ... and walk.png animated)
    """
    from ..io.atomic import check_target
    from ..scene import EXTENSIONS

    is_scene = path != "-" and fmt is None and Path(path).suffix.lower() in EXTENSIONS
    if slices is not None and not montage:
        raise click.UsageError("--slices goes with --montage")
    if montage and is_scene:
        raise click.UsageError("--montage draws the slices of a slicemap; IN is a scene")
    if color is not None and color_by == "depth":
        raise click.UsageError("--color is the colour of --color-by fixed, not of depth")
    if montage:
        for name in ("eye", "look_at", "up", "fov", "size", "color_by", "color", "samples"):
            if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE:
                raise click.UsageError(f"--{name.replace('_', '-')} applies to renders, not to --montage")
    else:
        for name in ("tile", "columns"):
            if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE:
                raise click.UsageError(f"--{name} goes with --montage")
    from ..formats.manifest import looks_like_manifest

    if path != "-" and fmt is None and looks_like_manifest(path):
        _view_sequence(path, output, eye, look_at, up, fov, size, color_by, color, samples, as_json)
        return
    options.picture_output(output, False)
    options.no_overwrite({"IN": path}, {"-o": output})
    check_target(Path(output))

    from ..effects import view as effect

    run = effect.run_view(
        path, output, is_scene=is_scene, eye=eye, look_at=look_at, up=up, fov=fov, size=size, color_by=color_by,
        color=color, as_montage=montage, slices=slices, tile=tile, columns=columns, fmt=fmt,
        allow_external_uris=allow_external_uris, samples=1 if montage else samples,
        stages=options.StageTimer("view", 3))
    image = run.image
    log.info("%s -> %s: %dx%d, %s in %.2f s", path, output, image.shape[1], image.shape[0], run.summary(),
             run.seconds["total"])
    if run.timings.stages:
        log.debug("view: %s", run.timings.summary())
    if as_json:
        options.emit_json(effect.report(run))


def _view_sequence(path: str, output: str, eye: Any, look_at: Any, up: Any, fov: float, size: Any,
                   color_by: Any, color: Any, samples: int, as_json: bool) -> None:
    """IN a sequence manifest: every frame drawn on one camera, numbered PNGs + an animated -o."""
    from ..effects.sequence.pictures import frame_pictures, view_sequence
    from ..formats.manifest import read_manifest

    options.picture_output(output, True)
    seq = read_manifest(path)
    names = frame_pictures(output, [f["frame"] for f in seq.frames])
    options.no_overwrite({"IN": [path] + [str(seq.frame_path(f)) for f in seq.frames]}, {"-o": [output] + names})
    result = view_sequence(path, output, eye=eye, look_at=look_at, up=up, fov=fov, size=size, color_by=color_by,
                           color=color, samples=samples)
    log.info("%s -> %s (%d frames at %.3g fps) and %s ...", path, output, len(names), result["fps"], names[0])
    if as_json:
        options.emit_json(result)
