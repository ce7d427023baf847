"""Colour, material and normal per set voxel on the CPU (numba): the oracle of the GL path.

Each fragment of the voxel rules in ``cpu`` (a covered pixel centre of a triangle, with its
depth) is one *sample* of what the surface looks like there, of weight one pixel of projected
coverage. The sample lands in the voxel the fragment set (surface), or, in solid mode, in each
set voxel of the two slices whose centres straddle the crossing (the surface voxels of the
solid). At the sample:

- barycentrics of the pixel centre in the (clipped, grid-space) triangle give the point of the
  source face (``prepare.grid_triangles`` carries the face index and its barycentrics through
  the clipping);
- colour = material factor x texture x vertex colour, all linear. The texture is sampled at the
  interpolated UV with one tap (no mipmaps): bilinear between the four nearest texel centres,
  or the nearest texel when the sampler's magFilter is NEAREST; wrap per glTF sampler (REPEAT,
  CLAMP_TO_EDGE, MIRRORED_REPEAT); texels are decoded from sRGB to linear before filtering,
  as an sRGB texture on a GPU is; alpha is linear;
- normal = the source face's geometric unit normal (world space, glTF winding);
- material = the face's material index.

Per voxel: colour and normal are the coverage-weighted means (here: the mean over its samples;
the normal then renormalised), the material the most frequent, ties to the lower index.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import njit, prange
from ..slicemap import linear_to_srgb8, srgb_to_linear  # noqa: F401 - re-exported
from ..scene.materials import CLAMP_TO_EDGE, MIRRORED_REPEAT
from .attributes_numpy import SRGB_LUT  # noqa: F401 - re-exported
from .cpu import _SPAN_MIN_WIDTH, _row_span, covers, eye_linear, fitted_depth, pixel_range, triangle_setup


@njit(cache=True)
def _wrap(i, n, mode):
    if 0 <= i < n:  # inside the texture: every mode leaves it (and no integer division)
        return i
    if mode == CLAMP_TO_EDGE:
        return min(max(i, 0), n - 1)
    if mode == MIRRORED_REPEAT:
        m = i % (2 * n)
        if m < 0:
            m += 2 * n
        return 2 * n - 1 - m if m >= n else m
    m = i % n
    return m + n if m < 0 else m


@njit(cache=True)
def _texel(data, offset, w, x, y, c, lut):
    v = data[offset + (y * w + x) * 4 + c]
    return lut[v] if c < 3 else v / 255.0


@njit(cache=True)
def sample_texture(data, offset, w, h, wrap_s, wrap_t, nearest, u, v, lut, out):
    """Linear RGBA of one texture at (u, v) into ``out`` (4,)."""
    if nearest:
        x = _wrap(int(math.floor(u * w)), w, wrap_s)
        y = _wrap(int(math.floor(v * h)), h, wrap_t)
        for c in range(4):
            out[c] = _texel(data, offset, w, x, y, c, lut)
        return
    fx = u * w - 0.5
    fy = v * h - 0.5
    x0 = math.floor(fx)
    y0 = math.floor(fy)
    ax = fx - x0
    ay = fy - y0
    xa = _wrap(int(x0), w, wrap_s)
    xb = _wrap(int(x0) + 1, w, wrap_s)
    ya = _wrap(int(y0), h, wrap_t)
    yb = _wrap(int(y0) + 1, h, wrap_t)
    p00 = offset + (ya * w + xa) * 4
    p10 = offset + (ya * w + xb) * 4
    p01 = offset + (yb * w + xa) * 4
    p11 = offset + (yb * w + xb) * 4
    for c in range(4):
        if c < 3:
            t00, t10, t01, t11 = lut[data[p00 + c]], lut[data[p10 + c]], lut[data[p01 + c]], lut[data[p11 + c]]
        else:
            t00, t10, t01, t11 = data[p00 + c] / 255.0, data[p10 + c] / 255.0, data[p01 + c] / 255.0, data[p11 + c] / 255.0
        top = (1.0 - ax) * t00 + ax * t10
        bottom = (1.0 - ax) * t01 + ax * t11
        out[c] = (1.0 - ay) * top + ay * bottom


@njit(cache=True)
def _popcount(x):
    """Set bits of a 32-bit value (SWAR)."""
    x = np.uint64(x) & np.uint64(0xFFFFFFFF)
    x = x - ((x >> np.uint64(1)) & np.uint64(0x55555555))
    x = (x & np.uint64(0x33333333)) + ((x >> np.uint64(2)) & np.uint64(0x33333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F)
    return int(((x * np.uint64(0x01010101)) & np.uint64(0xFFFFFFFF)) >> np.uint64(24))


@njit(cache=True)
def _record(words, rank, k, j, i):
    """Record index of voxel (i, j, k), or -1 when it is not set."""
    q = k >> 5
    b = k & 31
    word = np.uint64(words[q, j, i])
    if not (word >> np.uint64(b)) & np.uint64(1):
        return -1
    return rank[q, j, i] + _popcount(word & ((np.uint64(1) << np.uint64(b)) - np.uint64(1)))


@njit(cache=True)
def _add(r, color, normal, mat, color_sum, normal_sum, weight, tally, frag_rec, frag_mat, n):
    for c in range(4):
        color_sum[r, c] += color[c]
    for c in range(3):
        normal_sum[r, c] += normal[c]
    weight[r] += 1.0
    if mat < tally.shape[1]:  # a dense (N, M) material tally
        tally[r, mat] += 1
    elif n < len(frag_rec):  # else the list of (record, material), reduced by ``majority``
        frag_rec[n] = r
        frag_mat[n] = mat
    return n + 1


@njit(cache=True)
def source_face(carried, face_base, t):
    """The scene face clipped triangle ``t`` came from: ``face_base + t`` where nothing was
    clipped (``face_base`` >= 0, ``carried`` unused), else the index ``carried`` holds."""
    if face_base >= 0:
        return face_base + t
    return int(carried[t, 0, 3] + 0.5)


@njit(cache=True)
def sample_color(t, f, mat, l0, l1, l2, carried, face_base, corner_uv, corner_color, factors, tex_of, tex_data,
                 tex_info, lut, color, tex):
    """Linear RGBA into ``color`` (4,) at barycentrics (l0, l1, l2) of clipped triangle ``t``
    (source face ``f``, material ``mat``): factor x vertex colour x texture. Where nothing was
    clipped (``face_base`` >= 0) the source barycentrics are (l0, l1, l2) themselves: the
    identity rows of ``carried`` give l0 * 1 + l1 * 0 + l2 * 0 = l0 (the sign of a zero aside,
    which no sum from +0.0 keeps), so the same sums."""
    uu = 0.0
    vv = 0.0
    vc0 = 0.0
    vc1 = 0.0
    vc2 = 0.0
    vc3 = 0.0
    for c in range(4):
        color[c] = factors[mat, c]
    for m in range(3):  # each sum in the order of the corners
        if face_base >= 0:
            bm = l0 if m == 0 else (l1 if m == 1 else l2)
        else:
            bm = l0 * carried[t, 0, m] + l1 * carried[t, 1, m] + l2 * carried[t, 2, m]
        uu += bm * corner_uv[f, m, 0]
        vv += bm * corner_uv[f, m, 1]
        vc0 += bm * corner_color[f, m, 0]
        vc1 += bm * corner_color[f, m, 1]
        vc2 += bm * corner_color[f, m, 2]
        vc3 += bm * corner_color[f, m, 3]
    color[0] *= vc0
    color[1] *= vc1
    color[2] *= vc2
    color[3] *= vc3
    ti = tex_of[mat]
    if ti >= 0:
        sample_texture(tex_data, tex_info[ti, 0], tex_info[ti, 1], tex_info[ti, 2], tex_info[ti, 3],
                       tex_info[ti, 4], tex_info[ti, 5] != 0, uu, vv, lut, tex)
        for c in range(4):
            color[c] *= tex[c]


@njit(cache=True)
def accumulate(tris, order, first, last, j_lo, j_hi, carried, face_base, width, height, depth, solid, ratio, fitted,
               ranges, words, rank, face_material, corner_uv, corner_color, face_normal, factors, tex_of, tex_data,
               tex_info, lut, want_color, color_sum, normal_sum, weight, tally, frag_rec, frag_mat):
    """Add the samples of triangles ``order[first:last]``'s fragments in rows j_lo..j_hi - 1
    into the per-record sums; returns the fragment count (the material list
    ``frag_rec``/``frag_mat`` holds the first len(frag_rec) of them)."""
    edges = np.zeros((3, 5))
    color = np.ones(4)
    tex = np.ones(4)
    normal = np.zeros(3)
    n = 0
    for o in range(first, last):
        t = order[o]
        ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax = triangle_setup(tris, t, edges)
        if not ok:
            continue
        i0, i1 = pixel_range(u0, u1, width)
        j0, j1 = pixel_range(v0, v1, height)
        j0 = max(j0, j_lo)
        j1 = min(j1, j_hi - 1)
        if i0 > i1 or j0 > j1:
            continue
        bu = tris[t, 1, 0] - au
        bv = tris[t, 1, 1] - av
        cu = tris[t, 2, 0] - au
        cv = tris[t, 2, 1] - av
        area = bu * cv - bv * cu
        f = source_face(carried, face_base, t)
        mat = face_material[f]
        for c in range(3):
            normal[c] = face_normal[f, c]
        wide = u1 - u0 > _SPAN_MIN_WIDTH
        for j in range(j0, j1 + 1):
            y = j + 0.5
            a, b = i0, i1
            if wide:
                a, b = _row_span(edges, y, i0, i1)
            for i in range(a, b + 1):
                x = i + 0.5
                if not covers(edges, x, y):
                    continue
                w = eye_linear(aw + gu * (x - au) + gv * (y - av), depth, ratio)
                if fitted:
                    near = ranges[0, j, i]
                    far = ranges[1, j, i]
                    if not (far > near) or w != w:
                        continue
                    if not solid and not (w >= 0.0 and w <= depth):
                        continue
                    w = fitted_depth(w, near, far, depth)
                if solid:
                    ks = min(max(np.floor(w - 0.5) + 1.0, 0.0), float(depth))
                    if not (ks == ks):
                        continue
                    k_lo = int(ks) - 1
                    k_hi = int(ks)
                else:
                    if not (w >= 0.0 and w <= depth):
                        continue
                    k_lo = min(int(np.floor(w)), depth - 1)
                    k_hi = k_lo
                if want_color:
                    l1 = ((x - au) * cv - (y - av) * cu) / area
                    l2 = (bu * (y - av) - bv * (x - au)) / area
                    l0 = 1.0 - l1 - l2
                    sample_color(t, f, mat, l0, l1, l2, carried, face_base, corner_uv, corner_color, factors,
                                 tex_of, tex_data, tex_info, lut, color, tex)
                for k in range(k_lo, k_hi + 1):
                    if k < 0 or k >= depth:
                        continue
                    r = _record(words, rank, k, j, i)
                    if r >= 0:
                        n = _add(r, color, normal, mat, color_sum, normal_sum, weight, tally, frag_rec, frag_mat, n)
    return n


@njit(cache=True)
def gather(corners, faces, start, stop):
    """(stop - start, 3, 3) float64 corners of faces start..stop - 1 (``corners[faces[start:stop]]``)."""
    out = np.empty((stop - start, 3, 3))
    for t in range(start, stop):
        for c in range(3):
            v = faces[t, c]
            for k in range(3):
                out[t - start, c, k] = corners[v, k]
    return out


@njit(cache=True)
def face_normals(vertices, faces):
    """(F, 3) float64 unit geometric normals (v1 - v0) x (v2 - v0) / |...| (glTF winding), zeros
    for degenerate faces; numpy's cross and norm, term for term."""
    out = np.zeros((faces.shape[0], 3))
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e0 = vertices[b, 0] - vertices[a, 0]
        e1 = vertices[b, 1] - vertices[a, 1]
        e2 = vertices[b, 2] - vertices[a, 2]
        g0 = vertices[c, 0] - vertices[a, 0]
        g1 = vertices[c, 1] - vertices[a, 1]
        g2 = vertices[c, 2] - vertices[a, 2]
        n0 = e1 * g2 - e2 * g1
        n1 = e2 * g0 - e0 * g2
        n2 = e0 * g1 - e1 * g0
        length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if length > 0:
            out[f, 0] = n0 / length
            out[f, 1] = n1 / length
            out[f, 2] = n2 / length
    return out


@njit(cache=True, parallel=True)
def accumulate_bands(tris, order, offsets, band_rows, workers, carried, face_base, width, height, depth, solid, ratio,
                     fitted, ranges, words, rank, face_material, corner_uv, corner_color, face_normal, factors,
                     tex_of, tex_data, tex_info, lut, want_color, color_sum, normal_sum, weight, tally):
    """``accumulate`` over bands of rows in parallel (``conservative_cpu._bands``: band b's
    triangles, in their order, are order[offsets[b]:offsets[b + 1]]). Records are in row order,
    so no two bands add into the same record, and each record gets its samples in triangle
    order, as the serial pass adds them: the same sums. Dense material tally only."""
    bands = offsets.shape[0] - 1
    counts = np.zeros(workers, np.int64)
    none_rec = np.zeros(0, np.int64)
    none_mat = np.zeros(0, np.int32)
    for wk in prange(workers):
        for b in range(wk, bands, workers):
            j_lo = b * band_rows
            counts[wk] += accumulate(tris, order, offsets[b], offsets[b + 1], j_lo, min(j_lo + band_rows, height),
                                     carried, face_base, width, height, depth, solid, ratio, fitted, ranges, words,
                                     rank, face_material, corner_uv, corner_color, face_normal, factors, tex_of,
                                     tex_data, tex_info, lut, want_color, color_sum, normal_sum, weight, tally,
                                     none_rec, none_mat)
    return counts.sum()


@njit(cache=True)
def srgb8(x, thresholds, base, buckets):
    """8-bit sRGB byte of a clamped linear value: the thresholds at or below it, from its
    bucket's lower end (``attributes_numpy.srgb8_table``; x ** (1 / 2.4) before, the same bytes)."""
    if not (x >= 0.0 and x <= 1.0):  # NaN (a NaN factor): no table index
        return 0
    byte = base[int(x * buckets)]
    while x >= thresholds[byte]:
        byte += 1
    return byte


@njit(cache=True, parallel=True)
def resolve(color_sum, normal_sum, weight, tally, thresholds, base, color_out, normal_out, material_out):
    """Means -> 8-bit sRGB + alpha (``srgb8``: ``thresholds``, ``base`` from
    ``attributes_numpy.srgb8_table``), unit normals (zeros where no sample landed) and, from a
    dense (N, M) ``tally`` (M > 0), the majority material (ties to the lower index; NO_MATERIAL
    where no sample landed) into ``material_out``, records in parallel."""
    buckets = len(base) - 1
    for r in prange(len(weight)):
        w = weight[r]
        if w <= 0.0:
            continue
        for c in range(4):
            x = min(max(color_sum[r, c] / w, 0.0), 1.0)
            if c < 3:
                color_out[r, c] = np.uint8(srgb8(x, thresholds, base, buckets))
            else:
                color_out[r, c] = np.uint8(math.floor(x * 255.0 + 0.5))
        length = math.sqrt(normal_sum[r, 0] ** 2 + normal_sum[r, 1] ** 2 + normal_sum[r, 2] ** 2)
        if length > 0.0:
            for c in range(3):
                normal_out[r, c] = normal_sum[r, c] / length
        best = 0
        for m in range(tally.shape[1]):
            if tally[r, m] > best:
                best = tally[r, m]
                material_out[r] = m


@njit(cache=True, parallel=True)
def _column_offsets(words):
    """(H, W) int64 records before column (j, i) (voxel order), and the total."""
    nq, h, w = words.shape
    counts = np.zeros((h, w), np.int64)
    for j in prange(h):  # memory order: word q's row j, then the next word's
        for q in range(nq):
            for i in range(w):
                if words[q, j, i] != 0:  # most words of a surface are empty
                    counts[j, i] += _popcount(words[q, j, i])
    offsets = np.zeros((h, w), np.int64)
    total = 0
    for j in range(h):
        for i in range(w):
            offsets[j, i] = total
            total += counts[j, i]
    return offsets, total


@njit(cache=True, parallel=True)
def _fill_ranks(words, offsets, rank):
    nq, h, w = words.shape
    for j in prange(h):
        for i in range(w):
            rank[0, j, i] = offsets[j, i]
        for q in range(1, nq):
            for i in range(w):
                below = words[q - 1, j, i]
                rank[q, j, i] = rank[q - 1, j, i] + (_popcount(below) if below != 0 else 0)


def record_ranks(words: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``attributes_numpy.record_ranks`` (which calls this where numba is loaded) in numba."""
    offsets, total = _column_offsets(words)
    rank = np.empty(words.shape, np.int32 if total < 2**31 else np.int64)
    _fill_ranks(words, offsets, rank)
    return rank, offsets, int(total)
