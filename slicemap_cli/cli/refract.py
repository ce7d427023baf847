"""``slicemap refract``: render a closed object as glass through its solid slicemap."""
from __future__ import annotations

import logging
from typing import Any

import click

from ..effects import defaults
from . import animated, options

log = logging.getLogger("slicemap")


@click.command(short_help="Render a closed object as refracting glass.")
@click.argument("scene_path", metavar="OBJECT")
@click.option("-o", "--output", required=True, metavar="PICTURE", callback=options.sequence_picture_path,
              help="The render: .png, .jpg or .jpeg, or '-' for PNG on stdout; with --frames the animated "
                   "picture, .png (APNG) or .gif.")
@click.option("--slicemap", "slicemap_path", default=None, metavar="PATH",
              help="A solid slicemap of OBJECT (slicemap voxelize --mode solid). Default: "
                   "voxelize it here at --resolution. Regular and fitted (--grid fitted) "
                   "slicemaps both work.")
@click.option("-r", "--resolution", type=int, default=256, show_default=True, callback=options.positive_int,
              help="Voxels on the longest side when voxelizing here.")
@options.grid_kind_option
@options.backend_option
@click.option("--object", "patterns", multiple=True, metavar="NAME",
              help="Only the objects whose names match this glob (repeatable). Default: all.")
@click.option("--ior", type=float, default=1.5, show_default=True, callback=options.refractive_index,
              help="Index of refraction inside the object (outside: 1).")
@click.option("--absorb", type=float, nargs=3, default=(0.0, 0.0, 0.0), show_default=True,
              callback=options.non_negative_triple, metavar="R G B",
              help="Beer-Lambert coefficients per world unit: colour *= exp(-sigma * path length).")
@options.camera_options('in front of the object, +Z side, a little right and above',
                        "the centre of the object's bounds", fov=defaults.REFRACT_FOV, size_help='Image size in pixels.')
@click.option("--background", default="checker", show_default=True, metavar="checker|IMAGE",
              help="Behind the object: a generated checkerboard, or an image file stretched over "
                   "the view of a plane behind the object.")
@click.option("--checks", type=float, default=8.0, show_default=True,
              help="Checker squares along the image height.")
@click.option("--thickness", "thickness_path", default=None, metavar="EXR", callback=options.file_only,
              help="Also write the thickness map: inside length along each view ray, one FLOAT "
                   "channel 'thickness' in world units.")
@click.option("--smoothing", type=float, default=defaults.REFRACT_KERNEL_RADIUS, show_default=True,
              help="Radius in voxels of the density kernel whose gradient gives exit normals.")
@click.option("--layers", type=click.IntRange(0, defaults.REFRACT_MAX_LAYERS), default=defaults.REFRACT_LAYERS, show_default=True,
              help="Depth-peeled layers of the exact surface in which exits are matched (exact "
                   "exit normals where they match); 0: voxel normals everywhere.")
@click.option("--fresnel/--no-fresnel", default=True, show_default=True,
              help="Schlick reflection of the background at the entry.")
@options.samples_option(4, "Pixels whose N samples disagree (internal reflections, edges) get 4N rays "
                         "instead, in four more passes. The render's time grows with N.")
@options.format_option
@options.time_options
@options.json_option
@options.force_tty_option
@click.pass_context
def refract(
    ctx: click.Context,
    scene_path: str,
    output: str,
    slicemap_path: str | None,
    resolution: int,
    grid_kind: str,
    backend: str,
    patterns: tuple[str, ...],
    ior: float,
    absorb: tuple[float, float, float],
    eye: Any,
    look_at: Any,
    up: tuple[float, float, float],
    fov: float,
    size: tuple[int, int],
    background: str,
    checks: float,
    thickness_path: str | None,
    smoothing: float,
    layers: int,
    fresnel: bool,
    samples: int,
    fmt: str | None,
    at_time: float | None,
    frames_spec: str | None,
    fps: float,
    animation: str | None,
    as_json: bool,
) -> None:
    """Render OBJECT (a closed mesh: .glb, .gltf, .obj, .ply) as refracting glass, on GL.

    The front surface is exact (the triangles are rasterized from the camera); the light path
    inside walks the solid slicemap voxel by voxel to its exit. There the exit is matched to the
    exact surface (depth-peeled --layers) for its normal, or else the normal comes from a
    smoothed density gradient of the voxels (--smoothing). Total internal reflection sends the
    light on inside. It is absorbed by exp(-sigma * path length) with --absorb.

    \b
    Examples:
      slicemap refract statue.obj -o statue.png
      slicemap refract statue.obj -o statue.png --ior 1.33 --absorb 0.8 0.3 0.1
      slicemap voxelize statue.obj --mode solid -r 512 -o solid.exr
      slicemap refract statue.obj --slicemap solid.exr -o statue.png --thickness t.exr
      slicemap refract statue.obj -o out.png --background photo.jpg --size 1024 1024 --eye 0 1 3
      slicemap refract spin.gltf --frames 0:2:0.5 -r 64 -o spin.png   (spin_0000.png ... and spin.png animated)

    An animated glTF moving rigidly (node transforms; no skins or morph targets) is posed at
    each frame's time (--time, --frames; see voxelize) and rendered as a static scene would be;
    the frames of a sequence share one grid, camera and backdrop made for every frame's box.
    """
    time_opts = {"at_time": at_time, "frames_spec": frames_spec, "fps": fps, "animation": animation}
    if animated.animated(time_opts):
        animated.run_refract_frames(ctx, scene_path, output, time_opts, as_json)
        return
    options.picture_output(output, False)
    from ..effects import refract as rf

    options.no_overwrite({"OBJECT": scene_path, "--slicemap": slicemap_path,
                          "--background": None if background == "checker" else background},
                         {"-o": output, "--thickness": thickness_path})
    run = rf.run_refract(
        scene_path, output, slicemap_path=slicemap_path, resolution=resolution, grid_kind=grid_kind,
        backend=backend, patterns=patterns, ior=ior, absorb=absorb, eye=eye, look_at=look_at, up=up, fov=fov,
        size=size, background=background, checks=checks, thickness_path=thickness_path, smoothing=smoothing,
        layers=layers, fresnel=fresnel, fmt=fmt, samples=samples, stages=options.StageTimer("refract", 4))
    log.debug("%s: %s", scene_path, run.timings.summary())
    log.info("%s -> %s: %d x %d, %d object pixels, grid %s, in %.2f s", scene_path, output,
             run.camera.width, run.camera.height, run.object_pixels, run.solid.grid.describe(), run.total)
    if as_json:
        options.emit_json(rf.report(run))
