"""Exact conservative voxelization on the CPU: every voxel a triangle touches.

Input is triangles in grid coordinates, ``tri_grid`` of shape (F, 3, 3) float64 holding (u, v, w)
per vertex, as :func:`slicemap_cli.voxelize.grid_triangles` makes them. Output is slicemap words
of shape (D/32, H, W) uint32: bit ``k % 32`` of ``words[k // 32, j, i]`` is voxel (i, j, k).

The rule
--------
Voxel (i, j, k) is set when its *closed* box [i, i+1] x [j, j+1] x [k, k+1] intersects a
(closed) triangle, for 0 <= i < W, 0 <= j < H, 0 <= k < D. So:

- geometry exactly on a face between two voxels touches both, on an edge all four, on a corner
  all eight (an axis-aligned box with its faces on voxel boundaries gives a shell two voxels
  thick across each face);
- geometry on the grid's far faces (u == W, v == H or w == D) touches the last voxel, geometry on
  the near faces (u == 0, ...) the first; voxels outside the grid are never set;
- a zero-area triangle (a segment or a point) sets the voxels the segment or point touches;
  triangles with a non-finite coordinate set nothing.

Intersection is decided by the separating axis test of Akenine-Moller (2001): the box and the
triangle are disjoint exactly when their projections are disjoint on one of 13 axes, the 3 box
axes, the triangle normal ``n = e0 x e1`` and the 9 cross products ``x_a x e_m`` of a box axis
with a triangle edge ``e_m`` (``e0 = v1 - v0``, ``e1 = v2 - v1``, ``e2 = v0 - v2``). With box
centre c, half size 1/2 and ``r = (|a_u| + |a_v| + |a_w|) / 2``, axis a separates when
``c . a < min_m(v_m . a) - r`` or ``c . a > max_m(v_m . a) + r``; a zero axis (from a zero edge
or a zero normal) separates nothing. Evaluated in float64: exact when every coordinate is a
multiple of 2**-p below 2**q with p + q <= 16 (e.g. 1/16 below 4096: the products of the normal
test need about three times that many bits). Otherwise it is rounded, and an exact contact (a
triangle lying in a voxel boundary plane) would go either way by rounding: each axis therefore
accepts a separation up to ``1e-9 * 2r * scale`` (scale: the largest coordinate or grid size),
so contacts count as touching for any coordinates, as the closed-box rule says.

Algorithm
---------
Per triangle, over the columns of its bounding box only: the axes without a w component (the
three ``x_w x e_m``, and any other whose w component is 0) decide whether the triangle touches
column (i, j); each remaining axis bounds k to an interval, and since the part of the triangle
inside the column is convex their intersection is the run of slices to set, written a word at a
time. The intervals
are computed with a division and widened by a rounding margin, then trimmed at both ends with
the exact axis test, so the result is the test above, voxel for voxel. Wide triangles first
narrow each row to the columns their edges allow. Rows are split into bands processed in
parallel (numba ``prange``), each band writing only its own rows, so no two threads write the
same word.

numba-compiled (``cache=True``). No GL, no click.
"""
from __future__ import annotations

import math

import numpy as np

from ..grid import WORD_BITS
from ..jit import njit, numba, prange
from .cpu import check_triangles, column_ranges

#: Axes per triangle besides the 3 box axes: 3 x_w x e_m, the normal, 3 x_u x e_m, 3 x_v x e_m.
_AXES = 10

#: Columns of the bounding box above which a row is first narrowed to its edges' span.
_SPAN_MIN_WIDTH = 4

#: Rows per band of the parallel loop: small enough that two threads share the work evenly,
#: large enough that few triangles are set up twice (once per band they cross).
BAND_ROWS = 16

# Relative rounding margin of the interval estimates (float64 rounding is ~1e-16; the estimate
# only has to contain the exact test's decision boundary, which the exact trim then finds).
_MARGIN = 1e-9


@njit(cache=True)
def _setup(tris, t, scale, ax, col_idx, w_idx):
    """Per-triangle axes. Fills ``ax`` (10, 8): a_u, a_v, a_w, lo, hi, margin, 1/a_w, tolerance.

    Axis a passes for box centre c when ``lo <= c . a <= hi``; ``col_idx[:n_col]`` lists the
    axes with a_w == 0, ``w_idx[:n_w]`` the others. ``scale`` bounds any coordinate a dot
    product sees (for the rounding margin). Returns (ok, n_col, n_w); not ok on overflow.
    """
    for m in range(3):
        n = (m + 1) % 3
        eu = tris[t, n, 0] - tris[t, m, 0]
        ev = tris[t, n, 1] - tris[t, m, 1]
        ew = tris[t, n, 2] - tris[t, m, 2]
        # x_w x e_m = (-e.v, e.u, 0)
        ax[m, 0] = -ev
        ax[m, 1] = eu
        ax[m, 2] = 0.0
        # x_u x e_m = (0, -e.w, e.v)
        ax[4 + m, 0] = 0.0
        ax[4 + m, 1] = -ew
        ax[4 + m, 2] = ev
        # x_v x e_m = (e.w, 0, -e.u)
        ax[7 + m, 0] = ew
        ax[7 + m, 1] = 0.0
        ax[7 + m, 2] = -eu
    # The normal e0 x e1, from the edge components stored above: e_m = (-ax[7+m, 2], ax[4+m, 2],
    # ax[7+m, 0]).
    e0u, e0v, e0w = -ax[7, 2], ax[4, 2], ax[7, 0]
    e1u, e1v, e1w = -ax[8, 2], ax[5, 2], ax[8, 0]
    ax[3, 0] = e0v * e1w - e0w * e1v
    ax[3, 1] = e0w * e1u - e0u * e1w
    ax[3, 2] = e0u * e1v - e0v * e1u
    n_col = 0
    n_w = 0
    for a in range(_AXES):
        au = ax[a, 0]
        av = ax[a, 1]
        aw = ax[a, 2]
        p0 = tris[t, 0, 0] * au + tris[t, 0, 1] * av + tris[t, 0, 2] * aw
        p1 = tris[t, 1, 0] * au + tris[t, 1, 1] * av + tris[t, 1, 2] * aw
        p2 = tris[t, 2, 0] * au + tris[t, 2, 1] * av + tris[t, 2, 2] * aw
        r = 0.5 * (abs(au) + abs(av) + abs(aw))
        ax[a, 3] = min(p0, p1, p2) - r
        ax[a, 4] = max(p0, p1, p2) + r
        # A contact exactly on a box face (a triangle lying in a voxel boundary plane) is
        # decided by rounding: accept a separation within float64 noise of zero, so the
        # closed-box rule holds for any coordinates, not only exactly representable ones.
        ax[a, 7] = _MARGIN * 2.0 * r * scale
        if not (math.isfinite(ax[a, 3]) and math.isfinite(ax[a, 4])):
            return False, 0, 0
        if aw == 0.0:
            col_idx[n_col] = a
            n_col += 1
        else:
            w_idx[n_w] = a
            n_w += 1
            ax[a, 6] = 1.0 / aw
            # Error bound of (lo - c.a) / a_w in slices, with a wide safety factor.
            ax[a, 5] = _MARGIN * (1.0 + 2.0 * r * scale * abs(ax[a, 6]))
    return True, n_col, n_w


@njit(cache=True)
def _passes(ax, idx, count, cu, cv, cw):
    """The exact axis test for box centre (cu, cv, cw) on axes ``idx[:count]``."""
    for m in range(count):
        a = idx[m]
        p = cu * ax[a, 0] + cv * ax[a, 1] + cw * ax[a, 2]
        if p < ax[a, 3] - ax[a, 7] or p > ax[a, 4] + ax[a, 7]:
            return False
    return True


@njit(cache=True)
def _index_range(lo, hi, first, last):
    """Integers i in [first, last] whose box [i, i+1] meets [lo, hi]: ceil(lo) - 1 .. floor(hi)."""
    a = max(np.ceil(lo) - 1.0, float(first))
    b = min(np.floor(hi), float(last))
    if not (a <= b):
        return 0, -1
    return int(a), int(b)


@njit(cache=True)
def _row_span(ax, col_idx, n_col, cv, i0, i1, scale):
    """Narrow [i0, i1] to the columns the column axes can allow in the row at v = cv (widened)."""
    lo = i0 + 0.5
    hi = i1 + 0.5
    for m in range(n_col):
        a = col_idx[m]
        au = ax[a, 0]
        if au == 0.0:
            continue
        base = cv * ax[a, 1]
        t1 = (ax[a, 3] - base) / au
        t2 = (ax[a, 4] - base) / au
        if t1 > t2:
            t1, t2 = t2, t1
        margin = _MARGIN * (1.0 + (abs(au) + abs(ax[a, 1])) * scale / abs(au))
        lo = max(lo, t1 - margin)
        hi = min(hi, t2 + margin)
    a = max(np.ceil(lo - 0.5), float(i0))
    b = min(np.floor(hi - 0.5), float(i1))
    if not (a <= b):
        return 0, -1
    return int(a), int(b)


@njit(cache=True)
def _set_run(words, j, i, k0, k1):
    """Set bits k0..k1 (inclusive) of column (i, j)."""
    k = k0
    while k <= k1:
        q = k >> 5
        lo = k & 31
        hi = min(k1 - (q << 5), 31)
        words[q, j, i] |= np.uint32(((1 << (hi - lo + 1)) - 1) << lo)
        k = (q + 1) << 5


@njit(cache=True)
def _column_run(ax, w_idx, n_w, cu, cv, kw0, kw1):
    """(k0, k1): the slices of column centre (cu, cv) (within kw0..kw1) the triangle set up in
    ``ax`` meets, by the exact axis test; k0 > k1 when none."""
    # Slices: the intersection of every w axis's interval of box centres k + 1/2,
    # widened by the margins (out) and narrowed by them (in: certainly exact).
    lo_out = -math.inf
    hi_out = math.inf
    lo_in = -math.inf
    hi_in = math.inf
    for m in range(n_w):
        x = w_idx[m]
        base = cu * ax[x, 0] + cv * ax[x, 1]
        t1 = (ax[x, 3] - base) * ax[x, 6]
        t2 = (ax[x, 4] - base) * ax[x, 6]
        if t1 > t2:
            t1, t2 = t2, t1
        margin = ax[x, 5]
        lo_out = max(lo_out, t1 - margin)
        hi_out = min(hi_out, t2 + margin)
        lo_in = max(lo_in, t1 + margin)
        hi_in = min(hi_in, t2 - margin)
    kf0 = max(np.ceil(lo_out - 0.5), float(kw0))
    kf1 = min(np.floor(hi_out - 0.5), float(kw1))
    if not (kf0 <= kf1):
        return 0, -1
    k0 = int(kf0)
    k1 = int(kf1)
    # Trim the widened run to the exact test where its ends are within the margin
    # of a bound; what is between the ends is exact too (the slices a convex set
    # meets form one run).
    while k0 <= k1:
        c = k0 + 0.5
        if (lo_in <= c and c <= hi_in) or _passes(ax, w_idx, n_w, cu, cv, c):
            break
        k0 += 1
    while k1 > k0:
        c = k1 + 0.5
        if (lo_in <= c and c <= hi_in) or _passes(ax, w_idx, n_w, cu, cv, c):
            break
        k1 -= 1
    return k0, k1


@njit(cache=True)
def triangle_box(tris, t, j_lo, j_hi, width, height, depth, ax, col_idx, w_idx):
    """(ok, i0, i1, j0, j1, kw0, kw1, scale, n_col, n_w): triangle ``t``'s voxel bounding box
    (rows within j_lo..j_hi - 1) and its axes set up in ``ax`` (``_setup``); not ok when it
    is not finite or meets no voxel of the box."""
    umin = min(tris[t, 0, 0], tris[t, 1, 0], tris[t, 2, 0])
    umax = max(tris[t, 0, 0], tris[t, 1, 0], tris[t, 2, 0])
    vmin = min(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
    vmax = max(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
    wmin = min(tris[t, 0, 2], tris[t, 1, 2], tris[t, 2, 2])
    wmax = max(tris[t, 0, 2], tris[t, 1, 2], tris[t, 2, 2])
    big = max(abs(umin), abs(umax), abs(vmin), abs(vmax), abs(wmin), abs(wmax))
    if not math.isfinite(big):
        return False, 0, -1, 0, -1, 0, -1, 0.0, 0, 0
    i0, i1 = _index_range(umin, umax, 0, width - 1)
    j0, j1 = _index_range(vmin, vmax, j_lo, j_hi - 1)
    kw0, kw1 = _index_range(wmin, wmax, 0, depth - 1)
    if i0 > i1 or j0 > j1 or kw0 > kw1:
        return False, 0, -1, 0, -1, 0, -1, 0.0, 0, 0
    scale = max(big, float(width), float(height), float(depth)) + 1.0
    ok, n_col, n_w = _setup(tris, t, scale, ax, col_idx, w_idx)
    return ok, i0, i1, j0, j1, kw0, kw1, scale, n_col, n_w


@njit(cache=True)
def _band(tris, order, first, last, j_lo, j_hi, width, height, depth, words):
    """Voxelize triangles ``order[first:last]`` into rows j_lo..j_hi - 1 of ``words``."""
    ax = np.zeros((_AXES, 8))
    col_idx = np.zeros(_AXES, np.int64)
    w_idx = np.zeros(_AXES, np.int64)
    for n in range(first, last):
        t = order[n]
        ok, i0, i1, j0, j1, kw0, kw1, scale, n_col, n_w = triangle_box(tris, t, j_lo, j_hi, width, height, depth,
                                                                       ax, col_idx, w_idx)
        if not ok:
            continue
        wide = i1 - i0 >= _SPAN_MIN_WIDTH
        for j in range(j0, j1 + 1):
            cv = j + 0.5
            a, b = i0, i1
            if wide:
                a, b = _row_span(ax, col_idx, n_col, cv, i0, i1, scale)
            for i in range(a, b + 1):
                cu = i + 0.5
                if not _passes(ax, col_idx, n_col, cu, cv, 0.0):
                    continue
                k0, k1 = _column_run(ax, w_idx, n_w, cu, cv, kw0, kw1)
                if k0 <= k1:
                    _set_run(words, j, i, k0, k1)


@njit(cache=True, parallel=True)
def _run(tris, order, offsets, band_rows, workers, width, height, depth, words):
    bands = offsets.shape[0] - 1
    # Bands are dealt round-robin so that dense and sparse rows spread over the workers.
    for w in prange(workers):
        for b in range(w, bands, workers):
            j_lo = b * band_rows
            j_hi = min(j_lo + band_rows, height)
            _band(tris, order, offsets[b], offsets[b + 1], j_lo, j_hi, width, height, depth, words)


@njit(cache=True)
def _bands(tris, height, band_rows):
    """Triangles per band of rows, as (order, offsets): band b holds order[offsets[b]:offsets[b+1]].

    A triangle goes to every band its rows ceil(vmin) - 1 .. floor(vmax) meet (counting sort, so
    each band keeps the triangles' order); non-finite triangles and those off the grid to none.
    """
    bands = (height + band_rows - 1) // band_rows
    count = tris.shape[0]
    first = np.empty(count, np.int64)
    last = np.empty(count, np.int64)
    offsets = np.zeros(bands + 1, np.int64)
    for t in range(count):
        vmin = min(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
        vmax = max(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
        j0, j1 = _index_range(vmin, vmax, 0, height - 1)
        if j0 > j1:
            first[t] = 0
            last[t] = -1
            continue
        first[t] = j0 // band_rows
        last[t] = j1 // band_rows
        for b in range(first[t], last[t] + 1):
            offsets[b + 1] += 1
    for b in range(bands):
        offsets[b + 1] += offsets[b]
    fill = offsets[:-1].copy()
    order = np.empty(offsets[bands], np.int64)
    for t in range(count):
        for b in range(first[t], last[t] + 1):
            order[fill[b]] = t
            fill[b] += 1
    return order, offsets


def conservative_cpu(tri_grid: np.ndarray, width: int, height: int, depth: int) -> np.ndarray:
    """Every voxel whose closed box intersects a triangle (see the module docstring).

    Parameters
    ----------
    tri_grid : (F, 3, 3) float64
        Vertex (u, v, w) grid coordinates per triangle. Any winding; may reach outside the grid;
        zero-area triangles set the voxels their segment or point touches.
    width, height, depth : int
        Grid size W, H, D; D a multiple of 32.

    Returns
    -------
    words : (D/32, H, W) uint32
        Bit ``k % 32`` of ``words[k // 32, j, i]`` is voxel (i, j, k).
    """
    tris = check_triangles(tri_grid, width, height, depth, None)
    width, height, depth = int(width), int(height), int(depth)
    words = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    if len(tris) == 0:
        return words
    order, offsets = _bands(tris, height, BAND_ROWS)
    workers = max(1, min(numba.get_num_threads(), len(offsets) - 1))
    _run(tris, order, offsets, BAND_ROWS, workers, width, height, depth, words)
    return words


# -- fitted grids ------------------------------------------------------------------------------
#
# On a fitted grid column (i, j) has its own slices: voxel k spans w in [near + k s, near + (k+1) s]
# with s = (far - near) / D (w in base slices). Its box still meets a triangle exactly when the
# triangle's part inside the closed column [i, i+1] x [j, j+1] (a convex polygon) has a point in
# that w slab; since w is linear, those points' w form one interval [w_lo, w_hi], the min and max
# of w over the clipped polygon's corners. So per (triangle, column): clip the triangle to the
# column's four planes (Sutherland-Hodgman, in float64, each plane closed and widened by the
# module's contact tolerance), take the w range of what is left, and set every slice whose slab
# meets it. This is a second exact method, by clipping rather than separating axes: with every
# column's range [0, D] it gives ``conservative_cpu``'s voxels (tested), and it also gives the
# columns' ranges for fitting a grid to the conservative rule (``conservative_range_cpu``).


@njit(cache=True)
def _clip_polygon(px, py, pw, n, axis, bound, sign, tol, qx, qy, qw):
    """Clip polygon (px, py, pw)[:n] to sign * (coord - bound) >= -tol; result in q*, count."""
    m = 0
    for a in range(n):
        b = (a + 1) % n
        ca = px[a] if axis == 0 else py[a]
        cb = px[b] if axis == 0 else py[b]
        da = sign * (ca - bound) + tol
        db = sign * (cb - bound) + tol
        if da >= 0.0:
            qx[m], qy[m], qw[m] = px[a], py[a], pw[a]
            m += 1
        if (da >= 0.0) != (db >= 0.0):
            t = da / (da - db)
            qx[m] = px[a] + t * (px[b] - px[a])
            qy[m] = py[a] + t * (py[b] - py[a])
            qw[m] = pw[a] + t * (pw[b] - pw[a])
            m += 1
    return m


@njit(cache=True)
def _column_w_span(tri, i, j, tol, bufs):
    """(ok, w_lo, w_hi): the w range of triangle ``tri`` (3, 3) inside closed column (i, j)."""
    px, py, pw, qx, qy, qw = bufs[0], bufs[1], bufs[2], bufs[3], bufs[4], bufs[5]
    for c in range(3):
        px[c], py[c], pw[c] = tri[c, 0], tri[c, 1], tri[c, 2]
    n = 3
    n = _clip_polygon(px, py, pw, n, 0, float(i), 1.0, tol, qx, qy, qw)
    if n == 0:
        return False, 0.0, 0.0
    n = _clip_polygon(qx, qy, qw, n, 0, float(i + 1), -1.0, tol, px, py, pw)
    if n == 0:
        return False, 0.0, 0.0
    n = _clip_polygon(px, py, pw, n, 1, float(j), 1.0, tol, qx, qy, qw)
    if n == 0:
        return False, 0.0, 0.0
    n = _clip_polygon(qx, qy, qw, n, 1, float(j + 1), -1.0, tol, px, py, pw)
    if n == 0:
        return False, 0.0, 0.0
    lo, hi = pw[0], pw[0]
    for c in range(1, n):
        lo = min(lo, pw[c])
        hi = max(hi, pw[c])
    return True, lo, hi


@njit(cache=True)
def _fitted_kernel(tris, width, height, depth, scale, ranges, words, lo_out, hi_out, fill):
    """fill: set the slices each (triangle, column) w range meets in ``ranges``' slices (words);
    else widen lo_out / hi_out to the ranges (clipped to the base grid's [0, D])."""
    bufs = np.empty((6, 8))
    for t in range(tris.shape[0]):
        tri = tris[t]
        finite = True
        for c in range(3):
            for a in range(3):
                if not np.isfinite(tri[c, a]):
                    finite = False
        if not finite:
            continue
        tol = 1e-9 * scale
        umin = min(tri[0, 0], tri[1, 0], tri[2, 0])
        umax = max(tri[0, 0], tri[1, 0], tri[2, 0])
        vmin = min(tri[0, 1], tri[1, 1], tri[2, 1])
        vmax = max(tri[0, 1], tri[1, 1], tri[2, 1])
        i0 = max(int(np.ceil(umin - tol)) - 1, 0)
        i1 = min(int(np.floor(umax + tol)), width - 1)
        j0 = max(int(np.ceil(vmin - tol)) - 1, 0)
        j1 = min(int(np.floor(vmax + tol)), height - 1)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                ok, w_lo, w_hi = _column_w_span(tri, i, j, tol, bufs)
                if not ok:
                    continue
                if w_hi < -tol or w_lo > depth + tol:
                    continue  # beyond the base grid's slices
                if not fill:
                    lo_out[j, i] = min(lo_out[j, i], max(w_lo, 0.0))
                    hi_out[j, i] = max(hi_out[j, i], min(w_hi, float(depth)))
                    continue
                near = ranges[0, j, i]
                far = ranges[1, j, i]
                if not (far > near):
                    continue  # empty column
                k0, k1 = slab_run(near, far, depth, w_lo, w_hi, tol)
                for k in range(k0, k1 + 1):
                    words[k >> 5, j, i] |= np.uint32(1 << (k & 31))


@njit(cache=True)
def slab_run(near, far, depth, w_lo, w_hi, tol):
    """(k0, k1): the slabs k = [near + k step, near + (k+1) step] (step = (far - near) / D) of
    a fitted column that meet [w_lo, w_hi] (closed, widened by tol); k0 > k1 when none. The
    test holds on one run of k (its two halves are monotonic), found by trimming a window."""
    step = (far - near) / depth
    k0 = int(np.floor((w_lo - tol - near) / step))
    k1 = int(np.floor((w_hi + tol - near) / step))
    k0 = max(k0 - 1, 0)
    k1 = min(k1 + 1, depth - 1)
    while k0 <= k1 and not (near + (k0 + 1) * step >= w_lo - tol and near + k0 * step <= w_hi + tol):
        k0 += 1
    while k1 >= k0 and not (near + (k1 + 1) * step >= w_lo - tol and near + k1 * step <= w_hi + tol):
        k1 -= 1
    return k0, k1


def fitted_scale(tris: np.ndarray, width: int, height: int, depth: int) -> float:
    """The coordinate scale of the fitted kernels' contact tolerance (1e-9 of it)."""
    finite = tris[np.all(np.isfinite(tris), axis=(1, 2))]
    biggest = float(np.abs(finite).max()) if finite.size else 0.0
    return max(biggest, float(width), float(height), float(depth), 1.0)


def conservative_fitted_cpu(tri_grid: np.ndarray, width: int, height: int, depth: int,
                            column_range: np.ndarray) -> np.ndarray:
    """Every voxel of a fitted grid whose closed box meets a triangle (see "fitted grids" above).

    ``column_range`` (2, H, W) float32: each column's (near, far) in base slices, NaN when empty
    (``Grid.column_range``). Returns words (D/32, H, W) uint32.
    """
    from ..grid import check_column_range

    tris = check_triangles(tri_grid, width, height, depth, None)
    ranges = np.ascontiguousarray(check_column_range(column_range, width, height), dtype=np.float64)
    words = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    dummy = np.zeros((1, 1))
    _fitted_kernel(tris, int(width), int(height), int(depth), fitted_scale(tris, width, height, depth), ranges, words,
                   dummy, dummy, True)
    return words


def conservative_range_cpu(tri_grid: np.ndarray, width: int, height: int, depth: int,
                           min_span: float = 1.0) -> np.ndarray:
    """A fitted grid's column ranges for the conservative rule: (2, H, W) float32 (near, far).

    near and far are the least and greatest w (within the base grid's [0, D]) of any triangle
    inside the closed column, so every voxel of the regular grid's conservative result lies in
    its column's range; far is at least near + ``min_span`` (kept inside [0, D]), near is
    rounded down and far up to float32, and columns no triangle meets are empty (NaN).
    """
    tris = check_triangles(tri_grid, width, height, depth, None)
    lo = np.full((height, width), np.inf)
    hi = np.full((height, width), -np.inf)
    dummy_words = np.zeros((1, 1, 1), np.uint32)
    _fitted_kernel(tris, int(width), int(height), int(depth), fitted_scale(tris, width, height, depth),
                   np.zeros((2, 1, 1)), dummy_words, lo, hi, False)
    full = np.isfinite(lo)
    return column_ranges(lo, np.maximum(hi, lo), full, depth, min_span)
