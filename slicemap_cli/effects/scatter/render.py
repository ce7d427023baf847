"""The scattering render on GL: the rest of the scene as ``shadow`` draws it (with the object's
coloured shadow), the object's exact entry surface, then one fullscreen pass that marches the
object's solid voxels and adds the light scattered towards the camera
(``scatter.march.frag.glsl``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ... import gl
from ...errors import GridError, SlicemapError
from ...scene import Scene
from ...slicemap import Slicemap
from ...timings import Timings
from .. import fullscreen, scene_pass
from ..camera import Camera
from ..light import Light
from ..refract import SKIP_CELLS
from ..shadow import (
    BACKGROUND, LightMaps, SolidLayer, check_solid_light_grid, layers_defines, layers_texture, layers_uniforms,
    render_shadows, solid_texture, solid_uniforms, spot_frustum,
)
from ..supersample import block_gamma_mean, sample_camera, samples_side
from ..volume import require_solid
from .medium import Medium

#: Depth written where nothing of the rest of the scene is seen (float32-safe "infinity").
FAR_AWAY = 1e30


@dataclass
class ScatterResult:
    """What a render produced, (H, W, ...) arrays with row 0 at the top.

    Attributes
    ----------
    image : (H, W, 3) uint8
        The picture, gamma 2.2 (the rest of the scene exactly as ``render_shadows`` gives it).
    mask : (H, W) bool
        Pixels whose view ray enters the object (in front of the rest of the scene).
    d_light : (H, W) float32
        Inside length of the light ray reaching the exit point (world units); NaN off the object.
    d_cam : (H, W) float32
        Inside length of the view ray from the exact entry to the exit; NaN off the object.
    exit_points : (H, W, 3) float32
        Where the march leaves the object's voxels for the last time; NaN off the object.
    timings : Timings
        Seconds per stage (rest, upload, entry, march, readback).
    """

    image: np.ndarray
    mask: np.ndarray
    d_light: np.ndarray
    d_cam: np.ndarray
    exit_points: np.ndarray
    timings: Timings = field(default_factory=Timings)


def check_slicemaps(solid: Slicemap, light_solid: Slicemap, light: Light) -> None:
    """Refuse slicemaps the march cannot use: the object's must be solid on an affine grid; the
    light's solid, on a regular grid that looks from ``light``."""
    require_solid(solid, what="the object's slicemap")
    if not solid.grid.is_affine:
        raise GridError("the object's slicemap must be on an orthographic (affine) grid; this one is projective")
    require_solid(light_solid, what="the light's slicemap")
    check_solid_light_grid(light_solid.grid)
    seen = Light.from_grid(light_solid.grid)
    if seen.kind != light.kind:
        raise SlicemapError(f"the light's slicemap looks from a {seen.kind} light, not from the {light.kind} light")


def render_scatter(
    obj: Scene,
    solid: Slicemap,
    light_solid: Slicemap,
    light: Light,
    camera: Camera,
    medium: Medium,
    rest: Scene | None = None,
    rest_maps: LightMaps | None = None,
    ambient: float = 0.25,
    bias: float = 1.0,
    receiver_plane: bool = True,
    ctx: Any = None,
    timings: Timings | None = None,
    samples: int = 1,
) -> ScatterResult:
    """Render ``obj`` as a scattering medium, in front of ``rest`` shadowed by ``rest_maps``.

    Parameters
    ----------
    obj : Scene
        The closed object(s): their triangles give the exact entry points.
    solid : Slicemap
        ``mode='solid'`` voxels of ``obj`` on an affine grid (regular or fitted): the march.
    light_solid : Slicemap
        ``mode='solid'`` voxels of ``obj`` on the light's grid: d_light by popcount.
    light : Light
        Directional or spot; ``rest_maps`` must be from the same light.
    medium : Medium
        sigma_s, sigma_a (per colour channel), g and the light's intensity.
    rest, rest_maps : optional
        The rest of the scene and its opacity layers; without them the background is plain.
    ambient, bias, receiver_plane
        As ``render_shadows`` (ambient also lights the medium, evenly).
    samples : int
        Rays per pixel (s x s) for the picture; the maps stay one ray per pixel centre.
    """
    check_slicemaps(solid, light_solid, light)
    if not 0.0 <= ambient <= 1.0:
        raise SlicemapError(f"ambient must be in 0..1, got {ambient}")
    if obj.triangle_count == 0:
        raise SlicemapError("no triangles of the scattering object to render")
    timings = timings if timings is not None else Timings()
    side = samples_side(samples)
    own = None
    if ctx is None:
        own = ctx = gl.create_context()
    try:
        args = (obj, solid, light_solid, light, medium, rest, rest_maps, ambient, bias, receiver_plane, ctx, timings)
        result = _render(camera, *args)
        if side > 1:
            fine = _render(sample_camera(camera, side), *args)
            result.image = block_gamma_mean(fine.image, side)
        return result
    finally:
        if own is not None:
            gl.release_context(own)


def _render(camera: Camera, obj: Scene, solid: Slicemap, light_solid: Slicemap, light: Light, medium: Medium,
            rest: Scene | None, rest_maps: LightMaps | None, ambient: float, bias: float, receiver_plane: bool,
            ctx: Any, timings: Timings) -> ScatterResult:
    w, h = camera.width, camera.height
    sigma_t = tuple(float(x) for x in medium.sigma_t)
    if rest is not None and rest.triangle_count > 0 and rest_maps is not None:
        with timings.timed("rest"):
            drawn = render_shadows(rest, rest_maps, camera, bias=bias, ambient=ambient, receiver_plane=receiver_plane,
                                   ctx=ctx, solid=SolidLayer(light_solid, sigma_t))
        rest_image = drawn.image
        rest_depth = np.where(drawn.covered, drawn.depth, FAR_AWAY)
    else:
        rest_image = np.empty((h, w, 3), dtype=np.uint8)
        rest_image[:] = np.round(255 * np.asarray(BACKGROUND) ** (1 / 2.2)).astype(np.uint8)
        rest_depth = np.full((h, w), FAR_AWAY)
    if rest is None or rest_maps is None or not rest_maps.layers:
        rest_maps = None
    max_tex = gl.limits(ctx)["max_texture_size"]
    if max(w, h, solid.grid.width, solid.grid.height, light_solid.grid.width, light_solid.grid.height) > max_tex:
        raise SlicemapError(f"image or grid larger than the GL texture limit of {max_tex} pixels")
    resources: list[Any] = []
    folder = Path(__file__).parent
    try:
        with timings.timed("upload"):
            rest_linear = (rest_image.astype(np.float32) / 255.0) ** 2.2
            rest_rgba = np.concatenate([rest_linear, rest_depth[..., None].astype(np.float32)], axis=2)[::-1]
            rest_tex = _float_texture(ctx, np.ascontiguousarray(rest_rgba, dtype=np.float32), resources)
            data, layers = gl.word_texture_data(solid.words)
            bits = ctx.texture_array((solid.grid.width, solid.grid.height, layers), 4, data.tobytes(), dtype="u4")
            bits.filter = (ctx.NEAREST, ctx.NEAREST)
            resources.append(bits)
            range_tex = gl.column_range_texture(ctx, solid.grid.column_range, empty=(0.0, -1.0))
            resources.append(range_tex)
            light_bits = solid_texture(ctx, light_solid, resources)
            # The rest's opacity layers: what they block of the light reaching the medium.
            if rest_maps is not None:
                layer_bits = layers_texture(ctx, rest_maps, resources)
                layer_range = gl.column_range_texture(ctx, rest_maps.grid.column_range)
            else:
                layer_bits = ctx.texture_array((1, 1, 1), 4, np.zeros(4, np.uint32).tobytes(), dtype="u4")
                layer_bits.filter = (ctx.NEAREST, ctx.NEAREST)
                resources.append(layer_bits)
                layer_range = gl.column_range_texture(ctx, None)
            resources.append(layer_range)
        with timings.timed("entry"):
            entry = _entry(ctx, obj, camera, folder, resources)
        with timings.timed("march"):
            program = ctx.program(
                vertex_shader=fullscreen.vertex_shader(),
                fragment_shader=gl.shader_source(folder, "scatter.march.frag.glsl",
                                                 {"FITTED": int(solid.grid.is_fitted), "SKIP_CELLS": SKIP_CELLS,
                                                  **layers_defines(rest_maps)}))
            resources.append(program)
            _set_uniforms(program, solid, light_solid, light, camera, medium, ambient, rest_maps, bias)
            outputs = [ctx.texture((w, h), 4, dtype="f4") for _ in range(3)]
            resources.extend(outputs)
            fbo = ctx.framebuffer(color_attachments=outputs)
            resources.append(fbo)
            for unit, texture in enumerate((bits, range_tex, light_bits, entry, rest_tex, layer_bits, layer_range)):
                texture.use(unit)
            quad = ctx.vertex_array(program, [])
            resources.append(quad)
            fbo.use()
            ctx.viewport = (0, 0, w, h)
            ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
            quad.render(ctx.TRIANGLES, vertices=3)
            ctx.finish()
        with timings.timed("readback"):
            planes = [np.frombuffer(fbo.read(viewport=(0, 0, w, h), components=4, attachment=t, dtype="f4"),
                                    dtype=np.float32).reshape(h, w, 4)[::-1] for t in range(3)]
    finally:
        gl.bind_default_framebuffer(ctx)
        gl.release(ctx, resources)
    return _result(planes, rest_image, timings)


def _float_texture(ctx: Any, rgba: np.ndarray, resources: list[Any]) -> Any:
    texture = ctx.texture((rgba.shape[1], rgba.shape[0]), 4, rgba.tobytes(), dtype="f4")
    texture.filter = (ctx.NEAREST, ctx.NEAREST)
    resources.append(texture)
    return texture


def _entry(ctx: Any, obj: Scene, camera: Camera, folder: Path, resources: list[Any]) -> Any:
    """The object's nearest surface per pixel (``scatter.entry.frag.glsl``) into a float texture."""
    w, h = camera.width, camera.height
    attributes, origin = scene_pass.corner_attributes(obj)
    near, far = camera.depth_range(obj.used_vertices())
    program = ctx.program(vertex_shader=scene_pass.vertex_shader(),
                          fragment_shader=gl.shader_source(folder, "scatter.entry.frag.glsl"))
    resources.append(program)
    clip = camera.projection_matrix(near, far) @ camera.view_matrix(origin)
    program["u_clip"].write(np.ascontiguousarray(clip.T, dtype=np.float32).tobytes())
    program["u_eye"].value = tuple(float(x) for x in camera.eye - origin)
    vbo = ctx.buffer(attributes)
    resources.append(vbo)
    vao = ctx.vertex_array(program, [(vbo, "3f 3f 12x", "in_local", "in_normal")])  # no colour here
    resources.append(vao)
    target = ctx.texture((w, h), 4, dtype="f4")
    target.filter = (ctx.NEAREST, ctx.NEAREST)
    depth = ctx.depth_renderbuffer((w, h))
    fbo = ctx.framebuffer(color_attachments=[target], depth_attachment=depth)
    resources += [target, depth, fbo]
    fbo.use()
    ctx.viewport = (0, 0, w, h)
    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    ctx.disable(ctx.CULL_FACE | ctx.BLEND)
    ctx.enable(ctx.DEPTH_TEST)
    vao.render(ctx.TRIANGLES)
    ctx.disable(ctx.DEPTH_TEST)
    ctx.finish()
    return target


def _set_uniforms(program: Any, solid: Slicemap, light_solid: Slicemap, light: Light, camera: Camera,
                  medium: Medium, ambient: float, rest_maps: LightMaps | None, bias: float) -> None:
    right, up, forward = camera.frame()
    spot = light.kind == "spot"
    values: dict[str, Any] = {
        "u_dims": (solid.grid.width, solid.grid.height, solid.grid.depth),
        "u_world_to_grid": solid.grid.world_to_grid,
        "u_size": (float(camera.width), float(camera.height)),
        "u_eye": tuple(camera.eye), "u_right": tuple(right), "u_up": tuple(up), "u_forward": tuple(forward),
        "u_half_extent": (camera.tan_half_fov * camera.aspect, camera.tan_half_fov),
        "u_sigma_s": tuple(float(x) for x in medium.sigma_s),
        "u_sigma_t": tuple(float(x) for x in medium.sigma_t),
        "u_g": float(medium.g), "u_radiance": float(medium.intensity), "u_ambient": float(ambient),
        "u_light_travel": tuple(float(x) for x in (light.direction if light.direction is not None else (0, 0, 1))),
        "u_spot": int(spot),
        "u_light_position": tuple(float(x) for x in (light.position if spot else (0.0, 0.0, 0.0))),
        "u_spot_frustum": spot_frustum(light) if spot else np.eye(4),
        "u_bits": 0, "u_range": 1, "u_solid_bits": 2, "u_entry": 3, "u_rest": 4, "u_layers_bits": 5,
        "u_layers_range": 6,
    }
    values.update(solid_uniforms(light_solid, np.eye(4)))
    if rest_maps is not None:
        values.update(layers_uniforms(rest_maps, bias))
    for name, value in values.items():
        if name not in program:
            continue
        if isinstance(value, np.ndarray):
            program[name].write(np.ascontiguousarray(value.T, dtype=np.float32).tobytes())
        else:
            program[name].value = value


def _result(planes: list[np.ndarray], rest_image: np.ndarray, timings: Timings) -> ScatterResult:
    colour, maps, exit_point = planes
    mask = colour[..., 3] > 0.5
    encoded = np.round(255.0 * np.clip(colour[..., :3], 0.0, 1.0) ** (1 / 2.2)).astype(np.uint8)
    image = np.where(mask[..., None], encoded, rest_image)
    return ScatterResult(
        image=np.ascontiguousarray(image),
        mask=mask,
        d_light=np.where(mask, maps[..., 0], np.nan).astype(np.float32),
        d_cam=np.where(mask, maps[..., 1], np.nan).astype(np.float32),
        exit_points=np.where(mask[..., None], exit_point[..., :3], np.nan).astype(np.float32),
        timings=timings,
    )
