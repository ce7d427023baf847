"""The tie mask: voxels whose value two correct implementations of the sampling rules may
legitimately disagree on, so that a GL result can be compared with ``cpu.voxelize_cpu``
outside them (``(gl ^ cpu) & ~ambiguous == 0``; ``check`` and the tests do).

Input and output as in :mod:`slicemap_cli.voxelize.cpu` (triangles in grid coordinates,
words-shaped masks); the kernels share that module's triangle set-up, coverage and depth
helpers, so a tie is decided on the same arithmetic as the rule it relaxes.

Ambiguity (ties)
----------------
A GPU snaps vertex positions to fixed point (8 or more subpixel bits) and interpolates depth
in float32, so near-ties may go the other way there. :func:`ambiguous_cpu` marks the voxels
whose value two correct implementations of the rules may legitimately disagree on:

1. Coverage: a centre within ``coverage_eps`` pixels (perpendicular distance, edge function
   over edge length) of one of a triangle's edges while inside the triangle grown by
   ``coverage_eps`` (for a zero-area triangle: within ``coverage_eps`` of one of its edges).
   A sliver (projected height under ``SLIVER_HEIGHT`` = 1/16 pixel, zero area included)
   flags the whole of every column it covers or passes within ``coverage_eps`` of: the GPU
   sets up its depth plane by dividing by the snapped area, so such a fragment may land at
   any depth, or be dropped when that depth is not finite.
   surface: the slices that triangle would set in the column if it covered the centre;
   solid: the rest of the column from the earliest slice its toggle could land on (a missing or
   doubled crossing flips the parity of everything beyond it).
2. Depth: w known only to ``depth_eps``; by default
   ``1e-3 + 4e-7 * (|dw/du| * max(W, |u|) + |dw/dv| * max(H, |v|) + |w|) + (|dw/du| + |dw/dv|) / 256``
   (a float32 plane-evaluation error bound over the coordinates the triangle reaches, plus the
   tilt of the plane when its vertices snap to 1/256 pixel; steep triangles have large gradients), clamped to the triangle's own w range.
   surface: when [w - eps, w + eps] crosses a slice boundary or the near/far face (w near 0 or
   D: a fragment may be dropped), every slice it reaches; solid: when it crosses a slice centre
   k + 0.5, the slices between the possible kstart values.
3. Fitted grids: the interval of 2. is mapped through the column's linear map (the depth bound
   grows with the depth resolution gain D / (far - near)), widened by the remap's own float32
   rounding ``DEPTH_EPS_ABS + DEPTH_EPS_REL * D`` and clamped to [0, D]; the near/far-face
   tests of surface stay in w_b (that is where a fragment can be dropped). Empty columns are
   never ambiguous: both backends leave them empty.

numba-compiled (``cache=True``), single-threaded. No GL, no click.
"""
from __future__ import annotations

import math

import numpy as np

from ..grid import WORD_BITS
from ..jit import njit
from .cpu import check_triangles, covers, eye_linear, fitted_depth, kernel_ranges, pixel_range, triangle_setup

#: Default coverage tie radius, in pixels (a GPU's 8 subpixel bits are 1/256).
COVERAGE_EPS = 1.0 / 64.0

#: A GPU's vertex snapping step, in pixels (8 subpixel bits).
SNAP_PIXELS = 1.0 / 256.0

#: Default depth tie bound ``DEPTH_EPS_ABS + DEPTH_EPS_REL * (|dw/du| W + |dw/dv| H + |w|)``.
DEPTH_EPS_ABS = 1e-3
DEPTH_EPS_REL = 4e-7

#: Triangles whose projected height (twice the area over the longest edge) is under this many
#: pixels count as slivers: every column they may touch is ambiguous (see "Ambiguity").
SLIVER_HEIGHT = 1.0 / 16.0


# -- numba kernels -----------------------------------------------------------------------------


@njit(cache=True)
def _flag_range(mask, j, i, k0, k1):
    """Set bits k0..k1 (inclusive) of column (i, j)."""
    k = k0
    while k <= k1:
        q = k >> 5
        lo = k & 31
        hi = min(k1 - (q << 5), 31)
        bits = ((1 << (hi - lo + 1)) - 1) << lo
        mask[q, j, i] |= np.uint32(bits)
        k = (q + 1) << 5


@njit(cache=True)
def _surface_slice(x, depth):
    return min(int(np.floor(x)), depth - 1)


@njit(cache=True)
def _kstart(x, depth):
    return int(min(max(np.floor(x - 0.5) + 1.0, 0.0), float(depth)))


@njit(cache=True)
def _flag_depths(mask, j, i, lo, hi, near, depth, solid):
    """Flag what a fragment whose w lies somewhere in [lo, hi] may change in column (i, j)."""
    if solid:
        a = _kstart(lo, depth)
        if near:
            b = depth  # coverage in doubt: the whole rest of the column may flip
        else:
            b = _kstart(hi, depth)
        if a < b:
            _flag_range(mask, j, i, a, b - 1)
        return
    x0 = max(lo, 0.0)
    x1 = min(hi, float(depth))
    if not (x0 <= x1):
        return  # entirely in front of or behind the grid: sets nothing either way
    k0 = _surface_slice(x0, depth)
    k1 = _surface_slice(x1, depth)
    # Ambiguous when coverage is in doubt, when w may cross a slice boundary, or when the
    # fragment may fall off the near (w < 0) or far (w > D) face.
    if near or k0 != k1 or lo < 0.0 or hi > depth:
        _flag_range(mask, j, i, k0, k1)


@njit(cache=True)
def _flag_depths_fitted(mask, j, i, lo, hi, near_edge, depth, solid, near, far, margin):
    """``_flag_depths`` for a fitted column [near, far]: [lo, hi] are base depths."""
    if solid:
        a = _kstart(fitted_depth(lo, near, far, depth) - margin, depth)
        if near_edge:
            b = depth
        else:
            b = _kstart(fitted_depth(hi, near, far, depth) + margin, depth)
        if a < b:
            _flag_range(mask, j, i, a, b - 1)
        return
    x0 = max(lo, 0.0)
    x1 = min(hi, float(depth))
    if not (x0 <= x1):
        return  # entirely in front of or behind the base grid: dropped either way
    y0 = min(max(fitted_depth(x0, near, far, depth) - margin, 0.0), float(depth))
    y1 = min(max(fitted_depth(x1, near, far, depth) + margin, 0.0), float(depth))
    k0 = _surface_slice(y0, depth)
    k1 = _surface_slice(y1, depth)
    if near_edge or k0 != k1 or lo < 0.0 or hi > depth:
        _flag_range(mask, j, i, k0, k1)


@njit(cache=True)
def _ambiguous(tris, width, height, depth, solid, coverage_eps, depth_eps, mask, ratio, fitted, ranges, margin):
    edges = np.zeros((3, 5))
    inv_len = np.zeros(3)
    for t in range(tris.shape[0]):
        ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax = triangle_setup(tris, t, edges)
        if not (
            math.isfinite(u0) and math.isfinite(u1) and math.isfinite(v0) and math.isfinite(v1)
            and math.isfinite(wmin) and math.isfinite(wmax)
        ):
            continue
        i0, i1 = pixel_range(u0 - coverage_eps, u1 + coverage_eps, width)
        j0, j1 = pixel_range(v0 - coverage_eps, v1 + coverage_eps, height)
        if i0 > i1 or j0 > j1:
            continue
        wabs = max(abs(wmin), abs(wmax))
        eps0 = DEPTH_EPS_ABS + DEPTH_EPS_REL * wabs if depth_eps < 0.0 else depth_eps
        sliver = not ok
        if ok:
            area2 = abs((tris[t, 1, 0] - tris[t, 0, 0]) * (tris[t, 2, 1] - tris[t, 0, 1])
                        - (tris[t, 1, 1] - tris[t, 0, 1]) * (tris[t, 2, 0] - tris[t, 0, 0]))
            longest = 0.0
            for e in range(3):
                longest = max(longest, math.hypot(tris[t, (e + 1) % 3, 0] - tris[t, e, 0],
                                                  tris[t, (e + 1) % 3, 1] - tris[t, e, 1]))
            sliver = area2 < SLIVER_HEIGHT * longest
        if sliver:
            # Zero or sliver projected area (height under SLIVER_HEIGHT pixels): a GPU's snapped
            # copy may cover centres near it, and its depth plane, set up by dividing by that
            # tiny area, may put the fragment at any depth: flag whole columns.
            for j in range(j0, j1 + 1):
                y = j + 0.5
                for i in range(i0, i1 + 1):
                    x = i + 0.5
                    near = False
                    for e in range(3):
                        pu = tris[t, e, 0]
                        pv = tris[t, e, 1]
                        du = tris[t, (e + 1) % 3, 0] - pu
                        dv = tris[t, (e + 1) % 3, 1] - pv
                        ll = du * du + dv * dv
                        s = 0.0
                        if ll > 0.0:
                            s = min(max(((x - pu) * du + (y - pv) * dv) / ll, 0.0), 1.0)
                        ex = x - (pu + s * du)
                        ey = y - (pv + s * dv)
                        if ex * ex + ey * ey < coverage_eps * coverage_eps:
                            near = True
                    if fitted and not (ranges[1, j, i] > ranges[0, j, i]):
                        continue  # empty fitted column: both backends leave it empty
                    if near or (ok and covers(edges, x, y)):
                        _flag_range(mask, j, i, 0, depth - 1)
            continue
        for e in range(3):
            inv_len[e] = 1.0 / math.hypot(edges[e, 2], edges[e, 3])
        # float32 plane evaluation error grows with the coordinates involved (a clipped or huge
        # triangle reaches far outside the grid), and snapping the vertices to 1/256 pixel
        # tilts the plane by up to a gradient times that.
        reach_u = max(float(width), abs(u0), abs(u1))
        reach_v = max(float(height), abs(v0), abs(v1))
        grad = abs(gu) * reach_u + abs(gv) * reach_v
        snap = (abs(gu) + abs(gv)) * SNAP_PIXELS
        for j in range(j0, j1 + 1):
            y = j + 0.5
            for i in range(i0, i1 + 1):
                x = i + 0.5
                near_edge = False
                in_grown = True
                for e in range(3):
                    du = edges[e, 2]
                    dv = edges[e, 3]
                    dist = edges[e, 4] * (du * (y - edges[e, 1]) - dv * (x - edges[e, 0])) * inv_len[e]
                    if dist <= -coverage_eps:
                        in_grown = False
                    if abs(dist) < coverage_eps:
                        near_edge = True
                near = near_edge and in_grown
                if not near and not covers(edges, x, y):
                    continue
                w = aw + gu * (x - au) + gv * (y - av)
                if w != w:
                    continue
                eps = DEPTH_EPS_ABS + DEPTH_EPS_REL * (grad + abs(w)) + snap if depth_eps < 0.0 else depth_eps
                # A fragment's w stays (up to eps0) within the triangle's own w range, however
                # steep it is: clamp the interval so edge-on faces don't flag whole columns.
                wc = min(max(w, wmin), wmax)
                lo = eye_linear(max(wc - eps, wmin - eps0), depth, ratio)
                hi = eye_linear(min(wc + eps, wmax + eps0), depth, ratio)
                if fitted:
                    cn = ranges[0, j, i]
                    cf = ranges[1, j, i]
                    if cf > cn:
                        _flag_depths_fitted(mask, j, i, lo, hi, near, depth, solid, cn, cf, margin)
                else:
                    _flag_depths(mask, j, i, lo, hi, near, depth, solid)


# -- public API --------------------------------------------------------------------------------


def ambiguous_cpu(
    tri_grid: np.ndarray,
    width: int,
    height: int,
    depth: int,
    mode: str = "surface",
    coverage_eps: float = COVERAGE_EPS,
    depth_eps: float | None = None,
    eye_linear_ratio: float = 1.0,
    column_range: np.ndarray | None = None,
) -> np.ndarray:
    """Voxels whose value two correct implementations of the rules may disagree on.

    See "Ambiguity" in the module docstring. Compare a GL result with
    :func:`~slicemap_cli.voxelize.cpu.voxelize_cpu` as ``(gl ^ cpu) & ~ambiguous == 0``.

    Parameters
    ----------
    tri_grid, width, height, depth, mode
        As for :func:`~slicemap_cli.voxelize.cpu.voxelize_cpu`.
    coverage_eps : float
        Distance in pixels from an edge within which coverage is a tie.
    depth_eps : float or None
        Depth tie bound in slices; None uses ``DEPTH_EPS_ABS + DEPTH_EPS_REL *
        (|dw/du| W + |dw/dv| H + |w|)`` per fragment. On a fitted grid it is in base slices
        and is mapped through each column's range (plus the remap's rounding when None).
    eye_linear_ratio, column_range
        As for :func:`~slicemap_cli.voxelize.cpu.voxelize_cpu`.

    Returns
    -------
    mask : (D/32, H, W) uint32
        Packed like the words: a set bit marks an ambiguous voxel.
    """
    tris = check_triangles(tri_grid, width, height, depth, mode)
    if not coverage_eps >= 0.0:
        raise ValueError(f"coverage_eps must be >= 0, got {coverage_eps}")
    if depth_eps is not None and not depth_eps >= 0.0:
        raise ValueError(f"depth_eps must be >= 0 or None, got {depth_eps}")
    fitted, ranges = kernel_ranges(column_range, width, height)
    margin = DEPTH_EPS_ABS + DEPTH_EPS_REL * depth if depth_eps is None else 0.0
    mask = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    _ambiguous(
        tris, int(width), int(height), int(depth), mode == "solid", float(coverage_eps),
        -1.0 if depth_eps is None else float(depth_eps), mask, float(eye_linear_ratio),
        fitted, ranges, float(margin),
    )
    return mask
