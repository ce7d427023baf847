"""``voxelize --attributes``: colour, material and normal of every set voxel of a Slicemap.

``voxel_attributes(scene, slicemap, names)`` samples the scene's surface with the voxel rules of
the slicemap's mode (the CPU kernels of ``attributes_cpu``; see there for the sampling and the
averaging rules) and returns a ``VoxelAttributes``: one record per set voxel, in voxel order.
On the GL backend the same rules run on the GPU through the path that made the words
(``attributes_gl``; the CPU kernels are its oracle and take over where the context cannot).
The scene must be loaded with ``load_scene(..., attributes=True)``; its textures are decoded
here, and only when colour is asked for.
"""
from __future__ import annotations

import sys
from typing import Any, Iterable

import numpy as np

from ..errors import SlicemapError
from ..scene import Scene
from ..slicemap import NO_MATERIAL, Slicemap, VoxelAttributes, parse_attributes
from ..timings import Timings
from .prepare import grid_triangles, triangle_corners

#: Triangles per kernel call (bounds the float64 copies of the clipped triangles).
BLOCK = 1 << 18
#: The material majority is tallied in a dense (records x materials) int32 array up to this
#: many entries (256 MiB); beyond, from a list of (record, material) samples (``majority``).
TALLY_ENTRIES = 1 << 26


def _face_normals(scene: Scene) -> np.ndarray:
    """(F, 3) unit geometric normals (``attributes_cpu.face_normals``: numpy's cross and norm,
    term for term, without the (F, 3, 3) temporaries; its numpy twin where numba is not loaded)."""
    if "numba" in sys.modules:
        from .attributes_cpu import face_normals
    else:
        from .attributes_numpy import face_normals

    return face_normals(np.ascontiguousarray(scene.vertices, np.float64), np.ascontiguousarray(scene.faces, np.int64))


def _texture_tables(textures: list) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """(per-material texture index or -1, each distinct texture's texels as a flat uint8 array,
    (T, 6) int64 rows of byte offset (into the texels joined in that order), width, height,
    wrap_s, wrap_t, nearest)."""
    tex_of = np.full(max(len(textures), 1), -1, np.int64)
    chunks, info, offset = [], [], 0
    seen: dict[int, int] = {}
    for m, tex in enumerate(textures):
        if tex is None:
            continue
        key = id(tex.pixels)
        if key not in seen:
            seen[key] = len(info)
            h, w = tex.pixels.shape[:2]
            info.append((offset, w, h, tex.wrap_s, tex.wrap_t, int(tex.nearest)))
            chunks.append(tex.pixels.reshape(-1))
            offset += tex.pixels.size
        tex_of[m] = seen[key]
    return tex_of, chunks, np.array(info, np.int64).reshape(-1, 6) if info else np.zeros((1, 6), np.int64)


def voxel_attributes(scene: Scene, slicemap: Slicemap, names: Iterable[str], strict: bool = False,
                     timings: Timings | None = None, warnings: list[str] | None = None,
                     backend: str = "cpu", ctx: Any = None) -> VoxelAttributes:
    """The records of ``slicemap``'s set voxels (surface, solid or conservative mode, any grid).

    ``names``: some of 'color', 'normal', 'material'. ``strict``: a texture that cannot be read
    is an error rather than a warning (its material's factor colour is used otherwise).
    ``backend``: 'gl' samples on ``ctx`` through the GL path that made the words (``attributes_gl``;
    the CPU kernels where that context cannot), 'cpu' in numba.
    """
    from ..scene.textures import decode_textures
    from .attributes_numpy import SRGB_LUT, record_ranks

    names = parse_attributes(names)
    if scene.surface is None:
        raise SlicemapError("the scene was loaded without attributes (load_scene(..., attributes=True))")
    if slicemap.mode not in ("surface", "solid", "conservative"):
        raise SlicemapError(f"--attributes supports --mode surface, solid and conservative, not {slicemap.mode}")
    timings = timings if timings is not None else Timings()
    warnings = warnings if warnings is not None else []
    surface = scene.surface
    grid = slicemap.grid
    want_color = "color" in names
    with timings.timed("textures"):
        textures = decode_textures(surface.materials, scene.source or "scene", strict, warnings) if want_color \
            else [None] * len(surface.materials)
    tex_of, tex_chunks, tex_info = _texture_tables(textures)
    inputs = {"factors": np.array([m.factor for m in surface.materials], np.float64).reshape(-1, 4),
              "tex_of": tex_of, "tex_chunks": tex_chunks, "tex_info": tex_info, "lut": SRGB_LUT,
              "face_material": surface.face_material, "vertex_uv": surface.vertex_uv,
              "corner_index": surface.corner_index,
              "corner_color": surface.vertex_color,  # None: no vertex colours (1 everywhere)
              # unasked, the normal sums are not kept: zeros stand in (calloc pages, never written)
              "face_normal": _face_normals(scene) if "normal" in names else np.zeros((len(scene.faces), 3))}
    with timings.timed("attributes"):
        # what clipped triangles carry from their source face; None where nothing was clipped
        vertices, faces, carried = grid_triangles(scene, grid, lambda: _carry(len(scene.faces)))
        words = np.ascontiguousarray(slicemap.words)
        rank, _offsets, total = record_ranks(words)
    materials = len(surface.materials)
    found = None
    if backend == "gl" and ctx is not None:
        from .attributes_gl import gl_records
        from .gl_voxelizer import GLVoxelizer

        voxelizer = GLVoxelizer.of(ctx)
        path = voxelizer.last_path or ("compute" if voxelizer.uses_compute(slicemap.mode) else "raster")
        found = gl_records(ctx, path, vertices, faces, carried, grid, slicemap.mode, words, rank, total, inputs,
                           want_color, materials if "material" in names else 0, timings, "normal" in names)
    if found is None:
        from .attributes_numpy import records_numpy

        inputs["corner_uv"] = surface.corner_uv  # the CPU passes read UVs per corner
        # and every texel from one writable array (GL writes the textures into its buffer as they are)
        inputs["tex_data"] = np.concatenate(tex_chunks) if tex_chunks else np.zeros(4, np.uint8)

        with timings.timed("attributes"):
            # a small job in numpy rather than pay numba's start (~1 s) for milliseconds of work
            found = records_numpy(vertices, faces, carried, grid, slicemap.mode, words, rank, total, inputs,
                                  want_color, "material" in names, "normal" in names)
            if found is None:
                found = _cpu_records(vertices, faces, carried, grid, slicemap, words, rank, total, inputs,
                                     want_color, "material" in names)
    weight, color, normal, material = found
    coverage = np.minimum(weight, 2**32 - 1).astype(np.uint32)
    return VoxelAttributes(coverage, color if want_color else None, normal if "normal" in names else None,
                           material if "material" in names else None, [m.name for m in surface.materials])


def _carry(faces: int) -> np.ndarray:
    """(F, 3, 4) identity carry: per corner its barycentrics, then the face index."""
    carry = np.empty((faces, 3, 4))
    carry[:, :, :3] = np.eye(3)
    carry[:, :, 3] = np.arange(faces)[:, None]
    return carry


def _cpu_records(vertices: np.ndarray, faces: np.ndarray, carried: np.ndarray | None, grid: Any, slicemap: Slicemap,
                 words: np.ndarray, rank: np.ndarray, total: int, inputs: dict[str, np.ndarray], want_color: bool,
                 want_material: bool) -> tuple[np.ndarray, ...]:
    """(sample count, colour, normal, material or None) of every record, by the numba kernels:
    bands of rows in parallel with a dense material tally, else one serial pass that lists
    (record, material) samples."""
    from . import attributes_cpu as kernels
    from .attributes_conservative import accumulate_conservative, accumulate_conservative_bands
    from .conservative_cpu import BAND_ROWS, _bands, fitted_scale
    from ..jit import numba

    color_sum = np.zeros((total, 4))
    normal_sum = np.zeros((total, 3))
    weight = np.zeros(total)
    fitted = grid.column_range is not None
    ranges = np.ascontiguousarray(grid.column_range, np.float64) if fitted else np.zeros((2, 1, 1))
    materials = len(inputs["factors"])
    dense_tally = not want_material or total * materials <= TALLY_ENTRIES
    tally = np.zeros((total, materials) if dense_tally and want_material else (1, 0), np.int32)
    capacity = 0 if dense_tally else max(4 * total, 1 << 16)
    frag_rec, frag_mat = np.zeros(capacity, np.int64), np.zeros(capacity, np.int32)
    used = 0
    corners = vertices.astype(np.float64)
    conservative = slicemap.mode == "conservative"
    # the fitted conservative test's tolerance scale, of all the triangles (as the words had it)
    scale = fitted_scale(triangle_corners(corners, faces), grid.width, grid.height, grid.depth) if conservative and fitted else 1.0
    no_carry = np.zeros((1, 3, 4))
    corner_color = inputs["corner_color"]
    if corner_color is None:  # the kernels read every corner's colour: 1 without vertex colours
        corner_color = np.ones((len(inputs["face_material"]), 3, 4))
    for start in range(0, len(faces), BLOCK):
        tris = kernels.gather(corners, faces, start, min(start + BLOCK, len(faces)))
        block = no_carry if carried is None else np.ascontiguousarray(carried[start:start + BLOCK])
        face_base = start if carried is None else -1  # nothing clipped: triangle t is face face_base + t
        head = (block, face_base, grid.width, grid.height, grid.depth) + ((fitted, ranges, scale) if conservative else (
            slicemap.mode == "solid", float(grid.eye_linear_ratio), fitted, ranges)) + (words, rank)
        tables = (inputs["face_material"], inputs["corner_uv"], corner_color, inputs["face_normal"],
                  inputs["factors"], inputs["tex_of"], inputs["tex_data"], inputs["tex_info"], inputs["lut"],
                  want_color, color_sum, normal_sum, weight, tally)
        if not capacity and not (conservative and fitted):
            order, offsets = _bands(tris, grid.height, BAND_ROWS)
            workers = max(1, min(numba.get_num_threads(), len(offsets) - 1))
            bands = accumulate_conservative_bands if conservative else kernels.accumulate_bands
            bands(tris, order, offsets, BAND_ROWS, workers, *head, *tables)
            continue
        serial = accumulate_conservative if conservative else kernels.accumulate
        everything = (tris, np.arange(len(tris)), 0, len(tris), 0, grid.height)
        saved = (color_sum.copy(), normal_sum.copy(), weight.copy()) if capacity else None
        while True:
            n = serial(*everything, *head, *tables, frag_rec[used:], frag_mat[used:])
            if not capacity or used + n <= capacity:
                break
            capacity = 2 * (used + n)  # the material list overflowed: grow, redo the block
            frag_rec = np.concatenate([frag_rec[:used], np.zeros(capacity - used, np.int64)])
            frag_mat = np.concatenate([frag_mat[:used], np.zeros(capacity - used, np.int32)])
            color_sum[...], normal_sum[...], weight[...] = saved
        used += n if capacity else 0
    color = np.zeros((total, 4), np.uint8)
    normal = np.zeros((total, 3), np.float32)
    material = np.full(total, NO_MATERIAL, np.uint32)
    from .attributes_numpy import srgb8_table

    thresholds, base, _steps = srgb8_table()
    kernels.resolve(color_sum, normal_sum, weight, tally, thresholds, base, color, normal, material)
    if not want_material:
        return weight, color, normal, None
    if not dense_tally:
        material = majority(frag_rec[:used], frag_mat[:used], total)
    return weight, color, normal, material


def majority(frag_rec: np.ndarray, frag_mat: np.ndarray, total: int) -> np.ndarray:
    """Per record the most frequent material of its samples, ties to the lower index."""
    out = np.full(total, NO_MATERIAL, np.uint32)
    if len(frag_rec) == 0:
        return out
    span = int(frag_mat.max()) + 1
    keys, counts = np.unique(frag_rec * span + frag_mat, return_counts=True)
    rec, mat = keys // span, keys % span
    order = np.lexsort((mat, -counts, rec))  # by record, then most samples, then lower index
    first = np.ones(len(order), bool)
    first[1:] = rec[order][1:] != rec[order][:-1]
    chosen = order[first]
    out[rec[chosen]] = mat[chosen].astype(np.uint32)
    return out


def fill_interior(slicemap: Slicemap) -> VoxelAttributes:
    """``--fill-attributes``: every record no sample reached (coverage 0, a solid's interior)
    takes the values of the nearest sampled record (Euclidean distance between voxel indices;
    scipy's KD-tree breaks ties). Coverage stays 0, so filled records remain recognisable."""
    from scipy.spatial import cKDTree

    from ..slicemap import record_voxels

    attrs = slicemap.attributes
    assert attrs is not None
    sampled = attrs.coverage > 0
    if sampled.all() or not sampled.any():
        return attrs
    ijk = record_voxels(slicemap.words)
    _, nearest = cKDTree(ijk[sampled]).query(ijk[~sampled], k=1)
    source = np.nonzero(sampled)[0][nearest]
    out = VoxelAttributes(attrs.coverage.copy(), None, None, None, list(attrs.materials))
    for name in attrs.names:
        values = getattr(attrs, name).copy()
        values[~sampled] = values[source]
        setattr(out, name, values)
    return out
