"""Pictures of slicemaps and scenes: a shaded render of the set voxels, a montage of slices.

``render_slicemap`` marches every camera ray through the voxels on GL, in one fullscreen pass
(``view.march.frag.glsl``). The ray p(t) = eye + t d goes to homogeneous grid coordinates,
H(t) = world_to_grid (eye, 1) + t world_to_grid (d, 0), a straight line also for a perspective
grid (a projective map keeps lines straight). It is clipped to the box of the set voxels, then
walks the grid's columns (u, v) with a 2D DDA (Amanatides & Woo), every boundary crossing solved
exactly in t. In each column the ray spans a range of slices; the first set bit of that range
in ray order (findLSB/findMSB over the column's words, fetched with texelFetch from an RGBA32UI
array texture, 4 words per texel) is the voxel it hits, or it goes on to the next column. Since
the slice coordinate is monotonic along the ray, a ray reads about (columns crossed + D / 32)
words, not one per voxel.

Every grid kind is drawn as it is stored: affine grids; perspective grids (their frustum voxels,
with eye-linear or projective slices); fitted grids (each column's own depth range from a float
texture of ``Grid.column_range``: the slice range of a column segment is taken in that
column's slices).

The hit face is shaded flat, Lambert plus ambient, under a light fixed to the camera (above
left, behind the viewer: ``LIGHT_IN_CAMERA``); the colour is a ramp by distance from the camera
over the set voxels' box (``color_by='depth'``) or one colour (``'fixed'``). The background is
plain (``BACKGROUND``).

``render_scene`` rasterizes a scene's triangles from the same camera, flat-shaded by face
normal under the same light, in each object's base colour. ``montage`` lays slices out as a
black-on-white grid of tiles, with numpy and Pillow only (no GL).

Cameras are ``slicemap_cli.effects.shadow.Camera``: pixel (x, y) of a W x H image (row 0 at
the top) looks along ``normalize(f + sx tan(fov/2) (W/H) r + sy tan(fov/2) u)``, with
``sx = 2 (x + 0.5) / W - 1``, ``sy = 1 - 2 (y + 0.5) / H`` and (r, u, f) the camera's right, up
and forward axes (``camera_frame``); ``default_camera`` frames a grid's world box.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .. import gl
from ..errors import SlicemapError
from ..grid import WORD_BITS, Grid
from ..scene import Scene
from ..slicemap import Slicemap
from ..voxelize import Timings
from .camera import DEFAULT_VIEW_DIRECTION, Camera
from . import scene_pass
from .shadow import write_png

__all__ = [
    "BACKGROUND", "COLOR_MODES", "Camera", "Montage", "ViewRender", "camera_frame", "default_camera",
    "montage", "occupied_box", "parse_slices", "pixel_directions", "render_scene", "render_slicemap",
    "write_png",
]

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

COLOR_MODES = ("depth", "fixed")

#: Montage layout, pixels and 8-bit colours (see ``montage``).
MONTAGE_MARGIN = 8
MONTAGE_GAP = 6
MONTAGE_LABEL = 14
MONTAGE_MIN_BLOCK = 32
MONTAGE_PAGE = (208, 208, 208)
MONTAGE_BORDER = (64, 64, 64)
MONTAGE_SET = (0, 0, 0)
MONTAGE_CLEAR = (255, 255, 255)
MONTAGE_TEXT = (32, 32, 32)

#: Default longest tile side of a montage, pixels, and the most tiles a default montage shows.
MONTAGE_TILE = 128
MONTAGE_DEFAULT_TILES = 64
#: Most tiles any montage may have (a picture of ~1024 tiles of 128 px is ~200 megapixels).
MONTAGE_MAX_TILES = 1024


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
) -> Camera:
    """A camera that frames ``grid``'s world box (its eight corners; a fitted grid's base box).

    ``look_at`` defaults to the box's centre, ``eye`` to a point along ``direction`` (from the
    box towards the camera) far enough for the box's bounding sphere to fit; see
    ``Camera.framing``.
    """
    return Camera.framing(grid.corners_world(), width=width, height=height, fov=fov, direction=direction,
                          up=up, eye=eye, look_at=look_at)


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
    color_by : {'depth', 'fixed'}
        A colour ramp (``DEPTH_COLORS``) by the hit's distance from the eye over the set voxels'
        box, or one colour for every voxel.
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
        world_to_grid = grid.world_to_grid
        h0 = world_to_grid @ np.append(camera.eye, 1.0)
        right, up, forward = camera_frame(camera)
        tan = math.tan(math.radians(camera.fov) / 2)
        near, far = _depth_range(camera, grid, clip_lo, clip_hi)
        colors = DEPTH_COLORS if color_by == "depth" else (rgb, rgb)
    with timings.timed("compile"):
        program = ctx.program(
            vertex_shader=gl.shader_source(__file__, "fullscreen.vert.glsl"),
            fragment_shader=gl.shader_source(__file__, "view.march.frag.glsl", {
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
    return ViewRender(image, covered, depth, normal, voxel_ijk, face, camera, timings)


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
                              fragment_shader=gl.shader_source(__file__, "view.scene.frag.glsl"))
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


# -- montage -----------------------------------------------------------------------------------


_RANGE = re.compile(r"^(\d*)\.\.(\d*)(?::(\d+))?$")


def parse_slices(spec: str, depth: int | None = None) -> list[int]:
    """Slice indices from a spec: comma-separated ``K``, ``A..B`` (inclusive), ``A..B:STEP``;
    ``A..`` runs to the last slice, ``..B`` from 0. Order kept, repeats dropped.

    With ``depth`` None only the syntax is checked (open ranges give no indices).

    Raises
    ------
    SlicemapError
        Bad syntax, a step of 0, a descending range, or (with ``depth``) a slice outside
        0..depth-1.
    """
    out: list[int] = []
    items = [item.strip() for item in str(spec).split(",")]
    if not any(items):
        raise SlicemapError(f"no slices in {spec!r} (give e.g. 0,5,9 or 0..63 or 0..255:8)")
    for item in items:
        if item.isdigit():
            first, last, step = int(item), int(item), 1
        else:
            match = _RANGE.match(item)
            if match is None:
                raise SlicemapError(f"cannot read slices {item!r} (give K, A..B or A..B:STEP, comma-separated)")
            step = int(match.group(3) or 1)
            if step < 1:
                raise SlicemapError(f"slice step must be at least 1 in {item!r}")
            first = int(match.group(1) or 0)
            if match.group(2):
                last = int(match.group(2))
            elif depth is not None:
                last = depth - 1
            else:
                continue
            if last < first:
                raise SlicemapError(f"slice range {item!r} runs backwards")
        if depth is not None:
            for k in (first, last):
                if k >= depth:
                    raise SlicemapError(f"slice {k} is out of range: the slicemap has {depth} slices (0..{depth - 1})")
        out.extend(range(first, last + 1, step))
    return list(dict.fromkeys(out))


def default_slices(slicemap: Slicemap, most: int = MONTAGE_DEFAULT_TILES) -> list[int]:
    """The slices from the first to the last that holds a set voxel (every slice when none
    does), evenly thinned to at most ``most``."""
    box = occupied_box(slicemap)
    first, stop = (0, slicemap.grid.depth) if box is None else (int(box[0][2]), int(box[1][2]))
    step = max(1, -(-(stop - first) // most))
    return list(range(first, stop, step))


@dataclass
class Montage:
    """A grid of slice tiles, and where they are.

    Each tile is one block: a label strip of ``MONTAGE_LABEL`` rows with the slice index, then
    the slice framed by a 1-pixel border (``MONTAGE_BORDER``). Set voxels are black, clear ones
    white; u runs to the right and v up (row H - 1 of the slice at the top). Blocks are laid
    out row by row, ``columns`` to a row, ``MONTAGE_GAP`` apart, ``MONTAGE_MARGIN`` from the
    edge, on ``MONTAGE_PAGE``.

    Attributes
    ----------
    image : (H, W, 3) uint8
    slices : list of int
        The slice of each tile, in layout order.
    columns : int
        Tiles per row.
    scale : int
        Pixels per voxel (>= 1) when tiles are enlarged; 1 when reduced.
    reduce : int
        Voxels per pixel side (>= 1) when tiles are reduced: a pixel is black when any voxel of
        its ``reduce`` x ``reduce`` block is set; 1 when enlarged.
    origins : (N, 2) int64
        (x, y) of each tile's top-left slice pixel (inside the border).
    tile : (int, int)
        Slice pixels of a tile, (width, height).
    """

    image: np.ndarray
    slices: list[int]
    columns: int
    scale: int
    reduce: int
    origins: np.ndarray
    tile: tuple[int, int]


def _slice_image(words: np.ndarray, k: int) -> np.ndarray:
    """(H, W) bool: slice k of words (D/32, H, W)."""
    return ((words[k // WORD_BITS] >> np.uint32(k % WORD_BITS)) & np.uint32(1)).astype(bool)


def montage(
    slicemap: Slicemap,
    slices: Sequence[int] | None = None,
    tile_size: int = MONTAGE_TILE,
    columns: int | None = None,
) -> Montage:
    """Lay ``slices`` (default ``default_slices``) out as a picture; numpy and Pillow, no GL.

    Tiles are the stored slices (of a perspective or fitted grid: surfaces in the world, not
    planes). A slice whose longer side is under ``tile_size`` is enlarged by a whole factor up to
    it; a larger one is reduced by the smallest whole factor that fits, keeping every set voxel
    visible (see ``Montage.reduce``). ``columns`` defaults to a near 4:3 picture.
    """
    from PIL import Image, ImageDraw, ImageFont

    grid = slicemap.grid
    chosen = default_slices(slicemap) if slices is None else [int(k) for k in slices]
    if not chosen:
        raise SlicemapError("no slices to show")
    if len(chosen) > MONTAGE_MAX_TILES:
        raise SlicemapError(f"{len(chosen)} slices is more than a montage shows ({MONTAGE_MAX_TILES}); "
                            "take every n-th with A..B:STEP")
    bad = [k for k in chosen if not 0 <= k < grid.depth]
    if bad:
        raise SlicemapError(f"slice {bad[0]} is out of range: the slicemap has {grid.depth} slices (0..{grid.depth - 1})")
    if int(tile_size) < 1:
        raise SlicemapError(f"tile size must be a positive number of pixels, got {tile_size}")
    longest = max(grid.width, grid.height)
    if longest <= tile_size:
        scale, reduce = max(1, int(tile_size) // longest), 1
    else:
        scale, reduce = 1, -(-longest // int(tile_size))
    tw = -(-grid.width // reduce) * scale
    th = -(-grid.height // reduce) * scale
    block_w, block_h = max(tw + 2, MONTAGE_MIN_BLOCK), MONTAGE_LABEL + th + 2
    n = len(chosen)
    if columns is None:
        columns = int(math.ceil(math.sqrt(n * 4 / 3 * block_h / block_w)))
    columns = int(min(max(columns, 1), n))
    rows = -(-n // columns)
    width = 2 * MONTAGE_MARGIN + columns * block_w + (columns - 1) * MONTAGE_GAP
    height = 2 * MONTAGE_MARGIN + rows * block_h + (rows - 1) * MONTAGE_GAP
    page = np.empty((height, width, 3), dtype=np.uint8)
    page[:] = MONTAGE_PAGE
    origins = np.zeros((n, 2), dtype=np.int64)
    labels = []
    for index, k in enumerate(chosen):
        x = MONTAGE_MARGIN + (index % columns) * (block_w + MONTAGE_GAP)
        y = MONTAGE_MARGIN + (index // columns) * (block_h + MONTAGE_GAP)
        page[y:y + block_h, x:x + block_w] = MONTAGE_CLEAR
        page[y + MONTAGE_LABEL:y + block_h, x:x + tw + 2] = MONTAGE_BORDER
        bits = _slice_image(slicemap.words, k)[::-1]  # v up: the last row at the top
        if reduce > 1:
            pad_h, pad_w = (-bits.shape[0]) % reduce, (-bits.shape[1]) % reduce
            # Pad at the top (row 0 after the flip is v = H - 1) so that blocks align with v = 0.
            bits = np.pad(bits, ((pad_h, 0), (0, pad_w)))
            bits = bits.reshape(bits.shape[0] // reduce, reduce, bits.shape[1] // reduce, reduce).any(axis=(1, 3))
        elif scale > 1:
            bits = np.repeat(np.repeat(bits, scale, axis=0), scale, axis=1)
        ox, oy = x + 1, y + MONTAGE_LABEL + 1
        page[oy:oy + th, ox:ox + tw] = np.where(bits[..., None], MONTAGE_SET, MONTAGE_CLEAR).astype(np.uint8)
        origins[index] = (ox, oy)
        labels.append((x + 2, y + 1, str(k)))
    picture = Image.fromarray(page, mode="RGB")
    draw = ImageDraw.Draw(picture)
    font = ImageFont.load_default()
    for x, y, text in labels:
        draw.text((x, y), text, fill=MONTAGE_TEXT, font=font)
    return Montage(np.asarray(picture), chosen, columns, scale, reduce, origins, (tw, th))
