"""The refraction render on GL: depth-peeled exact surfaces, then one fullscreen pass that
refracts, marches the solid voxels, finds exits and shades (``refract.march.frag.glsl``); see
the package docstring for the steps."""
from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import gl
from ...errors import GridError, SlicemapError
from ...scene import Scene
from ...slicemap import Slicemap
from ...timings import Timings
from .. import fullscreen
from ..camera import Camera
from ..defaults import REFRACT_KERNEL_RADIUS as DEFAULT_KERNEL_RADIUS
from ..defaults import REFRACT_LAYERS as DEFAULT_LAYERS
from ..defaults import REFRACT_MAX_LAYERS as MAX_LAYERS
from ..supersample import block_mean, block_nanmean, sample_camera, samples_side
from ..volume import require_solid
from .backdrop import Backdrop

#: Clear cells the march may cross after the entry before it must be inside the solid: the
#: exact surface and the voxel-centre boundary differ by up to about one voxel diagonal.
SKIP_CELLS = 3

#: Radius (voxels) of the density kernel whose 1/2 level refines exit points; small, since the
#: bisection evaluates it eight times per exit.
DENSITY_RADIUS = 2.0

#: An exit is matched to a layer's surface point s (seen through the exit's pixel) when the
#: march exit q lies within this many voxels of s, within ``MATCH_PLANE_VOXELS`` of the tangent
#: plane at s, and the ray's crossing of that plane also lies within this radius of q.
MATCH_RADIUS_VOXELS = 3.0
MATCH_PLANE_VOXELS = 1.5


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


#: Texture units of the range texture (after the voxels (0), the background (1) and the layers)
#: and of the pixel flags of a refining pass.
RANGE_UNIT = 2 + MAX_LAYERS
FLAGS_UNIT = RANGE_UNIT + 1


def _check_arguments(slicemap: Slicemap, ior: float, absorb: Sequence[float], kernel_radius: float,
                     layers: int, max_exits: int) -> np.ndarray:
    """Refuse what the render cannot do; returns sigma (3,) float64."""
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
    return sigma


@dataclass(eq=False)
class _Textures:
    """What a render uploads: the voxels' words (``bits``), the column ranges, the background
    image, one texture per peeled surface layer, and the triangles (None: thickness only)."""

    bits: Any
    ranges: Any
    background: Any
    surfaces: list[Any]
    vbo: Any
    width: int
    height: int
    flags: Any = None


def _result(planes: list[np.ndarray], thickness: bool, timings: Timings) -> RefractResult:
    """The read-back targets (colour, exit, extra; rows top first) as a ``RefractResult``."""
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


# -- the renderer ---------------------------------------------------------------------------------


class RefractRenderer:
    """Programs and textures on one GL context; build once, render several views."""

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self._programs: dict[Any, Any] = {}

    def _program(self, vertex_shader: str, frag: str, defines: dict[str, Any]) -> Any:
        """The program of ``vertex_shader`` (its text) and the fragment shader file ``frag`` beside
        this module with ``defines``, compiled once per renderer."""
        key = (vertex_shader, frag, tuple(sorted(defines.items())))
        if key not in self._programs:
            self._programs[key] = self.ctx.program(
                vertex_shader=vertex_shader,
                fragment_shader=gl.shader_source(Path(__file__).parent, frag, defines),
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
        jitter: tuple[float, float] = (0.0, 0.0),
        flags: np.ndarray | None = None,
        corners: Any = None,
    ) -> RefractResult:
        """Render; see ``render_refraction``. ``scene=None`` renders the thickness map only.

        ``jitter`` (pixels, x right and y up) moves every ray off its pixel's centre, the layers'
        too. ``flags`` (H, W) bool, row 0 at the top: march only those pixels (the others come
        back as background-less zeros: a refining pass reads the flagged pixels alone).
        ``corners``: see ``render_refraction``.
        """
        sigma = _check_arguments(slicemap, ior, absorb, kernel_radius, layers, max_exits)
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
        drawn = scene if refract else None
        resources: list[Any] = []
        gl.bind_default_framebuffer(ctx)
        try:
            with timings.timed("upload"):
                textures = self._upload(slicemap, backdrop, drawn, w, h, peeled, resources, corners)
                if flags is not None:
                    textures.flags = self._flags_texture(flags, resources)
            with timings.timed("gbuffer"):
                self._gbuffer(textures, drawn, camera, resources, jitter)
            with timings.timed("march"):
                defines = {
                    "REFRACT": int(refract), "THICKNESS": int(thickness),
                    "BACKGROUND_IMAGE": int(backdrop.image is not None), "MAX_EXITS": int(max_exits),
                    "KERNEL_RADIUS": f"{float(kernel_radius):.6f}", "REFINE_STEPS": int(refine_steps),
                    "DENSITY_RADIUS": f"{DENSITY_RADIUS:.6f}", "SKIP_CELLS": SKIP_CELLS,
                    "N_LAYERS": peeled, "MATCH_EXITS": int(layers > 0),
                    "FITTED": int(grid.is_fitted), "FLAGGED": int(flags is not None),
                }
                program = self._program(fullscreen.vertex_shader(), "refract.march.frag.glsl", defines)
                self._set_uniforms(program, slicemap, camera, backdrop, ior, sigma, fresnel)
                if "u_jitter" in program:
                    program["u_jitter"].value = tuple(float(j) for j in jitter)
                fbo = self._march(program, textures, w, h, resources)
            with timings.timed("readback"):
                planes = []
                for t in range(3):
                    raw = fbo.read(viewport=(0, 0, w, h), components=4, attachment=t, dtype="f4")
                    # GL's row 0 is the bottom (Camera.pixel_rays); the images' is the top
                    planes.append(np.frombuffer(raw, dtype=np.float32).reshape(h, w, 4)[::-1])
        finally:
            gl.bind_default_framebuffer(ctx)
            for resource in reversed(resources):
                resource.release()
        return _result(planes, thickness, timings)

    def _upload(self, slicemap: Slicemap, backdrop: Backdrop, scene: Scene | None, w: int, h: int, peeled: int,
                resources: list[Any], corners: Any = None) -> _Textures:
        """The voxels, column ranges and background image as textures, empty surface layers, and
        (``scene``) the triangles with their vertex normals; every GL object also goes to
        ``resources``."""
        ctx, grid = self.ctx, slicemap.grid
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
        vbo = None if scene is None or corners is None else corners(ctx, scene)  # the caller's
        if scene is not None and vbo is None:
            index = scene.faces.reshape(-1)
            interleaved = np.hstack([scene.vertices[index], vertex_normals(scene)[index]])
            vbo = ctx.buffer(np.ascontiguousarray(interleaved, dtype=np.float32).tobytes())
            resources.append(vbo)
        return _Textures(bits, range_tex, bg_tex, surfaces, vbo, w, h)

    def _flags_texture(self, flags: np.ndarray, resources: list[Any]) -> Any:
        """(H, W) bool, row 0 at the top, as a one-channel float texture (GL rows bottom first)."""
        data = np.ascontiguousarray(np.asarray(flags, dtype=np.float32)[::-1])
        tex = self.ctx.texture((data.shape[1], data.shape[0]), 1, data.tobytes(), dtype="f4")
        resources.append(tex)
        tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        return tex

    def _gbuffer(self, textures: _Textures, scene: Scene | None, camera: Camera, resources: list[Any],
                 jitter: tuple[float, float] = (0.0, 0.0)) -> None:
        """Depth-peel ``scene``'s triangles into the surface layers (cleared when there is none),
        the projection moved by ``jitter`` pixels."""
        ctx, surfaces, w, h = self.ctx, textures.surfaces, textures.width, textures.height
        depth = ctx.depth_renderbuffer((w, h))
        resources.append(depth)
        targets = []
        for tex in surfaces:
            targets.append(ctx.framebuffer(color_attachments=[tex], depth_attachment=depth))
            resources.append(targets[-1])
        for fbo in targets:  # empty layers where nothing is drawn (thickness only)
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if scene is not None:
            scene_bounds = scene.bounds()
            near, far = _near_far(camera, scene_bounds)
            program = self._program(gl.shader_source(Path(__file__).parent, "refract.gbuffer.vert.glsl"),
                                    "refract.gbuffer.frag.glsl", {})
            shift = np.eye(4)
            shift[0, 3], shift[1, 3] = -2.0 * jitter[0] / w, -2.0 * jitter[1] / h
            program["u_view_projection"].write(
                (shift @ camera.view_projection(near, far)).T.astype(np.float32).tobytes())
            program["u_eye"].value = tuple(camera.eye)
            # surfaces closer than this along a pixel ray are one (float32 distances)
            program["u_epsilon"].value = 1e-5 * float(np.linalg.norm(scene_bounds[1] - scene_bounds[0]) + far)
            program["u_previous"].value = 0
            vao = ctx.vertex_array(program, [(textures.vbo, "3f 3f", "in_position", "in_normal")])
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

    def _march(self, program: Any, textures: _Textures, w: int, h: int, resources: list[Any]) -> Any:
        """The fullscreen pass into three float targets; returns their framebuffer."""
        ctx = self.ctx
        outputs = [ctx.texture((w, h), 4, dtype="f4") for _ in range(3)]
        resources.extend(outputs)
        fbo2 = ctx.framebuffer(color_attachments=outputs)
        resources.append(fbo2)
        textures.bits.use(0)
        textures.background.use(1)
        textures.ranges.use(RANGE_UNIT)
        if "u_range" in program:
            program["u_range"].value = RANGE_UNIT
        if textures.flags is not None:
            textures.flags.use(FLAGS_UNIT)
            program["u_flags"].value = FLAGS_UNIT
        for n, tex in enumerate(textures.surfaces):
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
        return fbo2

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
    samples: int = 1,
    refine: bool = True,
    corners: Any = None,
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
    samples : int
        Rays per pixel, a square s x s (``effects.supersample``): the picture and the thickness
        are their means, the other planes the mean (or for ``mask`` the majority, ``thin`` any,
        ``exits`` the most) of the samples on the object.
    refine : bool
        With ``samples`` > 1: pixels whose samples disagree (``REFINE_CONTRAST``) take the mean
        of 4 s^2 rays instead (``REFINE_OFFSETS``: four more passes over those pixels alone).
        The other planes stay those of the s x s samples.
    corners : callable(ctx, scene) -> buffer or None, optional
        The triangles' vertex buffer already on ``ctx`` ((F*3, 6) float32: world position and
        vertex normal per corner of ``scene.faces``; an animated frame's, built from its resident
        rig), kept by the caller; None from it: built and uploaded here.
    """
    side = samples_side(samples)
    kwargs = dict(ior=ior, absorb=absorb, backdrop=backdrop, thickness=thickness, fresnel=fresnel,
                  kernel_radius=kernel_radius, refine_steps=refine_steps, max_exits=max_exits,
                  layers=layers, timings=timings, corners=corners)

    def run(renderer: RefractRenderer) -> RefractResult:
        if side == 1:
            return renderer.render(slicemap, camera, scene, **kwargs)
        fine_camera = sample_camera(camera, side)
        fine = renderer.render(slicemap, fine_camera, scene, **kwargs)
        result = _downsampled(fine, side)
        if refine:
            result.image = _refined_image(fine, side, lambda jitter, flags: renderer.render(
                slicemap, fine_camera, scene, jitter=jitter, flags=flags, **kwargs).image)
        return result

    with gl.context() if ctx is None else nullcontext(ctx) as own:
        renderer = RefractRenderer(own)
        try:
            return run(renderer)
        finally:
            renderer.release()


#: A supersampled pixel whose samples' colours spread by more than this (max - min, in any
#: channel, linear [0, 1]) is refined: a silhouette, an edge of the backdrop seen through the
#: object, or (most of them) the chaotic paths of internal reflections and near-critical exits,
#: where neighbouring rays leave in very different directions.
REFINE_CONTRAST = 0.1

#: The refining passes: the supersampled camera with its rays moved a quarter of a sample
#: apart (in sample units), which puts 2s x 2s rays on a regular grid inside each pixel.
REFINE_OFFSETS = ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25))


def _refined_image(fine: RefractResult, side: int, render_pass: Any) -> np.ndarray:
    """The (H, W, 3) picture of the supersampled render ``fine``: the mean of each pixel's
    samples, or where they disagree (``REFINE_CONTRAST``) the mean of ``REFINE_OFFSETS`` passes
    ``render_pass(jitter, flags) -> (H*s, W*s, 3)`` that march the flagged pixels only."""
    image = block_mean(fine.image, side)
    h, w = image.shape[:2]
    blocks = fine.image.reshape(h, side, w, side, 3)
    spread = (blocks.max(axis=(1, 3)) - blocks.min(axis=(1, 3))).max(axis=-1)
    flagged = _grown(spread > REFINE_CONTRAST)
    if flagged.any():
        fine_flags = np.repeat(np.repeat(flagged, side, axis=0), side, axis=1)
        total = np.zeros(fine.image.shape, dtype=np.float64)
        for jitter in REFINE_OFFSETS:
            total += render_pass(jitter, fine_flags)
        image[flagged] = block_mean(total / len(REFINE_OFFSETS), side)[flagged]
    return np.ascontiguousarray(image, dtype=np.float32)


def _grown(flags: np.ndarray) -> np.ndarray:
    """``flags`` and their 8 neighbours: a refined pixel beside an unrefined one would stand out
    as a lone dot where the picture is chaotic (the rim band), so the band is refined whole."""
    grown = flags.copy()
    grown[1:] |= flags[:-1]
    grown[:-1] |= flags[1:]
    rows = grown.copy()
    grown[:, 1:] |= rows[:, :-1]
    grown[:, :-1] |= rows[:, 1:]
    return grown


def _downsampled(fine: RefractResult, side: int) -> RefractResult:
    """A supersampled ``RefractResult`` brought back to one value per pixel."""
    def f32(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float32)

    mask = block_mean(fine.mask, side) >= 0.5
    return RefractResult(
        image=f32(block_mean(fine.image, side)),
        mask=mask,
        thickness=None if fine.thickness is None else f32(block_mean(fine.thickness, side)),
        exit_points=f32(np.where(mask[..., None], block_nanmean(fine.exit_points, side), np.nan)),
        path_length=f32(np.where(mask, block_nanmean(fine.path_length, side), np.nan)),
        exits=np.where(mask, fine.exits.reshape(mask.shape[0], side, mask.shape[1], side).max(axis=(1, 3)),
                       0).astype(np.int32),
        thin=mask & (block_mean(fine.thin, side) > 0),
        matched=f32(np.where(mask, block_nanmean(fine.matched, side), np.nan)),
        timings=fine.timings,
    )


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

