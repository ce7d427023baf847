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

import numba
import numpy as np
from numba import njit, prange

from .grid import WORD_BITS
from .raster_cpu import _check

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
def _band(tris, order, first, last, j_lo, j_hi, width, height, depth, words):
    """Voxelize triangles ``order[first:last]`` into rows j_lo..j_hi - 1 of ``words``."""
    ax = np.zeros((_AXES, 8))
    col_idx = np.zeros(_AXES, np.int64)
    w_idx = np.zeros(_AXES, np.int64)
    for n in range(first, last):
        t = order[n]
        umin = min(tris[t, 0, 0], tris[t, 1, 0], tris[t, 2, 0])
        umax = max(tris[t, 0, 0], tris[t, 1, 0], tris[t, 2, 0])
        vmin = min(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
        vmax = max(tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
        wmin = min(tris[t, 0, 2], tris[t, 1, 2], tris[t, 2, 2])
        wmax = max(tris[t, 0, 2], tris[t, 1, 2], tris[t, 2, 2])
        big = max(abs(umin), abs(umax), abs(vmin), abs(vmax), abs(wmin), abs(wmax))
        if not math.isfinite(big):
            continue
        i0, i1 = _index_range(umin, umax, 0, width - 1)
        j0, j1 = _index_range(vmin, vmax, j_lo, j_hi - 1)
        kw0, kw1 = _index_range(wmin, wmax, 0, depth - 1)
        if i0 > i1 or j0 > j1 or kw0 > kw1:
            continue
        scale = max(big, float(width), float(height), float(depth)) + 1.0
        ok, n_col, n_w = _setup(tris, t, scale, ax, col_idx, w_idx)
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
                    continue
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
    tris = _check(tri_grid, width, height, depth, None)
    width, height, depth = int(width), int(height), int(depth)
    words = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    if len(tris) == 0:
        return words
    order, offsets = _bands(tris, height, BAND_ROWS)
    workers = max(1, min(numba.get_num_threads(), len(offsets) - 1))
    _run(tris, order, offsets, BAND_ROWS, workers, width, height, depth, words)
    return words
