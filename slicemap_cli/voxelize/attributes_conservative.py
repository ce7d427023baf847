"""``voxelize --attributes`` in conservative mode on the CPU (numba): the oracle of the GL path.

Conservative mode sets every voxel whose closed box a triangle touches (``conservative_cpu``,
the exact separating-axis test). Here each such *contact* (triangle, voxel) is one sample of
weight one, found by that same test (so the voxels that get samples are exactly the voxels the
words have): per triangle, the columns of its bounding box that pass the column axes, and in
each the run of slices ``conservative_cpu._column_run`` gives.

The sample is taken at the point of the triangle nearest the voxel's centre (i + 1/2, j + 1/2,
k + 1/2), in grid coordinates (Ericson, *Real-Time Collision Detection*, 5.1.5: the Voronoi
regions of the corners and edges, else the projection onto the plane). For a voxel on a face
that is the orthogonal projection of its centre onto the face, the texel "under the voxel".
Colour, normal and material at that point follow ``attributes_cpu`` (factor x texture x vertex
colour, linear; the face's geometric normal; its material), and the per-voxel rules are the same:
colour and normal are the means over the voxel's samples (every contact weighs one, so a voxel's
coverage is the number of triangles touching it), the material the most frequent, ties to the
lower index.

On a fitted grid the contacts are ``conservative_cpu._fitted_kernel``'s (the triangle's depth range
inside each closed column against the column's slabs) and a voxel's centre is its slab's middle in
base slices; that pass is serial (``accumulate_conservative`` with ``fitted``).
"""
from __future__ import annotations

import numpy as np

from ..jit import njit, prange
from .attributes_cpu import _add, _record, sample_color, source_face
from .conservative_cpu import (_AXES, _SPAN_MIN_WIDTH, _column_run, _column_w_span, _passes, _row_span, slab_run,
                               triangle_box)


@njit(cache=True)
def closest_point(tris, t, pu, pv, pw):
    """Barycentrics (l0, l1, l2) in triangle ``t`` of its point nearest (pu, pv, pw)."""
    au, av, aw = tris[t, 0, 0], tris[t, 0, 1], tris[t, 0, 2]
    abu, abv, abw = tris[t, 1, 0] - au, tris[t, 1, 1] - av, tris[t, 1, 2] - aw
    acu, acv, acw = tris[t, 2, 0] - au, tris[t, 2, 1] - av, tris[t, 2, 2] - aw
    apu, apv, apw = pu - au, pv - av, pw - aw
    d1 = abu * apu + abv * apv + abw * apw
    d2 = acu * apu + acv * apv + acw * apw
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpu, bpv, bpw = apu - abu, apv - abv, apw - abw
    d3 = abu * bpu + abv * bpv + abw * bpw
    d4 = acu * bpu + acv * bpv + acw * bpw
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        s = d1 / (d1 - d3) if d1 - d3 > 0.0 else 0.0
        return 1.0 - s, s, 0.0
    cpu_, cpv, cpw = apu - acu, apv - acv, apw - acw
    d5 = abu * cpu_ + abv * cpv + abw * cpw
    d6 = acu * cpu_ + acv * cpv + acw * cpw
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        s = d2 / (d2 - d6) if d2 - d6 > 0.0 else 0.0
        return 1.0 - s, 0.0, s
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        span = (d4 - d3) + (d5 - d6)
        s = (d4 - d3) / span if span > 0.0 else 0.0
        return 0.0, 1.0 - s, s
    denom = va + vb + vc
    if not denom > 0.0:  # a degenerate triangle that no region above took
        return 1.0, 0.0, 0.0
    l1 = vb / denom
    l2 = vc / denom
    return 1.0 - l1 - l2, l1, l2


@njit(cache=True)
def _fitted_triangle(tris, t, f, mat, normal, carried, face_base, width, height, depth, ranges, scale, words, rank,
                     corner_uv, corner_color, factors, tex_of, tex_data, tex_info, lut, want_color, color_sum,
                     normal_sum, weight, tally, frag_rec, frag_mat, n, bufs, color, tex):
    """The contacts of triangle ``t`` on a fitted grid (``conservative_cpu._fitted_kernel``'s
    test: the triangle's depth range inside the closed column against each column's slabs); the
    voxel's centre is its slab's middle, in base slices. Returns the running contact count."""
    tri = tris[t]
    for c in range(3):
        for a in range(3):
            if not np.isfinite(tri[c, a]):
                return n
    tol = 1e-9 * scale
    i0 = max(int(np.ceil(min(tri[0, 0], tri[1, 0], tri[2, 0]) - tol)) - 1, 0)
    i1 = min(int(np.floor(max(tri[0, 0], tri[1, 0], tri[2, 0]) + tol)), width - 1)
    j0 = max(int(np.ceil(min(tri[0, 1], tri[1, 1], tri[2, 1]) - tol)) - 1, 0)
    j1 = min(int(np.floor(max(tri[0, 1], tri[1, 1], tri[2, 1]) + tol)), height - 1)
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            ok, w_lo, w_hi = _column_w_span(tri, i, j, tol, bufs)
            if not ok or w_hi < -tol or w_lo > depth + tol:
                continue
            near = ranges[0, j, i]
            far = ranges[1, j, i]
            if not (far > near):
                continue
            k0, k1 = slab_run(near, far, depth, w_lo, w_hi, tol)
            step = (far - near) / depth
            for k in range(k0, k1 + 1):
                r = _record(words, rank, k, j, i)
                if r < 0:
                    continue
                if want_color:
                    l0, l1, l2 = closest_point(tris, t, i + 0.5, j + 0.5, near + (k + 0.5) * step)
                    sample_color(t, f, mat, l0, l1, l2, carried, face_base, corner_uv, corner_color, factors, tex_of,
                                 tex_data, tex_info, lut, color, tex)
                n = _add(r, color, normal, mat, color_sum, normal_sum, weight, tally, frag_rec, frag_mat, n)
    return n


@njit(cache=True)
def accumulate_conservative(tris, order, first, last, j_lo, j_hi, carried, face_base, width, height, depth, fitted,
                            ranges, scale, words, rank, face_material, corner_uv, corner_color, face_normal, factors,
                            tex_of, tex_data, tex_info, lut, want_color, color_sum, normal_sum, weight, tally,
                            frag_rec, frag_mat):
    """Add the samples of triangles ``order[first:last]``'s contacts in rows j_lo..j_hi - 1 into
    the per-record sums (arguments as ``attributes_cpu.accumulate``); returns the contact count.
    ``fitted``: a fitted grid of column ``ranges`` (2, H, W), every row, whatever j_lo and j_hi
    say; ``scale``: ``conservative_cpu.fitted_scale`` of all the triangles."""
    ax = np.zeros((_AXES, 8))
    col_idx = np.zeros(_AXES, np.int64)
    w_idx = np.zeros(_AXES, np.int64)
    bufs = np.empty((6, 8))
    color = np.ones(4)
    tex = np.ones(4)
    normal = np.zeros(3)
    n = 0
    for o in range(first, last):
        t = order[o]
        f = source_face(carried, face_base, t)
        mat = face_material[f]
        for c in range(3):
            normal[c] = face_normal[f, c]
        if fitted:
            n = _fitted_triangle(tris, t, f, mat, normal, carried, face_base, width, height, depth, ranges, scale,
                                 words, rank, corner_uv, corner_color, factors, tex_of, tex_data, tex_info, lut,
                                 want_color, color_sum, normal_sum, weight, tally, frag_rec, frag_mat, n, bufs, color,
                                 tex)
            continue
        ok, i0, i1, j0, j1, kw0, kw1, scale_t, n_col, n_w = triangle_box(tris, t, j_lo, j_hi, width, height, depth,
                                                                         ax, col_idx, w_idx)
        if not ok:
            continue
        wide = i1 - i0 >= _SPAN_MIN_WIDTH
        for j in range(j0, j1 + 1):
            cv = j + 0.5
            a, b = i0, i1
            if wide:
                a, b = _row_span(ax, col_idx, n_col, cv, i0, i1, scale_t)
            for i in range(a, b + 1):
                cu = i + 0.5
                if not _passes(ax, col_idx, n_col, cu, cv, 0.0):
                    continue
                k0, k1 = _column_run(ax, w_idx, n_w, cu, cv, kw0, kw1)
                for k in range(k0, k1 + 1):
                    r = _record(words, rank, k, j, i)
                    if r < 0:
                        continue
                    if want_color:
                        l0, l1, l2 = closest_point(tris, t, cu, cv, k + 0.5)
                        sample_color(t, f, mat, l0, l1, l2, carried, face_base, corner_uv, corner_color, factors,
                                     tex_of, tex_data, tex_info, lut, color, tex)
                    n = _add(r, color, normal, mat, color_sum, normal_sum, weight, tally, frag_rec, frag_mat, n)
    return n


@njit(cache=True, parallel=True)
def accumulate_conservative_bands(tris, order, offsets, band_rows, workers, carried, face_base, width, height, depth,
                                  fitted, ranges, scale, words, rank, face_material, corner_uv, corner_color,
                                  face_normal, factors, tex_of, tex_data, tex_info, lut, want_color, color_sum,
                                  normal_sum, weight, tally):
    """``accumulate_conservative`` over bands of rows in parallel (as
    ``attributes_cpu.accumulate_bands``: the same sums; dense material tally only)."""
    bands = offsets.shape[0] - 1
    counts = np.zeros(workers, np.int64)
    none_rec = np.zeros(0, np.int64)
    none_mat = np.zeros(0, np.int32)
    for wk in prange(workers):
        for b in range(wk, bands, workers):
            j_lo = b * band_rows
            counts[wk] += accumulate_conservative(
                tris, order, offsets[b], offsets[b + 1], j_lo, min(
                    j_lo + band_rows, height), carried, face_base, width, height,
                depth, fitted, ranges, scale, words, rank, face_material, corner_uv, corner_color, face_normal, factors, tex_of, tex_data,
                tex_info, lut, want_color, color_sum, normal_sum, weight, tally, none_rec, none_mat)
    return counts.sum()
