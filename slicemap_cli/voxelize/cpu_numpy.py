"""The CPU backend's surface and solid rules in plain numpy, for jobs too small to pay for numba.

A process that runs a numba kernel first spends about a second importing numba and setting up
its CPU target, cached kernels or not; voxelizing a few thousand triangles at 64^3 is a few
milliseconds of work. So ``api._run_cpu`` sends small jobs here (``plan_small``: at most
``SMALL_CANDIDATES`` pixel centres in the triangles' bounding boxes, a regular grid, finite
coordinates, numba not loaded already; the bounding boxes found there are the ones the
rasterization uses) and the rest to :mod:`.cpu`'s kernels.

A process that goes on voxelizing (a library loop over a model folder, a batch of scenes) would
pay numpy's rules for ever where numba's kernels, once started, are 3-8x faster a job, so
the numpy rules stop being chosen once the process has spent ``NUMBA_START_SECONDS`` in them
(about what starting numba costs): the rent-or-buy rule, whose total stays within a few
times the better choice made in hindsight. Both give the same words, so which one ran never
shows in a result.

The rules are :mod:`.cpu`'s (its module docstring defines them), and so is the arithmetic: the
same float64 operations in the same order (``triangle_setup``, ``_edge_value``,
``eye_linear``), evaluated for all candidate centres of a block of triangles at once, so the
words are bit-identical to the kernels' (tests/test_cpu_numpy.py compares them on random,
tie-heavy and real scenes). Fragments are combined with ``np.bitwise_or.at`` /
``np.bitwise_xor.at``; solid mode's toggles are resolved by the same prefix XOR along columns.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from ..grid import WORD_BITS, Grid
from .prepare import triangle_corners

#: Most candidate pixel centres (summed bounding-box areas) a job may have to run here. Numpy
#: costs ~0.1 us a candidate; numba's start costs ~1 s, its kernel ~0.01 us a candidate.
SMALL_CANDIDATES = 4_000_000

#: Candidate centres evaluated at once, and triangles set up at once: temporaries of a few
#: hundred KB that the allocator reuses and the cache holds (whole-scene arrays are fresh pages).
BLOCK_CANDIDATES = 1 << 16
TRIANGLE_BLOCK = 1 << 15

MODES = ("surface", "solid")

#: Seconds of numpy rules after which a process starts numba instead: numba's import, its CPU
#: target and a cached kernel's load took 0.5-0.7 s on the 2-core test machine.
NUMBA_START_SECONDS = 0.5

#: Seconds this process has spent in ``voxelize_numpy``.
_numpy_seconds = 0.0


def _pixel_range(lo: np.ndarray, hi: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """cpu.pixel_range per triangle: (first, last) index with lo <= i + 0.5 <= hi in [0, n)."""
    a = np.maximum(lo - 0.5, 0.0)
    b = np.minimum(hi - 0.5, n - 1.0)
    empty = ~(a <= b)
    first = np.where(empty, 0, np.ceil(np.where(empty, 0.0, a))).astype(np.int64)
    last = np.where(empty, -1, np.floor(np.where(empty, 0.0, b))).astype(np.int64)
    return first, last


def _ranges(corners: np.ndarray, width: int, height: int) -> tuple[np.ndarray, ...]:
    """(i0, i1, j0, j1) pixel ranges of (F, 3, >=2) corners' bounding boxes (elementwise
    min/max: a reduction over an axis of 3 is several times slower)."""
    u, v = corners[:, :, 0], corners[:, :, 1]
    i0, i1 = _pixel_range(np.minimum(np.minimum(u[:, 0], u[:, 1]), u[:, 2]),
                          np.maximum(np.maximum(u[:, 0], u[:, 1]), u[:, 2]), width)
    j0, j1 = _pixel_range(np.minimum(np.minimum(v[:, 0], v[:, 1]), v[:, 2]),
                          np.maximum(np.maximum(v[:, 0], v[:, 1]), v[:, 2]), height)
    return i0, i1, j0, j1


def _setup(tris: np.ndarray, ranges: tuple[np.ndarray, ...]) -> dict[str, np.ndarray]:
    """cpu.triangle_setup for triangles whose pixel ranges (``_plan``) hold a centre: those of
    non-zero area, with their ranges."""
    i0, i1, j0, j1 = ranges
    au, av, aw = tris[:, 0, 0], tris[:, 0, 1], tris[:, 0, 2]
    bu, bv, bw = tris[:, 1, 0], tris[:, 1, 1], tris[:, 1, 2]
    cu, cv, cw = tris[:, 2, 0], tris[:, 2, 1], tris[:, 2, 2]
    area = (bu - au) * (cv - av) - (bv - av) * (cu - au)
    kept = np.flatnonzero(area != 0.0)
    tris, area = tris[kept], area[kept]
    au, av, aw = au[kept], av[kept], aw[kept]
    bu, bv, bw = bu[kept], bv[kept], bw[kept]
    cu, cv, cw = cu[kept], cv[kept], cw[kept]
    orient = np.where(area > 0.0, 1.0, -1.0)
    setup = {"au": au, "av": av, "aw": aw, "i0": i0[kept], "i1": i1[kept], "j0": j0[kept], "j1": j1[kept],
             "index": kept}
    for e in range(3):
        pu, pv = tris[:, e, 0], tris[:, e, 1]
        qu, qv = tris[:, (e + 1) % 3, 0], tris[:, (e + 1) % 3, 1]
        forward = (pu < qu) | ((pu == qu) & (pv < qv))
        # canonical order: the lexicographically smaller end first, the sign flipped when reversed
        setup[f"lu{e}"] = np.where(forward, pu, qu)
        setup[f"lv{e}"] = np.where(forward, pv, qv)
        setup[f"du{e}"] = np.where(forward, qu - pu, pu - qu)
        setup[f"dv{e}"] = np.where(forward, qv - pv, pv - qv)
        setup[f"s{e}"] = np.where(forward, orient, -orient)
    setup["gu"] = ((bw - aw) * (cv - av) - (cw - aw) * (bv - av)) / area
    setup["gv"] = ((cw - aw) * (bu - au) - (bw - aw) * (cu - au)) / area
    return setup


#: Per block of faces: (the faces whose bounding box holds a pixel centre, their (i0, i1, j0, j1)).
Plan = list[tuple[np.ndarray, tuple[np.ndarray, ...]]]


def _plan(vertices: np.ndarray, faces: np.ndarray, width: int, height: int, limit: int) -> Plan | None:
    """The triangles that reach a pixel centre and their pixel ranges, block by block; None
    once their bounding boxes hold more than ``limit`` candidate centres."""
    uv = vertices[:, :2].astype(np.float64)
    plan: Plan = []
    total = 0
    for start in range(0, len(faces), TRIANGLE_BLOCK):
        block = faces[start:start + TRIANGLE_BLOCK]
        i0, i1, j0, j1 = _ranges(uv[block], width, height)
        reach = np.flatnonzero((i0 <= i1) & (j0 <= j1))
        ranges = (i0[reach], i1[reach], j0[reach], j1[reach])
        total += int(np.sum((ranges[1] - ranges[0] + 1) * (ranges[3] - ranges[2] + 1)))
        if total > limit:
            return None
        plan.append((block[reach], ranges))
    return plan


def plan_small(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str) -> Plan | None:
    """The plan ``voxelize_numpy`` follows when the numpy rules are the faster way for this job
    (see the module docstring), else None."""
    if mode not in MODES or grid.is_fitted or "numba" in sys.modules or _numpy_seconds >= NUMBA_START_SECONDS:
        return None
    if len(faces) > SMALL_CANDIDATES or not np.isfinite(vertices).all():
        return None
    return _plan(vertices, faces, grid.width, grid.height, SMALL_CANDIDATES)


def small_enough(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str) -> bool:
    """Whether the numpy rules are the faster way for this job (see the module docstring)."""
    return plan_small(vertices, faces, grid, mode) is not None


class _NotFinite(Exception):
    """A depth came out NaN: the kernels' float rules for it are theirs alone."""


def _covered(s: dict[str, np.ndarray], t: np.ndarray, r: np.ndarray, depth: int, ratio: float):
    """(t, i, j, x, y, w) of the covered pixel centres among candidates r of set-up triangles t,
    w the depth in slices (cpu.eye_linear applied); _NotFinite when a depth is NaN."""
    nx = s["i1"][t] - s["i0"][t] + 1
    i = s["i0"][t] + r % nx
    j = s["j0"][t] + r // nx
    x = i + 0.5
    y = j + 0.5
    covered = np.ones(len(t), dtype=bool)
    for e in range(3):
        du, dv = s[f"du{e}"][t], s[f"dv{e}"][t]
        value = du * (y - s[f"lv{e}"][t]) - dv * (x - s[f"lu{e}"][t])
        # a centre on the edge: p + (eps, eps^2) decides, the sign of -dv, else of du
        value = np.where(value == 0.0, np.where(dv <= 0.0, 1.0, -1.0), value)
        covered &= value * s[f"s{e}"][t] > 0.0
    keep = np.flatnonzero(covered)
    t, i, j, x, y = t[keep], i[keep], j[keep], x[keep], y[keep]
    w = s["aw"][t] + s["gu"][t] * (x - s["au"][t]) + s["gv"][t] * (y - s["av"][t])
    if ratio != 1.0:  # cpu.eye_linear
        q = w / depth
        denominator = 1.0 - q * (1.0 - ratio)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            w = np.where(denominator > 0.0, depth * ratio * q / denominator, np.inf)
    if np.isnan(w).any():
        raise _NotFinite
    return t, i, j, x, y, w


def _fragments(s: dict[str, np.ndarray], t: np.ndarray, r: np.ndarray, depth: int, ratio: float, solid: bool):
    """(i, j, k) of the fragments that candidate r of triangle t makes, in cpu._rasterize's rules."""
    t, i, j, x, y, w = _covered(s, t, r, depth, ratio)
    if solid:
        ks = np.minimum(np.maximum(np.floor(w - 0.5) + 1.0, 0.0), float(depth))
        inside = ks < depth
        k = ks[inside].astype(np.int64)
    else:
        inside = (w >= 0.0) & (w <= depth)
        k = np.minimum(np.floor(w[inside]).astype(np.int64), depth - 1)
    return i[inside], j[inside], k


def prefix_xor(words: np.ndarray) -> None:
    """cpu._prefix_xor in numpy: toggle bits become spans along each column, in place, a band
    of rows at a time (its uint64 temporaries a few MB, not 2x the grid)."""
    nq, h, w = words.shape
    rows = max(1, BLOCK_CANDIDATES // max(1, nq * w))
    for j in range(0, h, rows):
        band = words[:, j:j + rows]
        x = band.astype(np.uint64)
        for shift in (1, 2, 4, 8, 16):
            x ^= x << np.uint64(shift)
        x &= np.uint64(0xFFFFFFFF)
        top = (x >> np.uint64(31)) & np.uint64(1)  # each word's own parity
        before = np.zeros_like(top)
        np.bitwise_xor.accumulate(top[:-1], axis=0, out=before[1:])  # parity of the words below it
        x ^= before * np.uint64(0xFFFFFFFF)
        band[...] = x.astype(np.uint32)


def voxelize_numpy(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str,
                   plan: Plan | None = None) -> np.ndarray | None:
    """``cpu.voxelize_cpu_indexed``'s words for a regular grid, or None when a depth is NaN
    (then the kernels decide). ``plan``: from ``plan_small`` (made here when not given)."""
    global _numpy_seconds
    start = time.perf_counter()
    try:
        return _voxelize(vertices, faces, grid, mode, plan)
    finally:
        _numpy_seconds += time.perf_counter() - start


def _voxelize(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str, plan: Plan | None) -> np.ndarray | None:
    width, height, depth = grid.width, grid.height, grid.depth
    if plan is None:
        plan = _plan(vertices, faces, width, height, limit=len(faces) * width * height)
    words = np.zeros((depth // WORD_BITS, height, width), np.uint32)
    corners = vertices.astype(np.float64)
    solid = mode == "solid"
    ratio = float(grid.eye_linear_ratio)
    for reaching, ranges in plan:
        if len(reaching) and not _rasterize(_setup(triangle_corners(corners, reaching), ranges), words, ratio, solid):
            return None
    if solid:
        prefix_xor(words)
    return words


def candidates(s: dict[str, np.ndarray], block: int = BLOCK_CANDIDATES):
    """(t, r): candidate centre r of set-up triangle t, whole triangles up to ``block`` centres
    at once (a bigger triangle alone), in triangle order."""
    counts = (s["i1"] - s["i0"] + 1) * (s["j1"] - s["j0"] + 1)
    ends = np.cumsum(counts)
    first = 0
    while first < len(counts):
        start = ends[first] - counts[first]
        last = max(first + 1, int(np.searchsorted(ends, start + block, side="right")))
        t = np.repeat(np.arange(first, last), counts[first:last])
        r = np.arange(len(t), dtype=np.int64) - np.repeat(ends[first:last] - counts[first:last] - start,
                                                          counts[first:last])
        yield t, r
        first = last


def _rasterize(s: dict[str, np.ndarray], words: np.ndarray, ratio: float, solid: bool) -> bool:
    """OR (surface) or XOR (solid toggles) the fragments of set-up triangles into ``words``;
    False when a depth is NaN."""
    depth, height, width = words.shape[0] * WORD_BITS, words.shape[1], words.shape[2]
    flat = words.reshape(-1)
    combine = np.bitwise_xor if solid else np.bitwise_or
    for t, r in candidates(s):
        try:
            i, j, k = _fragments(s, t, r, depth, ratio, solid)
        except _NotFinite:
            return False
        index = ((k >> 5) * height + j) * width + i
        combine.at(flat, index, (np.uint32(1) << (k & 31).astype(np.uint32)))
    return True
