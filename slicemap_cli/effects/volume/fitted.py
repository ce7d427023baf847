"""Volume, centroid and error bound of a solid slicemap on a *fitted* grid (numba).

Column (i, j) of a fitted grid holds D voxels, the boxes [i, i+1] x [j, j+1] x
[near + k s, near + (k+1) s] in base grid coordinates, s = (far - near) / D (docs/FORMAT.md,
"Fitted grids"); on an affine grid each has volume ``voxel_volume * s``. The volume estimate is
the sum of those over the set voxels.

The error bound follows ``volume``'s boundary-voxel argument, generalized to boxes of different
heights. Let box B (centre c, half extents 1/2, 1/2, s/2) straddle a locally flat surface
n.x = d, with c inside. Take the neighbouring column (i + sign n_u, j + sign n_v) (the column
itself when n_u = n_v = 0): along its centre line, the points beyond the plane start within
s/2 of c's depth (|n.(c + (sign n_u, sign n_v, 0)) - n.c| = |n_u| + |n_v| is twice the box's
lateral half-width along n), so the first voxel centre of that column at or beyond B's far (or
near) face, in the direction of sign n_w, lies beyond the plane. That centre lies within
(B_lo - s', B_hi + s') (s': the neighbour's slice height). So with the **neighbourhood** of B =
the voxels of the 3 x 3 columns around it whose centres lie in (B_lo - s', B_hi + s') -- for a
regular grid exactly the 26 neighbours -- every straddling voxel differs from a neighbour, and
is counted.

What a fitted grid does not cover -- a column's base depths outside [near, far], and the whole
of an empty column -- is treated as *virtual* clear voxels continuing the column's lattice (an
empty column gets the base lattice, s = 1): a solid fit covers every inside point of the
column's centre line, so those centres are outside. A virtual voxel is counted (with its
volume clipped to the base grid's [0, D]) when a set voxel lies in its neighbourhood: the
inside volume a fitted grid leaves uncovered, where a column's square reaches further into the
solid than its centre line, is in such voxels. Beyond the base grid nothing is counted (as for
regular grids: the grid covers the geometry).
"""
from __future__ import annotations

import math

import numpy as np

from ...grid import WORD_BITS
from ...jit import njit


@njit(cache=True)
def _prefix(words, j, ranges, depth, out):
    """Set-bit prefix sums of row ``j``: out[i, k] = set voxels of column (i, j) below slice k."""
    q, h, w = words.shape
    for i in range(w):
        out[i, 0] = 0
        if math.isnan(ranges[0, j, i]):
            for k in range(depth):
                out[i, k + 1] = 0
            continue
        total = 0
        for p in range(q):
            word = words[p, j, i]
            for b in range(WORD_BITS):
                total += (word >> np.uint32(b)) & np.uint32(1)
                out[i, p * WORD_BITS + b + 1] = total


@njit(cache=True)
def _virtual(near, s, k_first, k_last, lo_clip, hi_clip, a, b, starts, stops, n):
    """Add the virtual cells k in [k_first, k_last] of the lattice (near, s) that meet the open
    base interval (a, b) and overlap [lo_clip, hi_clip] to (starts, stops)[n:]; returns n."""
    if not (b > lo_clip and a < hi_clip):
        return n
    k0 = max(k_first, int(math.floor((a - near) / s)))
    k1 = min(k_last, int(math.ceil((b - near) / s)) - 1)
    if k1 >= k0:
        starts[n] = k0
        stops[n] = k1
        n += 1
    return n


@njit(cache=True)
def _merged_measure(near, s, lo_clip, hi_clip, starts, stops, n):
    """(cells, base-depth measure within [lo_clip, hi_clip]) of the union of k ranges."""
    if n == 0:
        return 0, 0.0
    order = np.argsort(starts[:n])
    cells, measure = 0, 0.0
    cur0, cur1 = starts[order[0]], stops[order[0]]
    for t in range(1, n + 1):
        if t < n:
            k0, k1 = starts[order[t]], stops[order[t]]
            if k0 <= cur1 + 1:
                cur1 = max(cur1, k1)
                continue
        cells += cur1 - cur0 + 1
        lo = max(lo_clip, near + cur0 * s)
        hi = min(hi_clip, near + (cur1 + 1) * s)
        if hi > lo:
            measure += hi - lo
        if t < n:
            cur0, cur1 = k0, k1
    return cells, measure


@njit(cache=True)
def _fitted_volume(words, ranges, depth):
    """Returns (sums (7,) float64, counts (3,) int64):

    sums: set volume, centroid u, v, w_b moments (all in base voxel units), boundary measure of
    real voxels, of virtual voxels, and 0; counts: set voxels, real boundary voxels, virtual
    boundary voxels.
    """
    q, h, w = words.shape
    rows = np.zeros((3, w, depth + 1), dtype=np.int32)
    sums = np.zeros(7)
    counts = np.zeros(3, dtype=np.int64)
    cap = 9 * (depth // 2 + 2)
    starts = np.empty(cap, dtype=np.int64)
    stops = np.empty(cap, dtype=np.int64)
    starts2 = np.empty(cap, dtype=np.int64)
    stops2 = np.empty(cap, dtype=np.int64)
    if h > 0:
        _prefix(words, 0, ranges, depth, rows[1])
    if h > 1:
        _prefix(words, 1, ranges, depth, rows[2])
    fd = float(depth)
    for j in range(h):
        # rows[0], rows[1], rows[2] are rows j - 1, j, j + 1
        for i in range(w):
            empty = math.isnan(ranges[0, j, i])
            if empty:
                near, s, kreal = 0.0, 1.0, 0
            else:
                near = ranges[0, j, i]
                s = (ranges[1, j, i] - near) / fd
                kreal = depth
            pre = rows[1, i]
            n_set = pre[depth]
            if n_set:
                counts[0] += n_set
                sums[0] += n_set * s
                sums[1] += n_set * s * (i + 0.5)
                sums[2] += n_set * s * (j + 0.5)
                ksum = 0.0
                for k in range(depth):
                    if pre[k + 1] != pre[k]:
                        ksum += k + 0.5
                sums[3] += s * (n_set * near + s * ksum)
            # real voxels
            for k in range(kreal):
                bit = pre[k + 1] != pre[k]
                lo = near + k * s
                hi = lo + s
                flagged = False
                for dj in range(-1, 2):
                    jj = j + dj
                    for di in range(-1, 2):
                        ii = i + di
                        if jj < 0 or jj >= h or ii < 0 or ii >= w or math.isnan(ranges[0, jj, ii]):
                            if bit:
                                flagged = True  # outside the grid or an empty column: clear
                            continue
                        n2 = ranges[0, jj, ii]
                        s2 = (ranges[1, jj, ii] - n2) / fd
                        k0 = int(math.floor((lo - n2) / s2 - 1.5)) + 1
                        k1 = int(math.ceil((hi - n2) / s2 + 0.5)) - 1
                        virtual_clear = k0 < 0 or k1 > depth - 1
                        k0 = max(k0, 0)
                        k1 = min(k1, depth - 1)
                        p2 = rows[dj + 1, ii]
                        n_in = p2[k1 + 1] - p2[k0] if k1 >= k0 else 0
                        if bit:
                            if virtual_clear or n_in < k1 - k0 + 1:
                                flagged = True
                        elif n_in > 0:
                            flagged = True
                        if flagged:
                            break
                    if flagged:
                        break
                if flagged:
                    counts[1] += 1
                    sums[4] += s
            # virtual voxels below near (k <= -1) and above far (k >= kreal), inside [0, D]
            nb, na = 0, 0
            k_below_first = int(math.floor(-near / s))
            k_above_last = int(math.ceil((fd - near) / s)) - 1
            for dj in range(-1, 2):
                jj = j + dj
                if jj < 0 or jj >= h:
                    continue
                for di in range(-1, 2):
                    ii = i + di
                    if ii < 0 or ii >= w or math.isnan(ranges[0, jj, ii]):
                        continue
                    p2 = rows[dj + 1, ii]
                    if p2[depth] == 0:
                        continue
                    n2 = ranges[0, jj, ii]
                    s2 = (ranges[1, jj, ii] - n2) / fd
                    k = 0
                    while k < depth:
                        if p2[k + 1] == p2[k]:
                            k += 1
                            continue
                        first = k
                        while k < depth and p2[k + 1] != p2[k]:
                            k += 1
                        # set run first..k-1: centres +- s2 reach the open interval (a, b)
                        a = n2 + (first - 0.5) * s2
                        b = n2 + (k + 0.5) * s2
                        if not empty:
                            nb = _virtual(near, s, k_below_first, -1, 0.0, near, a, b, starts, stops, nb)
                        na = _virtual(near, s, kreal, k_above_last, near + kreal * s, fd, a, b, starts2, stops2, na)
            if not empty:
                cells, measure = _merged_measure(near, s, 0.0, near, starts, stops, nb)
                counts[2] += cells
                sums[5] += measure
            cells, measure = _merged_measure(near, s, near + kreal * s, fd, starts2, stops2, na)
            counts[2] += cells
            sums[5] += measure
        # roll the rows
        rows[0] = rows[1]
        rows[1] = rows[2]
        if j + 2 < h:
            _prefix(words, j + 2, ranges, depth, rows[2])
        else:
            rows[2] = 0
    return sums, counts


def fitted_volume(words: np.ndarray, column_range: np.ndarray, depth: int) -> dict:
    """Volume terms of packed ``words`` (D/32, H, W) on a fitted grid, in base voxel volumes.

    Returns a dict: ``volume`` (set voxels weighted by (far - near) / D), ``centroid`` ((3,)
    base grid coordinates u, v, w_b of the volume-weighted mean voxel centre; NaN when none is
    set), ``voxels`` (set voxels), ``boundary_voxels`` (real boundary voxels plus virtual cells
    counted, see the module docstring) and ``boundary_volume`` (their volume).
    """
    ranges = np.ascontiguousarray(column_range, dtype=np.float64)
    words = np.ascontiguousarray(words, dtype=np.uint32)
    sums, counts = _fitted_volume(words, ranges, int(depth))
    volume = float(sums[0])
    centroid = sums[1:4] / volume if volume > 0 else np.full(3, np.nan)
    return {
        "volume": volume,
        "centroid": np.asarray(centroid, dtype=np.float64),
        "voxels": int(counts[0]),
        "boundary_voxels": int(counts[1] + counts[2]),
        "boundary_volume": float(sums[4] + sums[5]),
        "real_boundary_voxels": int(counts[1]),
        "virtual_boundary_voxels": int(counts[2]),
    }
