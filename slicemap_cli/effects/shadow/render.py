"""The shadow render on GL: one camera pass that looks every visible point up in the light maps.

The camera pass rasterizes the scene with a depth buffer (``scene_pass``); the fragment shader
(``shadow.render.frag.glsl``) maps each visible point through the light grid's matrix, fetches
its column's words from RGBA32UI array textures, popcounts the blockers before it and shades.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ... import gl
from ...errors import SlicemapError
from ...grid import WORD_BITS, Grid
from ...scene import Scene
from ...timings import Timings
from .. import scene_pass
from ..camera import Camera
from ..light import Light
from .layers import LightMaps, SolidLayer
from .lookup import RECEIVER_PLANE_MAX_SLICES, check_bias, solid_slice_length

#: Shadow classes of ``ShadowRender.fractions``: T at most this is "full" shadow (black in 8 bits).
FULL_SHADOW_T = 1.0 / 255.0

#: T at least this is "no" shadow (float32 rounding of products of ones).
NO_SHADOW_T = 1.0 - 1e-6

#: Background colour of the render (linear RGB, before gamma).
BACKGROUND = (0.82, 0.87, 0.93)


@dataclass
class ShadowRender:
    """What ``render_shadows`` computes, per camera pixel. Row 0 is the top of the image.

    Attributes
    ----------
    image : (H, W, 3) uint8
        Shaded picture, gamma 2.2.
    transmittance : (H, W) float32
        T at the visible point; 1 on the background.
    blockers : (H, W) float32
        n, blockers summed over the layers; 0 on the background.
    depth : (H, W) float32
        Distance of the visible point along the camera's viewing direction; inf on the background.
    covered : (H, W) bool
        Pixels that show the scene.
    position : (H, W, 3) float64
        World position of the visible point; NaN on the background (computed on access).
    normal : (H, W, 3) float32
        Unit face normal there, turned towards the camera; NaN on the background (on access).
    """

    image: np.ndarray
    transmittance: np.ndarray
    blockers: np.ndarray
    depth: np.ndarray
    covered: np.ndarray
    local_position: np.ndarray = field(repr=False)  # (H, W, 3) float32, world minus origin
    raw_normal: np.ndarray = field(repr=False)  # (H, W, 3) float32, garbage on the background
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def position(self) -> np.ndarray:
        world = self.local_position.astype(np.float64) + self.origin
        world[~self.covered] = np.nan
        return world

    @property
    def normal(self) -> np.ndarray:
        normal = np.array(self.raw_normal, dtype=np.float32)
        normal[~self.covered] = np.nan
        return normal

    def fractions(self) -> dict[str, float]:
        """Of the pixels that show the scene: the fraction in full shadow (T <= 1/255), partial
        shadow, and no shadow (T = 1)."""
        t = self.transmittance[self.covered]
        total = max(int(t.size), 1)
        full = int(np.count_nonzero(t <= FULL_SHADOW_T))
        none = int(np.count_nonzero(t >= NO_SHADOW_T))
        return {
            "covered": float(t.size) / max(self.covered.size, 1),
            "full_shadow": full / total,
            "partial_shadow": (t.size - full - none) / total,
            "no_shadow": none / total,
        }


def spot_frustum(light: Light) -> np.ndarray:
    """(4, 4) world -> homogeneous (u, v, ., q) of a spot light's own square frustum: a point is
    lit when q > 0 and 0 <= u, v <= q (the frame of ``light_grid``'s spot grid, one column)."""
    assert light.position is not None and light.target is not None and light.fov is not None
    frustum = Grid.for_perspective(light.position, light.target, light.fov, near=1.0, far=2.0, size=(1, 1, WORD_BITS))
    return frustum.world_to_grid


def _texels(maps: LightMaps) -> tuple[np.ndarray, int]:
    """Words of every layer as RGBA32UI array-texture data: ((layers*texels, H, W, 4), texels),
    layer l's texels (``gl.word_texture_data``) one after another."""
    grid = maps.grid
    texels = -(-grid.words // 4)
    if not maps.layers:
        return np.zeros((texels, grid.height, grid.width, 4), dtype=np.uint32), texels
    data = [gl.word_texture_data(layer.slicemap.words)[0] for layer in maps.layers]
    return (data[0] if len(data) == 1 else np.concatenate(data)), texels


def render_shadows(
    scene: Scene,
    maps: LightMaps,
    camera: Camera,
    bias: float = 1.0,
    ambient: float = 0.25,
    receiver_plane: bool = True,
    ctx: Any = None,
    timings: Timings | None = None,
    solid: SolidLayer | None = None,
    corners: Any = None,
) -> ShadowRender:
    """Render ``scene`` from ``camera`` with transmittance shadows from ``maps``, on GL.

    Every visible surface is drawn opaque (depth test on, no culling) in its base colour:
    ``colour = base * (ambient + (1 - ambient) * T * max(N . L, 0))`` with the face normal N
    turned towards the camera and L towards the light.

    Parameters
    ----------
    bias : float
        Slices; see the module docstring.
    ambient : float
        Light that reaches every surface, 0..1.
    receiver_plane : bool
        Count from where the receiver's own plane crosses its column's centre line (see the
        module docstring); False counts from the receiver's own depth only.
    ctx : moderngl context, optional
        Made (and released) here when not given.
    solid : SolidLayer, optional
        A closed object (not in ``scene``) that absorbs the light through it: the lit term is
        also multiplied by exp(-sigma * d_light) per channel, its coloured shadow.
    corners : callable(ctx, scene) -> (buffer, origin), optional
        The camera pass's vertex buffer already on ``ctx`` (``scene_pass.corner_attributes``'
        layout; an animated frame's, built from its resident rig) and the centre it is relative
        to, instead of building and uploading the corners here; the buffer stays the caller's.
    """
    check_bias(bias)
    if not 0.0 <= ambient <= 1.0:
        raise SlicemapError(f"ambient must be in 0..1, got {ambient}")
    if len(scene.faces) == 0:
        raise SlicemapError(f"{scene.source or 'scene'}: no triangles to render")
    timings = timings if timings is not None else Timings()
    if ctx is None:
        with gl.context() as own:
            return _render(own, scene, maps, camera, bias, ambient, receiver_plane, timings, solid, corners)
    return _render(ctx, scene, maps, camera, bias, ambient, receiver_plane, timings, solid, corners)


def _render(ctx: Any, scene: Scene, maps: LightMaps, camera: Camera, bias: float, ambient: float,
            receiver_plane: bool, timings: Timings, solid: SolidLayer | None = None,
            corners: Any = None) -> ShadowRender:
    grid = maps.grid
    with timings.timed("prepare"):
        attributes, origin = scene_pass.corner_attributes(scene) if corners is None else corners(ctx, scene)
        near, far = camera.depth_range(scene.used_vertices())
        clip = camera.projection_matrix(near, far) @ camera.view_matrix(origin)
        # The grid matrix takes local coordinates: world = local + origin.
        shift = np.eye(4)
        shift[:3, 3] = origin
        local_to_grid = grid.world_to_grid @ shift
        _check_limits(ctx, maps)
        texture_data, texels = _texels(maps)
    defines = {"N_LAYERS": len(maps.layers), "WORDS": grid.words, "TEXELS": texels, "FITTED": int(grid.is_fitted)}
    if solid is not None:
        defines["SOLID"] = 1
    with timings.timed("compile"):
        program = ctx.program(
            vertex_shader=scene_pass.vertex_shader(),
            fragment_shader=gl.shader_source(Path(__file__).parent, "shadow.render.frag.glsl", defines),
        )
    resources: list[Any] = [program]
    try:
        with timings.timed("upload"):
            vao, bits, range_tex, fbo = _upload(ctx, program, attributes, texture_data, maps, camera, resources)
        _set_uniforms(program, maps, camera, clip, local_to_grid, shift, origin, bias, ambient, receiver_plane)
        if solid is not None:
            solid_bits = solid_texture(ctx, solid.slicemap, resources)
            for name, value in solid_uniforms(solid.slicemap, shift).items():
                _set(program, name, value)
            _set(program, "u_solid_bits", 2)
            _set(program, "u_solid_sigma", solid.sigma)
        w, h = camera.width, camera.height
        with timings.timed("render"):
            fbo.use()
            ctx.viewport = (0, 0, w, h)
            ctx.disable(ctx.CULL_FACE | ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)
            # One clear value for every target: alpha 0 marks the background in all of them.
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            bits.use(location=0)
            range_tex.use(location=1)
            if solid is not None:
                solid_bits.use(location=2)
            vao.render(ctx.TRIANGLES)
            ctx.finish()
            ctx.disable(ctx.DEPTH_TEST)
        with timings.timed("readback"):
            rgba = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)
            maps_px = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)
            pos_px = np.frombuffer(fbo.read(components=4, attachment=2, dtype="f4"), np.float32).reshape(h, w, 4)
            normal_px = np.frombuffer(fbo.read(components=4, attachment=3, dtype="f4"), np.float32).reshape(h, w, 4)
    finally:
        gl.release(ctx, resources)
    with timings.timed("assemble"):
        return _assemble(rgba, maps_px, pos_px, normal_px, origin)


def _check_limits(ctx: Any, maps: LightMaps) -> None:
    """Refuse a light grid whose words do not fit this GL's array textures."""
    grid = maps.grid
    texels = -(-grid.words // 4)
    layers_needed = max(len(maps.layers), 1) * texels
    most_layers = int(ctx.info.get("GL_MAX_ARRAY_TEXTURE_LAYERS", 256))
    most_size = gl.limits(ctx)["max_texture_size"]
    if layers_needed > most_layers or max(grid.width, grid.height) > most_size:
        raise SlicemapError(
            f"the light grid ({grid.width}x{grid.height}x{grid.depth}, {len(maps.layers)} layers) needs "
            f"{layers_needed} texture layers of {grid.width}x{grid.height}; this GL allows {most_layers} "
            f"of at most {most_size}x{most_size}: use fewer --slices or a lower --light-resolution")


def _upload(ctx: Any, program: Any, attributes: np.ndarray, texture_data: np.ndarray, maps: LightMaps,
            camera: Camera, resources: list[Any]) -> tuple[Any, Any, Any, Any]:
    """The scene's vertices, the layers' words and column ranges, and the camera's targets on
    GL: (vertex array, word texture, range texture, framebuffer); each GL object also goes to
    ``resources`` as it is made, to be released."""
    grid = maps.grid
    if isinstance(attributes, np.ndarray):
        vbo = ctx.buffer(attributes)
        resources.append(vbo)
    else:  # already on the GPU (``render_shadows``' corners), the caller's to release
        vbo = attributes
    vao = ctx.vertex_array(program, [(vbo, *scene_pass.ATTRIBUTES)])
    resources.append(vao)
    bits = ctx.texture_array((grid.width, grid.height, texture_data.shape[0]), 4,
                             np.ascontiguousarray(texture_data), dtype="u4")
    # Integer textures are incomplete (read as 0) with a linear filter.
    bits.filter = (ctx.NEAREST, ctx.NEAREST)
    resources.append(bits)
    range_tex = gl.column_range_texture(ctx, grid.column_range)
    resources.append(range_tex)
    w, h = camera.width, camera.height
    color = ctx.texture((w, h), 4, dtype="f1")
    values = ctx.texture((w, h), 4, dtype="f4")
    position = ctx.texture((w, h), 4, dtype="f4")
    facing = ctx.texture((w, h), 4, dtype="f4")
    depth = ctx.depth_renderbuffer((w, h))
    resources += [color, values, position, facing, depth]
    fbo = ctx.framebuffer(color_attachments=[color, values, position, facing], depth_attachment=depth)
    resources.append(fbo)
    return vao, bits, range_tex, fbo


def _set_uniforms(program: Any, maps: LightMaps, camera: Camera, clip: np.ndarray, local_to_grid: np.ndarray,
                  shift: np.ndarray, origin: np.ndarray, bias: float, ambient: float, receiver_plane: bool) -> None:
    grid = maps.grid
    _set(program, "u_clip", clip)
    _set(program, "u_local_to_grid", local_to_grid)
    _set(program, "u_bits", 0)
    _set(program, "u_range", 1)
    _set(program, "u_grid", (grid.width, grid.height, grid.depth))
    _set(program, "u_bias", float(bias))
    _set(program, "u_to_light", tuple(float(x) for x in maps.light.to_light))
    spot = maps.light.kind == "spot"
    _set(program, "u_spot", int(spot))
    position = maps.light.position - origin if spot and maps.light.position is not None else np.zeros(3)
    _set(program, "u_light_position", tuple(float(x) for x in position))
    _set(program, "u_local_to_spot", spot_frustum(maps.light) @ shift if spot else np.eye(4))
    _set(program, "u_eye_ratio", float(grid.eye_linear_ratio))
    _set(program, "u_grid_to_local", np.linalg.inv(local_to_grid))
    _set(program, "u_plane_shift", RECEIVER_PLANE_MAX_SLICES if receiver_plane else 0.0)
    _set(program, "u_eye", tuple(float(x) for x in camera.eye - origin))
    _set(program, "u_forward", tuple(float(x) for x in camera.forward))
    _set(program, "u_ambient", float(ambient))
    if maps.layers:
        _set(program, "u_alpha", [float(a) for a in maps.alphas])


def _assemble(rgba: np.ndarray, maps_px: np.ndarray, pos_px: np.ndarray, normal_px: np.ndarray,
              origin: np.ndarray) -> ShadowRender:
    # GL rows run bottom-up; images run top-down. Masked assignment into one copy each: at
    # 1920x1080 np.where over all of these costs more than the render itself.
    covered = np.ascontiguousarray(maps_px[::-1, :, 3] > 0.5)
    background = ~covered
    image = np.ascontiguousarray(rgba[::-1, :, :3])
    image[background] = np.round(255 * np.asarray(BACKGROUND) ** (1 / 2.2)).astype(np.uint8)
    channels = []
    for index, fill in ((0, 1.0), (1, 0.0), (2, np.inf)):
        channel = np.ascontiguousarray(maps_px[::-1, :, index])
        channel[background] = fill
        channels.append(channel)
    return ShadowRender(image, channels[0], channels[1], channels[2], covered,
                        pos_px[::-1, :, :3], normal_px[::-1, :, :3], np.asarray(origin, dtype=np.float64))


def solid_texture(ctx: Any, slicemap: Any, resources: list[Any]) -> Any:
    """A light-space solid slicemap's words as an RGBA32UI array texture (``shadow.solid.glsl``'s
    ``u_solid_bits``), also appended to ``resources``."""
    data, layers = gl.word_texture_data(slicemap.words)
    grid = slicemap.grid
    texture = ctx.texture_array((grid.width, grid.height, layers), 4, np.ascontiguousarray(data), dtype="u4")
    texture.filter = (ctx.NEAREST, ctx.NEAREST)  # integer textures are incomplete with a linear filter
    resources.append(texture)
    return texture


def solid_uniforms(slicemap: Any, shift: np.ndarray) -> dict[str, Any]:
    """``shadow.solid.glsl``'s uniforms for a light-space solid slicemap, its points given in
    coordinates that ``shift`` (4, 4) takes to the world (the identity for world points)."""
    grid = slicemap.grid
    values: dict[str, Any] = {
        "u_solid_grid": (grid.width, grid.height, grid.depth),
        "u_solid_to_grid": grid.world_to_grid @ shift,
        "u_solid_ratio": float(grid.eye_linear_ratio),
        "u_solid_slice": solid_slice_length(grid),
        "u_solid_spot": int(not grid.is_affine),
        "u_solid_light": (0.0, 0.0, 0.0),
        "u_solid_axis": (0.0, 0.0, 1.0),
    }
    if not grid.is_affine:
        eye = np.asarray(grid.view["eye"], dtype=np.float64)
        axis = np.asarray(grid.view["target"], dtype=np.float64) - eye
        local_eye = np.linalg.solve(shift, np.r_[eye, 1.0])[:3]
        values["u_solid_light"] = tuple(float(x) for x in local_eye)
        values["u_solid_axis"] = tuple(float(x) for x in axis / np.linalg.norm(axis))
    return values


def _set(program: Any, name: str, value: Any) -> None:
    """Set a uniform; (4, 4) arrays go in as float32, column-major as GL expects."""
    # The GLSL compiler drops uniforms a variant does not use (no layers: no bias, no texture).
    if name not in program:
        return
    uniform = program[name]
    if isinstance(value, np.ndarray):
        uniform.write(np.ascontiguousarray(value.T, dtype=np.float32).tobytes())
    elif isinstance(value, list):
        uniform.write(np.asarray(value, dtype=np.float32).tobytes())
    else:
        uniform.value = value



def layers_texture(ctx: Any, maps: LightMaps, resources: list[Any]) -> Any:
    """Every opacity layer's words as one RGBA32UI array texture (``shadow.layers.glsl``'s
    ``u_layers_bits``: layer l's texels after layer l - 1's), also appended to ``resources``."""
    _check_limits(ctx, maps)
    data, _ = _texels(maps)
    grid = maps.grid
    texture = ctx.texture_array((grid.width, grid.height, data.shape[0]), 4, np.ascontiguousarray(data), dtype="u4")
    texture.filter = (ctx.NEAREST, ctx.NEAREST)  # integer textures are incomplete with a linear filter
    resources.append(texture)
    return texture


def layers_defines(maps: LightMaps | None) -> dict[str, int]:
    """``shadow.layers.glsl``'s injected constants for ``maps`` (None: no layers, T = 1)."""
    if maps is None or not maps.layers:
        return {"LAYERS_N": 0, "LAYERS_WORDS": 1, "LAYERS_TEXELS": 1, "LAYERS_FITTED": 0}
    grid = maps.grid
    return {"LAYERS_N": len(maps.layers), "LAYERS_WORDS": grid.words, "LAYERS_TEXELS": -(-grid.words // 4),
            "LAYERS_FITTED": int(grid.is_fitted)}


def layers_uniforms(maps: LightMaps, bias: float) -> dict[str, Any]:
    """``shadow.layers.glsl``'s uniforms for ``maps``, for points in world coordinates."""
    check_bias(bias)
    grid = maps.grid
    return {"u_layers_to_grid": grid.world_to_grid, "u_layers_grid": (grid.width, grid.height, grid.depth),
            "u_layers_ratio": float(grid.eye_linear_ratio), "u_layers_bias": float(bias),
            "u_layers_alpha": np.asarray(maps.alphas, dtype=np.float32)}
