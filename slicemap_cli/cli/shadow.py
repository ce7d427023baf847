"""``slicemap shadow``: a scene rendered with transmittance shadows from light-space slicemaps."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import click

from ..effects import shadow as effect
from ..effects.camera import Camera
from ..effects.light import MAX_SPOT_FOV, Light
from ..formats.atomic import check_target
from ..scene import load_scene
from ..voxelize import Timings
from . import options

log = logging.getLogger("slicemap")

#: Options that make a light; with --slicemap the light comes from the file instead.
_LIGHT_FLAGS = {"light_dir": "--light-dir", "light_pos": "--light-pos", "light_target": "--light-target",
                "light_fov": "--light-fov", "light_resolution": "--light-resolution", "slices": "--slices",
                "light_fit": "--light-fit", "save_path": "--save-slicemap"}


def _bias(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not value >= 0:
        raise click.BadParameter(f"must be a number of slices >= 0, got {value}")
    return value


def _unit_interval(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not 0.0 <= value <= 1.0:
        raise click.BadParameter(f"must be between 0 and 1, got {value}")
    return value


def _slices(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and (value < 32 or value % 32):
        raise click.BadParameter(f"must be a positive multiple of 32, got {value}")
    return value


def _light_fov(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not 0.0 < value <= MAX_SPOT_FOV:
        raise click.BadParameter(f"must be between 0 and {MAX_SPOT_FOV:g} degrees, got {value}")
    return value


def _direction(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not any(value):
        raise click.BadParameter("must not be the zero vector")
    return value


@click.command(short_help="Render a scene with transmittance shadows (layered, semi-transparent).")
@click.argument("scene_path", metavar="SCENE")
@click.option("-o", "--output", default=None, metavar="PNG",
              help="The shaded render, a PNG (default: SCENE's name + _shadow.png, here).")
@click.option("--light-dir", type=float, nargs=3, default=None, callback=_direction, metavar="DX DY DZ",
              help="Directional light: the direction light travels [default: -0.4 -1 -0.3, from above].")
@click.option("--light-pos", type=float, nargs=3, default=None, metavar="X Y Z",
              help="Spot light at this point instead (a perspective light grid).")
@click.option("--light-target", type=float, nargs=3, default=None, metavar="X Y Z",
              help="With --light-pos: the point the spot aims at [default: the scene's centre].")
@click.option("--light-fov", type=float, default=None, callback=_light_fov, metavar="DEG",
              help="With --light-pos: the spot's full angle [default: just enough for the scene].")
@click.option("--light-resolution", type=int, default=512, show_default=True, callback=options._positive_int,
              metavar="N", help="Light grid: N columns on its longer side; slices as N cubic voxels "
                                 "over the scene's longest side would have (a spot: N x N columns of N slices).")
@click.option("--slices", type=int, default=None, callback=_slices, metavar="D",
              help="Light grid depth in slices, a multiple of 32 (default: see --light-resolution).")
@click.option("--light-fit", type=click.Choice(effect.LIGHT_FITS), default="shadows", show_default=True,
              help="Where the light grid's columns go: 'shadows' puts them over just the part of the "
                   "light's view where a shadow can fall (two surfaces in one light column, found by a "
                   "first voxelization of the scene), which is finer under the casters of a scene on a "
                   "large ground; 'scene' spreads them over the whole scene.")
@click.option("--opacity", type=float, default=None, callback=_unit_interval, metavar="A",
              help="Override the scene's opacity (glTF alpha, OBJ d) of the non-opaque objects.")
@click.option("--opacity-for", type=click.Choice(effect.OPACITY_SCOPES), default="transparent", show_default=True,
              help="Which objects --opacity overrides: the non-opaque ones, or all.")
@click.option("--bias", type=float, default=1.0, show_default=True, callback=_bias, metavar="SLICES",
              help="Slices skipped just before a receiver's own: counted are slices k < floor(w - bias).")
@click.option("--receiver-plane/--no-receiver-plane", default=True, show_default=True,
              help="Count from where a receiver's own plane crosses its light column's centre "
                   "(no self-shadowing on surfaces steep to the light), or from its own depth.")
@click.option("--ambient", type=float, default=0.25, show_default=True, callback=_unit_interval, metavar="A",
              help="Light reaching every surface, shadowed or not.")
@options.camera_options('above-front, the whole scene in view',
                        "the centre of the scene's bounds", fov=40.0, size_help='Image size in pixels.')
@click.option("--maps", "maps_path", default=None, metavar="EXR",
              help="Also write T, the blocker count n and the view depth per pixel (FLOAT channels).")
@click.option("--slicemap", "slicemap_path", default=None, metavar="FILE",
              help="Use the light slicemap(s) saved by --save-slicemap (or any orthographic slicemap "
                   "of this scene) instead of voxelizing.")
@click.option("--save-slicemap", "save_path", default=None, metavar="FILE",
              help="Write the light slicemaps: FILE, FILE's name + .layer1, .layer2 ... per opacity class.")
@options.json_option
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
    """
    if slicemap_path is not None:
        given = [flag for name, flag in _LIGHT_FLAGS.items()
                 if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE]
        if given:
            flags = ", ".join(given)
            raise click.UsageError(f"{flags} cannot be combined with --slicemap: the light comes from the slicemap")
    if light_dir is not None and light_pos is not None:
        raise click.UsageError("give --light-dir (directional) or --light-pos (spot), not both")
    if light_pos is None and (light_target is not None or light_fov is not None):
        raise click.UsageError("--light-target and --light-fov need --light-pos")
    if maps_path is not None and Path(maps_path).suffix.lower() != ".exr":
        raise click.BadParameter(f"writes OpenEXR; give a .exr name, not {maps_path!r}", param_hint="--maps")
    output = output if output is not None else Path(scene_path).stem + "_shadow.png"
    for target in (output, maps_path, save_path):
        if target is not None:
            check_target(Path(target))

    start = time.perf_counter()
    light_timings, render_timings = Timings(), Timings()
    timed = options.StageTimer("shadow", 4 if save_path is None else 5)
    seconds = timed.seconds
    scene = timed("load", lambda: load_scene(scene_path))
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)

    from .. import gl

    gl_ctx = gl.create_context()
    try:
        log.debug("GL renderer: %s", gl.renderer(gl_ctx))
        if slicemap_path is not None:
            maps = timed("light_maps", lambda: effect.load_light_maps(
                slicemap_path, scene, opacity=opacity, scope=opacity_for))
        else:
            if light_pos is not None:
                light = Light.spot(light_pos, light_target, light_fov,
                                          points=scene.used_vertices())
            else:
                light = Light(light_dir if light_dir is not None else effect.DEFAULT_LIGHT_DIRECTION)
            maps = timed("light_maps", lambda: effect.build_light_maps(
                scene, light, resolution=light_resolution, slices=slices, opacity=opacity,
                scope=opacity_for, ctx=gl_ctx, timings=light_timings, fit=light_fit))
        if slicemap_path is not None and maps.layers and effect.META_KEY not in maps.layers[0].slicemap.meta:
            classes = effect.opacity_classes(scene, opacity, opacity_for)
            if len(classes) > 1:
                log.warning("%s holds every object in one layer of alpha %g; the scene has %d opacity "
                            "classes (make the slicemap with --save-slicemap to keep them apart)",
                            Path(slicemap_path).name, maps.layers[0].alpha, len(classes))
        log.info("%s: %s, light grid %s, %s", scene_path, maps.light.describe(), maps.grid.describe(),
                 _describe_layers(maps))
        saved = []
        if save_path is not None:
            saved = timed("save_slicemap", lambda: effect.save_light_maps(maps, save_path))
        camera = Camera.framing(scene.used_vertices(), width=size[0], height=size[1],
                                       fov=fov, up=up, eye=eye, look_at=look_at)
        result = timed("render", lambda: effect.render_shadows(
            scene, maps, camera, bias=bias, ambient=ambient, receiver_plane=receiver_plane, ctx=gl_ctx,
            timings=render_timings))
    finally:
        gl.release_context(gl_ctx)

    fractions = result.fractions()
    description = {"light": maps.light.to_metadata(), "camera": camera.to_metadata(), "bias": bias,
                   "receiver_plane": receiver_plane,
                   "source": Path(scene_path).name, "source_sha256": scene.sha256}
    def write() -> None:
        effect.write_png(result.image, output)
        if maps_path is not None:
            effect.write_maps_exr(result, maps_path, description)

    timed("write", write)
    timed.close()
    seconds["total"] = time.perf_counter() - start
    log.info("%s -> %s: %dx%d, %.1f%% full / %.1f%% partial / %.1f%% no shadow in %.2f s", scene_path, output,
             camera.width, camera.height, 100 * fractions["full_shadow"], 100 * fractions["partial_shadow"],
             100 * fractions["no_shadow"], seconds["total"])
    log.debug("light maps: %s; render: %s", light_timings.summary(), render_timings.summary())
    if as_json:
        stages = {f"light_{k}": v for k, v in light_timings.stages.items()}
        stages.update({f"render_{k}": v for k, v in render_timings.stages.items()})
        options.emit_json({
            "input": scene_path,
            "output": str(output),
            "maps": maps_path,
            "slicemaps": [str(p) for p in saved],
            "light": maps.light.to_metadata(),
            "light_grid": {"width": maps.grid.width, "height": maps.grid.height, "slices": maps.grid.depth,
                           "voxel_size": maps.grid.voxel_size.tolist() if maps.grid.is_affine else None,
                           "fit": None if slicemap_path is not None else light_fit,
                           "view": maps.grid.view},
            "layers": [{"alpha": layer.alpha, "objects": layer.objects, "voxels_set": layer.slicemap.count()}
                       for layer in maps.layers],
            "camera": camera.to_metadata(),
            "bias": bias,
            "receiver_plane": receiver_plane,
            "pixels": fractions,
            "seconds": {k: round(v, 6) for k, v in seconds.items()},
            "stages": {k: round(v, 6) for k, v in stages.items()},
        })


def _describe_layers(maps: LightMaps) -> str:
    if not maps.layers:
        return "nothing casts a shadow"
    parts = [f"alpha {layer.alpha:.3g} ({len(layer.objects)} objects)" for layer in maps.layers]
    return f"{len(parts)} opacity layer{'s' if len(parts) > 1 else ''}: " + ", ".join(parts)

