"""CPU voxelization: the ``--backend cpu`` rasterizer and the reference the GL backend is tested against.

Input is triangles already in grid coordinates, ``tri_grid`` of shape (F, 3, 3) float64 holding
(u, v, w) per vertex (see :mod:`slicemap_cli.grid`). Output is slicemap words of shape
(D/32, H, W) uint32: bit ``k % 32`` of ``words[k // 32, j, i]`` is voxel (i, j, k).

Sampling rules
--------------
These rules define the product; the GL backend follows the same ones.

Coverage
    Pixel (i, j) is sampled once, at its centre p = (i + 0.5, j + 0.5); pixels outside
    [0, W) x [0, H) are never sampled, and triangles reaching outside the grid are clipped to
    the grid's pixel range. A triangle covers p when p is strictly inside its projection on the
    (u, v) plane. A centre exactly on an edge or a vertex is decided by *simulation of
    simplicity*: p is treated as p + (e, e^2) for an infinitesimal e > 0. For the edge function
    ``E(p) = (b.u - a.u) * (p.v - a.v) - (b.v - a.v) * (p.u - a.u)`` that means: when E == 0,
    use the sign of ``-(b.v - a.v)``, and when that is 0 too, the sign of ``(b.u - a.u)``. The
    perturbed point lies on no edge, so on a closed mesh every centre is covered by exactly one
    of the two triangles sharing an edge, and by exactly one triangle of a fan around a shared
    vertex: the crossing parity of a column is exact. Each edge is evaluated with its endpoints
    in canonical order (lexicographically smaller (u, v) first) and the sign flipped for the
    triangle's orientation and the edge's direction, so both triangles of a shared edge compute
    bit-identical values. Orientation (CW or CCW) does not matter. A triangle whose projected
    area (computed in float64) is exactly zero covers nothing. With vertex coordinates that are
    multiples of 1/256 and below 2**16 in magnitude every edge function is exact in float64; in
    general it is rounded, but consistently per edge.

Depth
    w at a covered centre is the triangle's plane there (barycentric interpolation, float64;
    a face of constant w gives exactly that w).

surface
    A covered centre with 0 <= w <= D sets slice ``k = min(floor(w), D - 1)``: the box is closed,
    so geometry on the far face w == D belongs to the last slice. w < 0 or w > D sets nothing.
    Fragments are OR-combined. A triangle seen edge-on covers nothing.

solid
    A covered centre sets every slice whose centre lies beyond w, i.e. ``k + 0.5 > w``:
    ``k >= kstart = floor(w - 0.5) + 1`` clamped to [0, D] (w < 0: all slices; w > D - 0.5:
    none). Fragments are XOR-combined, so on a closed mesh a voxel is set exactly when its centre
    is inside (crossing parity along the column). Implemented as one toggle bit at kstart per
    fragment and a prefix-XOR scan along each column at the end.

Fitted grids
------------
A fitted grid gives column (i, j) its own depth range [near, far] in base slice coordinates
w_b (the w above, eye-linear mapping included). :func:`depth_range_cpu` computes them in a
pre-pass with the coverage and depth rules above: surface, the min and max w_b of the
fragments with 0 <= w_b <= D; solid, the first and last crossing (any w_b) clipped to [0, D],
with far = D when the column has an odd number of crossings. Then far = max(far, near +
MIN_SPAN) (kept inside [0, D] by moving near down), near is rounded down and far up to
float32; a column with no fragments (surface) or no inside interval (solid) is empty (NaN).
Rasterizing into it, a fragment first passes the base tests (surface: 0 <= w_b <= D), then
``w = D (w_b - near) / (far - near)`` clamped to [0, D] (only rounding or a range fitted to
other geometry can take it outside), and the surface and solid rules apply to that w. Empty
columns take no fragments.

The voxels where a GPU may legitimately decide a tie the other way (a centre on an edge, a
depth at a slice boundary) are marked by :mod:`slicemap_cli.voxelize.ties`, which builds on the
kernels here (``triangle_setup``, ``covers``, ``pixel_range``, ``eye_linear``,
``fitted_depth``).

numba-compiled (``cache=True``), single-threaded: one pass over the triangles, each visiting the
pixel centres of its bounding box (row spans for larger triangles). No GL, no click.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import GridError
from ..grid import MAX_DIMENSION, WORD_BITS, Grid, check_column_range
from ..jit import njit, prange
from .prepare import triangle_corners

#: Modes this backend rasterizes.
MODES = ("surface", "solid")

#: Smallest depth range of a fitted column, in base slices: a flat column gets D slices over
#: one regular slice (so the gain over the regular grid is at most D).
MIN_SPAN = 1.0

# Triangles whose bounding box is at most this many pixels wide test every centre in it;
# wider ones first narrow each row to the span the edges allow (saves work on big faces).
_SPAN_MIN_WIDTH = 8.0


# -- numba kernels -----------------------------------------------------------------------------


@njit(cache=True)
def triangle_setup(tris, t, edges):
    """Per-triangle constants; fills ``edges`` (3, 5): lo.u, lo.v, du, dv, sign.

    Returns (ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax). ``ok`` is False for a
    non-finite or zero-area triangle. The sign of edge e makes ``sign * E_canonical(p) > 0``
    mean "p on the inner side".
    """
    au = tris[t, 0, 0]
    av = tris[t, 0, 1]
    aw = tris[t, 0, 2]
    bu = tris[t, 1, 0]
    bv = tris[t, 1, 1]
    bw = tris[t, 1, 2]
    cu = tris[t, 2, 0]
    cv = tris[t, 2, 1]
    cw = tris[t, 2, 2]
    u0 = min(au, bu, cu)
    u1 = max(au, bu, cu)
    v0 = min(av, bv, cv)
    v1 = max(av, bv, cv)
    wmin = min(aw, bw, cw)
    wmax = max(aw, bw, cw)
    area = (bu - au) * (cv - av) - (bv - av) * (cu - au)
    finite = (
        math.isfinite(u0) and math.isfinite(u1) and math.isfinite(v0) and math.isfinite(v1)
        and math.isfinite(wmin) and math.isfinite(wmax) and math.isfinite(area)
    )
    if not finite or area == 0.0:
        return False, u0, u1, v0, v1, au, av, aw, 0.0, 0.0, wmin, wmax
    orient = 1.0 if area > 0.0 else -1.0
    for e in range(3):
        pu = tris[t, e, 0]
        pv = tris[t, e, 1]
        qu = tris[t, (e + 1) % 3, 0]
        qv = tris[t, (e + 1) % 3, 1]
        if pu < qu or (pu == qu and pv < qv):
            edges[e, 0] = pu
            edges[e, 1] = pv
            edges[e, 2] = qu - pu
            edges[e, 3] = qv - pv
            edges[e, 4] = orient
        else:
            # Reversed edge: E_{q->p} == -E_{p->q} exactly, so evaluate canonically and flip.
            edges[e, 0] = qu
            edges[e, 1] = qv
            edges[e, 2] = pu - qu
            edges[e, 3] = pv - qv
            edges[e, 4] = -orient
    # Plane w = aw + gu (u - au) + gv (v - av): barycentric interpolation written so that a
    # face of constant w gives exactly that w (no 1 - l1 - l2 rounding).
    gu = ((bw - aw) * (cv - av) - (cw - aw) * (bv - av)) / area
    gv = ((cw - aw) * (bu - au) - (bw - aw) * (cu - au)) / area
    return True, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax


@njit(cache=True)
def _edge_value(edges, e, x, y):
    """Canonical edge function of edge e at (x, y), with the tie rule applied when it is 0."""
    du = edges[e, 2]
    dv = edges[e, 3]
    value = du * (y - edges[e, 1]) - dv * (x - edges[e, 0])
    if value == 0.0:
        # p + (eps, eps^2): the sign of -dv, else of du (> 0 in canonical order when dv == 0).
        value = 1.0 if dv <= 0.0 else -1.0
    return value


@njit(cache=True)
def covers(edges, x, y):
    for e in range(3):
        if _edge_value(edges, e, x, y) * edges[e, 4] <= 0.0:
            return False
    return True


@njit(cache=True)
def pixel_range(lo, hi, n):
    """Indices i in [0, n) with lo <= i + 0.5 <= hi, as (first, last); first > last if none."""
    a = max(lo - 0.5, 0.0)
    b = min(hi - 0.5, n - 1.0)
    if not (a <= b):
        return 0, -1
    return int(np.ceil(a)), int(np.floor(b))


@njit(cache=True)
def _row_span(edges, y, i0, i1):
    """Narrow [i0, i1] to the centres of row y that the edges can allow, with a 1-pixel margin."""
    xlo = i0 + 0.5
    xhi = i1 + 0.5
    for e in range(3):
        s = edges[e, 4]
        slope = -s * edges[e, 3]
        if slope == 0.0:
            continue  # a horizontal edge: the bounding box already bounds it
        offset = s * (edges[e, 2] * (y - edges[e, 1]) + edges[e, 3] * edges[e, 0])
        x = -offset / slope
        if slope > 0.0:
            xlo = max(xlo, x)
        else:
            xhi = min(xhi, x)
    a = max(xlo - 0.5 - 1.0, float(i0))
    b = min(xhi - 0.5 + 1.0, float(i1))
    if not (a <= b):
        return 0, -1
    return int(np.ceil(a)), int(np.floor(b))


@njit(cache=True)
def eye_linear(s, depth, ratio):
    """Slice coordinate of projective depth ``s`` for a grid whose slices are uniform in eye
    depth; ``ratio`` is near / far (see ``Grid.slice_coordinate``). 1.0 means identity."""
    if ratio == 1.0:
        return s
    t = s / depth
    denominator = 1.0 - t * (1.0 - ratio)
    if not (denominator > 0.0):
        return math.inf
    return depth * ratio * t / denominator


@njit(cache=True)
def fitted_depth(w, near, far, depth):
    """Slice coordinate of base depth ``w`` in a fitted column [near, far], clamped to [0, D]."""
    x = depth * (w - near) / (far - near)
    return min(max(x, 0.0), float(depth))


@njit(cache=True)
def _rasterize(tris, width, height, depth, solid, words, ratio, fitted, ranges):
    """Write every fragment into ``words``: OR one bit (surface) or XOR a toggle bit (solid).

    ``fitted``: remap each fragment into its column's range ``ranges`` (2, H, W) float64.
    """
    edges = np.zeros((3, 5))
    for t in range(tris.shape[0]):
        ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax = triangle_setup(tris, t, edges)
        if not ok:
            continue
        i0, i1 = pixel_range(u0, u1, width)
        j0, j1 = pixel_range(v0, v1, height)
        if i0 > i1 or j0 > j1:
            continue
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
                        continue  # an empty column takes no fragment
                    if not solid and not (w >= 0.0 and w <= depth):
                        continue  # outside the base grid: a surface fragment sets nothing
                    w = fitted_depth(w, near, far, depth)
                if solid:
                    # kstart = floor(w - 0.5) + 1 clamped to [0, D], in float so huge w is safe.
                    ks = min(max(np.floor(w - 0.5) + 1.0, 0.0), float(depth))
                    if not (ks < depth):
                        continue  # beyond the last slice centre (or NaN): toggles nothing
                    k = int(ks)
                    words[k >> 5, j, i] ^= np.uint32(1 << (k & 31))
                else:
                    if not (w >= 0.0 and w <= depth):
                        continue
                    k = min(int(np.floor(w)), depth - 1)
                    words[k >> 5, j, i] |= np.uint32(1 << (k & 31))


@njit(cache=True, parallel=True)
def _prefix_xor(words):
    """Turn toggle bits into spans: bit k becomes the XOR of toggles 0..k of its column.

    Rows in parallel (each thread owns whole rows), words in order within a row, with the
    row's carries in a small array that stays in cache (a grid-sized carry array made every
    word's pass stream it through memory again: 2048^3 took 3 s).
    """
    nq, h, w = words.shape
    mask32 = np.uint64(0xFFFFFFFF)
    for j in prange(h):
        carry = np.zeros(w, np.uint64)
        for q in range(nq):
            for i in range(w):
                # uint64 so the shifts cannot spill into a sign bit; the low 32 bits are the word.
                x = np.uint64(words[q, j, i])
                x ^= x << np.uint64(1)
                x ^= x << np.uint64(2)
                x ^= x << np.uint64(4)
                x ^= x << np.uint64(8)
                x ^= x << np.uint64(16)
                x = (x & mask32) ^ carry[i]
                words[q, j, i] = np.uint32(x)
                carry[i] = mask32 if (x >> np.uint64(31)) & np.uint64(1) else np.uint64(0)


@njit(cache=True)
def _count(tris, width, height, counts):
    """counts[j, i] += number of triangles covering centre (i, j), at any depth."""
    edges = np.zeros((3, 5))
    for t in range(tris.shape[0]):
        ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax = triangle_setup(tris, t, edges)
        if not ok:
            continue
        i0, i1 = pixel_range(u0, u1, width)
        j0, j1 = pixel_range(v0, v1, height)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if covers(edges, i + 0.5, j + 0.5):
                    counts[j, i] += 1


@njit(cache=True)
def _depth_extent(tris, width, height, depth, solid, ratio, lo, hi, counts):
    """Per column: min and max base w of its fragments (surface: those with 0 <= w <= D) into
    ``lo``/``hi`` (start at +inf/-inf), fragments counted into ``counts``."""
    edges = np.zeros((3, 5))
    for t in range(tris.shape[0]):
        ok, u0, u1, v0, v1, au, av, aw, gu, gv, wmin, wmax = triangle_setup(tris, t, edges)
        if not ok:
            continue
        i0, i1 = pixel_range(u0, u1, width)
        j0, j1 = pixel_range(v0, v1, height)
        if i0 > i1 or j0 > j1:
            continue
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
                if w != w:
                    continue  # NaN toggles and sets nothing in either mode
                if not solid and not (w >= 0.0 and w <= depth):
                    continue
                if w < lo[j, i]:
                    lo[j, i] = w
                if w > hi[j, i]:
                    hi[j, i] = w
                counts[j, i] += 1



# -- public API --------------------------------------------------------------------------------


def check_triangles(tri_grid: np.ndarray, width: int, height: int, depth: int, mode: str | None = None) -> np.ndarray:
    """``tri_grid`` as contiguous (F, 3, 3) float64 for the kernels, after checking its shape,
    the grid size (D a multiple of 32) and ``mode`` (None: any; else one of ``MODES``)."""
    tris = np.ascontiguousarray(tri_grid, dtype=np.float64)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3):
        raise ValueError(f"tri_grid must have shape (F, 3, 3), got {tris.shape}")
    for name, value in (("width", width), ("height", height), ("depth", depth)):
        if int(value) != value or not 1 <= value <= MAX_DIMENSION:
            raise GridError(f"grid {name} must be an integer in 1..{MAX_DIMENSION}, got {value}")
    if depth % WORD_BITS:
        raise GridError(f"grid depth must be a multiple of {WORD_BITS}, got {depth}")
    if mode is not None and mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} for the CPU backend (known: {', '.join(MODES)})")
    return tris


def kernel_ranges(column_range: np.ndarray | None, width: int, height: int) -> tuple[bool, np.ndarray]:
    """(fitted, (2, H, W) float64 ranges) for the kernels; a dummy array when not fitted."""
    if column_range is None:
        return False, np.zeros((2, 1, 1))
    return True, np.ascontiguousarray(check_column_range(column_range, width, height), dtype=np.float64)


def voxelize_cpu(
    tri_grid: np.ndarray,
    width: int,
    height: int,
    depth: int,
    mode: str = "surface",
    eye_linear_ratio: float = 1.0,
    column_range: np.ndarray | None = None,
    words: np.ndarray | None = None,
    finish: bool = True,
) -> np.ndarray:
    """Voxelize triangles given in grid coordinates (see the module docstring for the rules).

    Parameters
    ----------
    tri_grid : (F, 3, 3) float64
        Vertex (u, v, w) grid coordinates per triangle. Any winding; may reach outside the grid.
    width, height, depth : int
        Grid size W, H, D; D a multiple of 32.
    mode : {'surface', 'solid'}
        'surface': one bit per covered pixel centre, OR-combined. 'solid': voxel centres inside
        a closed mesh (XOR parity along each column).
    eye_linear_ratio : float
        1.0: w is the slice coordinate. Otherwise w is projective depth and slices are uniform
        in eye depth with near / far = this ratio (``Grid.slice_coordinate``).
    column_range : (2, H, W) float32, optional
        A fitted grid's (near, far) per column (``Grid.column_range``, e.g. from
        :func:`depth_range_cpu`); see "Fitted grids" in the module docstring.
    words : (D/32, H, W) uint32, optional
        Fragments of earlier triangles (a call with ``finish=False``) to add these to.
    finish : bool
        False leaves solid mode's toggles unresolved, for more triangles in a later call.

    Returns
    -------
    words : (D/32, H, W) uint32
        Bit ``k % 32`` of ``words[k // 32, j, i]`` is voxel (i, j, k).
    """
    tris = check_triangles(tri_grid, width, height, depth, mode)
    fitted, ranges = kernel_ranges(column_range, width, height)
    if words is None:
        words = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    elif words.shape != (depth // WORD_BITS, height, width) or words.dtype != np.uint32:
        raise ValueError(f"words must be ({depth // WORD_BITS}, {height}, {width}) uint32")
    _rasterize(tris, int(width), int(height), int(depth), mode == "solid", words, float(eye_linear_ratio),
               fitted, ranges)
    if mode == "solid" and finish:
        _prefix_xor(words)
    return words


#: Triangles gathered to float64 (F, 3, 3) at a time for ``voxelize_cpu_indexed`` (~19 MB).
GATHER_BLOCK = 1 << 18


def voxelize_cpu_indexed(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str) -> np.ndarray:
    """``voxelize_cpu`` over (V, 3) float32 vertices and (F, 3) faces, gathering the float64
    corners block by block rather than all at once (fragments only OR or XOR bits, so the order
    of blocks does not matter; the result is the same words)."""
    words = None
    corners = vertices.astype(np.float64)
    for start in range(0, max(len(faces), 1), GATHER_BLOCK):
        triangles = triangle_corners(corners, faces[start:start + GATHER_BLOCK])
        words = voxelize_cpu(triangles, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio,
                             grid.column_range, words=words, finish=start + GATHER_BLOCK >= len(faces))
    return words


def depth_range_cpu(
    tri_grid: np.ndarray,
    width: int,
    height: int,
    depth: int,
    mode: str = "surface",
    eye_linear_ratio: float = 1.0,
    min_span: float = MIN_SPAN,
) -> np.ndarray:
    """The fitted-grid pre-pass: each column's (near, far) in base slice coordinates.

    See "Fitted grids" in the module docstring for the rules. Computed in float64, then near
    rounded down and far rounded up to float32, so every fragment that counted lies in
    [near, far] exactly.

    Parameters
    ----------
    tri_grid, width, height, depth, mode, eye_linear_ratio
        As for :func:`voxelize_cpu`.
    min_span : float
        Smallest far - near, in base slices (``MIN_SPAN``); at most D.

    Returns
    -------
    column_range : (2, H, W) float32
        ``[0]`` near, ``[1]`` far, both in [0, D]; NaN in empty columns.
    """
    tris = check_triangles(tri_grid, width, height, depth, mode)
    if not 0.0 < min_span <= depth:
        raise ValueError(f"min_span must be in (0, {depth}], got {min_span}")
    lo = np.full((height, width), np.inf)
    hi = np.full((height, width), -np.inf)
    counts = np.zeros((height, width), np.int64)
    solid = mode == "solid"
    _depth_extent(tris, int(width), int(height), int(depth), solid, float(eye_linear_ratio), lo, hi, counts)
    d = float(depth)
    if solid:
        # The inside of a column lies between its first and last crossing; with an odd count
        # (an open mesh) parity leaves everything past the last one inside.
        near = np.maximum(lo, 0.0)
        far = np.where(counts % 2 == 1, d, np.minimum(hi, d))
        with np.errstate(invalid="ignore"):
            full = (counts > 0) & (near < far)
    else:
        near, far = lo, hi
        full = counts > 0
    return column_ranges(near, far, full, depth, min_span)


def column_ranges(near: np.ndarray, far: np.ndarray, full: np.ndarray, depth: int, min_span: float) -> np.ndarray:
    """(2, H, W) float32 fitted ranges from float64 (near, far) per column and the columns that
    hold anything (``full``; the others become NaN): far is raised to near + ``min_span``
    (lowering near when that passes D), then near is rounded down and far up to float32, so
    [near, far] still holds everything it held."""
    d = float(depth)
    near = np.where(full, near, 0.0)
    far = np.where(full, far, 0.0)
    far = np.maximum(far, near + min_span)
    over = far > d
    far = np.where(over, d, far)
    near = np.where(over, np.minimum(near, d - min_span), near)
    near32 = near.astype(np.float32)
    near32 = np.where(near32.astype(np.float64) > near, np.nextafter(near32, np.float32(-np.inf)), near32)
    far32 = far.astype(np.float32)
    far32 = np.where(far32.astype(np.float64) < far, np.nextafter(far32, np.float32(np.inf)), far32)
    out = np.stack([near32, far32]).astype(np.float32)
    out[:, ~full] = np.float32(np.nan)
    return out


def count_fragments(tri_grid: np.ndarray, width: int, height: int) -> np.ndarray:
    """How many triangles cover each pixel centre, at any depth (the coverage rule alone).

    Returns
    -------
    counts : (H, W) int32
        ``counts[j, i]`` for centre (i + 0.5, j + 0.5). On a closed mesh every entry is even.
    """
    tris = check_triangles(tri_grid, width, height, WORD_BITS, None)
    counts = np.zeros((height, width), np.int32)
    _count(tris, int(width), int(height), counts)
    return counts
