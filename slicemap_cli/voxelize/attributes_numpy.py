"""The attribute pass's rules (``attributes_cpu``) in plain numpy, for jobs too small to pay for numba.

A process that runs a numba kernel first spends about a second importing numba and setting up
its CPU target; the attribute pass of a few thousand triangles at 512^3 is tens of milliseconds
of work. So, as ``cpu_numpy`` does for the words, ``records_numpy`` takes the small regular
surface and solid jobs (``CANDIDATES``, ``RECORDS``; numba not loaded already), and
``record_ranks``/``face_normals`` here serve every backend, so that the GL path never loads
numba at all.

The arithmetic is the kernels': the fragments are ``cpu_numpy``'s (the same float64
operations as ``cpu``'s rasterizer), each sample's colour is ``attributes_cpu.sample_color``'s
operations in the same order, and the per-record sums are added one sample at a time from 0.0
in the kernels' order (one ``np.bincount`` over all samples, listed by ascending triangle, as
the serial and banded kernels add them), so the records are bit-identical to theirs
(tests/test_attributes_numpy.py compares them).
The 8-bit sRGB encoding of the resolve (here and in the kernels) uses, instead of a power
per record, the 255 exact thresholds of the encoding (``srgb8_thresholds``: found by bisection
with libm's ``pow``, which the kernels called before), through a table of buckets.
"""
from __future__ import annotations

import math
import sys
from functools import lru_cache
from typing import Any

import numpy as np

from ..grid import Grid
from ..scene.materials import CLAMP_TO_EDGE, MIRRORED_REPEAT
from ..slicemap import NO_MATERIAL, srgb_to_linear
from .prepare import triangle_corners

#: sRGB byte -> linear, for the kernels and shaders.
SRGB_LUT = srgb_to_linear(np.arange(256) / 255.0)

#: The material tally of the numpy path is dense (records x materials) up to this many entries.
TALLY_ENTRIES = 1 << 24
#: Most candidate pixel centres a job may have for the numpy path (its samples are all kept
#: until the end, ~50 bytes each; ``cpu_numpy.SMALL_CANDIDATES`` is twice this).
CANDIDATES = 2_000_000
#: Most records (a solid's interior has many, each of ~80 bytes of sums) for the numpy path.
RECORDS = 1 << 21


def record_ranks(words: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(Q, H, W) records before word q of column (j, i), records in voxel order (rows j, then
    columns i, then slices k; int32 below 2^31 records, else int64); the (H, W) int64 prefix
    count of set voxels per column; the number of records. ``attributes_cpu.record_ranks``
    where numba is loaded (the same numbers, faster), else numpy a word plane at a time (a
    reduction along the strided first axis is several times slower)."""
    if "numba" in sys.modules:
        from .attributes_cpu import record_ranks as kernel

        return kernel(words)
    counts = np.bitwise_count(words)
    nq, h, w = words.shape
    below = np.zeros((nq, h, w), np.int64 if nq * 32 >= 2**31 else np.int32)  # in the column, below word q
    for q in range(1, nq):
        np.add(below[q - 1], counts[q - 1], out=below[q])
    per_column = (below[-1] + counts[-1]).astype(np.int64).reshape(-1) if nq else np.zeros(h * w, np.int64)
    offsets = np.zeros(h * w, np.int64)
    np.cumsum(per_column[:-1], out=offsets[1:])
    total = int(offsets[-1] + per_column[-1]) if per_column.size else 0
    offsets = offsets.reshape(h, w)
    rank = below if below.dtype == (np.int32 if total < 2**31 else np.int64) else below.astype(np.int64)
    rank += offsets.astype(rank.dtype)
    return rank, offsets, total


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float64 unit geometric normals (v1 - v0) x (v2 - v0) / |...| (glTF winding), zeros
    for degenerate faces: ``attributes_cpu.face_normals``'s operations, in blocks of faces."""
    out = np.zeros((len(faces), 3))
    for start in range(0, len(faces), 1 << 16):
        f = faces[start:start + (1 << 16)]
        a, b, c = vertices[f[:, 0]], vertices[f[:, 1]], vertices[f[:, 2]]
        e0, e1, e2 = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], b[:, 2] - a[:, 2]
        g0, g1, g2 = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1], c[:, 2] - a[:, 2]
        n = np.stack([e1 * g2 - e2 * g1, e2 * g0 - e0 * g2, e0 * g1 - e1 * g0], axis=1)
        length = np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])
        ok = length > 0
        out[start:start + len(f)][ok] = n[ok] / length[ok, None]
    return out


def _srgb8(x: float) -> int:
    """The kernels' encoding of one clamped linear value (``attributes_cpu.resolve``)."""
    x = x * 12.92 if x <= 0.0031308 else 1.055 * x ** (1.0 / 2.4) - 0.055
    return math.floor(x * 255.0 + 0.5)


@lru_cache(maxsize=1)
def srgb8_thresholds() -> np.ndarray:
    """(255,) float64: entry b - 1 is the least x in [0, 1] the kernels encode as byte >= b, so
    a clamped value's byte is the number of thresholds at or below it (the encoding rises with
    x). Bisection between adjacent doubles, from a bracket around the analytic inverse."""
    out = np.empty(255)
    for b in range(1, 256):
        target = (b - 0.5) / 255.0
        guess = target / 12.92 if target <= 0.04045 else ((target + 0.055) / 1.055) ** 2.4
        lo, hi = max(guess * (1 - 1e-9), 0.0), min(guess * (1 + 1e-9), 1.0)
        if _srgb8(lo) >= b:
            lo = 0.0
        if _srgb8(hi) < b:
            hi = 1.0
        while True:  # byte(lo) < b <= byte(hi), unless lo is 0 and already >= b
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if _srgb8(mid) >= b:
                hi = mid
            else:
                lo = mid
        out[b - 1] = lo if _srgb8(lo) >= b else hi
    return out


#: Buckets of the sRGB table over [0, 1] (a power of two: x * BUCKETS and its floor are exact).
BUCKETS = 4096


@lru_cache(maxsize=1)
def srgb8_table() -> tuple[np.ndarray, np.ndarray, int]:
    """The kernels' 8-bit sRGB encoding as a table: (``srgb8_thresholds`` with +inf appended,
    (BUCKETS + 1,) int64 byte at each bucket's lower end, most thresholds inside one bucket).
    The byte of x is base[q] (q = floor(x * BUCKETS)) plus the thresholds in (q / BUCKETS, x]:
    at most ``steps`` comparisons, ``srgb8``."""
    thresholds = srgb8_thresholds()
    lower = np.arange(BUCKETS + 1) / BUCKETS
    base = np.searchsorted(thresholds, lower, side="right")
    steps = int((np.diff(base).max() if len(base) > 1 else 0) + 1)
    return np.append(thresholds, np.inf), base.astype(np.int64), steps


def srgb8(x: np.ndarray) -> np.ndarray:
    """The kernels' 8-bit sRGB bytes (int64) of clamped linear values (``srgb8_table``)."""
    thresholds, base, steps = srgb8_table()
    x = np.where(x == x, x, 0.0)  # NaN (a NaN factor) as 0, as the kernels' ``srgb8``
    byte = base[(x * BUCKETS).astype(np.int64)]
    for _ in range(steps):
        byte += x >= thresholds[byte]
    return byte


def resolve(color_sum: list[np.ndarray] | None, normal_sum: list[np.ndarray] | None, weight: np.ndarray,
            tally: np.ndarray | None, materials: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``attributes_cpu.resolve`` in numpy: (colour uint8 (N, 4), normal float32 (N, 3),
    material uint32 (N,)) from the per-channel sums (``color_sum`` None: colour not asked,
    zeros; ``normal_sum`` None: normal not asked, zeros) and the flat (N * materials) tally."""
    total = len(weight)
    everywhere = bool(total) and bool(weight.min() > 0.0)  # surface mode: every record has samples
    hit = slice(None) if everywhere else np.flatnonzero(weight > 0.0)
    w = weight[hit]
    color = np.zeros((total, 4), np.uint8)
    if color_sum is not None:
        for c in range(4):
            x = np.minimum(np.maximum(color_sum[c][hit] / w, 0.0), 1.0)
            if c < 3:
                color[hit, c] = srgb8(x)
            else:
                color[hit, c] = np.floor(x * 255.0 + 0.5)
    normal = np.zeros((total, 3), np.float32)
    if normal_sum is not None:
        n0, n1, n2 = normal_sum[0][hit], normal_sum[1][hit], normal_sum[2][hit]
        length = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        ok = np.flatnonzero(length > 0.0)
        rows = ok if everywhere else hit[ok]
        for c, n in enumerate((n0, n1, n2)):
            normal[rows, c] = n[ok] / length[ok]
    material = np.full(total, NO_MATERIAL, np.uint32)
    if tally is not None and materials:
        counts = tally.reshape(total, materials)[hit]
        best = counts.argmax(axis=1)
        sampled = np.flatnonzero(np.take_along_axis(counts, best[:, None], axis=1)[:, 0] > 0)
        material[sampled if everywhere else hit[sampled]] = best[sampled]
    return color, normal, material


def _wrap(i: np.ndarray, n: np.ndarray, mode: np.ndarray) -> np.ndarray:
    """``attributes_cpu._wrap`` per element."""
    first = mode[0]
    if (mode == first).all():  # one sampler (the usual case): its rule only
        if first == CLAMP_TO_EDGE:
            return np.minimum(np.maximum(i, 0), n - 1)
        if first != MIRRORED_REPEAT:
            return i % n
    clamp = np.minimum(np.maximum(i, 0), n - 1)
    m = i % (2 * n)
    mirror = np.where(m >= n, 2 * n - 1 - m, m)
    return np.where(mode == CLAMP_TO_EDGE, clamp, np.where(mode == MIRRORED_REPEAT, mirror, i % n))


def _texture(inputs: dict[str, np.ndarray], ti: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """``attributes_cpu.sample_texture`` per element (texture ti >= 0 of each): linear RGBA."""
    info = inputs["tex_info"][ti]
    texels, lut = inputs["tex_data"].view(np.uint32), inputs["lut"]  # RGBA texels: 4 bytes each
    offset, w, h, wrap_s, wrap_t, nearest = (info[:, c] for c in range(6))
    offset = offset // 4

    def channels(texel: np.ndarray) -> list[np.ndarray]:
        as_bytes = texel.view(np.uint8).reshape(-1, 4)  # little-endian: byte c is channel c
        return [lut[as_bytes[:, 0]], lut[as_bytes[:, 1]], lut[as_bytes[:, 2]], as_bytes[:, 3] / 255.0]

    fx = u * w - 0.5
    fy = v * h - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    ax = fx - x0
    ay = fy - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xa, xb = _wrap(x0, w, wrap_s), _wrap(x0 + 1, w, wrap_s)
    ya, yb = _wrap(y0, h, wrap_t), _wrap(y0 + 1, h, wrap_t)
    row_a, row_b = offset + ya * w, offset + yb * w
    t00, t10 = channels(texels[row_a + xa]), channels(texels[row_a + xb])
    t01, t11 = channels(texels[row_b + xa]), channels(texels[row_b + xb])
    bx = 1.0 - ax
    by = 1.0 - ay
    out = [by * (bx * t00[c] + ax * t10[c]) + ay * (bx * t01[c] + ax * t11[c]) for c in range(4)]
    near = np.flatnonzero(nearest)
    if len(near):  # magFilter NEAREST: the texel under (u, v)
        xn = _wrap(np.floor(u[near] * w[near]).astype(np.int64), w[near], wrap_s[near])
        yn = _wrap(np.floor(v[near] * h[near]).astype(np.int64), h[near], wrap_t[near])
        for c, values in enumerate(channels(texels[offset[near] + yn * w[near] + xn])):
            out[c][near] = values
    return out


def _colors(inputs: dict[str, np.ndarray], tri: np.ndarray, carried: np.ndarray | None, t: np.ndarray,
            f: np.ndarray, mat: np.ndarray, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """``attributes_cpu.sample_color`` per fragment (with the kernel's barycentrics): linear RGBA.
    ``tri``: (N, 3, 3) corners of each fragment's clipped triangle ``t``."""
    au, av = tri[:, 0, 0], tri[:, 0, 1]
    bu, bv = tri[:, 1, 0] - au, tri[:, 1, 1] - av
    cu, cv = tri[:, 2, 0] - au, tri[:, 2, 1] - av
    area = bu * cv - bv * cu
    l1 = ((x - au) * cv - (y - av) * cu) / area
    l2 = (bu * (y - av) - bv * (x - au)) / area
    l0 = 1.0 - l1 - l2
    uv, vc = inputs["corner_uv"], inputs["corner_color"]
    zero = np.zeros(len(t))
    uu, vv, vcol = zero, zero, [zero] * 4
    for m in range(3):  # each sum in the order of the corners
        if carried is None:  # nothing clipped: the identity rows' sums (attributes_cpu.sample_color)
            bm = (l0, l1, l2)[m]
        else:
            bm = l0 * carried[t, 0, m] + l1 * carried[t, 1, m] + l2 * carried[t, 2, m]
        uu = uu + bm * uv[f, m, 0]
        vv = vv + bm * uv[f, m, 1]
        if vc is None:  # no vertex colours: each is 1, and bm * 1.0 is bm exactly (the same sums)
            vcol = [vcol[0] + bm] * 4
        else:
            vcol = [vcol[c] + bm * vc[f, m, c] for c in range(4)]
    color = [inputs["factors"][mat, c] * vcol[c] for c in range(4)]
    ti = inputs["tex_of"][mat]
    textured = np.flatnonzero(ti >= 0)
    if len(textured):
        tex = _texture(inputs, ti[textured], uu[textured], vv[textured])
        for c in range(4):
            color[c][textured] *= tex[c]
    return color


def records_numpy(vertices: np.ndarray, faces: np.ndarray, carried: np.ndarray | None, grid: Grid, mode: str,
                  words: np.ndarray, rank: np.ndarray, total: int, inputs: dict[str, Any], want_color: bool,
                  want_material: bool, want_normal: bool = True,
                  even_with_numba: bool = False) -> tuple[np.ndarray, ...] | None:
    """``attributes._cpu_records``'s (sample count, colour, normal, material or None) for a
    small regular surface or solid job, or None where the kernels must run (numba loaded,
    unless ``even_with_numba``; a fitted grid, another mode, too many candidates or records,
    a non-finite triangle or depth)."""
    from . import cpu_numpy

    materials = len(inputs["factors"]) if want_material else 0
    if mode not in cpu_numpy.MODES or grid.is_fitted or ("numba" in sys.modules and not even_with_numba):
        return None
    if total > RECORDS or total * materials > TALLY_ENTRIES:
        return None
    corners = vertices.astype(np.float64)
    plans = _plan(corners, faces, grid) if np.isfinite(corners).all() else None
    if plans is None:
        return None
    samples: list[tuple[np.ndarray, ...]] = []
    for index, block, ranges in plans:
        s = cpu_numpy._setup(block, ranges)
        for t, r in cpu_numpy.candidates(s):
            try:
                found = _samples(s, t, r, grid, mode, words, rank)
            except cpu_numpy._NotFinite:
                return None
            if found is None:
                continue
            rec, t, x, y = found
            rows = s["index"][t]  # of the block
            t = index[rows]  # the clipped triangle
            f = t.astype(np.int64) if carried is None else (carried[t, 0, 3] + 0.5).astype(np.int64)
            colors = _colors(inputs, block[rows], carried, t, f, inputs["face_material"][f], x, y) if want_color else []
            samples.append((rec, f, *colors))
    return _sums(samples, total, inputs, materials, want_color, want_normal)


def _plan(corners: np.ndarray, faces: np.ndarray, grid: Grid) -> list[tuple[np.ndarray, np.ndarray, tuple]] | None:
    """Per block of triangles: (the indices of those whose bounding box holds a pixel centre,
    their float64 corners, their pixel ranges); None past ``CANDIDATES`` candidate centres."""
    from . import cpu_numpy

    plans, candidates = [], 0
    for start in range(0, len(faces), cpu_numpy.TRIANGLE_BLOCK):
        block = triangle_corners(corners, faces[start:start + cpu_numpy.TRIANGLE_BLOCK])
        ranges = cpu_numpy._ranges(block, grid.width, grid.height)
        reach = np.flatnonzero((ranges[0] <= ranges[1]) & (ranges[2] <= ranges[3]))
        ranges = tuple(r[reach] for r in ranges)
        candidates += int(np.sum((ranges[1] - ranges[0] + 1) * (ranges[3] - ranges[2] + 1)))
        if candidates > CANDIDATES:
            return None
        if len(reach):
            plans.append((start + reach, block[reach], ranges))
    return plans


def _samples(s: dict[str, np.ndarray], t: np.ndarray, r: np.ndarray, grid: Grid, mode: str, words: np.ndarray,
             rank: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """(record, set-up triangle, x, y) of each sample that candidates r of triangles t give, in
    the kernels' order (``attributes_cpu.accumulate``: a solid's lower slice, then its upper)."""
    from . import cpu_numpy

    height, width, depth = grid.height, grid.width, grid.depth
    t, i, j, x, y, w = cpu_numpy._covered(s, t, r, depth, float(grid.eye_linear_ratio))
    if mode == "solid":
        ks = np.minimum(np.maximum(np.floor(w - 0.5) + 1.0, 0.0), float(depth)).astype(np.int64)
        frag = np.repeat(np.arange(len(t)), 2)
        k = np.stack([ks - 1, ks], axis=1).reshape(-1)
        ok = np.flatnonzero((k >= 0) & (k < depth))
        frag, k = frag[ok], k[ok]
    else:
        frag = np.flatnonzero((w >= 0.0) & (w <= depth))
        k = np.minimum(np.floor(w[frag]).astype(np.int64), depth - 1)
    at = ((k >> 5) * height + j[frag]) * width + i[frag]
    word = words.reshape(-1)[at].astype(np.int64)
    bit = k & 31
    kept = np.flatnonzero((word >> bit) & 1)
    if not len(kept):
        return None
    frag, at, word, bit = frag[kept], at[kept], word[kept], bit[kept]
    rec = rank.reshape(-1)[at].astype(np.int64) + np.bitwise_count(word & ((1 << bit) - 1))
    return rec, t[frag], x[frag], y[frag]


def _sums(samples: list[tuple[np.ndarray, ...]], total: int, inputs: dict[str, Any], materials: int,
          want_color: bool, want_normal: bool) -> tuple[np.ndarray, ...]:
    """The records from all samples, in order: ``np.bincount`` adds its weights one at a time in
    input order, from 0.0, as the kernels add a record's samples."""
    rec = np.concatenate([s[0] for s in samples]) if samples else np.zeros(0, np.int64)
    f = np.concatenate([s[1] for s in samples]) if samples else np.zeros(0, np.int64)
    weight = np.bincount(rec, minlength=total).astype(np.float64)
    normal_sum = [np.bincount(rec, inputs["face_normal"][f, c], minlength=total) for c in range(3)] \
        if want_normal else None
    color_sum = None
    if want_color:
        color_sum = [np.bincount(rec, np.concatenate([s[2 + c] for s in samples]) if samples else None,
                                 minlength=total) for c in range(4)]
    tally = None
    if materials:
        mat = inputs["face_material"][f].astype(np.int64)
        keep = mat < materials
        tally = np.bincount(rec[keep] * materials + mat[keep], minlength=total * materials)
    color, normal, material = resolve(color_sum, normal_sum, weight, tally, materials)
    return weight, color, normal, (material if materials else None)
