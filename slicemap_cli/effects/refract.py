"""Refraction through a closed object, and thickness maps, from a solid slicemap on GL.

The paper's "local refinement": exact geometry where it is known, the voxels for the rest.

1. **Surfaces (exact).** The object's triangles are rasterized from the camera and depth-peeled
   into ``layers`` layers: per pixel, the distance and interpolated vertex normal of the nearest
   surface, of the next one beyond it, and so on. Layer 0 is the entry point and normal.
2. **Refraction in.** Snell's law with ``ior``; Schlick's Fresnel term sends part of the light
   to the reflected direction (``fresnel=True``).
3. **March (voxels).** The refracted ray walks the solid slicemap voxel by voxel (Amanatides &
   Woo), the bits fetched from an RGBA32UI array texture (4 words = 128 slices per texel). It
   leaves the object at the first clear voxel after a set one; the exit is then refined to the
   1/2 level of a smoothed density within one voxel length (bisection). This voxel exit is the
   one reported in ``RefractResult.exit_points``.
4. **Exit normal.** Where the exit can be matched to the exact surface (a peeled layer seen
   through the exit's pixel, within a few voxels of it and of its tangent plane), the exit moves
   to the ray's crossing of that tangent plane and takes the layer's exact normal. Elsewhere
   (``layers=0``, or surfaces not in the layers) the normal is ``-grad rho`` of the density
   ``rho = sum occ(c) K(|p - c|)`` over voxel centres, ``K(r) = (1 - r^2/R^2)^2`` with R =
   ``kernel_radius`` voxels (3: the bits of a 6 x 6 x 6 neighbourhood).
5. **Refraction out**, or total internal reflection: the reflected ray marches on inside, up to
   ``max_exits`` exits; after the last one the ray leaves as it is.
6. **Background.** A backdrop plane facing the camera behind the object (``Backdrop``): a
   checkerboard, or an image stretched over what the camera sees of the plane.
7. **Absorption.** Beer-Lambert ``exp(-sigma * L)``, L the path length inside (all segments).

If the refracted ray finds no set voxel within ``SKIP_CELLS`` cells of the entry (a part thinner
than the voxels), it leaves with the view direction, as through a sheet of parallel faces.

The thickness map is the inside length of each view ray through the set voxels (exact over the
voxel boxes, from the same traversal).

The camera is ``effects.camera.Camera`` (``default_camera`` frames an object's box). Pixel (x, y)
of a W x H image looks along ``normalize(forward + sx tan(fov/2) aspect right + sy tan(fov/2) up)``
with ``sx = 2 (x + 0.5) / W - 1`` and ``sy = 1 - 2 (y + 0.5) / H``, (right, up, forward) =
``Camera.frame()``: GL renders row 0 at the bottom (``Camera.pixel_rays``), and the read-back
flips it.

GL through ``slicemap_cli.gl``; no click. Images are (H, W, ...) with row 0 at the top.
"""
from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .. import gl
from ..errors import GridError, SlicemapError
from ..scene import Scene
from ..slicemap import Slicemap
from ..voxelize import Timings
from .camera import Camera
from .volume import require_solid

log = logging.getLogger(__name__)

#: Clear cells the march may cross after the entry before it must be inside the solid: the
#: exact surface and the voxel-centre boundary differ by up to about one voxel diagonal.
SKIP_CELLS = 3

#: Radius (voxels) of the density kernel whose 1/2 level refines exit points; small, since the
#: bisection evaluates it eight times per exit.
DENSITY_RADIUS = 2.0

#: Default radius (voxels) of the kernel whose gradient gives exit normals. Against the exact
#: normals of the sample creature at 192^3: median error 7 degrees at R = 2, 2.6 at R = 3,
#: 1.3 at R = 4; the cost grows as R^3.
DEFAULT_KERNEL_RADIUS = 3.0

#: Depth-peeled layers of the exact surface searched for exits (at most ``MAX_LAYERS``).
DEFAULT_LAYERS = 6
MAX_LAYERS = 8

#: An exit is matched to a layer's surface point s (seen through the exit's pixel) when the
#: march exit q lies within this many voxels of s, within ``MATCH_PLANE_VOXELS`` of the tangent
#: plane at s, and the ray's crossing of that plane also lies within this radius of q.
MATCH_RADIUS_VOXELS = 3.0
MATCH_PLANE_VOXELS = 1.5


# -- camera -------------------------------------------------------------------------------------

#: Default view: a little narrower than the other renderers' and from lower in front, framing
#: the object's box itself (``Camera.framing_box``) rather than its bounding sphere.
DEFAULT_FOV = 35.0
DEFAULT_VIEW_DIRECTION = (0.35, 0.3, 1.0)
#: How much wider than the object's box the default view is.
FRAMING_MARGIN = 1.1


def default_camera(
    bounds: np.ndarray,
    width: int = 800,
    height: int = 600,
    fov: float = DEFAULT_FOV,
    direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
    up: Sequence[float] = (0.0, 1.0, 0.0),
    margin: float = FRAMING_MARGIN,
) -> Camera:
    """A camera looking at the centre of ``bounds`` (2, 3) from ``direction`` (from the object
    towards the eye), just far enough that the box's corners fit with ``margin`` to spare."""
    return Camera.framing_box(bounds, width, height, fov=fov, direction=direction, up=up, margin=margin)


# -- backdrop -------------------------------------------------------------------------------------


@dataclass
class Backdrop:
    """The plane behind the object, facing the camera.

    A ray (o, d) with ``dot(d, forward) > 0`` meets the plane through ``center`` with normal
    ``forward`` at h; ``(s, t) = (dot(h - center, right), dot(h - center, up)) / half_height``.
    The camera's own view of the plane spans s in [-aspect, aspect], t in [-1, 1]. Checker:
    square ``floor(s * checks / 2) + floor(t * checks / 2)`` even -> ``light``, odd -> ``dark``.
    Image (H, W, 3) float in [0, 1], row 0 at the top: sampled bilinearly (clamped at the edges)
    at u = (s / aspect + 1) / 2 from the left, v = (t + 1) / 2 from the bottom. Rays that never
    reach the plane get ``sky``.
    """

    center: np.ndarray
    half_height: float
    checks: float = 8.0
    light: tuple[float, float, float] = (0.92, 0.90, 0.84)
    dark: tuple[float, float, float] = (0.16, 0.30, 0.42)
    sky: tuple[float, float, float] = (0.5, 0.5, 0.5)
    image: np.ndarray | None = None

    @classmethod
    def behind(cls, camera: Camera, bounds: np.ndarray, distance: float = 1.5, **kwargs: Any) -> "Backdrop":
        """The plane ``distance`` bounding-sphere radii behind the centre of ``bounds`` (2, 3)
        along the view axis, sized so the camera's view of it is exactly covered."""
        box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        centre = box.mean(axis=0)
        radius = float(np.linalg.norm(box[1] - box[0])) / 2
        _, _, forward = camera.frame()
        along = float(np.dot(centre - np.asarray(camera.eye), forward)) + distance * radius
        center = np.asarray(camera.eye) + along * forward
        return cls(center=center, half_height=along * camera.tan_half_fov, **kwargs)


def load_background(path: str | Path) -> np.ndarray:
    """An image file -> (H, W, 3) float32 in [0, 1], row 0 at the top (Pillow)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            rgb = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    except FileNotFoundError:
        raise SlicemapError(f"{path}: background image not found") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise SlicemapError(f"{path}: cannot read the background image ({exc})") from None
    return rgb


# -- results -------------------------------------------------------------------------------------


@dataclass
class RefractResult:
    """What a render produced, (H, W, ...) arrays with row 0 at the top.

    Attributes
    ----------
    image : (H, W, 3) float32
        Linear colour in [0, 1] (object and background).
    mask : (H, W) bool
        Pixels whose view ray hits the object's triangles.
    thickness : (H, W) float32 or None
        Inside length of the view ray through the set voxels, world units.
    exit_points : (H, W, 3) float32
        World point where the refracted ray first leaves the voxels (the entry where it found
        none); NaN off the object.
    path_length : (H, W) float32
        Length inside, over all internal segments; NaN off the object.
    exits : (H, W) int32
        Exits taken (1 + internal reflections); 0 off the object.
    thin : (H, W) bool
        The march found no solid after the entry (part thinner than the voxels).
    matched : (H, W) float32
        Fraction of the pixel's exits matched to the exact surface layers; NaN off the object.
    timings : Timings
        Seconds per stage: upload, gbuffer, march, readback.
    """

    image: np.ndarray
    mask: np.ndarray
    thickness: np.ndarray | None
    exit_points: np.ndarray
    path_length: np.ndarray
    exits: np.ndarray
    thin: np.ndarray
    matched: np.ndarray
    timings: Timings = field(default_factory=Timings)

    def to_uint8(self) -> np.ndarray:
        """(H, W, 3) uint8 of ``image``, clipped and rounded."""
        return np.round(np.clip(self.image, 0.0, 1.0) * 255.0).astype(np.uint8)


# -- geometry helpers ------------------------------------------------------------------------------


def vertex_normals(scene: Scene) -> np.ndarray:
    """(V, 3) float64 unit vertex normals: trimesh's angle-weighted face-normal average."""
    import trimesh

    mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    return normals


def _check_grid(slicemap: Slicemap) -> None:
    require_solid(slicemap)
    if not slicemap.grid.is_affine:
        raise GridError("refraction marches orthographic (affine) grids only; this one is projective")


#: Texture unit of the range texture: after the voxels (0), the background (1) and the layers.
RANGE_UNIT = 2 + MAX_LAYERS


# -- the renderer ---------------------------------------------------------------------------------


class RefractRenderer:
    """Programs and textures on one GL context; build once, render several views."""

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self._programs: dict[Any, Any] = {}

    def _program(self, vert: str, frag: str, defines: dict[str, Any]) -> Any:
        key = (vert, frag, tuple(sorted(defines.items())))
        if key not in self._programs:
            self._programs[key] = self.ctx.program(
                vertex_shader=gl.shader_source(__file__, vert),
                fragment_shader=gl.shader_source(__file__, frag, defines),
            )
        return self._programs[key]

    def release(self) -> None:
        for program in self._programs.values():
            program.release()
        self._programs.clear()

    def render(
        self,
        slicemap: Slicemap,
        camera: Camera,
        scene: Scene | None = None,
        ior: float = 1.5,
        absorb: Sequence[float] = (0.0, 0.0, 0.0),
        backdrop: Backdrop | None = None,
        thickness: bool = False,
        fresnel: bool = True,
        kernel_radius: float = DEFAULT_KERNEL_RADIUS,
        refine_steps: int = 6,
        max_exits: int = 4,
        layers: int = DEFAULT_LAYERS,
        timings: Timings | None = None,
    ) -> RefractResult:
        """Render; see ``render_refraction``. ``scene=None`` renders the thickness map only."""
        _check_grid(slicemap)
        if not ior >= 1.0:
            raise SlicemapError(f"index of refraction must be >= 1, got {ior}")
        sigma = np.asarray(absorb, dtype=np.float64).reshape(-1)
        if sigma.shape != (3,) or np.any(sigma < 0) or not np.all(np.isfinite(sigma)):
            raise SlicemapError(f"absorption needs three non-negative numbers (R G B), got {list(absorb)}")
        if not kernel_radius >= 1.0:
            raise SlicemapError(f"kernel radius must be at least 1 voxel, got {kernel_radius}")
        if not 0 <= layers <= MAX_LAYERS:
            raise SlicemapError(f"surface layers must be 0..{MAX_LAYERS}, got {layers}")
        if max_exits < 1:
            raise SlicemapError(f"max_exits must be at least 1, got {max_exits}")
        timings = timings if timings is not None else Timings()
        ctx, grid = self.ctx, slicemap.grid
        w, h = camera.width, camera.height
        refract = scene is not None and scene.triangle_count > 0
        if backdrop is None:
            bounds = scene.bounds() if refract else grid.world_bounds()
            backdrop = Backdrop.behind(camera, bounds)
        max_tex = gl.limits(ctx)["max_texture_size"]
        if max(w, h, grid.width, grid.height) > max_tex:
            raise SlicemapError(f"image or grid larger than the GL texture limit of {max_tex} pixels")
        peeled = max(1, layers)  # layer 0 is the entry itself
        resources: list[Any] = []
        gl.bind_default_framebuffer(ctx)
        try:
            with timings.timed("upload"):
                data, n_layers = gl.word_texture_data(slicemap.words)
                bits = ctx.texture_array((grid.width, grid.height, n_layers), 4, data.tobytes(), dtype="u4")
                resources.append(bits)
                bits.filter = (ctx.NEAREST, ctx.NEAREST)
                bits.repeat_x = bits.repeat_y = False
                # empty columns (0, -1): 'far > near' fails without relying on NaN handling
                range_tex = gl.column_range_texture(ctx, grid.column_range, empty=(0.0, -1.0))
                resources.append(range_tex)
                image = backdrop.image
                bg_size = (1, 1) if image is None else (image.shape[1], image.shape[0])
                bg_data = (np.zeros((1, 1, 3), np.float32) if image is None
                           else np.ascontiguousarray(image[::-1], dtype=np.float32))
                bg_tex = ctx.texture(bg_size, 3, bg_data.tobytes(), dtype="f4")
                resources.append(bg_tex)
                bg_tex.filter = (ctx.LINEAR, ctx.LINEAR)
                bg_tex.repeat_x = bg_tex.repeat_y = False
                surfaces = [ctx.texture((w, h), 4, dtype="f4") for _ in range(peeled)]
                resources.extend(surfaces)
                for tex in surfaces:
                    tex.filter = (ctx.NEAREST, ctx.NEAREST)
                if refract:
                    assert scene is not None
                    corners = scene.faces.reshape(-1)
                    interleaved = np.hstack([scene.vertices[corners], vertex_normals(scene)[corners]])
                    vbo = ctx.buffer(np.ascontiguousarray(interleaved, dtype=np.float32).tobytes())
                    resources.append(vbo)

            with timings.timed("gbuffer"):
                depth = ctx.depth_renderbuffer((w, h))
                resources.append(depth)
                targets = []
                for tex in surfaces:
                    targets.append(ctx.framebuffer(color_attachments=[tex], depth_attachment=depth))
                    resources.append(targets[-1])
                for fbo in targets:  # empty layers where nothing is drawn (thickness only)
                    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                if refract:
                    assert scene is not None
                    scene_bounds = scene.bounds()
                    near, far = _near_far(camera, scene_bounds)
                    program = self._program("refract.gbuffer.vert.glsl", "refract.gbuffer.frag.glsl", {})
                    program["u_view_projection"].write(
                        camera.view_projection(near, far).T.astype(np.float32).tobytes())
                    program["u_eye"].value = tuple(camera.eye)
                    # surfaces closer than this along a pixel ray are one (float32 distances)
                    program["u_epsilon"].value = 1e-5 * float(np.linalg.norm(scene_bounds[1] - scene_bounds[0]) + far)
                    program["u_previous"].value = 0
                    vao = ctx.vertex_array(program, [(vbo, "3f 3f", "in_position", "in_normal")])
                    resources.append(vao)
                    ctx.disable(ctx.CULL_FACE | ctx.BLEND)
                    ctx.enable(ctx.DEPTH_TEST)
                    ctx.depth_func = "<"
                    for n, fbo in enumerate(targets):
                        fbo.use()
                        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # the depth buffer is shared
                        ctx.viewport = (0, 0, w, h)
                        program["u_peel"].value = int(n > 0)
                        if n > 0:
                            surfaces[n - 1].use(0)
                        vao.render(ctx.TRIANGLES)
                    ctx.disable(ctx.DEPTH_TEST)
                    gl.bind_default_framebuffer(ctx)
                ctx.finish()

            with timings.timed("march"):
                defines = {
                    "REFRACT": int(refract), "THICKNESS": int(thickness),
                    "BACKGROUND_IMAGE": int(image is not None), "MAX_EXITS": int(max_exits),
                    "KERNEL_RADIUS": f"{float(kernel_radius):.6f}", "REFINE_STEPS": int(refine_steps),
                    "DENSITY_RADIUS": f"{DENSITY_RADIUS:.6f}", "SKIP_CELLS": SKIP_CELLS,
                    "N_LAYERS": peeled, "MATCH_EXITS": int(layers > 0),
                    "FITTED": int(grid.is_fitted),
                }
                program = self._program("fullscreen.vert.glsl", "refract.march.frag.glsl", defines)
                self._set_uniforms(program, slicemap, camera, backdrop, ior, sigma, fresnel)
                outputs = [ctx.texture((w, h), 4, dtype="f4") for _ in range(3)]
                resources.extend(outputs)
                fbo2 = ctx.framebuffer(color_attachments=outputs)
                resources.append(fbo2)
                bits.use(0)
                bg_tex.use(1)
                range_tex.use(RANGE_UNIT)
                if "u_range" in program:
                    program["u_range"].value = RANGE_UNIT
                for n, tex in enumerate(surfaces):
                    tex.use(2 + n)
                    if f"u_layer{n}" in program:
                        program[f"u_layer{n}"].value = 2 + n
                quad = ctx.vertex_array(program, [])
                resources.append(quad)
                fbo2.use()
                ctx.viewport = (0, 0, w, h)
                ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
                quad.render(ctx.TRIANGLES, vertices=3)
                ctx.finish()

            with timings.timed("readback"):
                planes = []
                for t in range(3):
                    raw = fbo2.read(viewport=(0, 0, w, h), components=4, attachment=t, dtype="f4")
                    # GL's row 0 is the bottom (Camera.pixel_rays); the images' is the top
                    planes.append(np.frombuffer(raw, dtype=np.float32).reshape(h, w, 4)[::-1])
        finally:
            gl.bind_default_framebuffer(ctx)
            for resource in reversed(resources):
                resource.release()
        colour, exit_info, extra = planes
        mask = colour[..., 3] > 0.5
        exit_points = np.where(mask[..., None], exit_info[..., :3], np.nan).astype(np.float32)
        path = np.where(mask, exit_info[..., 3], np.nan).astype(np.float32)
        return RefractResult(
            image=np.ascontiguousarray(colour[..., :3]),
            mask=mask,
            thickness=np.ascontiguousarray(extra[..., 0]) if thickness else None,
            exit_points=exit_points,
            path_length=path,
            exits=np.where(mask, extra[..., 1], 0).astype(np.int32),
            thin=mask & (extra[..., 2] > 0.5),
            matched=np.where(mask, extra[..., 3], np.nan).astype(np.float32),
            timings=timings,
        )

    def _set_uniforms(self, program: Any, slicemap: Slicemap, camera: Camera, backdrop: Backdrop,
                      ior: float, sigma: np.ndarray, fresnel: bool) -> None:
        grid = slicemap.grid
        world_to_grid = grid.world_to_grid
        right, up, forward = camera.frame()
        values: dict[str, Any] = {
            "u_dims": (grid.width, grid.height, grid.depth),
            "u_size": (float(camera.width), float(camera.height)),
            "u_eye": tuple(camera.eye),
            "u_right": tuple(right), "u_up": tuple(up), "u_forward": tuple(forward),
            "u_half_extent": (camera.tan_half_fov * camera.aspect, camera.tan_half_fov),
            "u_ior": float(ior),
            "u_sigma": tuple(float(s) for s in sigma),
            "u_fresnel": 1.0 if fresnel else 0.0,
            "u_backdrop_center": tuple(float(c) for c in backdrop.center),
            "u_backdrop_half": float(backdrop.half_height),
            "u_aspect": float(camera.aspect),
            "u_checks": float(backdrop.checks),
            "u_check_light": tuple(backdrop.light), "u_check_dark": tuple(backdrop.dark),
            "u_sky": tuple(backdrop.sky),
            "u_voxel": float(grid.voxel_size.max()),
            "u_match_plane": MATCH_PLANE_VOXELS,
            "u_match_radius": MATCH_RADIUS_VOXELS,
            "u_bits": 0, "u_background": 1,
        }
        matrices = {
            "u_world_to_grid": world_to_grid.T.astype(np.float32),  # GLSL is column-major
            "u_normal_to_world": world_to_grid[:3, :3].astype(np.float32),  # = transpose(M3), column-major
        }
        for name, value in values.items():
            if name in program:
                program[name].value = value
        for name, matrix in matrices.items():
            if name in program:
                program[name].write(np.ascontiguousarray(matrix).tobytes())


def _near_far(camera: Camera, bounds: np.ndarray) -> tuple[float, float]:
    """Depth range around the bounding sphere of ``bounds``, for the G-buffer's depth test."""
    box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    centre = box.mean(axis=0)
    radius = float(np.linalg.norm(box[1] - box[0])) / 2 or 1e-6
    _, _, forward = camera.frame()
    along = float(np.dot(centre - np.asarray(camera.eye), forward))
    far = along + 1.01 * radius
    near = max(along - 1.01 * radius, far * 1e-4)
    if far <= 0:
        raise SlicemapError("the object is behind the camera")
    return near, far


def render_refraction(
    scene: Scene,
    slicemap: Slicemap,
    camera: Camera,
    ior: float = 1.5,
    absorb: Sequence[float] = (0.0, 0.0, 0.0),
    backdrop: Backdrop | None = None,
    thickness: bool = False,
    fresnel: bool = True,
    kernel_radius: float = DEFAULT_KERNEL_RADIUS,
    refine_steps: int = 6,
    max_exits: int = 4,
    layers: int = DEFAULT_LAYERS,
    ctx: Any = None,
    timings: Timings | None = None,
) -> RefractResult:
    """Render ``scene`` as a refracting solid through its solid slicemap.

    Parameters
    ----------
    scene : Scene
        The closed object(s): their triangles give the exact entry points and normals.
    slicemap : Slicemap
        ``mode='solid'`` voxels of the same object on an affine grid, in the same world frame.
    camera : Camera
    ior : float
        Index of refraction inside (outside is 1).
    absorb : (3,) float
        Beer-Lambert coefficients sigma (R, G, B) per world unit; colour *= exp(-sigma * L).
    backdrop : Backdrop, optional
        Default: a checkerboard ``Backdrop.behind(camera, scene.bounds())``.
    thickness : bool
        Also compute the thickness map along the view rays.
    fresnel : bool
        Schlick reflection of the backdrop at the entry.
    kernel_radius : float
        Radius (voxels) of the density kernel whose gradient gives exit normals.
    refine_steps : int
        Bisection steps refining the exit within one voxel (0: the voxel face).
    max_exits : int
        Exits tried before giving up on total internal reflection.
    layers : int
        Depth-peeled layers of the exact surface (0..8) in which exits are matched: where the
        march exit lies near a layer's surface (``MATCH_RADIUS_VOXELS``, ``MATCH_PLANE_VOXELS``),
        the exit moves onto that surface's tangent plane and takes its exact normal. 0: voxel
        normals everywhere.
    ctx : moderngl.Context, optional
        Made and released here when not given.
    timings : Timings, optional
        Receives upload, gbuffer, march and readback seconds.
    """
    kwargs = dict(ior=ior, absorb=absorb, backdrop=backdrop, thickness=thickness, fresnel=fresnel,
                  kernel_radius=kernel_radius, refine_steps=refine_steps, max_exits=max_exits,
                  layers=layers, timings=timings)
    if ctx is not None:
        renderer = RefractRenderer(ctx)
        try:
            return renderer.render(slicemap, camera, scene, **kwargs)
        finally:
            renderer.release()
    with gl.context() as own:
        return RefractRenderer(own).render(slicemap, camera, scene, **kwargs)


def thickness_map(slicemap: Slicemap, camera: Camera, ctx: Any = None, timings: Timings | None = None) -> np.ndarray:
    """(H, W) float32 inside length of each view ray through the set voxels (world units).

    Exact for the voxel boxes: the ray's segments in set voxels, summed over the whole grid.
    """
    if ctx is not None:
        renderer = RefractRenderer(ctx)
        try:
            result = renderer.render(slicemap, camera, None, thickness=True, layers=0, timings=timings)
        finally:
            renderer.release()
    else:
        with gl.context() as own:
            result = RefractRenderer(own).render(slicemap, camera, None, thickness=True, layers=0, timings=timings)
    assert result.thickness is not None
    return result.thickness


# -- files -----------------------------------------------------------------------------------------


def _write_via_temp(path: str | Path, write: Callable[[str], None]) -> Path:
    """Write through a temporary file in the target's folder, then ``os.replace`` it."""
    target = Path(path)
    if target.is_dir():
        raise SlicemapError(f"{target}: is a folder, not a file name")
    folder = target.parent
    if not folder.is_dir():
        raise SlicemapError(f"{target}: cannot write: folder '{folder}' does not exist")
    fd, temp = tempfile.mkstemp(prefix="." + target.name + ".", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        write(temp)
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(temp, 0o666 & ~mask)
        os.replace(temp, target)
    except OSError as exc:
        raise SlicemapError(f"{target}: cannot write ({exc.strerror or exc})") from None
    finally:
        if os.path.exists(temp):
            os.unlink(temp)
    return target


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """(H, W, 3) float in [0, 1] or uint8 -> an 8-bit RGB PNG (Pillow), written atomically."""
    from PIL import Image

    data = rgb if rgb.dtype == np.uint8 else np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    image = Image.fromarray(np.ascontiguousarray(data), mode="RGB")
    return _write_via_temp(path, lambda temp: image.save(temp, format="PNG"))


def write_thickness_exr(path: str | Path, thickness: np.ndarray, meta: dict[str, Any] | None = None) -> Path:
    """(H, W) float32 -> an OpenEXR file with one FLOAT channel 'thickness', written atomically.

    ``meta`` (strings) goes into the header, e.g. the camera and the world unit.
    """
    import OpenEXR

    data = np.ascontiguousarray(thickness, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (meta or {}).items():
        header[key] = str(value)

    def write(temp: str) -> None:
        with OpenEXR.File(header, {"thickness": data}) as exr:
            exr.write(temp)

    return _write_via_temp(path, write)
