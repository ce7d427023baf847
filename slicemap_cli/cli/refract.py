"""``slicemap refract``: render a closed object as glass through its solid slicemap."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import click
import numpy as np

from .. import formats
from ..effects import refract as rf
from ..effects.volume import require_solid
from ..grid import Grid
from ..scene import load_scene
from ..voxelize import Timings, fit_grid, voxelize as run_voxelize
from . import options

log = logging.getLogger("slicemap")


@click.command(short_help="Render a closed object as refracting glass.")
@click.argument("scene_path", metavar="OBJECT")
@click.option("-o", "--output", required=True, metavar="PNG", help="The render (8-bit RGB PNG).")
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
                        "the centre of the object's bounds", fov=rf.DEFAULT_FOV, size_help='Image size in pixels.')
@click.option("--background", default="checker", show_default=True, metavar="checker|IMAGE",
              help="Behind the object: a generated checkerboard, or an image file stretched over "
                   "the view of a plane behind the object.")
@click.option("--checks", type=float, default=8.0, show_default=True,
              help="Checker squares along the image height.")
@click.option("--thickness", "thickness_path", default=None, metavar="EXR",
              help="Also write the thickness map: inside length along each view ray, one FLOAT "
                   "channel 'thickness' in world units.")
@click.option("--smoothing", type=float, default=rf.DEFAULT_KERNEL_RADIUS, show_default=True,
              help="Radius in voxels of the density kernel whose gradient gives exit normals.")
@click.option("--layers", type=click.IntRange(0, rf.MAX_LAYERS), default=rf.DEFAULT_LAYERS, show_default=True,
              help="Depth-peeled layers of the exact surface in which exits are matched (exact "
                   "exit normals where they match); 0: voxel normals everywhere.")
@click.option("--fresnel/--no-fresnel", default=True, show_default=True,
              help="Schlick reflection of the background at the entry.")
@options.format_option
@options.json_option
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
    fmt: str | None,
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
    """
    start = time.perf_counter()
    timings = Timings()
    bar = options.StageTimer("refract", 4)
    with timings.timed("load"):
        scene = load_scene(scene_path).select(list(patterns) or None)
    bar.step("load")
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    open_objects = [o.name for o in scene.objects if not o.watertight]
    if open_objects:
        log.warning("%s: not watertight (%s); the inside of the voxels may be wrong", scene_path,
                    ", ".join(open_objects[:5]) + (" ..." if len(open_objects) > 5 else ""))
    bounds = scene.bounds()
    backdrop_image = None if background == "checker" else rf.load_background(background)
    # Fail on unwritable outputs before any work (the writes themselves are atomic).
    for target in (output, thickness_path):
        if target is not None and not Path(target).resolve().parent.is_dir():
            raise click.FileError(target, hint="its folder does not exist")

    from .. import gl

    gl_ctx = gl.create_context()
    try:
        if slicemap_path is not None:
            with timings.timed("read"):
                solid = formats.read(slicemap_path, format=fmt)
            require_solid(solid, what=slicemap_path)
            _check_match(solid, scene, slicemap_path)
        else:
            grid = Grid.for_bounds(bounds, axis="z", resolution=resolution)
            with timings.timed("voxelize"):
                if grid_kind == "fitted":
                    grid = fit_grid(scene, grid, "solid")
                solid = run_voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)
        bar.step("voxels")
        defaults = rf.default_camera(bounds, size[0], size[1], fov=fov, up=up)
        target_point = defaults.look_at if look_at is None else np.asarray(look_at, dtype=np.float64)
        if eye is not None:
            camera_eye = np.asarray(eye, dtype=np.float64)
        else:  # keep the default distance and direction, about the chosen point
            camera_eye = defaults.eye - defaults.look_at + target_point
        camera = rf.Camera(camera_eye, target_point, up, fov, size[0], size[1])
        backdrop = rf.Backdrop.behind(camera, bounds, checks=checks, image=backdrop_image)
        result = bar("render", lambda: rf.render_refraction(
            scene, solid, camera, ior=ior, absorb=absorb, backdrop=backdrop,
            thickness=thickness_path is not None, fresnel=fresnel, kernel_radius=smoothing,
            layers=layers, ctx=gl_ctx, timings=timings,
        ))
    except BaseException:
        bar.close()
        raise
    finally:
        gl.release_context(gl_ctx)
    with timings.timed("write"):
        rf.write_png(output, result.image)
        if thickness_path is not None:
            assert result.thickness is not None
            rf.write_thickness_exr(thickness_path, result.thickness, {
                "slicemap_camera": camera.to_metadata(), "slicemap_units": "world units along the view ray"})
    bar.step("write")
    bar.close()
    total = time.perf_counter() - start
    object_pixels = int(result.mask.sum())
    log.debug("%s: %s", scene_path, timings.summary())
    log.info("%s -> %s: %d x %d, %d object pixels, grid %s, in %.2f s", scene_path, output,
             camera.width, camera.height, object_pixels, solid.grid.describe(), total)
    if as_json:
        options.emit_json({
            "input": scene_path,
            "output": output,
            "thickness": thickness_path,
            "slicemap": slicemap_path,
            "grid": {"width": solid.grid.width, "height": solid.grid.height, "slices": solid.grid.depth,
                     "voxel_size": solid.grid.voxel_size.tolist(),
                     "fitted": options.fitted_summary(solid.grid)},
            "camera": camera.to_metadata(),
            "ior": ior,
            "absorb": list(absorb),
            "object_pixels": object_pixels,
            "internal_reflection_pixels": int((result.exits > 1).sum()),
            "thin_pixels": int(result.thin.sum()),
            "matched_exits": float(np.nanmean(result.matched)) if object_pixels else None,
            "mean_path_length": float(np.nanmean(result.path_length)) if object_pixels else None,
            "seconds": {k: round(v, 6) for k, v in timings.stages.items()} | {"total": round(total, 6)},
        })


def _check_match(solid: Any, scene: Any, path: str) -> None:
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
