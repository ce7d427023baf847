"""The GL side of ``slicemap cull``: counting through shadow volumes, and their fill.

One scene pass stores, per camera pixel, the visible surface's ray parameter s (from its plane),
its diffuse term and its object id. Each volume pass rasterizes shadow-volume faces at camera
resolution with no depth test and no culling: the fragment shader compares the face's s with
the visible one (z-fail) and adds +1 / -1 / 0 into an R32F target by additive blending, so the
target ends up holding every pixel's winding number through the volumes. A ``GL_SAMPLES_PASSED``
query per caster counts the fragments its volume costs: the fill, which is what culling and
clamping save. Every fragment is kept (none is discarded), so the query counts them all.

Shading (``shade``) is done on the CPU from the read-back passes.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import gl
from ...scene import Scene
from ..camera import Camera
from ..light import Light
from .geometry import triangle_planes
from .results import CullResult
from .volumes import Volume

#: Relative tolerance of the volume pass's depth comparison (see cull.volume.frag.glsl).
DEPTH_TOLERANCE = 1e-5

#: Background colour of renders (linear RGB).
BACKGROUND = (0.82, 0.87, 0.93)


def _eye_planes(planes: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """World planes (N, 4) -> planes in eye-relative coordinates (same normal, d + n . eye)."""
    out = np.array(planes, dtype=np.float64, copy=True).reshape(-1, 4)
    out[:, 3] = out[:, 3] + out[:, :3] @ eye
    return out


def _matrix_bytes(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()  # GLSL mat4 is column-major


@dataclass(eq=False)
class Passes:
    """What the camera sees and how the volumes count there (rows bottom-first, as GL reads)."""

    camera: Camera
    surface: np.ndarray  # (H, W, 4) float32: s, n.l, object id (-1: background), 1
    counts: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (H, W) float32 winding
    fill: dict[str, list[int]] = field(default_factory=dict)  # name -> fragments per volume

    @property
    def object_ids(self) -> np.ndarray:
        """(H, W) int64 visible object id, -1 for background."""
        return np.rint(self.surface[:, :, 2]).astype(np.int64)

    def receiver_mask(self, receiver_ids: Sequence[int]) -> np.ndarray:
        """(H, W) bool: pixels whose visible surface belongs to a receiver."""
        return np.isin(self.object_ids, np.asarray(list(receiver_ids), dtype=np.int64))

    def shadow_mask(self, name: str, receiver_ids: Sequence[int]) -> np.ndarray:
        """(H, W) bool: receiver pixels with a positive winding number through volumes ``name``."""
        return self.receiver_mask(receiver_ids) & (self.counts[name] > 0.5)

    def points(self) -> np.ndarray:
        """(H, W, 3) float64 world points the pixels see (NaN on background)."""
        s = self.surface[:, :, 0].astype(np.float64)
        points = self.camera.eye + s[:, :, None] * self.camera.pixel_rays()
        points[self.object_ids < 0] = np.nan
        return points


class ShadowCounter:
    """Scene pass once, then any number of volume passes, on one GL context."""

    def __init__(self, ctx: Any, scene: Scene, camera: Camera, light: Light) -> None:
        self.ctx, self.camera, self.light = ctx, camera, light
        self.size = (camera.width, camera.height)
        self.near, self.far = camera.depth_range(scene.used_vertices())
        rotation = np.eye(4)
        rotation[:3, :3] = camera.rotation()
        self.view_proj = camera.projection_matrix(self.near, self.far) @ rotation
        self.view_proj_inf = camera.projection_matrix(self.near, None) @ rotation
        self.rays = camera.ray_basis()
        self._released = False
        self._objects: list[Any] = []
        self.surface_tex = self._keep(ctx.texture(self.size, 4, dtype="f4"))
        self.surface_tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self.count_tex = self._keep(ctx.texture(self.size, 1, dtype="f4"))
        self.depth = self._keep(ctx.depth_renderbuffer(self.size))
        self.scene_fbo = self._keep(ctx.framebuffer(color_attachments=[self.surface_tex], depth_attachment=self.depth))
        self.count_fbo = self._keep(ctx.framebuffer(color_attachments=[self.count_tex]))
        self.scene_program = self._keep(ctx.program(
            vertex_shader=gl.shader_source(Path(__file__).parent, "cull.scene.vert.glsl"),
            fragment_shader=gl.shader_source(Path(__file__).parent, "cull.scene.frag.glsl"),
        ))
        self.volume_program = self._keep(ctx.program(
            vertex_shader=gl.shader_source(Path(__file__).parent, "cull.volume.vert.glsl"),
            fragment_shader=gl.shader_source(Path(__file__).parent, "cull.volume.frag.glsl"),
        ))
        self.surface = self._scene_pass(scene)

    def _keep(self, obj: Any) -> Any:
        self._objects.append(obj)
        return obj

    def _set_rays(self, program: Any) -> None:
        program["u_size"].value = tuple(float(x) for x in self.size)
        for name, row in zip(("u_ray_x", "u_ray_y", "u_ray_z"), self.rays):
            program[name].value = tuple(float(x) for x in row)

    def _scene_pass(self, scene: Scene) -> np.ndarray:
        ctx = mgl = self.ctx  # GL constants are the context's attributes
        eye = self.camera.eye
        tris = scene.vertices[scene.faces]
        planes = _eye_planes(triangle_planes(tris), eye)
        pos = (tris - eye).reshape(-1, 3).astype("f4")
        plane = np.repeat(planes, 3, axis=0).astype("f4")
        ident = np.repeat(scene.face_object.astype("f4"), 3)  # SceneObject ids
        program = self.scene_program
        program["u_view_proj"].write(_matrix_bytes(self.view_proj))
        self._set_rays(program)
        if self.light.kind == "directional":
            program["u_light"].value = tuple(float(x) for x in -self.light.direction) + (0.0,)
        else:
            program["u_light"].value = tuple(float(x) for x in self.light.position - eye) + (1.0,)
        buffers = [ctx.buffer(np.ascontiguousarray(a)) for a in (pos, plane, ident)]
        vao = ctx.vertex_array(program, [(buffers[0], "3f", "in_pos"), (buffers[1], "4f", "in_plane"),
                                         (buffers[2], "1f", "in_id")])
        try:
            self.scene_fbo.use()
            ctx.viewport = (0, 0, *self.size)
            ctx.disable(mgl.BLEND | mgl.CULL_FACE)
            ctx.enable(mgl.DEPTH_TEST)
            ctx.depth_func = "<"
            self.scene_fbo.clear(3.0e38, 0.0, -1.0, 0.0, depth=1.0)
            vao.render(mgl.TRIANGLES)
            ctx.finish()
            raw = self.scene_fbo.read(components=4, dtype="f4")
        finally:
            ctx.disable(mgl.DEPTH_TEST)
            gl.bind_default_framebuffer(ctx)
            vao.release()
            for b in buffers:
                b.release()
        return np.frombuffer(raw, dtype="f4").reshape(self.size[1], self.size[0], 4).copy()

    def count(self, volumes: Sequence[Volume]) -> tuple[np.ndarray, list[int]]:
        """Winding numbers (H, W) float32 through ``volumes``, and each volume's fill (fragments)."""
        ctx = mgl = self.ctx  # GL constants are the context's attributes
        eye = self.camera.eye
        sizes = [v.triangle_count for v in volumes]
        fills = [0] * len(volumes)
        self.count_fbo.use()
        ctx.viewport = (0, 0, *self.size)
        self.count_fbo.clear(0.0, 0.0, 0.0, 0.0)
        if sum(sizes) == 0:
            raw = self.count_fbo.read(components=1, dtype="f4")
            gl.bind_default_framebuffer(ctx)
            return np.frombuffer(raw, dtype="f4").reshape(self.size[1], self.size[0]).copy(), fills
        corners = np.concatenate([v.corners for v in volumes if v.triangle_count]).reshape(-1, 4).copy()
        finite = corners[:, 3] != 0
        corners[finite, :3] = corners[finite, :3] / corners[finite, 3:4] - eye
        corners[finite, 3] = 1.0
        planes = np.concatenate([v.planes for v in volumes if v.triangle_count])
        planes = np.repeat(_eye_planes(planes, eye), 3, axis=0)
        planes[np.repeat(np.all(planes[::3, :3] == 0, axis=1), 3)] = 0.0
        program = self.volume_program
        program["u_view_proj"].write(_matrix_bytes(self.view_proj_inf))
        self._set_rays(program)
        program["u_tolerance"].value = DEPTH_TOLERANCE
        program["u_surface"].value = 0
        buffers = [ctx.buffer(np.ascontiguousarray(corners, dtype="f4")),
                   ctx.buffer(np.ascontiguousarray(planes, dtype="f4"))]
        vao = ctx.vertex_array(program, [(buffers[0], "4f", "in_pos"), (buffers[1], "4f", "in_plane")])
        query = ctx.query(samples=True)
        try:
            self.surface_tex.use(location=0)
            ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
            ctx.enable(mgl.BLEND)
            ctx.blend_func = mgl.ONE, mgl.ONE
            ctx.blend_equation = mgl.FUNC_ADD
            first = 0
            for k, n in enumerate(sizes):
                if n == 0:
                    continue
                with query:
                    vao.render(mgl.TRIANGLES, vertices=3 * n, first=3 * first)
                fills[k] = int(query.samples)
                first += n
            ctx.finish()
            raw = self.count_fbo.read(components=1, dtype="f4")
        finally:
            ctx.disable(mgl.BLEND)
            gl.bind_default_framebuffer(ctx)
            if hasattr(query, "release"):
                query.release()
            vao.release()
            for b in buffers:
                b.release()
        return np.frombuffer(raw, dtype="f4").reshape(self.size[1], self.size[0]).copy(), fills

    def release(self) -> None:
        if self._released:
            return
        gl.bind_default_framebuffer(self.ctx)
        for obj in reversed(self._objects):
            obj.release()
        self._released = True

    def __enter__(self) -> "ShadowCounter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def measure(ctx: Any, scene: Scene, result: CullResult, camera: Camera) -> Passes:
    """Count through the unclamped volumes ('full') and the culled and clamped ones ('culled'),
    store each caster's fill in ``result`` and return the passes."""
    with ShadowCounter(ctx, scene, camera, result.light) as counter:
        passes = Passes(camera, counter.surface)
        for name, volumes in (("full", result.full_volumes()), ("culled", result.clamped_volumes())):
            counts, fill = counter.count(volumes)
            passes.counts[name], passes.fill[name] = counts, fill
    for caster, before, after in zip(result.casters, passes.fill["full"], passes.fill["culled"]):
        caster.fill_before, caster.fill_after = int(before), int(after)
    return passes


def shade(passes: Passes, scene: Scene, name: str, receiver_ids: Sequence[int], ambient: float = 0.3) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image, row 0 at the top: base colour x (ambient + (1 - ambient) n.l),
    the n.l term dropped on receiver pixels in shadow."""
    ids = passes.object_ids
    colours = np.zeros((max([o.id for o in scene.objects] + [0]) + 2, 3))
    for o in scene.objects:
        colours[o.id] = o.base_color[:3]
    lit = passes.surface[:, :, 1].astype(np.float64)
    shadow = passes.shadow_mask(name, receiver_ids)
    lit = np.where(shadow, 0.0, lit)
    rgb = colours[np.clip(ids, 0, None)] * (ambient + (1.0 - ambient) * lit)[:, :, None]
    rgb[ids < 0] = BACKGROUND
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(np.clip(rgb, 0, 1), 1 / 2.4) - 0.055)
    return (np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)[::-1]
