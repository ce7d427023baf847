"""``slicemap shadow``: a scene rendered with transmittance shadows from light-space slicemaps."""
from __future__ import annotations

import logging
from pathlib import Path

import click

from ..effects import defaults
from . import animated, options

log = logging.getLogger("slicemap")

#: Options that make a light; with --slicemap the light comes from the file instead.
_LIGHT_FLAGS = {"light_dir": "--light-dir", "light_pos": "--light-pos", "light_target": "--light-target",
                "light_fov": "--light-fov", "light_resolution": "--light-resolution", "slices": "--slices",
                "light_fit": "--light-fit", "save_path": "--save-slicemap", "light_from_scene": "--light-from-scene"}


@click.command(short_help="Render a scene with transmittance shadows (layered, semi-transparent).")
@click.argument("scene_path", metavar="SCENE")
@click.option("-o", "--output", default=None, metavar="PICTURE", callback=options.sequence_picture_path,
              help="The shaded render: .png, .jpg or .jpeg, or '-' for PNG on stdout (default: SCENE's "
                   "name + _shadow.png, here); with --frames the animated picture, .png (APNG) or .gif.")
@options.light_options(
    direction_help="Directional light: the direction light travels [default: -0.4 -1 -0.3, from above].",
    position_help="Spot light at this point instead (a perspective light grid).", spot=True)
@options.light_resolution_option(512, "Light grid: N columns on its longer side; slices as N cubic voxels "
                                      "over the scene's longest side would have (a spot: N x N columns of N slices).")
@click.option("--slices", type=int, default=None, callback=options.slice_count, metavar="D",
              help="Light grid depth in slices, a multiple of 32 (default: see --light-resolution).")
@click.option("--light-fit", type=click.Choice(defaults.SHADOW_LIGHT_FITS), default="shadows", show_default=True,
              help="Where the light grid's columns go: 'shadows' puts them over just the part of the "
                   "light's view where a shadow can fall (two surfaces in one light column, found by a "
                   "first voxelization of the scene), which is finer under the casters of a scene on a "
                   "large ground; 'scene' spreads them over the whole scene.")
@click.option("--opacity", type=float, default=None, callback=options.unit_interval, metavar="A",
              help="Override the scene's opacity (glTF alpha, OBJ d) of the non-opaque objects.")
@click.option("--opacity-for", type=click.Choice(defaults.SHADOW_OPACITY_SCOPES), default="transparent", show_default=True,
              help="Which objects --opacity overrides: the non-opaque ones, or all.")
@click.option("--bias", type=float, default=1.0, show_default=True, callback=options.bias_slices, metavar="SLICES",
              help="Slices skipped just before a receiver's own: counted are slices k < floor(w - bias).")
@click.option("--receiver-plane/--no-receiver-plane", default=True, show_default=True,
              help="Count from where a receiver's own plane crosses its light column's centre "
                   "(no self-shadowing on surfaces steep to the light), or from its own depth.")
@click.option("--ambient", type=float, default=0.25, show_default=True, callback=options.unit_interval, metavar="A",
              help="Light reaching every surface, shadowed or not.")
@options.camera_options('above-front, the casters and their shadows in view (not all of a large flat ground)',
                        "the centre of the casters and their shadows", fov=40.0, size_help='Image size in pixels.')
@click.option("--maps", "maps_path", default=None, metavar="EXR", callback=options.file_only,
              help="Also write T, the blocker count n and the view depth per pixel (FLOAT channels).")
@click.option("--slicemap", "slicemap_path", default=None, metavar="FILE",
              help="Use the light slicemap(s) saved by --save-slicemap (or any orthographic slicemap "
                   "of this scene) instead of voxelizing.")
@click.option("--save-slicemap", "save_path", default=None, metavar="FILE", callback=options.file_only,
              help="Write the light slicemaps: FILE, FILE's name + .layer1, .layer2 ... per opacity class.")
@options.samples_option(4, "A second render of the picture alone; --maps and --json stay one sample per pixel.")
@click.option("--light-from-scene", is_flag=True,
              help="Light the scene with its glTF's first KHR_lights_punctual light (directional; spot: "
                   "the square frustum round its outer cone; point: a spot aimed at the scene), placed by "
                   "its node; with --time/--frames, where that node is at each frame's time.")
@options.time_options
@options.json_option
@options.force_tty_option
@click.pass_context
def shadow(
    ctx: click.Context,
    scene_path: str,
    output: str | None,
    light_dir: tuple[float, float, float] | None,
    light_pos: tuple[float, float, float] | None,
    light_target: tuple[float, float, float] | None,
    light_fov: float | None,
    light_resolution: int,
    slices: int | None,
    light_fit: str,
    opacity: float | None,
    opacity_for: str,
    bias: float,
    receiver_plane: bool,
    ambient: float,
    eye: tuple[float, float, float] | None,
    look_at: tuple[float, float, float] | None,
    up: tuple[float, float, float],
    fov: float,
    size: tuple[int, int],
    maps_path: str | None,
    slicemap_path: str | None,
    save_path: str | None,
    samples: int,
    light_from_scene: bool,
    at_time: float | None,
    frames_spec: str | None,
    fps: float,
    animation: str | None,
    as_json: bool,
) -> None:
    """Render SCENE (.glb, .gltf, .obj, .ply) lit by a directional light (--light-dir) or a spot
    light (--light-pos), with transmittance shadows.

    The scene is voxelized from the light into a slicemap per opacity class (glTF alpha, OBJ d;
    see --opacity). For every visible point p the blockers n_l of each class are the set slices
    of p's light column before p's own slice, minus --bias slices (see --receiver-plane);
    T = prod (1 - alpha_l)^n_l, so
    semi-transparent leaves give layered, soft shadows and any opaque blocker gives T = 0.
    Shading: base colour * (ambient + (1 - ambient) * T * max(N.L, 0)). All per-pixel work
    runs on OpenGL.

    \b
    Examples:
      slicemap shadow tree.glb -o tree.png
      slicemap shadow tree.glb --light-dir 0 -1 0.5 --opacity 0.3 --maps maps.exr --json
      slicemap shadow tree.glb --light-pos 3 7 2 --eye -4.5 4.2 6 -o spot.png
      slicemap shadow tree.glb --save-slicemap light.exr -o a.png
      slicemap shadow tree.glb --slicemap light.exr --eye 6 3 6 -o b.png
      slicemap shadow walk.gltf --frames 0:1:0.25 -o walk.png   (walk_0000.png ... and walk.png animated)
      slicemap shadow walk.gltf --time 0.5 --light-from-scene -o lit.png

    An animated glTF (--time, --frames; see voxelize) is posed at each frame's time and rendered
    as a static scene would be; the frames of a sequence share one light grid over every frame's
    box (--light-fit scene) and one camera, and a sequence writes -o's STEM_0000.png ... plus -o
    itself as an animated PNG.
    """
    from ..effects import shadow as effect
    from ..io.atomic import check_target

    if slicemap_path is not None:
        given = [flag for name, flag in _LIGHT_FLAGS.items()
                 if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE]
        if given:
            flags = ", ".join(given)
            raise click.UsageError(f"{flags} cannot be combined with --slicemap: the light comes from the slicemap")
    if light_from_scene and (light_dir is not None or light_pos is not None):
        raise click.UsageError("--light-from-scene takes the light from the scene: drop --light-dir/--light-pos")
    options.one_light(light_dir, light_pos, "spot")
    if light_pos is None and (light_target is not None or light_fov is not None):
        raise click.UsageError("--light-target and --light-fov need --light-pos")
    if maps_path is not None and Path(maps_path).suffix.lower() != ".exr":
        raise click.BadParameter(f"writes OpenEXR; give a .exr name, not {maps_path!r}", param_hint="--maps")
    output = output if output is not None else Path(scene_path).stem + "_shadow.png"
    time_opts = {"at_time": at_time, "frames_spec": frames_spec, "fps": fps, "animation": animation}
    if animated.animated(time_opts):
        animated.run_shadow_frames(ctx, scene_path, output, time_opts, as_json)
        return
    options.picture_output(output, False)
    options.no_overwrite({"SCENE": scene_path, "--slicemap": slicemap_path},
                         {"-o": output, "--maps": maps_path, "--save-slicemap": save_path})
    for target in (output, maps_path, save_path):
        if target is not None:
            check_target(Path(target))

    run = effect.run_shadow(
        scene_path, output, light_dir=light_dir, light_pos=light_pos, light_target=light_target,
        light_fov=light_fov, light_resolution=light_resolution, slices=slices, light_fit=light_fit,
        opacity=opacity, opacity_for=opacity_for, bias=bias, receiver_plane=receiver_plane, ambient=ambient,
        eye=eye, look_at=look_at, up=up, fov=fov, size=size, maps_path=maps_path, slicemap_path=slicemap_path,
        save_path=save_path, samples=samples, light=_scene_light(scene_path) if light_from_scene else None,
        stages=options.StageTimer("shadow", (4 if save_path is None else 5) + (samples > 1)))
    fractions = run.render.fractions()
    log.info("%s -> %s: %dx%d, %.1f%% full / %.1f%% partial / %.1f%% no shadow in %.2f s", scene_path, output,
             run.camera.width, run.camera.height, 100 * fractions["full_shadow"], 100 * fractions["partial_shadow"],
             100 * fractions["no_shadow"], run.seconds["total"])
    log.debug("light maps: %s; render: %s", run.light_timings.summary(), run.render_timings.summary())
    if as_json:
        options.emit_json(effect.report(run))


def _scene_light(scene_path: str):
    """--light-from-scene on a static scene: a function of the loaded scene giving its first
    punctual light where its node rests."""
    from ..effects.sequence.effects import scene_light
    from ..scene.rig import load_rig

    rig = load_rig(scene_path)
    return lambda scene: scene_light(rig, rig.pose(0.0, None), scene.used_vertices())
