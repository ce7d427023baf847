"""Culling and clamping: each caster's verdict (rules a, b, c) and its clamped volume.

A kept volume is cut to each receiver interval behind the caster (one piece per interval, closed
with caps on the cut planes); with ``tiles=N`` the footprint is first split into N x N tiles,
each with its own intervals, and tiles with the same intervals merged into one piece. See the
package docstring ("Clamping and culling") for the rules and why counting through the clamped
volumes gives the same shadow on every receiver.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import SlicemapError
from ...grid import Grid
from ...scene import Scene, SceneObject
from ..camera import Camera
from ..light import Light
from .geometry import INTERIOR, boundary_edges, clip_closed, split_triangles, weld
from .lightspace import CULL_LIGHTS, columns_touched, dilate, from_light_space, light_plane, to_light_space
from .objects import object_faces
from .occluders import Occluders
from .receivers import ReceiverMap
from .results import CasterResult, CullResult, Piece
from .volumes import Volume, build_chains, full_volume


def _point_clip_plane(grid: Grid) -> np.ndarray | None:
    """For a perspective light grid: the world plane a little in front of the light, beyond which
    (towards the receivers) casters are kept; None for orthographic grids."""
    if grid.is_affine:
        return None
    m = grid.world_to_grid
    near = float(grid.view.get("near", 1.0))
    plane = m[3] - 1e-3 * near * np.array([0.0, 0.0, 0.0, 1.0])  # q >= 1e-3 near
    return plane / np.linalg.norm(plane[:3])


def _place(result: "CasterResult", grid: Grid, points: np.ndarray | None = None) -> np.ndarray:
    """Store the caster's chain in light space on ``result`` (``points``: its chain points already
    there); returns the light-space triangles (M, 3, 3)."""
    chain = result.chain
    if points is None:
        points = to_light_space(grid, chain.points)
    tris = points[chain.corner_ids]
    if not np.all(np.isfinite(tris)):
        raise SlicemapError(f"caster {result.name!r} cannot be placed in the light grid")
    result.uvs, result.edge_uvs, result.point_uvs = tris, points[chain.edges], points
    result.s_near = float(tris[:, :, 2].min()) if len(tris) else float("inf")
    uv = tris[:, :, :2].reshape(-1, 2)
    result.complete = bool(np.all(uv >= 0) and np.all(uv[:, 0] <= grid.width) and np.all(uv[:, 1] <= grid.height))
    return tris


def _set_footprint(result: "CasterResult", columns: np.ndarray) -> None:
    result.columns = np.unique(columns)
    result.footprint = int(len(result.columns))


def _sweep(tris: np.ndarray, points: np.ndarray, edges: np.ndarray,
           face_labels: np.ndarray, side_labels: np.ndarray, s_far: float) -> tuple[np.ndarray, np.ndarray]:
    """The finite sweep of a light-space chain to s = s_far: S, sides, S reversed at s_far."""
    a, b = points[edges[:, 0]], points[edges[:, 1]]
    a2, b2 = a.copy(), b.copy()
    a2[:, 2] = s_far
    b2[:, 2] = s_far
    far = tris[:, ::-1].copy()
    far[:, :, 2] = s_far
    out = np.concatenate([tris, np.stack([b, a, a2], axis=1), np.stack([b, a2, b2], axis=1), far])
    labels = np.concatenate([face_labels, side_labels, side_labels, np.full(len(far), -1, np.int64)])
    return out, labels


class _Planes:
    """Rows of world planes, appended in blocks; ``add`` returns the first new row."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []
        self.rows = 0

    def add(self, planes: np.ndarray) -> int:
        block = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
        first = self.rows
        self.blocks.append(block)
        self.rows += len(block)
        return first

    def table(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.zeros((0, 4))


def _clamp_piece(
    tris: np.ndarray,
    points: np.ndarray,
    edges: np.ndarray,
    face_labels: np.ndarray,
    side_labels: np.ndarray,
    intervals: list[tuple[float, float]],
    plane_table: _Planes,
    grid: Grid,
) -> tuple[np.ndarray, np.ndarray]:
    """Light-space clamped triangles (N, 3, 3) and their plane rows for one tile's chain."""
    outs, labels = [], []
    s_top = float(tris[:, :, 2].max())
    for s0, s1 in intervals:
        s_far = max(s1, s_top) + 1.0 + abs(s1) * 1e-6
        swept, lab = _sweep(tris, points, edges, face_labels, side_labels, s_far)
        lo_row = plane_table.add(light_plane(grid, 2, s0))
        hi_row = plane_table.add(light_plane(grid, 2, s1))
        swept, lab = clip_closed(swept, lab, 2, s0, "above", lo_row)
        if len(swept):
            swept, lab = clip_closed(swept, lab, 2, s1, "below", hi_row)
        if len(swept):
            if np.any(lab < 0):  # the far cap lies beyond s1 and must be gone
                raise AssertionError("far cap survived clamping")
            outs.append(swept)
            labels.append(lab)
    if not outs:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    return np.concatenate(outs), np.concatenate(labels)


def _outside(grid: Grid, frustum: np.ndarray, lo: np.ndarray, hi: np.ndarray,
             intervals: Sequence[tuple[float, float]]) -> bool:
    """True when the light-space box [lo, hi] (u, v) x [first s0, last s1] lies outside one of the
    ``frustum`` planes (every corner on its outer side)."""
    s0, s1 = intervals[0][0], intervals[-1][1]
    corners = np.array([[u, v, s_] for u in (lo[0], hi[0]) for v in (lo[1], hi[1]) for s_ in (s0, s1)])
    world = from_light_space(grid, corners)
    if not np.all(np.isfinite(world)):
        return False
    outside = (world @ frustum[:, :3].T + frustum[:, 3]) < 0
    return bool(np.any(np.all(outside, axis=0)))


def _tile_edges(lo: int, hi: int, tiles: int) -> list[int]:
    """Integer cut positions splitting columns lo..hi (inclusive) into up to ``tiles`` parts."""
    n = hi - lo + 1
    cuts = sorted({lo + (n * k) // tiles for k in range(tiles)} | {hi + 1})
    return cuts


@dataclass(eq=False)
class _Footprint:
    """A caster's footprint as a mask over its own box of columns, grown by the receiver map's
    dilation and a tile margin: ``mask[y, x]`` is column (ox + x, oy + y); (rows, cols) its set
    cells; i0..i1, j0..j1 (inclusive) the box of the set columns."""

    mask: np.ndarray
    ox: int
    oy: int
    ex: int
    ey: int
    rows: np.ndarray
    cols: np.ndarray
    i0: int
    i1: int
    j0: int
    j1: int

    @classmethod
    def of(cls, result: CasterResult, receiver_map: ReceiverMap, width: int, height: int) -> "_Footprint":
        assert result.columns is not None
        grow = receiver_map.dilation + 1
        fi, fj = result.columns % width, result.columns // width
        ox, oy = max(int(fi.min()) - grow, 0), max(int(fj.min()) - grow, 0)
        ex, ey = min(int(fi.max()) + grow + 1, width), min(int(fj.max()) + grow + 1, height)
        mask2d = np.zeros((ey - oy, ex - ox), bool)
        mask2d[fj - oy, fi - ox] = True
        for _ in range(receiver_map.dilation):
            mask2d = dilate(mask2d)
        rows, cols_ = np.nonzero(mask2d)
        i0, i1, j0, j1 = int(cols_.min()) + ox, int(cols_.max()) + ox, int(rows.min()) + oy, int(rows.max()) + oy
        return cls(mask2d, ox, oy, ex, ey, rows, cols_, i0, i1, j0, j1)


def clamp_caster(
    result: CasterResult,
    grid: Grid,
    receiver_map: ReceiverMap,
    tiles: int = 1,
    max_intervals: int = 4,
    frustum: np.ndarray | None = None,
) -> None:
    """Apply rule (a) and clamp: fills ``result.pieces`` and ``result.clamped``, or culls it.

    With ``frustum`` (camera planes, ``Camera.frustum_planes``) a caster whose pieces' light-space
    boxes all lie outside one plane is culled by rule (c) before its volume is built: the clamped
    volume lies inside those boxes.
    """
    chain = result.chain
    if chain.empty:
        result.status, result.rule = "culled", "a"
        return
    width, height = grid.width, grid.height
    if result.uvs is None:
        _place(result, grid)
    if result.columns is None:
        _set_footprint(result, columns_touched(result.uvs[:, :, :2], width, height)[1])
    if result.footprint == 0:
        result.status, result.rule = "culled", "a"
        return
    footprint = _Footprint.of(result, receiver_map, width, height)
    plane_table = _Planes()
    face_labels = np.arange(len(result.uvs), dtype=np.int64) + plane_table.add(chain.face_planes)
    side_first = plane_table.add(chain.edge_planes)
    skipped_outside = False
    if tiles <= 1:
        pieces = _clamp_whole(result, grid, receiver_map, footprint, face_labels, chain.edge_labels + side_first,
                              plane_table, max_intervals, frustum)
        if pieces is None:
            return  # culled by rule (c)
    else:
        pieces, skipped_outside = _clamp_tiles(result, grid, receiver_map, footprint, face_labels, side_first,
                                               plane_table, tiles, max_intervals, frustum)
    if not result.pieces:
        result.status, result.rule = "culled", ("c" if skipped_outside else "a")
        return
    table = plane_table.table()
    uvs = np.concatenate([p[0] for p in pieces])
    labels = np.concatenate([p[1] for p in pieces])
    world = from_light_space(grid, uvs.reshape(-1, 3)).reshape(-1, 3, 3)
    corners = np.concatenate([world, np.ones((len(world), 3, 1))], axis=2)
    result.clamped = Volume(corners, table[labels])


def _clamp_whole(
    result: CasterResult,
    grid: Grid,
    receiver_map: ReceiverMap,
    footprint: _Footprint,
    face_labels: np.ndarray,
    side_labels: np.ndarray,
    plane_table: _Planes,
    max_intervals: int,
    frustum: np.ndarray | None,
) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """One piece for the whole footprint (``tiles=1``); None when rule (c) culls the caster."""
    tris, points, fp = result.uvs, result.point_uvs, footprint
    assert tris is not None and points is not None
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    columns = (fp.rows + fp.oy) * grid.width + (fp.cols + fp.ox)
    intervals = receiver_map.intervals(columns, result.s_near, max_intervals)
    if intervals:
        result.pieces.append(Piece((fp.i0, fp.j0, fp.i1 + 1, fp.j1 + 1), intervals))
        lo, hi = tris[:, :, :2].reshape(-1, 2).min(axis=0), tris[:, :, :2].reshape(-1, 2).max(axis=0)
        if frustum is not None and _outside(grid, frustum, lo, hi, intervals):
            result.status, result.rule = "culled", "c"
            return None
        pieces.append(_clamp_piece(tris, points, result.chain.edges, face_labels,
                                   side_labels, intervals, plane_table, grid))
    return pieces


def _clamp_tiles(
    result: CasterResult,
    grid: Grid,
    receiver_map: ReceiverMap,
    footprint: _Footprint,
    face_labels: np.ndarray,
    side_first: int,
    plane_table: _Planes,
    tiles: int,
    max_intervals: int,
    frustum: np.ndarray | None,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], bool]:
    """One piece per group of footprint tiles that share their intervals (``tiles > 1``), and
    whether rule (c) dropped any group."""
    groups = _tile_groups(result, grid, receiver_map, footprint, face_labels, side_first, plane_table,
                          tiles, max_intervals)
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    skipped_outside = False
    # tiles with the same intervals make one piece: the walls between them cancel
    for intervals, members in groups.items():
        t = np.concatenate([m[1] for m in members])
        parent = np.concatenate([m[2] for m in members])
        labels = np.concatenate([m[3] for m in members])
        rects = np.array([m[0] for m in members])
        uv = t[:, :, :2].reshape(-1, 2)
        if frustum is not None and _outside(grid, frustum, uv.min(axis=0), uv.max(axis=0), intervals):
            skipped_outside = True
            continue
        pts, ids = weld(t)
        ids = ids.reshape(-1, 3)
        tile_edges, tile_labels = boundary_edges(ids, labels)
        if np.any(tile_labels < 0):
            raise AssertionError("an interior edge of a tile chain did not cancel")
        box = (int(rects[:, 0].min()), int(rects[:, 1].min()), int(rects[:, 2].max()), int(rects[:, 3].max()))
        result.pieces.append(Piece(box, list(intervals), len(members)))
        pieces.append(_clamp_piece(t, pts, tile_edges, parent, tile_labels,
                                   list(intervals), plane_table, grid))
    return pieces, skipped_outside


def _tile_groups(
    result: CasterResult,
    grid: Grid,
    receiver_map: ReceiverMap,
    footprint: _Footprint,
    face_labels: np.ndarray,
    side_first: int,
    plane_table: _Planes,
    tiles: int,
    max_intervals: int,
) -> dict[tuple[tuple[float, float], ...], list]:
    """The chain cut into the footprint's N x N tiles, grouped by the tiles' receiver intervals:
    intervals -> [(tile box, triangles, face labels, edge labels), ...]."""
    chain, tris, fp, width = result.chain, result.uvs, footprint, grid.width
    assert tris is not None
    n_faces = len(tris)
    cut_u, cut_v = _tile_edges(fp.i0, fp.i1, tiles), _tile_edges(fp.j0, fp.j1, tiles)
    wall_rows: dict[tuple[int, int], int] = {}

    def wall(axis: int, value: int) -> int:
        # a tile wall's plane row, one per cut position, shared by the tiles on both sides
        key = (axis, value)
        if key not in wall_rows:
            wall_rows[key] = plane_table.add(light_plane(grid, axis, float(value)))
        return wall_rows[key]

    # label the chain's boundary edges with their side-plane rows; the rest cancel
    a_ids = chain.corner_ids.reshape(-1)
    b_ids = np.roll(chain.corner_ids, -1, axis=1).reshape(-1)
    base = int(len(chain.points)) + 1
    on_boundary = np.isin(a_ids * base + b_ids, chain.edges[:, 0] * base + chain.edges[:, 1])
    edge_labels = np.where(on_boundary, np.arange(n_faces * 3) + side_first, INTERIOR).reshape(n_faces, 3)

    def slabs(part: tuple[np.ndarray, np.ndarray, np.ndarray], axis: int, cuts: list[int]) -> list:
        # cut at every position in turn, peeling one slab off per gap: both sides of a cut
        # come from one split, so a tile edge is bit-identical seen from either tile
        out, rest = [], part
        for k, value in enumerate(cuts):
            plane = np.zeros(4)
            plane[axis], plane[3] = 1.0, -float(value)
            below, above = split_triangles(rest[0], plane, rest[2], wall(axis, value), snap_axis=axis)
            if k > 0:
                out.append((below[0], rest[1][below[1]], below[2]))
            rest = (above[0], rest[1][above[1]], above[2])
        return out

    groups: dict[tuple[tuple[float, float], ...], list] = {}
    for (ua, ub), strip in zip(zip(cut_u[:-1], cut_u[1:]), slabs((tris, face_labels, edge_labels), 0, cut_u)):
        if not len(strip[0]):
            continue
        for (va, vb), (t, parent, labels) in zip(zip(cut_v[:-1], cut_v[1:]), slabs(strip, 1, cut_v)):
            if not len(t):
                continue
            wy, wx = max(va - 1, fp.oy), max(ua - 1, fp.ox)
            sub = fp.mask[wy - fp.oy : min(vb + 1, fp.ey) - fp.oy, wx - fp.ox : min(ub + 1, fp.ex) - fp.ox]
            rr, cc = np.nonzero(sub)
            columns = (rr + wy) * width + (cc + wx)
            intervals = receiver_map.intervals(columns, float(t[:, :, 2].min()), max_intervals)
            if intervals:
                groups.setdefault(tuple(intervals), []).append(((ua, va, ub, vb), t, parent, labels))
    return groups


def cull_casters(
    scene: Scene,
    light: Light,
    receiver_map: ReceiverMap,
    casters: Sequence[SceneObject] | None = None,
    camera: Camera | None = None,
    tiles: int = 1,
    max_intervals: int = 4,
    receivers: Sequence[str] = (),
) -> CullResult:
    """Build, cull and clamp the shadow volume of every caster.

    Parameters
    ----------
    scene : Scene
        The whole scene (world triangles).
    light : Light
        Directional or point.
    receiver_map : ReceiverMap
        The receivers' slicemap on the light grid (``build_receiver_map``).
    casters : sequence of SceneObject, optional
        Objects of ``scene`` that cast shadows (default: all).
    camera : Camera, optional
        For rule (c); without it nothing is culled by (c).
    tiles : int
        Clamp per N x N tile of each footprint (1: per caster).
    max_intervals : int
        At most this many depth intervals per piece (the closest ones are merged).

    Returns
    -------
    CullResult
        One ``CasterResult`` per caster, in scene order, with both volumes and the verdict.
    """
    light.require(CULL_LIGHTS, "shadow-volume culling")
    if tiles < 1 or int(tiles) != tiles:
        raise SlicemapError(f"tiles must be a positive integer, got {tiles}")
    if max_intervals < 1:
        raise SlicemapError(f"max_intervals must be a positive integer, got {max_intervals}")
    grid = receiver_map.grid
    if not light.matches(grid):
        raise SlicemapError("the receiver slicemap was not made from this light (its grid looks along "
                            "another direction or from another point)")
    objects = list(scene.objects if casters is None else casters)
    seconds: dict[str, float] = {}
    clip = _point_clip_plane(grid) if light.kind == "point" else None
    start = time.perf_counter()
    chains = build_chains(scene.vertices, [object_faces(scene, o) for o in objects], light, clip_plane=clip)
    results = [CasterResult(o.name, int(o.id), c.kind, int(o.face_count), c, full_volume(c, light))
               for o, c in zip(objects, chains)]
    seconds["volumes"] = time.perf_counter() - start

    start = time.perf_counter()
    placed = _place_all(results, grid)
    seconds["light_space"] = time.perf_counter() - start

    frustum = None
    if camera is not None:
        near, _ = camera.depth_range(scene.used_vertices())
        frustum = camera.frustum_planes(near)
    start = time.perf_counter()
    for res in results:
        clamp_caster(res, grid, receiver_map, tiles, max_intervals, frustum)
    seconds["cull_a_and_clamp"] = time.perf_counter() - start

    start = time.perf_counter()
    if frustum is not None:
        _cull_outside(results, frustum)
    seconds["cull_c"] = time.perf_counter() - start

    start = time.perf_counter()
    _cull_shadowed(results, placed, grid)
    seconds["cull_b"] = time.perf_counter() - start
    return CullResult(light, receiver_map, results, list(receivers), camera, int(tiles), int(max_intervals), seconds)


@dataclass(eq=False)
class _Placed:
    """Every live (non-empty) chain in light space at once: ``tris`` (M, 3, 3), their caster
    ``tri_owner`` (M,) as an index into ``live``, and ``pairs`` = ``columns_touched(tris)``."""

    live: list[CasterResult]
    tris: np.ndarray | None = None
    tri_owner: np.ndarray | None = None
    pairs: tuple[np.ndarray, np.ndarray] | None = None


def _place_all(results: list[CasterResult], grid: Grid) -> _Placed:
    """Every chain into light space and onto the columns at once, then split by caster."""
    placed = _Placed([r for r in results if not r.chain.empty])
    live = placed.live
    if live:
        sizes = np.array([len(r.chain.points) for r in live])
        points = to_light_space(grid, np.concatenate([r.chain.points for r in live]))
        for r, chunk in zip(live, np.split(points, np.cumsum(sizes)[:-1])):
            _place(r, grid, chunk)
        tris = np.concatenate([r.uvs for r in live])
        tri_owner = np.repeat(np.arange(len(live)), [len(r.uvs) for r in live])
        pairs = columns_touched(tris[:, :, :2], grid.width, grid.height)
        owner = tri_owner[pairs[0]]
        order = np.argsort(owner, kind="stable")
        bounds = np.searchsorted(owner[order], np.arange(len(live) + 1))
        for k, r in enumerate(live):
            _set_footprint(r, pairs[1][order[bounds[k] : bounds[k + 1]]])
        placed.tris, placed.tri_owner, placed.pairs = tris, tri_owner, pairs
    return placed


def _cull_outside(results: list[CasterResult], frustum: np.ndarray) -> None:
    """Rule (c) on the built volumes: every corner outside one frustum plane."""
    for res in results:
        if not res.kept:
            continue
        pts = res.clamped.finite_corners()
        outside = (pts @ frustum[:, :3].T + frustum[:, 3]) < 0
        if len(pts) and np.any(np.all(outside, axis=0)):
            res.status, res.rule = "culled", "c"
            res.clamped = Volume.empty()


def _cull_shadowed(results: list[CasterResult], placed: _Placed, grid: Grid) -> None:
    """Rule (b): kept casters wholly in the grid whose footprint other casters cover nearer the
    light."""
    live = placed.live
    candidates = [r for r in results if r.kept and r.complete]
    if not (candidates and len(live) > 1):
        return
    assert placed.tris is not None and placed.tri_owner is not None and placed.pairs is not None
    edges = np.concatenate([r.edge_uvs for r in live])
    edge_owner = np.repeat(np.arange(len(live)), [len(r.edge_uvs) for r in live])
    occluders = Occluders(placed.tris, placed.tri_owner, placed.pairs, edges, edge_owner, grid.width, grid.height)
    index = {id(r): k for k, r in enumerate(live)}
    for res in candidates:
        if occluders.covers(index[id(res)], res.columns, res.s_near):
            res.status, res.rule = "culled", "b"
            res.clamped = Volume.empty()
