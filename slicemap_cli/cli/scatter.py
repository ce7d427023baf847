"""``slicemap scatter``: a closed object rendered as a scattering medium (wax, jade, milk)."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from . import options

log = logging.getLogger("slicemap")

#: Options that make the light; with --light-slicemap it comes from the file instead.
_LIGHT_FLAGS = {"light_dir": "--light-dir", "light_pos": "--light-pos", "light_target": "--light-target",
                "light_fov": "--light-fov", "light_resolution": "--light-resolution", "slices": "--slices",
                "save_light_slicemap": "--save-light-slicemap"}

#: --medium's names (effects.scatter.PRESETS, listed here so that --help imports no numpy).
MEDIA = ("wax", "jade", "milk")


@click.command(short_help="Render a closed object as a scattering medium (wax, jade, milk).")
@click.argument("scene_path", metavar="SCENE")
@click.option("-o", "--output", default=None, metavar="PICTURE", callback=options.picture_path,
              help="The render: .png, .jpg or .jpeg, or '-' for PNG on stdout (default: SCENE's name + "
                   "_scatter.png, here).")
@click.option("--object", "patterns", multiple=True, metavar="NAME",
              help="The scattering objects: names matching this glob (repeatable; closed meshes). "
                   "Default: all. The others are drawn as `slicemap shadow` draws them.")
@click.option("--medium", type=click.Choice(MEDIA), default="wax", show_default=True,
              help="Coefficients to start from (per world unit, for an object about a metre across); "
                   "--sigma-s, --sigma-a and --g override them.")
@click.option("--sigma-s", type=float, nargs=3, default=None, callback=options.medium_coefficients, metavar="R G B",
              help="Scattering coefficient per world unit, per colour channel.")
@click.option("--sigma-a", type=float, nargs=3, default=None, callback=options.medium_coefficients, metavar="R G B",
              help="Absorption coefficient per world unit, per colour channel.")
@click.option("--g", "g", type=float, default=None, callback=options.phase_asymmetry, metavar="G",
              help="Henyey-Greenstein asymmetry: > 0 scatters forward (bright against the light), < 0 back.")
@click.option("--intensity", type=float, default=3.0, show_default=True, callback=options.non_negative, metavar="E",
              help="The light's strength: 1 lights a white surface facing it to full white.")
@click.option("--ambient", type=float, default=0.25, show_default=True, callback=options.unit_interval, metavar="A",
              help="Light from everywhere, on the rest of the scene and inside the medium.")
@options.light_options(
    direction_help="Directional light: the direction light travels [default: -0.4 -1 -0.3, from above].",
    position_help="Spot light at this point instead (a perspective light grid).", spot=True)
@options.light_resolution_option(256, "The object's solid slicemap from the light: N columns on its longer side.")
@click.option("--slices", type=int, default=None, callback=options.slice_count, metavar="D",
              help="Its depth in slices, a multiple of 32 (default: cubic voxels).")
@click.option("-r", "--resolution", type=int, default=256, show_default=True, callback=options.positive_int,
              help="The object's solid slicemap for the camera march: voxels on the longest side.")
@options.grid_kind_option
@options.backend_option
@click.option("--floor/--no-floor", default=None,
              help="A floor under the object for its shadow [default: only when the scene has nothing else].")
@options.camera_options("above-front, the object and its shadow in view", "the centre of the object and its shadow",
                        fov=40.0, size_help="Image size in pixels.")
@click.option("--maps", "maps_path", default=None, metavar="EXR", callback=options.file_only,
              help="Also write d_light and d_cam at the exit and the exit point (FLOAT channels, world units).")
@click.option("--slicemap", "slicemap_path", default=None, metavar="FILE",
              help="The object's solid slicemap for the march (voxelize --mode solid, any affine grid).")
@click.option("--light-slicemap", "light_slicemap_path", default=None, metavar="FILE",
              help="The object's solid slicemap from the light (--save-light-slicemap, or voxelize --mode "
                   "solid --view-dir / --eye); the light comes from it.")
@click.option("--save-slicemap", "save_slicemap", default=None, metavar="FILE", callback=options.file_only,
              help="Write the object's solid slicemap for the march.")
@click.option("--save-light-slicemap", "save_light_slicemap", default=None, metavar="FILE",
              callback=options.file_only, help="Write the object's solid slicemap from the light.")
@options.samples_option(1, "The render's time grows with N.")
@options.format_option
@options.json_option
@options.force_tty_option
@click.pass_context
def scatter(ctx: click.Context, scene_path: str, output: str | None, medium: str, sigma_s: Any, sigma_a: Any,
            g: float | None, intensity: float, maps_path: str | None, slicemap_path: str | None,
            light_slicemap_path: str | None, save_slicemap: str | None, save_light_slicemap: str | None,
            as_json: bool, **rest: Any) -> None:
    """Render a closed object of SCENE (.glb, .gltf, .obj, .ply) as a scattering medium, on GL.

    Single scattering: the view ray enters at the exact surface and marches the object's solid
    voxels; at each step it gathers sigma_s * phase * light * exp(-sigma_t (d_light + d_cam)),
    d_light the popcount of the point's column in the solid slicemap from the light, d_cam the
    length marched, phase Henyey-Greenstein (--g), sigma_t = sigma_s + sigma_a per channel.
    The rest of the scene (or a floor) is drawn as `slicemap shadow` draws it, with the object's
    coloured shadow.

    \b
    Examples:
      slicemap scatter statue.obj -o statue.png --medium jade
      slicemap scatter statue.obj -o milk.png --sigma-s 60 62 66 --sigma-a 0.1 0.2 0.6 --g 0.1
      slicemap scatter statue.obj --maps depths.exr --json -o s.png
      slicemap scatter statue.obj --save-light-slicemap light.exr --save-slicemap solid.exr -o a.png
      slicemap scatter statue.obj --light-slicemap light.exr --slicemap solid.exr --eye 2 1 3 -o b.png
    """
    from ..effects import scatter as effect
    from ..io.atomic import check_target

    if light_slicemap_path is not None:
        given = [flag for name, flag in _LIGHT_FLAGS.items()
                 if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE]
        if given:
            raise click.UsageError(f"{', '.join(given)} cannot be combined with --light-slicemap: the light "
                                   "comes from that slicemap")
    options.one_light(rest["light_dir"], rest["light_pos"], "spot")
    if rest["light_pos"] is None and (rest["light_target"] is not None or rest["light_fov"] is not None):
        raise click.UsageError("--light-target and --light-fov need --light-pos")
    if maps_path is not None and Path(maps_path).suffix.lower() != ".exr":
        raise click.BadParameter(f"writes OpenEXR; give a .exr name, not {maps_path!r}", param_hint="--maps")
    output = output if output is not None else Path(scene_path).stem + "_scatter.png"
    options.no_overwrite({"SCENE": scene_path, "--slicemap": slicemap_path, "--light-slicemap": light_slicemap_path},
                         {"-o": output, "--maps": maps_path, "--save-slicemap": save_slicemap,
                          "--save-light-slicemap": save_light_slicemap})
    for target in (output, maps_path, save_slicemap, save_light_slicemap):
        if target is not None:
            check_target(Path(target))
    base = effect.PRESETS[medium]
    chosen = effect.Medium(sigma_s if sigma_s is not None else base[0], sigma_a if sigma_a is not None else base[1],
                           g if g is not None else base[2], intensity)
    run = effect.run_scatter(
        scene_path, output, medium=chosen, slicemap_path=slicemap_path, light_slicemap_path=light_slicemap_path,
        maps_path=maps_path, save_slicemap=save_slicemap, save_light_slicemap=save_light_slicemap,
        fmt=rest.pop("fmt"), grid_kind=rest.pop("grid_kind"), patterns=rest.pop("patterns"),
        stages=options.StageTimer("scatter", 6), **rest)
    log.info("%s -> %s: %d x %d, %d object pixels, grid %s, light grid %s, in %.2f s", scene_path, output,
             run.camera.width, run.camera.height, int(run.result.mask.sum()), run.solid.grid.describe(),
             run.light_solid.grid.describe(), run.seconds["total"])
    log.debug("%s: %s", scene_path, run.timings.summary())
    if as_json:
        options.emit_json(effect.report(run))
