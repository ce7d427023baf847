"""``voxelize --attributes`` on GL (4.3+: storage buffers and their atomics), both GL paths.

The words come first, from the voxelizer's own pass. Then the same triangles go through the
path that made them once more, with a stage that turns each fragment into a sample
(``shaders/attributes.common.glsl``, the rules of ``attributes_cpu``, the oracle, in float32):

- rasterizer path: ``raster.vert.glsl`` and ``attributes.frag.glsl``, tile by tile as the words
  pass drew them, so the rasterizer makes the same fragments (the triangle is ``gl_PrimitiveID``);
- compute path: ``scan.comp.glsl`` with ``ATTRS`` (the same centre tests and depth arithmetic).

- conservative mode: ``conservative.vert.glsl``/``conservative.geom.glsl`` (the words pass's
  rectangles) and ``attributes_conservative.frag.glsl`` on the rasterizer path,
  ``conservative.comp.glsl`` with ``ATTRS`` on the compute path; each voxel of the run the words
  pass's test finds is one contact sample (``attributes_conservative``'s rules).

A sample adds, with ``atomicAdd`` on one storage buffer, its linear colour and its normal as
fixed point (1/65536) to its record's sums, 1 to its count and 1 to its material's tally
(records are found from the words and a per-word rank, so the store is in voxel order). Then
``attributes_resolve.comp.glsl`` turns each record's sums into the record. The fixed point
rounds each sample by at most 2^-17, so a colour channel may differ from the CPU backend's by
one 8-bit step where the mean lies at a rounding boundary; counts and materials are exact.

``gl_records`` returns None (the caller then runs the CPU kernels) where a buffer would exceed
the context's storage block size or the context is older than GL 4.3.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .. import gl
from ..grid import Grid
from ..timings import Timings
from .gl_common import RANGE_UNIT, range_texture, shader

log = logging.getLogger(__name__)

#: Words per record ahead of the material tally (colour 4, normal 3, count 1).
HEAD = 8
#: Words per resolved record (colour, normal 3, material, count).
RESOLVED = 6
#: Materials tallied on the GPU at most (one word each per record).
MAX_TALLY = 64
#: Room in the compute path's sample list per record at first (surface: about one sample per
#: voxel; a scan that finds more runs again with room for all).
SAMPLES_PER_RECORD = 2
MIN_SAMPLES = 1 << 12


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def _tables(factors: np.ndarray, tex_of: np.ndarray, tex_chunks: list[np.ndarray], tex_info: np.ndarray,
            lut: np.ndarray) -> tuple[list[tuple[int, np.ndarray]], int, int, int, int]:
    """The tables buffer (see attributes.common.glsl) as (word offset, uint32 or uint8 array)
    parts to write, its size in words and its (tex, lut, texel) bases. The textures are parts of
    their own: written into the buffer as decoded, never joined in a numpy array first."""
    materials = np.zeros((len(factors), 5), np.uint32)
    materials[:, :4] = _bits(factors).reshape(-1, 4)
    materials[:, 4] = tex_of[: len(factors)].astype(np.int64).astype(np.uint32)
    info = np.array(tex_info, np.int64).reshape(-1, 6).copy()
    info[:, 0] //= 4  # byte offset -> texel offset
    heads = [materials.reshape(-1), info.astype(np.uint32).reshape(-1), _bits(lut)]
    bases = [int(b) for b in np.cumsum([0] + [len(p) for p in heads])]
    parts = list(zip(bases[:3], heads))
    texel_base, at = bases[3], bases[3]
    for chunk in tex_chunks:  # RGBA8 texels: 4 bytes, one word each
        parts.append((at, chunk))
        at += chunk.size // 4
    return parts, max(at, texel_base + 1), bases[1], bases[2], texel_base


def _face_table(face_material: np.ndarray, vertex_uv: np.ndarray, corner_index: np.ndarray,
                corner_color: np.ndarray | None, face_normal: np.ndarray, want_color: bool,
                want_normal: bool) -> tuple[np.ndarray, dict[str, int]]:
    """Per source face: material, then what the pass reads of it (3 corner UVs when colour is
    asked, the normal when asked, 3 corner RGBA colours when asked and the mesh has some), and
    the layout's defines for attributes.common.glsl. Floats are written straight into the
    table's float32 view (the same rounding as astype, without a float32 copy first); the
    corners' UVs are gathered from the vertices' float32 UVs (rounding commutes with gathering)."""
    columns = [("FACE_UV", 6 if want_color else 0), ("FACE_NORMAL", 3 if want_normal else 0),
               ("FACE_COLOR", 12 if want_color and corner_color is not None else 0)]
    defines, width = {"VERTEX_COLOR": int(want_color and corner_color is not None)}, 1
    for name, size in columns:
        defines[name] = width
        width += size
    defines["FACE_WORDS"] = width
    out = np.empty((len(face_material), width), np.uint32)
    out[:, 0] = face_material
    floats = out.view(np.float32)
    if want_color:
        uv32 = vertex_uv.astype(np.float32)
        floats[:, defines["FACE_UV"]:defines["FACE_UV"] + 6] = uv32[corner_index].reshape(-1, 6)
    if want_normal:
        floats[:, defines["FACE_NORMAL"]:defines["FACE_NORMAL"] + 3] = face_normal
    if defines["VERTEX_COLOR"]:
        floats[:, defines["FACE_COLOR"]:defines["FACE_COLOR"] + 12] = corner_color.reshape(-1, 12)
    return out, defines


def gl_records(ctx: Any, path: str, vertices: np.ndarray, faces: np.ndarray, carried: np.ndarray | None, grid: Grid,
               mode: str, words: np.ndarray, rank: np.ndarray, total: int, inputs: dict[str, np.ndarray],
               want_color: bool, tally: int, timings: Timings, want_normal: bool = True) -> tuple[np.ndarray, ...] | None:
    """(count, colour (N, 4) uint8, normal (N, 3) float32, material (N,) uint32) of the
    ``total`` records of ``words``, sampled through ``path`` ('raster' or 'compute'); None where
    this context cannot hold it. ``inputs``: the arrays ``attributes.voxel_attributes`` builds.
    ``carried``: what each clipped triangle carries from its face (None: nothing was clipped).
    ``want_normal`` False: the normals are not summed (zeros; fewer atomics per sample)."""
    if ctx.version_code < 430 or total == 0 or tally > MAX_TALLY:
        return None
    stride = HEAD + tally
    if carried is None:  # nothing was clipped: triangle t is face t with the identity barycentrics
        carry = np.zeros(1, np.uint32)
    else:
        carry = np.zeros((len(faces), 10), np.uint32)
        carry[:, :9] = _bits(carried[:, :, :3]).reshape(-1, 9)
        carry[:, 9] = np.rint(carried[:, 0, 3]).astype(np.uint32)
    table_parts, table_words, tex_base, lut_base, texel_base = _tables(
        inputs["factors"], inputs["tex_of"], inputs["tex_chunks"], inputs["tex_info"], inputs["lut"])
    face_table, layout = _face_table(inputs["face_material"], inputs["vertex_uv"], inputs["corner_index"],
                                     inputs["corner_color"], inputs["face_normal"], want_color, want_normal)
    arrays = {0: np.ascontiguousarray(vertices, np.float32), 1: np.ascontiguousarray(faces, np.uint32), 3: carry,
              4: face_table, 6: np.ascontiguousarray(words, np.uint32),
              8: np.ascontiguousarray(rank, np.uint32)}
    limit = int(ctx.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 0))
    if max([a.nbytes for a in arrays.values()] + [table_words * 4, total * stride * 4, total * RESOLVED * 4]) > limit:
        log.debug("attributes: a buffer exceeds this GL's storage block size; using the CPU kernels")
        return None
    defines = {"SOLID": int(mode == "solid"), "FITTED": int(grid.column_range is not None),
               "WANT_COLOR": int(want_color), "TALLY": tally, "CONSERVATIVE": int(mode == "conservative"),
               "WANT_NORMAL": int(want_normal), "IDENTITY_CARRY": int(carried is None), **layout}
    uniforms = {"u_columns": (grid.width, grid.height), "u_tex_base": tex_base, "u_lut_base": lut_base,
                "u_texel_base": texel_base, "u_stride": stride, "u_depth": grid.depth,
                "u_eye_ratio": float(grid.eye_linear_ratio)}
    resources: list[Any] = []
    try:
        with timings.timed("upload"):
            for binding, array in arrays.items():
                buffer = ctx.buffer(array)
                buffer.bind_to_storage_buffer(binding)
                resources.append(buffer)
            tables = ctx.buffer(reserve=table_words * 4)
            resources.append(tables)
            for offset, part in table_parts:
                tables.write(np.ascontiguousarray(part), offset=offset * 4)
            tables.bind_to_storage_buffer(5)
            accum = ctx.buffer(reserve=total * stride * 4)
            accum.clear()
            accum.bind_to_storage_buffer(7)
            resources.append(accum)
            if grid.column_range is not None:
                resources.append(range_texture(ctx, grid, RANGE_UNIT))
                uniforms["u_range"] = RANGE_UNIT
        with timings.timed("attributes"):
            if path == "compute":
                _compute_pass(ctx, resources, faces, grid, defines, uniforms, timings, total, limit)
            else:
                _raster_pass(ctx, resources, grid, defines, uniforms, len(faces), timings)
            ctx.memory_barrier()
            out = ctx.buffer(reserve=total * RESOLVED * 4)
            resources.append(out)
            out.bind_to_storage_buffer(3)
            resolve = _program(ctx, ("resolve", tally), lambda: ctx.compute_shader(
                shader("attributes_resolve.comp.glsl", {"TALLY": tally})))
            resolve["u_records"].value = total
            resolve["u_stride"].value = stride
            groups = -(-total // 64)
            gl.dispatch(resolve, min(groups, 65535), -(-groups // 65535))
            ctx.memory_barrier()
        with timings.timed("readback"):
            records = np.frombuffer(out.read(), dtype=np.uint32).reshape(total, RESOLVED)
    finally:
        gl.release(ctx, resources)
    color = np.ascontiguousarray(records[:, 0]).view(np.uint8).reshape(total, 4)
    normal = np.ascontiguousarray(records[:, 1:4]).view(np.float32)
    return records[:, 5].copy(), color, normal, records[:, 4].copy()


def _program(ctx: Any, key: tuple, make: Any) -> Any:
    """A program kept with the context (``gl.session(ctx).attribute_programs``), made on first use."""
    programs = gl.session(ctx).attribute_programs
    if key not in programs:
        programs[key] = make()
    return programs[key]


def _set(program: Any, uniforms: dict[str, Any]) -> None:
    for name, value in uniforms.items():
        if name in program:
            program[name].value = value


def _compute_pass(ctx: Any, resources: list[Any], faces: np.ndarray, grid: Grid, defines: dict[str, int],
                  uniforms: dict[str, Any], timings: Timings, total: int, limit: int) -> None:
    """scan.comp.glsl (conservative: conservative.comp.glsl) with ATTRS over every column: the
    small triangles, then the queued large ones. Surface and solid list their samples there
    (DEFER) for attributes_samples.comp.glsl to add, one invocation each; the list starts with
    room for ``SAMPLES_PER_RECORD`` a record, and the scan runs again with room for every sample
    where it needs more (in one storage block of ``limit`` bytes; else the scan adds them itself)."""
    queue = ctx.buffer(np.zeros(2 + len(faces), np.uint32))
    resources.append(queue)
    queue.bind_to_storage_buffer(2)
    capacity = max(SAMPLES_PER_RECORD * total, MIN_SAMPLES)
    defer = not defines["CONSERVATIVE"] and 4 + 12 * capacity <= limit
    while True:
        samples = _scan(ctx, resources, queue, faces, grid, {**defines, "DEFER": int(defer)}, uniforms, timings,
                        capacity if defer else 0)
        if not defer or samples <= capacity:
            break
        capacity = samples  # the list was short: again, with room for all of them
        if 4 + 12 * capacity > limit:
            defer = False
    if not defer or samples == 0:
        return
    ctx.memory_barrier()
    adder = _program(ctx, ("samples", tuple(defines.items())), lambda: ctx.compute_shader(
        shader("attributes_samples.comp.glsl", {**defines, "DEFER": 2})))
    _set(adder, {**uniforms, "u_samples": samples})
    groups = -(-samples // 64)
    with timings.gpu_timed(ctx, f"attributes compute, {samples} samples"):
        gl.dispatch(adder, min(groups, 65535), -(-groups // 65535))


def _scan(ctx: Any, resources: list[Any], queue: Any, faces: np.ndarray, grid: Grid, defines: dict[str, int],
          uniforms: dict[str, Any], timings: Timings, capacity: int) -> int:
    """One run of the scan (the small triangles, then the queued large ones); with DEFER, the
    number of samples it found (listed up to ``capacity``), else 0."""
    queue.write(np.zeros(2, np.uint32))  # overflow, large_count
    extra: dict[str, Any] = {}
    if defines["DEFER"]:
        listed = ctx.buffer(reserve=4 + 12 * capacity)
        listed.write(np.zeros(1, np.uint32))
        listed.bind_to_storage_buffer(9)
        resources.append(listed)
        extra["u_sample_capacity"] = capacity
    source = "conservative.comp.glsl" if defines["CONSERVATIVE"] else "scan.comp.glsl"

    def program(large: int) -> Any:  # the large triangles' program is made only when some are queued
        made = _program(ctx, ("scan", large, tuple(defines.items())), lambda: ctx.compute_shader(
            shader(source, {**defines, "LARGE": large, "ATTRS": 1})))
        _set(made, {**uniforms, **extra, "u_origin": (0, 0), "u_size": (grid.width, grid.height),
                    "u_grid": (float(grid.width), float(grid.height)), "u_count": len(faces)})
        return made

    groups = -(-len(faces) // 64)
    with timings.gpu_timed(ctx, "attributes compute"):
        gl.dispatch(program(0), min(groups, 65535), -(-groups // 65535))
    ctx.memory_barrier()
    large = int(np.frombuffer(queue.read(size=8), dtype=np.uint32)[1])
    if large:
        with timings.gpu_timed(ctx, f"attributes compute, {large} large triangles"):
            gl.dispatch(program(1), min(large, 65535), -(-large // 65535))
    if not defines["DEFER"]:
        return 0
    ctx.memory_barrier()
    return int(np.frombuffer(listed.read(size=4), dtype=np.uint32)[0])


def _raster_pass(ctx: Any, resources: list[Any], grid: Grid, defines: dict[str, int], uniforms: dict[str, Any],
                 count: int, timings: Timings) -> None:
    """raster.vert.glsl + attributes.frag.glsl, tile by tile as ``RasterPath`` draws the words."""
    from .gl_voxelizer import GLVoxelizer

    raster = GLVoxelizer.of(ctx).raster_path
    if defines["CONSERVATIVE"]:  # the words pass's rectangles (conservative.geom.glsl), every triangle
        stages = {"vertex_shader": shader("conservative.vert.glsl"),
                  "geometry_shader": shader("conservative.geom.glsl", {"CULL_SMALL": 0, "ATTRS": 1}),
                  "fragment_shader": shader("attributes_conservative.frag.glsl", defines)}
    else:
        stages = {"vertex_shader": shader("raster.vert.glsl"),
                  "fragment_shader": shader("attributes.frag.glsl", defines)}
    program = _program(ctx, ("raster", tuple(defines.items())), lambda: ctx.program(**stages))
    _set(program, uniforms)
    tiles = list(raster.tiles(grid))
    size = (max(t[2] for t in tiles), max(t[3] for t in tiles))
    target = ctx.texture(size, 1, dtype="u1")
    gl.bind_default_framebuffer(ctx)
    fbo = ctx.framebuffer(color_attachments=[target])
    vao = ctx.vertex_array(program, [(resources[0], "3f", "in_grid")], index_buffer=resources[1],
                           index_element_size=4)
    resources += [vao, fbo, target]
    fbo.use()
    ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
    raster.logic.depth_clamp(True)
    for u0, v0, tw, th in tiles:
        ctx.viewport = (0, 0, tw, th)
        _set(program, {"u_tile": (float(u0), float(v0), float(tw), float(th)), "u_origin": (u0, v0)})
        with timings.gpu_timed(ctx, f"attributes raster tile {u0},{v0}"):
            vao.render(ctx.TRIANGLES, vertices=3 * count)
    gl.finish(ctx)
