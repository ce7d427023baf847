"""The view renders on GL: the set voxels of a slicemap, marched per pixel in one fullscreen
pass (``view.march.frag.glsl``), and a scene's triangles rasterized (``view.scene.frag.glsl``),
both flat-shaded under a light fixed to the camera; see the package docstring."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import gl
from ...errors import SlicemapError
from ...grid import Grid
from ...scene import Scene
from ...slicemap import Slicemap
from ...timings import Timings
from .. import fullscreen, scene_pass
from ..camera import DEFAULT_VIEW_DIRECTION, Camera

#: Background of renders, linear RGB (gamma-encoded on output, like the shaded pixels).
BACKGROUND = (0.82, 0.85, 0.89)

#: Light direction towards the light, in the camera's (right, up, backwards) frame: above left,
#: behind the viewer, so the three faces a box shows get three different shades.
LIGHT_IN_CAMERA = (-0.3, 0.85, 0.45)

#: Share of the light every face gets, lit or not.
AMBIENT = 0.3

#: ``color_by='depth'``: linear colours at the nearest and the farthest set voxels.
DEPTH_COLORS = ((0.95, 0.62, 0.25), (0.25, 0.45, 0.85))

#: ``color_by='fixed'``: the default colour.
FIXED_COLOR = (0.8, 0.8, 0.8)

#: ``color_by='voxel'``: each voxel in its own colour (``voxelize --attributes color``).
COLOR_MODES = ("depth", "fixed", "voxel")


# -- cameras -----------------------------------------------------------------------------------


def default_camera(
    grid: Grid,
    width: int = 800,
    height: int = 600,
    fov: float = 40.0,
    eye: Sequence[float] | None = None,
    look_at: Sequence[float] | None = None,
    up: Sequence[float] = (0.0, 1.0, 0.0),
    direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
    points: np.ndarray | None = None,
) -> Camera:
    """A camera that frames ``grid``.

    With neither ``eye`` nor ``look_at``, it looks at the centre of the box around ``points``
    (N, 3; ``view`` passes ``occupied_points_world``; default or empty: the grid's eight corners,
    a fitted grid's base box) from ``direction``, just far enough that every point fits
    (``Camera.framing_points``). Otherwise ``look_at`` defaults to the centre of the grid's world
    box, ``eye`` to a point along ``direction`` far enough for the box's bounding sphere to fit;
    see ``Camera.framing``.
    """
    if eye is None and look_at is None:
        # the points themselves fit the view: closer than the bounding sphere of ``framing``
        framed = grid.corners_world() if points is None or len(points) == 0 else points
        return Camera.framing_points(framed, width=width, height=height, fov=fov, direction=direction, up=up)
    return Camera.framing(grid.corners_world(), width=width, height=height, fov=fov, direction=direction,
                          up=up, eye=eye, look_at=look_at)


def occupied_points_world(slicemap: Slicemap) -> np.ndarray | None:
    """(2N, 3) float64 world points around what is set: for each of the N columns holding a set
    voxel, its centre line at the front of its first set voxel and at the back of its last.
    None when no voxel is set. What ``view``'s default camera frames, so that empty parts of
    the grid (a flat ground edge-on to the slices, padding, far outliers cut away) do not
    shrink the picture."""
    words = slicemap.words
    nonzero = words != 0  # (Q, H, W)
    columns = nonzero.any(axis=0)
    if not columns.any():
        return None
    rows, cols = np.nonzero(columns)
    q = words.shape[0]
    first_word = np.argmax(nonzero, axis=0)[rows, cols]
    last_word = q - 1 - np.argmax(nonzero[::-1], axis=0)[rows, cols]
    first = words[first_word, rows, cols].astype(np.int64)
    last = words[last_word, rows, cols].astype(np.int64)
    lowest = np.log2((first & -first).astype(np.float64)).astype(np.int64)  # a power of two: exact
    highest = np.frexp(last.astype(np.float64))[1] - 1  # the exponent of the top bit: exact
    near = first_word * 32 + lowest
    far = last_word * 32 + highest + 1
    u, v = cols + 0.5, rows + 0.5
    uvw = np.concatenate([np.stack([u, v, near], axis=1), np.stack([u, v, far], axis=1)]).astype(np.float64)
    if slicemap.grid.is_fitted:  # w of a fitted column is closed on its far face
        uvw[:, 2] = np.minimum(uvw[:, 2], slicemap.grid.depth)
    points = slicemap.grid.to_world(uvw)
    return points[np.isfinite(points).all(axis=1)]


def camera_frame(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward): the camera's orthonormal world axes, (3,) float64 each."""
    return camera.frame()


def pixel_directions(camera: Camera) -> np.ndarray:
    """(H, W, 3) float64 unit ray directions of the pixel centres (row 0 at the top)."""
    right, up, forward = camera_frame(camera)
    tan = math.tan(math.radians(camera.fov) / 2)
    sx = (2 * (np.arange(camera.width) + 0.5) / camera.width - 1) * tan * camera.width / camera.height
    sy = (1 - 2 * (np.arange(camera.height) + 0.5) / camera.height) * tan
    d = forward + sx[None, :, None] * right + sy[:, None, None] * up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _to_light(camera: Camera) -> np.ndarray:
    right, up, forward = camera_frame(camera)
    a, b, c = LIGHT_IN_CAMERA
    v = a * right + b * up - c * forward
    return v / np.linalg.norm(v)


# -- results -----------------------------------------------------------------------------------


@dataclass
class ViewRender:
    """A render, per pixel; row 0 is the top of the image.

    Attributes
    ----------
    image : (H, W, 3) uint8
        Shaded picture, gamma 2.2.
    covered : (H, W) bool
        Pixels whose ray hits a set voxel (or a triangle of the scene).
    depth : (H, W) float32
        Distance from the eye along the pixel's ray to the hit; inf on the background.
    normal : (H, W, 3) float32
        Unit world normal of the face hit, turned towards the camera; NaN on the background.
    voxel : (H, W, 3) int32 or None
        Slicemap renders: (i, j, k) of the voxel hit; -1 on the background.
    face : (H, W) int8 or None
        Slicemap renders: the grid axis of the face hit (0 u, 1 v, 2 w, 3 the eye is inside the
        voxel); -1 on the background.
    camera : Camera
    timings : Timings
        Seconds per stage.
    """

    image: np.ndarray
    covered: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    voxel: np.ndarray | None
    face: np.ndarray | None
    camera: Camera
    timings: Timings = field(default_factory=Timings)

    @property
    def position(self) -> np.ndarray:
        """(H, W, 3) float64 world points hit; NaN on the background."""
        d = pixel_directions(self.camera)
        with np.errstate(invalid="ignore"):
            points = self.camera.eye + d * self.depth[..., None].astype(np.float64)
        points[~self.covered] = np.nan
        return points

    def coverage(self) -> float:
        """Fraction of the pixels that show something."""
        return float(self.covered.mean()) if self.covered.size else 0.0


# -- slicemap render ---------------------------------------------------------------------------


def occupied_box(slicemap: Slicemap) -> tuple[np.ndarray, np.ndarray] | None:
    """((i, j, k) of the first, (i, j, k) one past the last) column, row and slice holding a
    set voxel, int64 (3,) each; None when no voxel is set."""
    words = slicemap.words
    columns = np.bitwise_or.reduce(words, axis=0) != 0  # (H, W)
    if not columns.any():
        return None
    rows = np.nonzero(columns.any(axis=1))[0]
    cols = np.nonzero(columns.any(axis=0))[0]
    per_word = np.bitwise_or.reduce(words.reshape(words.shape[0], -1), axis=1)  # (Q,)
    bits = np.unpackbits(per_word.astype("<u4").view(np.uint8), bitorder="little").astype(bool)
    slices = np.nonzero(bits)[0]
    lo = np.array([cols[0], rows[0], slices[0]], dtype=np.int64)
    hi = np.array([cols[-1] + 1, rows[-1] + 1, slices[-1] + 1], dtype=np.int64)
    return lo, hi


def _clip_box(grid: Grid, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (u, v, s) box that holds every set voxel: s is the projective depth
    ``grid_to_world`` takes (base slices of a fitted grid, through its columns' ranges)."""
    w_lo, w_hi = float(lo[2]), float(hi[2])
    if grid.column_range is not None:
        near, far = grid.column_range[:, lo[1]:hi[1], lo[0]:hi[0]].astype(np.float64)
        full = ~np.isnan(near)
        if full.any():
            step = (far[full] - near[full]) / grid.depth
            w_lo = float(np.min(near[full] + lo[2] * step))
            w_hi = float(np.max(near[full] + hi[2] * step))
        else:  # bits only in columns marked empty: a malformed file; clip to the base grid
            w_lo, w_hi = 0.0, float(grid.depth)
    s = grid.projective_depth(np.array([w_lo, w_hi]))
    if not (np.all(np.isfinite(s)) and s[0] < s[1]):
        s = np.array([0.0, float(grid.depth)])
    return (np.array([lo[0], lo[1], s[0]], dtype=np.float64), np.array([hi[0], hi[1], s[1]], dtype=np.float64))


def _homogeneous(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    pts = np.c_[np.asarray(points, dtype=np.float64).reshape(-1, 3), np.ones(len(points))]
    h = pts @ matrix.T
    return h[:, :3] / h[:, 3:]


def _depth_range(camera: Camera, grid: Grid, clip_lo: np.ndarray, clip_hi: np.ndarray) -> tuple[float, float]:
    """Nearest and farthest distance from the eye to a corner of the clip box (world)."""
    corners = np.array([[x, y, z] for x in (clip_lo[0], clip_hi[0]) for y in (clip_lo[1], clip_hi[1])
                        for z in (clip_lo[2], clip_hi[2])])
    world = _homogeneous(grid.grid_to_world, corners)
    distance = np.linalg.norm(world - camera.eye, axis=1)
    distance = distance[np.isfinite(distance)]
    if len(distance) == 0:
        return 0.0, 0.0
    return float(distance.min()), float(distance.max())


def render_slicemap(
    slicemap: Slicemap,
    camera: Camera,
    color_by: str = "depth",
    color: Sequence[float] | None = None,
    ambient: float = AMBIENT,
    ctx: Any = None,
    timings: Timings | None = None,
) -> ViewRender:
    """Render the set voxels of ``slicemap`` from ``camera`` on GL (see the module docstring).

    Parameters
    ----------
    color_by : {'depth', 'fixed', 'voxel'}
        A colour ramp (``DEPTH_COLORS``) by the hit's distance from the eye over the set voxels'
        box, one colour for every voxel, or each voxel's own colour attribute (under the same
        shading: the march shades white, and each pixel is scaled by its voxel's colour).
    color : (3,) float, optional
        Linear RGB in 0..1 for ``'fixed'`` (default ``FIXED_COLOR``).
    ambient : float
        0..1.
    ctx : moderngl context, optional
        Made (and released) here when not given.

    Raises
    ------
    SlicemapError
        Bad options, or a grid larger than the GL's texture limits.
    GLUnavailable
        No GL context can be made.
    """
    if color_by not in COLOR_MODES:
        raise SlicemapError(f"unknown colour mode {color_by!r} (known: {', '.join(COLOR_MODES)})")
    if not 0.0 <= ambient <= 1.0:
        raise SlicemapError(f"ambient must be in 0..1, got {ambient}")
    rgb = _color(color if color is not None else FIXED_COLOR)
    if color_by == "voxel":
        if slicemap.attributes is None or slicemap.attributes.color is None:
            raise SlicemapError("--color-by voxel needs a slicemap with colours (voxelize --attributes color)")
        rgb = (1.0, 1.0, 1.0)
    timings = timings if timings is not None else Timings()
    box = occupied_box(slicemap)
    if box is None:
        # Nothing to hit: every pixel is background, with no GL needed.
        return _background_render(camera, timings, with_voxels=True)
    if ctx is None:
        with gl.context() as own:
            return _render_slicemap(own, slicemap, camera, box, color_by, rgb, ambient, timings)
    return _render_slicemap(ctx, slicemap, camera, box, color_by, rgb, ambient, timings)


def _color(value: Sequence[float]) -> tuple[float, float, float]:
    rgb = np.asarray(value, dtype=np.float64).reshape(-1)
    if rgb.shape != (3,) or not np.all((rgb >= 0) & (rgb <= 1)):
        raise SlicemapError(f"a colour is three numbers in 0..1 (R G B), got {list(np.ravel(value))}")
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))


def _background_render(camera: Camera, timings: Timings, with_voxels: bool) -> ViewRender:
    h, w = camera.height, camera.width
    image = np.empty((h, w, 3), dtype=np.uint8)
    image[:] = _background_u8()
    return ViewRender(
        image=image, covered=np.zeros((h, w), bool), depth=np.full((h, w), np.inf, np.float32),
        normal=np.full((h, w, 3), np.nan, np.float32),
        voxel=np.full((h, w, 3), -1, np.int32) if with_voxels else None,
        face=np.full((h, w), -1, np.int8) if with_voxels else None, camera=camera, timings=timings)


def _background_u8() -> np.ndarray:
    return np.round(255 * np.asarray(BACKGROUND) ** (1 / 2.2)).astype(np.uint8)


def _check_limits(ctx: Any, grid: Grid, layers: int, camera: Camera) -> None:
    most_size = gl.limits(ctx)["max_texture_size"]
    most_layers = int(ctx.info.get("GL_MAX_ARRAY_TEXTURE_LAYERS", 256))
    if max(grid.width, grid.height) > most_size or layers > most_layers:
        raise SlicemapError(
            f"the grid ({grid.width}x{grid.height}x{grid.depth}) needs {layers} texture layers of "
            f"{grid.width}x{grid.height}; this GL allows {most_layers} of at most {most_size}x{most_size}")
    viewport = gl.limits(ctx)["max_viewport"]
    if max(camera.width, camera.height) > min(most_size, viewport):
        raise SlicemapError(f"image {camera.width}x{camera.height} is larger than this GL's limit of "
                            f"{min(most_size, viewport)} pixels per side")


def _render_slicemap(ctx: Any, slicemap: Slicemap, camera: Camera, box: tuple[np.ndarray, np.ndarray],
                     color_by: str, rgb: tuple[float, float, float], ambient: float,
                     timings: Timings) -> ViewRender:
    grid = slicemap.grid
    lo, hi = box
    with timings.timed("prepare"):
        data, layers = gl.word_texture_data(slicemap.words)
        _check_limits(ctx, grid, layers, camera)
        clip_lo, clip_hi = _clip_box(grid, lo, hi)
        near, far = _depth_range(camera, grid, clip_lo, clip_hi)
        colors = DEPTH_COLORS if color_by == "depth" else (rgb, rgb)
    with timings.timed("compile"):
        program = ctx.program(
            vertex_shader=fullscreen.vertex_shader(),
            fragment_shader=gl.shader_source(Path(__file__).parent, "view.march.frag.glsl", {
                "EYE_LINEAR": int(grid.slice_mapping == "eye_linear"), "FITTED": int(grid.is_fitted)}),
        )
    resources: list[Any] = [program]
    w, h = camera.width, camera.height
    try:
        with timings.timed("upload"):
            bits = ctx.texture_array((grid.width, grid.height, layers), 4, data, dtype="u4")
            # Integer textures are incomplete (read as 0) with a linear filter.
            bits.filter = (ctx.NEAREST, ctx.NEAREST)
            resources.append(bits)
            range_tex = gl.column_range_texture(ctx, grid.column_range)
            resources.append(range_tex)
            color = ctx.texture((w, h), 4, dtype="f1")
            hit = ctx.texture((w, h), 4, dtype="f4")
            voxel = ctx.texture((w, h), 4, dtype="i4")
            resources += [color, hit, voxel]
            fbo = ctx.framebuffer(color_attachments=[color, hit, voxel])
            resources.append(fbo)
            vao = ctx.vertex_array(program, [])
            resources.append(vao)
        _set_march_uniforms(program, grid, camera, lo, hi, clip_lo, clip_hi, (near, far), colors, ambient)
        with timings.timed("march"):
            fbo.use()
            ctx.viewport = (0, 0, w, h)
            ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
            bits.use(location=0)
            range_tex.use(location=1)
            vao.render(ctx.TRIANGLES, vertices=3)
            ctx.finish()
        with timings.timed("readback"):
            rgba = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)
            hits = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)
            cells = np.frombuffer(fbo.read(components=4, attachment=2, dtype="i4"), np.int32).reshape(h, w, 4)
    finally:
        gl.release(ctx, resources)
    with timings.timed("assemble"):
        # GL rows run bottom-up; images run top-down.
        hits, cells = hits[::-1], cells[::-1]
        covered = np.ascontiguousarray(hits[..., 0] >= 0)
        image = np.ascontiguousarray(rgba[::-1, :, :3])
        image[~covered] = _background_u8()
        depth = np.where(covered, hits[..., 0], np.inf).astype(np.float32)
        normal = np.where(covered[..., None], hits[..., 1:], np.nan).astype(np.float32)
        voxel_ijk = np.where(covered[..., None], cells[..., :3], -1).astype(np.int32)
        face = np.where(covered, cells[..., 3], -1).astype(np.int8)
        if color_by == "voxel":
            _paint_voxels(image, slicemap, covered, voxel_ijk)
    return ViewRender(image, covered, depth, normal, voxel_ijk, face, camera, timings)


def _paint_voxels(image: np.ndarray, slicemap: Slicemap, covered: np.ndarray, voxel_ijk: np.ndarray) -> None:
    """Scale each covered pixel of a white render by its voxel's colour: the march's output is
    (linear shade)^(1/2.2), so this is (linear colour x shade)^(1/2.2), as a 'fixed' render of
    that colour would be."""
    from ...slicemap import record_index, srgb_to_linear

    records = record_index(slicemap.words, voxel_ijk[covered])
    base = srgb_to_linear(slicemap.attributes.color[records, :3] / 255.0) ** (1 / 2.2)
    image[covered] = np.clip(np.round(image[covered] * base), 0, 255).astype(np.uint8)


def _set_march_uniforms(program: Any, grid: Grid, camera: Camera, lo: np.ndarray, hi: np.ndarray,
                        clip_lo: np.ndarray, clip_hi: np.ndarray, depth_range: tuple[float, float],
                        colors: Any, ambient: float) -> None:
    """The march's uniforms: the grid and the occupied box, the camera's rays, the shading."""
    world_to_grid = grid.world_to_grid
    h0 = world_to_grid @ np.append(camera.eye, 1.0)
    right, up, forward = camera_frame(camera)
    tan = math.tan(math.radians(camera.fov) / 2)
    w, h = camera.width, camera.height
    near, far = depth_range
    values: dict[str, Any] = {
        "u_bits": 0, "u_range": 1,
        "u_dims": (grid.width, grid.height, grid.depth),
        "u_lo": tuple(int(x) for x in lo), "u_hi": tuple(int(x) for x in hi),
        "u_clip_lo": tuple(float(x) for x in clip_lo), "u_clip_hi": tuple(float(x) for x in clip_hi),
        "u_h0": tuple(float(x) for x in h0),
        "u_ratio": float(grid.eye_linear_ratio),
        "u_size": (float(w), float(h)),
        "u_right": tuple(right), "u_up": tuple(up), "u_forward": tuple(forward),
        "u_half_extent": (tan * w / h, tan),
        "u_to_light": tuple(_to_light(camera)),
        "u_ambient": float(ambient),
        "u_color_near": tuple(colors[0]), "u_color_far": tuple(colors[1]),
        "u_depth_range": (near, far),
        "u_background": BACKGROUND,
    }
    for index in range(4):
        values[f"u_row{index}"] = tuple(float(x) for x in world_to_grid[index])
    for name, value in values.items():
        if name in program:  # the compiler drops what a variant does not use
            program[name].value = value


# -- scene render ------------------------------------------------------------------------------


def render_scene(
    scene: Scene,
    camera: Camera,
    ambient: float = AMBIENT,
    ctx: Any = None,
    timings: Timings | None = None,
) -> ViewRender:
    """Rasterize ``scene`` from ``camera`` on GL: flat-shaded by face normal (turned towards the
    camera) under the light of ``render_slicemap``, in each object's base colour (RGB of
    ``SceneObject.base_color``; opacity is ignored: every face is drawn opaque)."""
    if not 0.0 <= ambient <= 1.0:
        raise SlicemapError(f"ambient must be in 0..1, got {ambient}")
    if scene.triangle_count == 0:
        raise SlicemapError(f"{scene.source or 'scene'}: no triangles to render")
    timings = timings if timings is not None else Timings()
    if ctx is None:
        with gl.context() as own:
            return _render_scene(own, scene, camera, ambient, timings)
    return _render_scene(ctx, scene, camera, ambient, timings)


def _render_scene(ctx: Any, scene: Scene, camera: Camera, ambient: float, timings: Timings) -> ViewRender:
    w, h = camera.width, camera.height
    with timings.timed("prepare"):
        viewport = gl.limits(ctx)["max_viewport"]
        if max(w, h) > viewport:
            raise SlicemapError(f"image {w}x{h} is larger than this GL's limit of {viewport} pixels per side")
        attributes, origin = scene_pass.corner_attributes(scene)
        near, far = camera.depth_range(scene.used_vertices())
        clip = camera.projection_matrix(near, far) @ camera.view_matrix(origin)
    with timings.timed("compile"):
        program = ctx.program(vertex_shader=scene_pass.vertex_shader(),
                              fragment_shader=gl.shader_source(Path(__file__).parent, "view.scene.frag.glsl"))
    resources: list[Any] = [program]
    try:
        with timings.timed("upload"):
            vbo = ctx.buffer(attributes)
            resources.append(vbo)
            vao = ctx.vertex_array(program, [(vbo, *scene_pass.ATTRIBUTES)])
            resources.append(vao)
            color = ctx.texture((w, h), 4, dtype="f1")
            hit = ctx.texture((w, h), 4, dtype="f4")
            depth = ctx.depth_renderbuffer((w, h))
            resources += [color, hit, depth]
            fbo = ctx.framebuffer(color_attachments=[color, hit], depth_attachment=depth)
            resources.append(fbo)
        program["u_clip"].write(np.ascontiguousarray(clip.T, dtype=np.float32).tobytes())
        for name, value in (("u_eye", tuple(float(x) for x in camera.eye - origin)),
                            ("u_to_light", tuple(float(x) for x in _to_light(camera))),
                            ("u_ambient", float(ambient))):
            if name in program:
                program[name].value = value
        with timings.timed("render"):
            fbo.use()
            ctx.viewport = (0, 0, w, h)
            ctx.disable(ctx.CULL_FACE | ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)
            # colour alpha 0 marks the background
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            vao.render(ctx.TRIANGLES)
            ctx.finish()
            ctx.disable(ctx.DEPTH_TEST)
        with timings.timed("readback"):
            rgba = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)
            hits = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)
    finally:
        gl.release(ctx, resources)
    with timings.timed("assemble"):
        hits = hits[::-1]
        covered = np.ascontiguousarray(rgba[::-1, :, 3] > 127)
        image = np.ascontiguousarray(rgba[::-1, :, :3])
        image[~covered] = _background_u8()
        # The fragment shader's distance is to the eye along the ray, as in slicemap renders.
        depth = np.where(covered, hits[..., 0], np.inf).astype(np.float32)
        normal = np.where(covered[..., None], hits[..., 1:], np.nan).astype(np.float32)
    return ViewRender(image, covered, depth, normal, None, None, camera, timings)
