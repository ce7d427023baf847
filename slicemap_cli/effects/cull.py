"""Culled and clamped shadow volumes (Lloyd, Wendt, Govindaraju & Manocha 2004, "CC shadow
volumes"), driven by a slicemap of the receivers seen from the light.

Shadow volumes are exact but expensive in fill: every caster's volume runs to infinity and is
rasterized even where nothing can receive its shadow. This module builds each caster's volume,
culls the volumes that cannot change the image and clamps the others to the light depths where
receivers are. The per-pixel counting and the fill measurement run on GL (``cull_gl``); all the
geometry here is numpy, vectorized over triangles.

Light space
-----------
Everything light-side happens in the coordinates of the receiver slicemap's grid: u, v are its
columns and s is the third coordinate ``grid_to_world`` takes (the slice coordinate for an
orthographic grid, projective depth for a perspective one, see ``Grid.for_perspective``). In
(u, v, s) light rays are the lines u, v = const and planes stay planes, so "project along the
light" is "set s", for directional and point lights alike.

Volumes
-------
A caster's *chain* S is its triangles that face the light, wound so that they face it:

* ``silhouette`` (closed, consistently wound meshes): the faces with n . L > 0. Their boundary
  is the silhouette; every light ray behind the caster crosses S once per entry into the mesh.
* ``per-triangle`` (anything else, the fallback for open meshes): every face that is not edge-on,
  flipped to face the light. This is the sum of the per-triangle volumes of the faces; side faces
  that two neighbouring volumes share with opposite orientation cancel, so what is left is the
  mesh's borders and its lit/unlit folds (twice).

The volume is S swept away from the light: S (near cap), one quad per boundary edge of S (the
sides) and, for a point light, S again at infinity, reversed (far cap; a directional light's far
cap is a single point at infinity). Its winding number at a point is the number of times the
light ray to that point crosses S: > 0 exactly where the point is in the caster's shadow. The
unclamped volume uses homogeneous points at infinity (w = 0).

Clamping and culling
--------------------
For each caster the footprint is the set of light columns whose closed square its projection
touches. The receivers' voxels in those columns, at slices behind the caster's nearest point,
are OR-ed into one column mask; its runs of set slices are the receiver intervals. Rules:

(a) no receiver voxel behind the caster in its footprint: culled.
(c) the clamped volume misses the camera's view frustum (all its vertices outside one plane).
(b) every footprint column is covered, over its whole square, by other casters nearer than the
    caster's nearest point (a light-space depth map of the casters' chains, see ``_Occluders``).

A kept volume is cut to each interval (one piece per interval, closed with caps on the cut
planes); with ``tiles=N`` the footprint is first split into N x N tiles, each with its own
intervals. Cutting a closed surface M by a plane and closing it with the projection (along the
light) of the part that was cut away gives a closed surface whose winding number equals M's on
the kept side and is 0 on the other, so counting through the clamped volumes gives the same
shadow on every receiver.

The receiver slicemap is conservative (``voxelize(mode='conservative')``: every voxel a receiver
triangle touches) on regular orthographic grids, so every receiver point lies in a set voxel;
intervals get half a slice of margin so that no cap plane comes near a receiver. Perspective and
fitted grids (``voxelize.fit_grid``: each column its own slices) have only the sampled surface
mode: the footprint is dilated by one column and each set voxel's interval padded by the depth
slope of the receiver triangles in its column (``sampled_pad``); a receiver triangle that covers
no column centre near a point of it can then still escape, so raise the resolution for fine
receivers.

Depths are compared on planes, never on interpolated depth (see ``cull_gl``): every volume face
carries the world plane it lies in, shared bit for bit by the faces of the unclamped and the
clamped volume that lie in one plane, so both count the same way at a receiver on that plane.

numpy only at import; GL is imported by the functions that need it.
"""
from __future__ import annotations

import fnmatch
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import GridError, SlicemapError
from ..grid import Grid
from ..scene import Scene, SceneObject
from ..slicemap import Slicemap
from .camera import Camera, vector3 as _vector

log = logging.getLogger(__name__)

#: The sample room's suggested light (travelling down, a little towards +x and -z).
DEFAULT_LIGHT_DIRECTION = (0.3, -1.0, -0.2)


#: Culling rules, as the report names them.
RULES = {
    "a": "no receiver behind the caster within its light-space footprint",
    "b": "entirely in the shadow of other casters",
    "c": "clamped volume outside the camera's view frustum",
}

VOLUME_KINDS = ("silhouette", "per-triangle")

#: Receiver intervals get this much margin (in slices) on both sides, so that no cap plane lies
#: within half a slice of a receiver.
INTERVAL_MARGIN = 0.5

#: Chain faces whose light depth changes faster than this (s units per column) count as steep
#: for rule (b): the columns they touch are not trusted to be covered smoothly.
STEEP_SLOPE = 4.0

#: Largest point-light frustum the fitted light grid may need.
MAX_POINT_FOV = 170.0

#: Column/triangle pairs tested at once by the footprint rasterizer (memory bound).
_PAIR_CHUNK = 1 << 22

#: Label of a triangle edge that is not on the boundary of its chain (it cancels).
_INTERIOR = -1


# ---------------------------------------------------------------------------------------------
# Light and camera
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Light:
    """A directional light (``direction``, the way its light travels) or a point light.

    Attributes
    ----------
    kind : {'directional', 'point'}
    vector : (3,) float64
        Unit direction of travel (directional) or world position (point).
    """

    kind: str
    vector: np.ndarray

    def __post_init__(self) -> None:
        if self.kind not in ("directional", "point"):
            raise SlicemapError(f"unknown light kind {self.kind!r} (known: directional, point)")
        vector = _vector(self.vector, "light direction" if self.kind == "directional" else "light position")
        if self.kind == "directional":
            length = float(np.linalg.norm(vector))
            if not length > 0:
                raise SlicemapError("light direction must not be the zero vector")
            vector = vector / length
        object.__setattr__(self, "vector", vector)

    @classmethod
    def directional(cls, direction: Sequence[float]) -> "Light":
        return cls("directional", np.asarray(direction, dtype=np.float64))

    @classmethod
    def point(cls, position: Sequence[float]) -> "Light":
        return cls("point", np.asarray(position, dtype=np.float64))

    def toward(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) vectors from ``points`` (N, 3) towards the light (unit for directional)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            return np.broadcast_to(-self.vector, points.shape).copy()
        return self.vector - points

    def at_infinity(self, points: np.ndarray) -> np.ndarray:
        """(N, 4) homogeneous points at infinity that ``points`` (N, 3) extrude to, away from the light."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            direction = np.broadcast_to(self.vector, points.shape)
        else:
            direction = points - self.vector
        return np.concatenate([direction, np.zeros((len(points), 1))], axis=1)

    def grid(self, points: np.ndarray, resolution: int = 256) -> Grid:
        """The light grid fitted to ``points`` (N, 3): orthographic along the direction, or a
        perspective frustum from the position around the points (slices linear in eye depth)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            return Grid.for_view(points, self.vector, resolution=resolution)
        lo, hi = points.min(axis=0), points.max(axis=0)
        target = (lo + hi) / 2
        forward = target - self.vector
        if not np.linalg.norm(forward) > 1e-9 * max(1.0, float(np.linalg.norm(hi - lo))):
            raise GridError("the point light sits at the centre of the receivers; a single light "
                            "frustum cannot see them all (use --light-dir or fewer --receivers)")
        frame = Grid.for_view(np.zeros((1, 3)), forward, resolution=1).grid_to_world[:3, :3]
        frame = frame / np.linalg.norm(frame, axis=0)
        local = (points - self.vector) @ frame
        if not np.all(local[:, 2] > 0):
            raise GridError("receivers lie beside or behind the point light; a single light frustum "
                            "cannot see them all (use --light-dir or fewer --receivers)")
        spread = float(np.max(np.abs(local[:, :2]) / local[:, 2:3]))
        fov = 2.0 * math.degrees(math.atan(spread * 1.01 + 1e-9))
        if fov > MAX_POINT_FOV:
            raise GridError(f"the receivers span {fov:.0f} degrees from the point light, more than "
                            f"{MAX_POINT_FOV:g}; use --light-dir or fewer --receivers")
        return Grid.for_perspective(self.vector, target, fov, points=points, resolution=resolution)

    def matches(self, grid: Grid) -> bool:
        """True when ``grid`` looks from this light (the check for a slicemap read from a file)."""
        if self.kind == "directional":
            if not grid.is_affine:
                return False
            axis = grid.grid_to_world[:3, 2]
            return bool(np.dot(axis / np.linalg.norm(axis), self.vector) > 1 - 1e-9)
        eye = grid.view.get("eye")
        return (not grid.is_affine and eye is not None
                and np.allclose(eye, self.vector, rtol=0, atol=1e-9 * max(1.0, float(np.abs(self.vector).max()))))

    def describe(self) -> str:
        v = ", ".join(f"{x:.3g}" for x in self.vector)
        return f"directional light along ({v})" if self.kind == "directional" else f"point light at ({v})"

    def to_metadata(self) -> dict[str, Any]:
        key = "direction" if self.kind == "directional" else "position"
        return {"kind": self.kind, key: [float(x) for x in self.vector]}


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------


def split_patterns(patterns: Iterable[str] | None) -> list[str] | None:
    """Globs from repeated options, each possibly comma-separated; None when none were given."""
    if not patterns:
        return None
    out = [p.strip() for item in patterns for p in str(item).split(",") if p.strip()]
    return out or None


def object_faces(scene: Scene, obj: SceneObject) -> np.ndarray:
    """(F, 3) int64 faces of one object."""
    return scene.faces[obj.first_face : obj.first_face + obj.face_count]


def used_vertices(scene: Scene) -> np.ndarray:
    """(N, 3) float64 positions the faces reference."""
    if len(scene.faces) == 0:
        raise SlicemapError(f"{scene.source or 'scene'}: no triangles")
    return scene.vertices[np.unique(scene.faces)]


def caster_field(
    count: int = 400,
    floor_size: float = 120.0,
    seed: int = 0,
    roof: bool = True,
) -> Scene:
    """A generated scene with many casters spread over a large floor (tests and benchmarks).

    ``floor`` is a closed slab (top at y = 0) of ``floor_size`` square; ``box_0`` ... are
    ``count`` boxes of 0.6..2.4 m with random heights and turns, a third of them floating up
    to 5 m above the floor. With ``roof`` a 14 m x 14 m slab floats at y = 9 over the middle of
    the -x -z quarter (no random box within 12 m of its centre), with four small boxes
    ``under_roof_0..3`` below it, entirely in its shadow for lights within about 20 degrees of
    straight down (rule b).
    Deterministic for a given seed (numpy's default generator, ``random()`` only).
    """
    rng = np.random.default_rng(seed)
    names, parts = [], []

    def box(centre: Sequence[float], size: Sequence[float], turn: float) -> tuple[np.ndarray, np.ndarray]:
        corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        corners = corners * np.asarray(size, dtype=np.float64)
        c, s = math.cos(turn), math.sin(turn)
        corners = corners @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]]) + np.asarray(centre, dtype=np.float64)
        # outward-wound quads of the unit cube's corner numbering (x major, then y, then z)
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        faces = np.array([[a, b, c_] for a, b, c_, d in quads] + [[a, c_, d] for a, b, c_, d in quads])
        return corners, faces

    half = floor_size / 2
    roof_at = (-half / 2, -half / 2)
    names.append("floor")
    parts.append(box((0.0, -0.1, 0.0), (floor_size, 0.2, floor_size), 0.0))
    placed = 0
    while placed < count:
        x, z = (rng.random(2) * 2 - 1) * (half - 2.0)
        if roof and abs(x - roof_at[0]) < 12.0 and abs(z - roof_at[1]) < 12.0:
            continue  # keep the roof's surroundings clear: what lies under it is placed below
        width, depth_ = 0.6 + 1.8 * rng.random(2)
        height = 0.6 + 2.4 * rng.random()
        lift = 0.5 + 4.5 * rng.random() if rng.random() < 1 / 3 else 0.0
        turn = rng.random() * math.pi
        names.append(f"box_{placed}")
        parts.append(box((x, lift + height / 2, z), (width, height, depth_), turn))
        placed += 1
    if roof:
        names.append("roof")
        parts.append(box((roof_at[0], 9.0, roof_at[1]), (14.0, 0.3, 14.0), 0.0))
        for k in range(4):
            names.append(f"under_roof_{k}")
            parts.append(box((roof_at[0] + 1.5 * k - 0.75, 0.5, roof_at[1] + 1.0 + 1.5 * (k % 2)),
                             (0.8, 1.0, 0.8), 0.3 * k))
    vertices, faces, objects, face_object = [], [], [], []
    offset, first = 0, 0
    for index, (name, (v, f)) in enumerate(zip(names, parts)):
        vertices.append(v)
        faces.append(f + offset)
        objects.append(SceneObject(index, name, first, len(f), (0.7, 0.7, 0.72, 1.0), 1.0, "OPAQUE", True))
        face_object.append(np.full(len(f), index, np.int32))
        offset += len(v)
        first += len(f)
    objects[0].base_color = (0.62, 0.5, 0.36, 1.0)
    return Scene(np.concatenate(vertices), np.concatenate(faces).astype(np.int64),
                 np.concatenate(face_object), objects, source="", sha256="")


# ---------------------------------------------------------------------------------------------
# Triangle soups: planes, splitting, boundaries
# ---------------------------------------------------------------------------------------------


def triangle_planes(triangles: np.ndarray) -> np.ndarray:
    """(M, 4) planes (n, d) of triangles (M, 3, 3), n unit along (b - a) x (c - a); zero for
    degenerate triangles."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    return np.concatenate([n, -np.einsum("ij,ij->i", n, a)[:, None]], axis=1)


def _planes_through(a: np.ndarray, b: np.ndarray, light: Light) -> np.ndarray:
    """(E, 4) planes holding segments a-b (E, 3) and the light (a side face of the volume)."""
    if light.kind == "directional":
        n = np.cross(b - a, np.broadcast_to(light.vector, a.shape))
    else:
        n = np.cross(a - light.vector, b - light.vector)
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-300
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    return np.concatenate([n, -np.einsum("ij,ij->i", n, a)[:, None]], axis=1)


def _drop_degenerate(tris: np.ndarray, *extra: np.ndarray) -> tuple[np.ndarray, ...]:
    """Remove triangles with two bit-identical corners (they cover nothing and cancel)."""
    same = (np.all(tris[:, 0] == tris[:, 1], axis=1) | np.all(tris[:, 1] == tris[:, 2], axis=1)
            | np.all(tris[:, 2] == tris[:, 0], axis=1))
    if not same.any():
        return (tris, *extra)
    keep = ~same
    return (tris[keep], *(e[keep] for e in extra))


def split_triangles(
    tris: np.ndarray,
    plane: np.ndarray,
    edge_labels: np.ndarray | None = None,
    cut_label: int = _INTERIOR,
    snap_axis: int | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Split triangles (M, 3, 3) by a plane into the parts below and above it.

    ``plane`` (4,) gives the signed distance x . plane[:3] + plane[3]; a corner at distance 0
    counts as above. Windings are kept. Every new corner is computed from the edge's (below,
    above) corners in that order, whichever triangle asks, so two triangles sharing an edge get
    bit-identical new corners; with ``snap_axis`` the corner's coordinate on that axis is set to
    the plane's value exactly (axis-aligned planes).

    Returns
    -------
    (below, above) : each a tuple (triangles (K, 3, 3), parent (K,) int64 index into ``tris``,
        edge labels (K, 3) int64). Label k of a triangle is the label of its edge from corner k to
        corner k + 1: pieces of an input edge keep that edge's label (``edge_labels``, default
        all ``_INTERIOR``), the new edge along the plane gets ``cut_label``, and the diagonal of
        a quad split in two gets ``_INTERIOR``.
    """
    tris = np.asarray(tris, dtype=np.float64)
    m = len(tris)
    labels = np.full((m, 3), _INTERIOR, np.int64) if edge_labels is None else np.asarray(edge_labels, np.int64)
    dist = tris @ plane[:3] + plane[3]
    below = dist < 0
    count = below.sum(axis=1)
    parents = np.arange(m)
    none = np.zeros((0, 3, 3)), np.zeros(0, np.int64), np.zeros((0, 3), np.int64)
    if not below.any():  # nothing to cut: skip the bookkeeping
        return none, (tris, parents, labels)
    if below.all():
        return (tris, parents, labels), none
    out_below: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    out_above: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    whole_above, whole_below = count == 0, count == 3
    out_above.append((tris[whole_above], parents[whole_above], labels[whole_above]))
    out_below.append((tris[whole_below], parents[whole_below], labels[whole_below]))

    def cut(p: np.ndarray, dp: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        # p below (dp < 0), q above (dq >= 0): always computed in this order
        t = dp / (dp - dq)
        x = p + t[:, None] * (q - p)
        x = np.where((dq == 0)[:, None], q, x)
        if snap_axis is not None:
            x[:, snap_axis] = -plane[3] / plane[snap_axis]
        return x

    for n_below in (1, 2):
        rows = count == n_below
        if not rows.any():
            continue
        sel, d, flags, lab, par = tris[rows], dist[rows], below[rows], labels[rows], parents[rows]
        odd = np.argmax(flags if n_below == 1 else ~flags, axis=1)  # the lone corner
        order = (odd[:, None] + np.arange(3)[None, :]) % 3
        a, b, c = (np.take_along_axis(sel, order[:, k : k + 1, None], axis=1)[:, 0] for k in range(3))
        da, db, dc = (np.take_along_axis(d, order[:, k : k + 1], axis=1)[:, 0] for k in range(3))
        lab_ab, lab_bc, lab_ca = (np.take_along_axis(lab, order[:, k : k + 1], axis=1)[:, 0] for k in range(3))
        cut_col = np.full(len(sel), cut_label, np.int64)
        inner = np.full(len(sel), _INTERIOR, np.int64)
        if n_below == 1:  # a below, b and c above
            x_ab, x_ca = cut(a, da, b, db), cut(a, da, c, dc)
        else:  # a above, b and c below
            x_ab, x_ca = cut(b, db, a, da), cut(c, dc, a, da)
        lone = (np.stack([a, x_ab, x_ca], axis=1), par, np.stack([lab_ab, cut_col, lab_ca], axis=1))
        quad1 = (np.stack([x_ab, b, c], axis=1), par, np.stack([lab_ab, lab_bc, inner], axis=1))
        quad2 = (np.stack([x_ab, c, x_ca], axis=1), par, np.stack([inner, lab_ca, cut_col], axis=1))
        if n_below == 1:
            out_below.append(lone)
            out_above += [quad1, quad2]
        else:
            out_above.append(lone)
            out_below += [quad1, quad2]

    def join(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.concatenate([p[0] for p in parts]).reshape(-1, 3, 3)
        return _drop_degenerate(t, np.concatenate([p[1] for p in parts]).astype(np.int64),
                                np.concatenate([p[2] for p in parts]).reshape(-1, 3).astype(np.int64))

    return join(out_below), join(out_above)


def clip_closed(
    tris: np.ndarray,
    face_labels: np.ndarray,
    axis: int,
    value: float,
    keep: str,
    cap_label: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Cut a closed triangle soup (M, 3, 3) at the plane x[axis] = value and close it again.

    The part on the ``keep`` side ('below' or 'above') is kept; the part cut away is projected
    onto the plane along ``axis`` and added (labelled ``cap_label``). The result is closed and its
    winding number equals the input's on the kept side, 0 on the other. Returns (triangles,
    face labels).
    """
    plane = np.zeros(4)
    plane[axis], plane[3] = 1.0, -float(value)
    below, above = split_triangles(tris, plane, snap_axis=axis)
    kept, removed = (below, above) if keep == "below" else (above, below)
    if len(kept[0]) == 0:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    cap = removed[0].copy()
    cap[:, :, axis] = value
    (cap,) = _drop_degenerate(cap)
    labels = np.concatenate([face_labels[kept[1]], np.full(len(cap), cap_label, np.int64)])
    return np.concatenate([kept[0], cap]), labels


def _weld(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact-duplicate merge: (unique points (U, 3), index (N,) into them)."""
    unique, inverse = np.unique(points.reshape(-1, 3), axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)


def boundary_edges(corner_ids: np.ndarray, edge_labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boundary of an oriented triangle chain.

    Parameters
    ----------
    corner_ids : (M, 3) int64
        Vertex ids (equal ids are the same point).
    edge_labels : (M, 3) int64
        Label of the edge from corner k to k + 1.

    Returns
    -------
    edges : (E, 2) int64
        Directed edges (a, b) left after a -> b and b -> a cancel, with multiplicity (an edge
        used twice in one direction appears twice).
    labels : (E,) int64
        The label of a surviving occurrence of each.
    """
    a = corner_ids.reshape(-1)
    b = np.roll(corner_ids, -1, axis=1).reshape(-1)
    labels = edge_labels.reshape(-1)
    keep = a != b
    a, b, labels = a[keep], b[keep], labels[keep]
    if len(a) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    sign = np.where(a < b, 1, -1)
    key = lo * (int(max(a.max(), b.max())) + 1) + hi
    order = np.lexsort((-sign, key))
    key_s, sign_s = key[order], sign[order]
    starts = np.r_[0, np.nonzero(np.diff(key_s))[0] + 1]
    group = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(key_s)]))
    net = np.add.reduceat(sign_s, starts)
    # rank of each occurrence among those with the same key and sign
    same = np.r_[True, (key_s[1:] != key_s[:-1]) | (sign_s[1:] != sign_s[:-1])]
    run_start = np.maximum.accumulate(np.where(same, np.arange(len(same)), 0))
    rank = np.arange(len(same)) - run_start
    survive = (sign_s == np.sign(net[group])) & (rank < np.abs(net[group]))
    chosen = order[survive]
    return np.stack([a[chosen], b[chosen]], axis=1), labels[chosen]


# ---------------------------------------------------------------------------------------------
# Volumes
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class Volume:
    """A closed shadow volume as an oriented triangle soup (outward faces wound counter-clockwise).

    Attributes
    ----------
    corners : (N, 3, 4) float64
        Homogeneous world corners; w = 0 for points at infinity.
    planes : (N, 4) float64
        World plane (n, d) of each face, n . x + d = 0, shared bit for bit by every face that lies
        in the same plane of the unclamped volume (so depth comparisons agree); zero for faces at
        infinity.
    """

    corners: np.ndarray
    planes: np.ndarray

    @classmethod
    def empty(cls) -> "Volume":
        return cls(np.zeros((0, 3, 4)), np.zeros((0, 4)))

    @property
    def triangle_count(self) -> int:
        return int(len(self.corners))

    def finite_corners(self) -> np.ndarray:
        """(K, 3) world positions of the finite corners."""
        c = self.corners.reshape(-1, 4)
        finite = c[:, 3] != 0
        return c[finite, :3] / c[finite, 3:4]

    def triangles(self) -> np.ndarray:
        """(N, 3, 3) world corners (finite volumes only)."""
        if self.triangle_count and np.any(self.corners[:, :, 3] == 0):
            raise SlicemapError("an unclamped volume reaches infinity and has no finite mesh")
        return self.corners[:, :, :3] / self.corners[:, :, 3:4]

    @staticmethod
    def concatenate(volumes: Sequence["Volume"]) -> "Volume":
        if not volumes:
            return Volume.empty()
        return Volume(np.concatenate([v.corners for v in volumes]), np.concatenate([v.planes for v in volumes]))


@dataclass(eq=False)
class Chain:
    """The light-facing part S of one caster, and what its volume is made of.

    Attributes
    ----------
    kind : {'silhouette', 'per-triangle'}
    triangles : (M, 3, 3) float64
        World corners, wound to face the light.
    corner_ids : (M, 3) int64
        Welded vertex ids of the corners (equal ids: the same point bit for bit).
    face_planes : (M, 4) float64
        Plane of each triangle (its source face's plane).
    edge_planes : (M * 3, 4) float64
        Side plane for the edge from corner k to k + 1 of triangle t, at row 3 t + k.
    edges : (E, 2) int64
        Boundary edges of S (corner ids), with multiplicity; ``edge_labels`` their row in
        ``edge_planes``.
    """

    kind: str
    triangles: np.ndarray
    corner_ids: np.ndarray
    face_planes: np.ndarray
    edge_planes: np.ndarray
    edges: np.ndarray
    edge_labels: np.ndarray
    points: np.ndarray  # (U, 3) welded points the ids refer to

    @property
    def empty(self) -> bool:
        return len(self.triangles) == 0


def build_chain(vertices: np.ndarray, faces: np.ndarray, light: Light, clip_plane: np.ndarray | None = None) -> Chain:
    """The chain S of one caster (``vertices`` (V, 3), ``faces`` (F, 3)) for ``light``; see
    ``build_chains``."""
    return build_chains(vertices, [faces], light, clip_plane)[0]


def build_chains(
    vertices: np.ndarray,
    faces: Sequence[np.ndarray],
    light: Light,
    clip_plane: np.ndarray | None = None,
) -> list[Chain]:
    """The chains S of several casters at once (``faces``: one (F_k, 3) array each, indexing
    ``vertices`` (V, 3)).

    Each caster's vertices are welded at 1e-8 (as trimesh merges). A caster whose welded edges
    all cancel (every edge used once in each direction: closed and consistently wound) gets a
    ``silhouette`` chain, anything else ``per-triangle``. ``clip_plane`` (4,) world plane: keep
    only the part with x . n + d >= 0 (a point light's chains are cut at the light's own plane).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces_list = [np.asarray(f, dtype=np.int64).reshape(-1, 3) for f in faces]
    n = len(faces_list)
    face_owner = np.repeat(np.arange(n), [len(f) for f in faces_list])
    all_faces = np.concatenate(faces_list) if n else np.zeros((0, 3), np.int64)
    corners = vertices[all_faces]  # (F, 3, 3)
    # weld per caster: the key starts with the caster, so each caster's ids are one contiguous run
    keys = np.concatenate([np.repeat(face_owner, 3)[:, None].astype(np.float64),
                           np.round(corners.reshape(-1, 3) * 1e8)], axis=1)
    if len(keys):
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        ids = inverse.reshape(-1, 3)
        points = corners.reshape(-1, 3)[first]
    else:
        ids, points = np.zeros((0, 3), np.int64), np.zeros((0, 3))
    tris = points[ids]
    nondegenerate = (ids[:, 0] != ids[:, 1]) & (ids[:, 1] != ids[:, 2]) & (ids[:, 2] != ids[:, 0])
    open_edges, open_owner = boundary_edges(ids[nondegenerate], np.repeat(face_owner[nondegenerate, None], 3, axis=1))
    has_faces = np.bincount(face_owner[nondegenerate], minlength=n) > 0
    closed = has_faces & (np.bincount(open_owner, minlength=n) == 0)
    kinds = ["silhouette" if c else "per-triangle" for c in closed]
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    facing = np.einsum("ij,ij->i", normals, light.toward(tris.mean(axis=1)))
    silhouette = closed[face_owner]
    chosen = np.where(silhouette, facing > 0, (facing != 0) & nondegenerate)
    flip = ~silhouette & (facing < 0)
    tris, ids, flip, owner = tris[chosen], ids[chosen], flip[chosen], face_owner[chosen]
    tris[flip] = tris[flip][:, ::-1]
    ids[flip] = ids[flip][:, ::-1]
    if clip_plane is not None and len(tris):
        _, (tris, parent, _) = split_triangles(tris, np.asarray(clip_plane, np.float64))
        owner = owner[parent]
        order = np.argsort(owner, kind="stable")
        tris, owner = tris[order], owner[order]
        keys = np.concatenate([np.repeat(owner, 3)[:, None].astype(np.float64), tris.reshape(-1, 3)], axis=1)
        if len(keys):
            _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
            ids, points = inverse.reshape(-1, 3), tris.reshape(-1, 3)[first]
        else:
            ids, points = np.zeros((0, 3), np.int64), np.zeros((0, 3))
    face_planes = triangle_planes(tris)
    edge_planes = _planes_through(tris.reshape(-1, 3), np.roll(tris, -1, axis=1).reshape(-1, 3), light)
    edges, edge_labels = boundary_edges(ids, np.arange(len(tris) * 3, dtype=np.int64).reshape(-1, 3))
    # split back per caster; the welded ids of caster k are the run point_bounds[k]..[k+1]
    tri_bounds = np.searchsorted(owner, np.arange(n + 1))
    edge_owner = owner[edge_labels // 3] if len(edge_labels) else np.zeros(0, np.int64)
    edge_order = np.argsort(edge_owner, kind="stable")
    edges, edge_labels, edge_owner = edges[edge_order], edge_labels[edge_order], edge_owner[edge_order]
    edge_bounds = np.searchsorted(edge_owner, np.arange(n + 1))
    point_owner = np.full(len(points), -1, np.int64)
    point_owner[ids.reshape(-1)] = np.repeat(owner, 3)
    # points no chain triangle uses belong to nobody; give each run its full span of ids
    first_id = np.full(n + 1, len(points), np.int64)
    used = point_owner >= 0
    np.minimum.at(first_id, point_owner[used], np.nonzero(used)[0])
    for k in range(n - 1, -1, -1):
        first_id[k] = min(first_id[k], first_id[k + 1])
    chains = []
    for k in range(n):
        t0, t1 = tri_bounds[k], tri_bounds[k + 1]
        e0, e1 = edge_bounds[k], edge_bounds[k + 1]
        p0, p1 = first_id[k], first_id[k + 1]
        chains.append(Chain(
            kinds[k], tris[t0:t1], ids[t0:t1] - p0, face_planes[t0:t1], edge_planes[3 * t0 : 3 * t1],
            edges[e0:e1] - p0, edge_labels[e0:e1] - 3 * t0, points[p0:p1],
        ))
    return chains


def full_volume(chain: Chain, light: Light) -> Volume:
    """The unclamped volume: S, its boundary edges extruded to infinity, and (point light) the far cap."""
    if chain.empty:
        return Volume.empty()
    ones = np.ones((len(chain.triangles), 3, 1))
    parts = [np.concatenate([chain.triangles, ones], axis=2)]
    planes = [chain.face_planes]
    a = chain.points[chain.edges[:, 0]]
    b = chain.points[chain.edges[:, 1]]
    a1, b1 = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    a_inf, b_inf = light.at_infinity(a), light.at_infinity(b)
    side_planes = chain.edge_planes[chain.edge_labels]
    # quad (b, a, a', b') keeps the orientation that cancels the chain's edge a -> b
    parts += [np.stack([b1, a1, a_inf], axis=1), np.stack([b1, a_inf, b_inf], axis=1)]
    planes += [side_planes, side_planes]
    if light.kind == "point":
        far = light.at_infinity(chain.triangles.reshape(-1, 3)).reshape(-1, 3, 4)[:, ::-1]
        parts.append(far)
        planes.append(np.zeros((len(far), 4)))
    return Volume(np.concatenate(parts), np.concatenate(planes))


# ---------------------------------------------------------------------------------------------
# Light space
# ---------------------------------------------------------------------------------------------


def to_light_space(grid: Grid, points: np.ndarray) -> np.ndarray:
    """World (N, 3) -> (u, v, s) (N, 3): grid columns and the projective third coordinate."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = np.c_[pts, np.ones(len(pts))] @ grid.world_to_grid.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :3] / h[:, 3:4]


def from_light_space(grid: Grid, uvs: np.ndarray) -> np.ndarray:
    """(u, v, s) (N, 3) -> world (N, 3)."""
    uvs = np.asarray(uvs, dtype=np.float64).reshape(-1, 3)
    h = np.c_[uvs, np.ones(len(uvs))] @ grid.grid_to_world.T
    return h[:, :3] / h[:, 3:4]


def light_plane(grid: Grid, axis: int, value: float) -> np.ndarray:
    """(4,) world plane of light-space coordinate ``axis`` (0 u, 1 v, 2 s) equal to ``value``."""
    m = grid.world_to_grid
    plane = m[axis] - value * m[3]
    return plane / np.linalg.norm(plane[:3])


def _gradients(tris_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|grad s| over (u, v) (per column, inf for faces edge-on to the light) and the s extent."""
    e1 = tris_uvs[:, 1] - tris_uvs[:, 0]
    e2 = tris_uvs[:, 2] - tris_uvs[:, 0]
    n = np.cross(e1, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(n[:, 2] != 0, np.hypot(n[:, 0], n[:, 1]) / np.abs(n[:, 2]), np.inf)
    extent = tris_uvs[:, :, 2].max(axis=1) - tris_uvs[:, :, 2].min(axis=1)
    return slope, extent


def columns_touched(tris_uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Conservative footprint: every column whose closed square [i, i+1] x [j, j+1] meets a
    triangle's projection.

    Parameters
    ----------
    tris_uv : (M, 3, 2) float64
        Triangle corners in columns (u, v).

    Returns
    -------
    (triangle (P,) int64, column (P,) int64 = j * width + i), one row per touching pair; a
    separating-axis test (the square's two axes and the triangle's three edge normals) with a
    small tolerance towards touching.
    """
    tris_uv = np.asarray(tris_uv, dtype=np.float64).reshape(-1, 3, 2)
    finite = np.all(np.isfinite(tris_uv), axis=(1, 2))
    lo = np.ceil(tris_uv.min(axis=1)) - 1
    hi = np.floor(tris_uv.max(axis=1))
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    valid = finite & np.all(hi >= lo, axis=1)
    index = np.nonzero(valid)[0]
    if len(index) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lo_i, hi_i = lo[index].astype(np.int64), hi[index].astype(np.int64)
    span = hi_i - lo_i + 1
    counts = span[:, 0] * span[:, 1]
    out_t, out_c = [], []
    bounds = np.r_[0, np.cumsum(counts)]
    start = 0
    while start < len(index):
        stop = int(np.searchsorted(bounds, bounds[start] + _PAIR_CHUNK, side="right")) - 1
        stop = max(stop, start + 1)
        sel = slice(start, stop)
        c = counts[sel]
        t = np.repeat(index[sel], c)
        local = np.arange(int(c.sum())) - np.repeat(bounds[start:stop] - bounds[start], c)
        w = np.repeat(span[sel, 0], c)
        i = np.repeat(lo_i[sel, 0], c) + local % w
        j = np.repeat(lo_i[sel, 1], c) + local // w
        tri = tris_uv[t]
        centre = np.stack([i + 0.5, j + 0.5], axis=1)
        ok = np.ones(len(t), bool)
        for k in range(3):
            e = tri[:, (k + 1) % 3] - tri[:, k]
            normal = np.stack([-e[:, 1], e[:, 0]], axis=1)
            proj = np.einsum("nkc,nc->nk", tri, normal)
            radius = 0.5 * (np.abs(normal[:, 0]) + np.abs(normal[:, 1]))
            mid = np.einsum("nc,nc->n", centre, normal)
            slack = 1e-9 * (radius + np.abs(mid)) + 1e-300
            ok &= (mid - radius <= proj.max(axis=1) + slack) & (mid + radius >= proj.min(axis=1) - slack)
        out_t.append(t[ok])
        out_c.append((j * width + i)[ok])
        start = stop
    return np.concatenate(out_t), np.concatenate(out_c)


def _centre_depths(tris_uvs: np.ndarray, tri: np.ndarray, col: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """For (triangle, column) pairs: does the triangle cover the column centre (closed test), and
    its s there."""
    t = tris_uvs[tri]
    p = np.stack([col % width + 0.5, col // width + 0.5], axis=1)
    a, b, c = t[:, 0, :2], t[:, 1, :2], t[:, 2, :2]

    def edge(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        return (p1[:, 0] - p0[:, 0]) * (p[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p[:, 0] - p0[:, 0])

    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    area = w0 + w1 + w2
    inside = ((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))
    inside &= area != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w0 * t[:, 0, 2] + w1 * t[:, 1, 2] + w2 * t[:, 2, 2]) / area
    return inside, s


def _dilate(mask: np.ndarray) -> np.ndarray:
    """3 x 3 dilation of a (H, W) bool mask."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    grown = out.copy()
    grown[:, 1:] |= out[:, :-1]
    grown[:, :-1] |= out[:, 1:]
    return grown


# ---------------------------------------------------------------------------------------------
# Receivers
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class ReceiverMap:
    """The receivers' slicemap and how far to trust it.

    Attributes
    ----------
    slicemap : Slicemap
        On the light grid; slice 0 nearest the light.
    dilation : int
        Columns to grow a footprint by before reading it (0 for conservative maps).
    pad : float
        Light depth (s units) by which a set voxel may miss the receiver points it stands for
        (0 for conservative maps): the largest of ``pad_map``.
    pad_map : (H * W,) float64, optional
        The same per column (a set voxel in column c is padded by ``pad_map[c]``); None: ``pad``
        everywhere.
    """

    slicemap: Slicemap
    dilation: int = 0
    pad: float = 0.0
    pad_map: np.ndarray | None = None  # (H * W,) per-column pad; ``pad`` is its maximum

    @property
    def grid(self) -> Grid:
        return self.slicemap.grid

    @property
    def conservative(self) -> bool:
        return self.slicemap.mode == "conservative"

    def column_bits(self, columns: np.ndarray) -> np.ndarray:
        """(D,) bool: OR of the receiver voxels over flat column indices (j * W + i)."""
        words = self.slicemap.words.reshape(self.slicemap.words.shape[0], -1)
        if len(columns) == 0:
            return np.zeros(self.grid.depth, bool)
        ored = np.bitwise_or.reduce(words[:, columns], axis=1).astype("<u4")
        return np.unpackbits(ored.view(np.uint8), bitorder="little").astype(bool)

    def intervals(self, columns: np.ndarray, s_near: float, max_intervals: int) -> list[tuple[float, float]]:
        """Light-depth (s) intervals holding every receiver point behind ``s_near`` in ``columns``.

        Each set voxel stands for [its slice - margin, its slice + 1 + margin] (in its own column's
        slices on a fitted grid), widened by ``pad``; overlapping ones are merged, and then the
        closest until at most ``max_intervals`` remain.
        """
        grid = self.grid
        columns = np.asarray(columns, dtype=np.int64)
        if len(columns) == 0:
            return []
        pads = self.pad_map[columns] if self.pad_map is not None else np.full(len(columns), self.pad)
        if grid.column_range is None:
            # one slice depth for all columns: OR the columns, then take the runs of set slices
            pad = float(pads.max())
            bits = self.column_bits(columns)
            if math.isfinite(s_near):
                w_near = float(grid.slice_coordinate(np.array([s_near - pad]))[0])
                if math.isfinite(w_near):
                    bits[: int(max(0, math.floor(w_near) - 1))] = False
            edges = np.diff(np.r_[0, bits.astype(np.int8), 0])
            starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
            lo = grid.projective_depth(starts - INTERVAL_MARGIN) - pad
            hi = grid.projective_depth(stops + 1 + INTERVAL_MARGIN) + pad
        else:
            # a fitted grid: every column has its own slices, so each set voxel is its own interval
            words = self.slicemap.words.reshape(self.slicemap.words.shape[0], -1)[:, columns]
            as_bytes = np.ascontiguousarray(words.T.astype("<u4")).view(np.uint8)
            bits = np.unpackbits(as_bytes, axis=1, bitorder="little")
            which, k = np.nonzero(bits)
            near, far = (grid.column_range[r].reshape(-1)[columns[which]].astype(np.float64) for r in (0, 1))
            step = (far - near) / grid.depth
            lo = grid.projective_depth(near + (k - INTERVAL_MARGIN) * step) - pads[which]
            hi = grid.projective_depth(near + (k + 1 + INTERVAL_MARGIN) * step) + pads[which]
        keep = np.isfinite(lo) & np.isfinite(hi) & (hi > s_near)
        lo, hi = lo[keep], hi[keep]
        if len(lo) == 0:
            return []
        order = np.argsort(lo, kind="stable")
        lo, hi = lo[order], hi[order]
        reach = np.maximum.accumulate(hi)
        first = np.r_[True, lo[1:] > reach[:-1]]  # a new interval starts past all before it
        merged = [[float(a), float(b)] for a, b in zip(lo[first], np.maximum.reduceat(hi, np.nonzero(first)[0]))]
        while len(merged) > max(1, max_intervals):
            gaps = [merged[k + 1][0] - merged[k][1] for k in range(len(merged) - 1)]
            k = int(np.argmin(gaps))
            merged[k][1] = max(merged[k][1], merged[k + 1][1])
            del merged[k + 1]
        return [(a, b) for a, b in merged]


def receiver_mode(grid: Grid) -> str:
    """'conservative' on orthographic grids, else the sampled 'surface'."""
    return "conservative" if grid.is_affine else "surface"


def sampled_pad(receivers: Scene, grid: Grid) -> np.ndarray:
    """Per-column light-depth pad (H * W,) for a sampled (surface) receiver map.

    A receiver point p in column c is sampled (if at all) at a column centre within one column of
    it, by the triangle it lies on: their depths differ by at most the triangle's s slope times
    the distance (under 2.13 columns), and by at most its s extent. Each column gets the largest
    such bound of the triangles touching it, so a set voxel's own column bounds its error.
    Triangles that cover no column centre near their points are not seen at all (raise the
    resolution for such fine receivers).
    """
    pad = np.zeros(grid.width * grid.height)
    if not len(receivers.faces):
        return pad
    tris = to_light_space(grid, receivers.vertices[receivers.faces].reshape(-1, 3)).reshape(-1, 3, 3)
    tris = tris[np.all(np.isfinite(tris), axis=(1, 2))]
    if not len(tris):
        return pad
    slope, extent = _gradients(tris)
    bound = np.minimum(slope * 2.13, extent) * (1 + 1e-6) + 1e-9
    tri, col = columns_touched(tris[:, :, :2], grid.width, grid.height)
    np.maximum.at(pad, col, bound[tri])
    # a sample one column away stands for p too: grow each column's pad over its neighbours
    grown = pad.reshape(grid.height, grid.width)
    out = grown.copy()
    out[1:] = np.maximum(out[1:], grown[:-1])
    out[:-1] = np.maximum(out[:-1], grown[1:])
    final = out.copy()
    final[:, 1:] = np.maximum(final[:, 1:], out[:, :-1])
    final[:, :-1] = np.maximum(final[:, :-1], out[:, 1:])
    return final.reshape(-1)


RECEIVER_GRIDS = ("regular", "fitted")


def build_receiver_map(
    receivers: Scene,
    grid: Grid,
    ctx: Any = None,
    backend: str = "gl",
    timings: Any = None,
    kind: str = "regular",
) -> ReceiverMap:
    """Voxelize ``receivers`` into ``grid`` and wrap it.

    ``kind='regular'``: the grid as given, conservative voxels where it allows (orthographic).
    ``kind='fitted'``: each column's slices fitted to the receivers' depth there
    (``voxelize.fit_grid``; surface voxels, so footprints are dilated and intervals padded).
    """
    from ..voxelize import voxelize

    if kind not in RECEIVER_GRIDS:
        raise SlicemapError(f"unknown receiver grid {kind!r} (known: {', '.join(RECEIVER_GRIDS)})")
    if kind == "fitted":
        from ..voxelize import fit_grid

        grid = fit_grid(receivers, grid, mode="surface")
        mode = "surface"
    else:
        mode = receiver_mode(grid)
    slicemap = voxelize(receivers, grid, mode=mode, backend=backend, ctx=ctx, timings=timings)
    return wrap_receiver_map(slicemap, receivers)


def wrap_receiver_map(slicemap: Slicemap, receivers: Scene) -> ReceiverMap:
    """A ``ReceiverMap`` for a slicemap of ``receivers`` made elsewhere (e.g. read from a file)."""
    if slicemap.mode == "conservative":
        return ReceiverMap(slicemap, 0, 0.0)
    pad = sampled_pad(receivers, slicemap.grid)
    return ReceiverMap(slicemap, 1, float(pad.max()), pad)


# ---------------------------------------------------------------------------------------------
# Occluders (rule b)
# ---------------------------------------------------------------------------------------------


class _Occluders:
    """A light-space depth map of every caster's chain, and where it cannot be trusted.

    ``nearest`` (H*W,) is the smallest s of any chain triangle covering each column centre.
    ``suspect`` holds, per column, the two smallest s of features that may break the nearest
    surface inside the column's square (boundary edges of a chain, and steep chain faces) from
    two different casters. Without such a feature nearer than s0 in a column, the nearest surface
    is continuous over the square with slope at most ``slope`` (s per column), so it stays below
    nearest(centre) + slope * sqrt(1/2) everywhere in it.
    """

    def __init__(
        self,
        tris: np.ndarray,
        tri_owner: np.ndarray,
        pairs: tuple[np.ndarray, np.ndarray],
        edges: np.ndarray,
        edge_owner: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        """``tris`` (M, 3, 3) every caster's chain in light space, ``tri_owner`` (M,) their
        caster, ``pairs`` = ``columns_touched(tris)``, ``edges`` (E, 2, 3) the chains' boundary
        edges and ``edge_owner`` (E,) theirs."""
        self.width, self.height = width, height
        n = width * height
        self.nearest = np.full(n, np.inf)
        tri, col = pairs
        inside, s = _centre_depths(tris, tri, col, width)
        np.minimum.at(self.nearest, col[inside], s[inside])
        slope, _extent = _gradients(tris)
        steep = slope > STEEP_SLOPE
        self.slope = float(slope[~steep].max()) if np.any(~steep) else 0.0
        hit = steep[tri]
        c_edge, s_edge, o_edge = self._edge_columns(edges, edge_owner)
        c = np.concatenate([col[hit], c_edge])
        s = np.concatenate([tris[tri[hit], :, 2].min(axis=1), s_edge])
        o = np.concatenate([tri_owner[tri[hit]], o_edge])
        self.best_s, self.second_s = np.full(n, np.inf), np.full(n, np.inf)
        self.best_owner = np.full(n, -1, np.int64)
        if len(c):
            order = np.lexsort((s, c))
            c, s, o = c[order], s[order], o[order]
            first = np.r_[True, c[1:] != c[:-1]]
            self.best_s[c[first]] = s[first]
            self.best_owner[c[first]] = o[first]
            other = o != self.best_owner[c]
            c2, s2 = c[other], s[other]
            if len(c2):
                first2 = np.r_[True, c2[1:] != c2[:-1]]
                self.second_s[c2[first2]] = s2[first2]

    def _edge_columns(self, edges: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Columns each segment (E, 2, 3) touches (sampled every half column, then 3 x 3 grown:
        conservative), with the segment's smallest s and its owner."""
        finite = np.all(np.isfinite(edges), axis=(1, 2))
        a, b, owner = edges[finite, 0], edges[finite, 1], owner[finite]
        length = np.hypot(*(b[:, :2] - a[:, :2]).T)
        samples = np.ceil(length / 0.5).astype(np.int64) + 1
        seg = np.repeat(np.arange(len(a)), samples)
        t = (np.arange(int(samples.sum())) - np.repeat(np.cumsum(samples) - samples, samples)) / np.maximum(
            np.repeat(samples - 1, samples), 1)
        p = a[seg, :2] + t[:, None] * (b[seg, :2] - a[seg, :2])
        base = np.floor(p).astype(np.int64)
        smin = np.minimum(a[:, 2], b[:, 2])[seg]
        who = owner[seg]
        cols, svals, owners = [], [], []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                i, j = base[:, 0] + di, base[:, 1] + dj
                ok = (i >= 0) & (i < self.width) & (j >= 0) & (j < self.height)
                cols.append((j * self.width + i)[ok])
                svals.append(smin[ok])
                owners.append(who[ok])
        return np.concatenate(cols), np.concatenate(svals), np.concatenate(owners)

    def covers(self, owner: int, columns: np.ndarray, s_near: float) -> bool:
        """True when every one of ``columns`` is covered by other casters' surfaces nearer than
        ``s_near`` over its whole square."""
        if len(columns) == 0:
            return False
        tolerance = 1e-7 * (1.0 + abs(s_near))
        bound = self.nearest[columns] + self.slope * math.sqrt(0.5) + tolerance
        if not np.all(bound < s_near):
            return False
        suspect = np.where(self.best_owner[columns] == owner, self.second_s[columns], self.best_s[columns])
        return bool(np.all(suspect >= s_near + tolerance))


# ---------------------------------------------------------------------------------------------
# Culling and clamping
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class Piece:
    """One clamped part of a caster's volume: a footprint tile and its receiver intervals."""

    columns: tuple[int, int, int, int]  # i0, j0, i1, j1 (columns i0 <= i < i1, j0 <= j < j1)
    intervals: list[tuple[float, float]]  # light depth s
    tiles: int = 1  # footprint tiles merged into this piece (they share its intervals)


@dataclass(eq=False)
class CasterResult:
    """What happened to one caster."""

    name: str
    object_id: int
    kind: str
    faces: int
    chain: Chain
    full: Volume
    clamped: Volume = field(default_factory=Volume.empty)
    status: str = "kept"
    rule: str | None = None
    s_near: float = float("inf")
    footprint: int = 0
    complete: bool = False
    pieces: list[Piece] = field(default_factory=list)
    fill_before: int | None = None
    fill_after: int | None = None
    uvs: np.ndarray | None = None  # (M, 3, 3) chain triangles in light space
    edge_uvs: np.ndarray | None = None  # (E, 2, 3) boundary edges in light space
    point_uvs: np.ndarray | None = None  # (U, 3) the chain's points in light space
    columns: np.ndarray | None = None  # flat footprint columns (sorted)

    @property
    def kept(self) -> bool:
        return self.status == "kept"


@dataclass(eq=False)
class CullResult:
    """Every caster's volumes and verdict, with what they were computed from."""

    light: Light
    receiver_map: ReceiverMap
    casters: list[CasterResult]
    receivers: list[str]
    camera: Camera | None
    tiles: int
    max_intervals: int
    seconds: dict[str, float] = field(default_factory=dict)

    def full_volumes(self) -> list[Volume]:
        return [c.full for c in self.casters]

    def clamped_volumes(self) -> list[Volume]:
        return [c.clamped if c.kept else Volume.empty() for c in self.casters]

    def culled_by(self) -> dict[str, int]:
        counts = {rule: 0 for rule in RULES}
        for c in self.casters:
            if c.rule:
                counts[c.rule] += 1
        return counts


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
    tris, points = result.uvs, result.point_uvs
    if result.footprint == 0:
        result.status, result.rule = "culled", "a"
        return
    # the footprint as a mask over its own box (grown by the dilation and a tile margin)
    grow = receiver_map.dilation + 1
    fi, fj = result.columns % width, result.columns // width
    ox, oy = max(int(fi.min()) - grow, 0), max(int(fj.min()) - grow, 0)
    ex, ey = min(int(fi.max()) + grow + 1, width), min(int(fj.max()) + grow + 1, height)
    mask2d = np.zeros((ey - oy, ex - ox), bool)
    mask2d[fj - oy, fi - ox] = True
    for _ in range(receiver_map.dilation):
        mask2d = _dilate(mask2d)
    n_faces = len(tris)
    plane_table = _Planes()
    face_labels = np.arange(n_faces, dtype=np.int64) + plane_table.add(chain.face_planes)
    side_first = plane_table.add(chain.edge_planes)
    side_labels = chain.edge_labels + side_first
    rows, cols_ = np.nonzero(mask2d)
    i0, i1, j0, j1 = int(cols_.min()) + ox, int(cols_.max()) + ox, int(rows.min()) + oy, int(rows.max()) + oy
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    skipped_outside = False
    if tiles <= 1:
        columns = (rows + oy) * width + (cols_ + ox)
        intervals = receiver_map.intervals(columns, result.s_near, max_intervals)
        if intervals:
            result.pieces.append(Piece((i0, j0, i1 + 1, j1 + 1), intervals))
            lo, hi = tris[:, :, :2].reshape(-1, 2).min(axis=0), tris[:, :, :2].reshape(-1, 2).max(axis=0)
            if frustum is not None and _outside(grid, frustum, lo, hi, intervals):
                result.status, result.rule = "culled", "c"
                return
            pieces.append(_clamp_piece(tris, points, chain.edges, face_labels,
                                       side_labels, intervals, plane_table, grid))
    else:
        cut_u, cut_v = _tile_edges(i0, i1, tiles), _tile_edges(j0, j1, tiles)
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
        edge_labels = np.where(on_boundary, np.arange(n_faces * 3) + side_first, _INTERIOR).reshape(n_faces, 3)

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
                wy, wx = max(va - 1, oy), max(ua - 1, ox)
                sub = mask2d[wy - oy : min(vb + 1, ey) - oy, wx - ox : min(ub + 1, ex) - ox]
                rr, cc = np.nonzero(sub)
                columns = (rr + wy) * width + (cc + wx)
                intervals = receiver_map.intervals(columns, float(t[:, :, 2].min()), max_intervals)
                if intervals:
                    groups.setdefault(tuple(intervals), []).append(((ua, va, ub, vb), t, parent, labels))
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
            pts, ids = _weld(t)
            ids = ids.reshape(-1, 3)
            tile_edges, tile_labels = boundary_edges(ids, labels)
            if np.any(tile_labels < 0):
                raise AssertionError("an interior edge of a tile chain did not cancel")
            box = (int(rects[:, 0].min()), int(rects[:, 1].min()), int(rects[:, 2].max()), int(rects[:, 3].max()))
            result.pieces.append(Piece(box, list(intervals), len(members)))
            pieces.append(_clamp_piece(t, pts, tile_edges, parent, tile_labels,
                                       list(intervals), plane_table, grid))
    if not result.pieces:
        result.status, result.rule = "culled", ("c" if skipped_outside else "a")
        return
    table = plane_table.table()
    uvs = np.concatenate([p[0] for p in pieces])
    labels = np.concatenate([p[1] for p in pieces])
    world = from_light_space(grid, uvs.reshape(-1, 3)).reshape(-1, 3, 3)
    corners = np.concatenate([world, np.ones((len(world), 3, 1))], axis=2)
    result.clamped = Volume(corners, table[labels])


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
    import time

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

    # every chain into light space and onto the columns at once, then split by caster
    start = time.perf_counter()
    live = [r for r in results if not r.chain.empty]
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
    seconds["light_space"] = time.perf_counter() - start

    frustum = None
    if camera is not None:
        near, _ = camera.depth_range(used_vertices(scene))
        frustum = camera.frustum_planes(near)
    start = time.perf_counter()
    for res in results:
        clamp_caster(res, grid, receiver_map, tiles, max_intervals, frustum)
    seconds["cull_a_and_clamp"] = time.perf_counter() - start

    start = time.perf_counter()
    if frustum is not None:
        for res in results:
            if not res.kept:
                continue
            pts = res.clamped.finite_corners()
            outside = (pts @ frustum[:, :3].T + frustum[:, 3]) < 0
            if len(pts) and np.any(np.all(outside, axis=0)):
                res.status, res.rule = "culled", "c"
                res.clamped = Volume.empty()
    seconds["cull_c"] = time.perf_counter() - start

    start = time.perf_counter()
    candidates = [r for r in results if r.kept and r.complete]
    if candidates and len(live) > 1:
        edges = np.concatenate([r.edge_uvs for r in live])
        edge_owner = np.repeat(np.arange(len(live)), [len(r.edge_uvs) for r in live])
        occluders = _Occluders(tris, tri_owner, pairs, edges, edge_owner, grid.width, grid.height)
        index = {id(r): k for k, r in enumerate(live)}
        for res in candidates:
            if occluders.covers(index[id(res)], res.columns, res.s_near):
                res.status, res.rule = "culled", "b"
                res.clamped = Volume.empty()
    seconds["cull_b"] = time.perf_counter() - start
    return CullResult(light, receiver_map, results, list(receivers), camera, int(tiles), int(max_intervals), seconds)


def select_objects(scene: Scene, patterns: Sequence[str] | None, what: str) -> list[SceneObject]:
    """Objects whose name matches any glob (all when ``patterns`` is None); SlicemapError if none."""
    if not patterns:
        return list(scene.objects)
    chosen = [o for o in scene.objects if any(fnmatch.fnmatchcase(o.name, p) for p in patterns)]
    if not chosen:
        names = ", ".join(scene.object_names()[:20])
        raise SlicemapError(f"no object matches --{what} {','.join(patterns)} (objects: {names})")
    return chosen


def interval_report(grid: Grid, intervals: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """Intervals as slices (grid w) and, on orthographic grids, as metres along the light from the
    grid's first slice."""
    s = np.asarray(intervals, dtype=np.float64).reshape(-1, 2)
    w = grid.slice_coordinate(s)
    out: dict[str, Any] = {"slices": [[round(float(a), 4), round(float(b), 4)] for a, b in w]}
    if grid.is_affine:
        step = float(grid.voxel_size[2])
        out["metres"] = [[round(float(a) * step, 6), round(float(b) * step, 6)] for a, b in w]
    return out


# ---------------------------------------------------------------------------------------------
# Report and files
# ---------------------------------------------------------------------------------------------


def report(result: CullResult, passes: Any = None, receiver_ids: Sequence[int] = ()) -> dict[str, Any]:
    """The JSON-ready report: per caster verdict, intervals, polygons and fill; totals.

    ``passes`` (``cull_gl.Passes``) adds fill and the shadow-mask comparison; without it those
    fields are None.
    """
    grid = result.receiver_map.grid
    casters = []
    for c in result.casters:
        pieces = [{"columns": list(p.columns), "tiles": p.tiles, **interval_report(grid, p.intervals)}
                  for p in c.pieces]
        near = float(grid.slice_coordinate(np.array([c.s_near]))[0]) if math.isfinite(c.s_near) else None
        casters.append({
            "name": c.name,
            "id": c.object_id,
            "volume": c.kind,
            "faces": c.faces,
            "status": c.status,
            "rule": c.rule,
            "reason": RULES.get(c.rule or "", None),
            "near_slice": None if near is None or not math.isfinite(near) else round(near, 4),
            "footprint_columns": c.footprint,
            "intervals": pieces[0]["slices"] if len(pieces) == 1 else None,
            "pieces": pieces,
            "polygons_before": c.full.triangle_count,
            "polygons_after": c.clamped.triangle_count if c.kept else 0,
            "fill_before": c.fill_before,
            "fill_after": c.fill_after if c.kept else (0 if c.fill_after is not None else None),
        })
    kept = sum(1 for c in result.casters if c.kept)
    fill_before = sum(c["fill_before"] for c in casters) if passes is not None else None
    fill_after = sum(c["fill_after"] for c in casters) if passes is not None else None
    totals: dict[str, Any] = {
        "casters": len(casters),
        "kept": kept,
        "culled": len(casters) - kept,
        "culled_by": result.culled_by(),
        "polygons_before": sum(c["polygons_before"] for c in casters),
        "polygons_after": sum(c["polygons_after"] for c in casters),
        "fill_before": fill_before,
        "fill_after": fill_after,
        "fill_ratio": (None if fill_before is None else
                       (round(fill_before / fill_after, 4) if fill_after else (None if fill_before else 1.0))),
    }
    if passes is not None:
        receivers = passes.receiver_mask(receiver_ids)
        full = passes.shadow_mask("full", receiver_ids)
        culled = passes.shadow_mask("culled", receiver_ids)
        totals.update({
            "receiver_pixels": int(receivers.sum()),
            "shadowed_pixels": int(full.sum()),
            "differing_pixels": int(np.count_nonzero(full != culled)),
        })
    rmap = result.receiver_map
    return {
        "light": result.light.to_metadata(),
        "receivers": list(result.receivers),
        "receiver_map": {
            "grid": grid.describe(),
            "mode": rmap.slicemap.mode,
            "voxels_set": rmap.slicemap.count(),
            "footprint_dilation": rmap.dilation,
            "depth_pad_slices": round(float(rmap.pad), 4),
            "grid_metadata": grid.to_metadata(),
        },
        "camera": result.camera.to_metadata() if result.camera is not None else None,
        "tiles": result.tiles,
        "max_intervals": result.max_intervals,
        "casters": casters,
        "totals": totals,
    }


VOLUME_FORMATS = (".obj", ".ply")


def write_volumes(result: CullResult, path: Any) -> Any:
    """Write the kept casters' clamped volumes, one object per caster, atomically.

    OBJ: one ``o NAME`` per caster. PLY: one mesh with a face property ``caster`` (the caster's
    index in the header comments ``comment caster K NAME``). Faces keep their orientation
    (outwards); vertices are not merged.
    """
    from pathlib import Path

    import trimesh

    from ..io.atomic import write_atomically

    target = Path(path)
    ext = target.suffix.lower()
    if ext not in VOLUME_FORMATS:
        raise SlicemapError(f"{target}: unknown volume mesh format '{ext or target.name}' "
                            f"(known: {', '.join(VOLUME_FORMATS)})")
    kept = [c for c in result.casters if c.kept and c.clamped.triangle_count]
    meshes = []
    for c in kept:
        tris = c.clamped.triangles()
        meshes.append(trimesh.Trimesh(tris.reshape(-1, 3), np.arange(len(tris) * 3).reshape(-1, 3), process=False))
    if ext == ".obj":
        tscene = trimesh.Scene()
        for c, mesh in zip(kept, meshes):
            tscene.add_geometry(mesh, geom_name=c.name, node_name=c.name)
        text = tscene.export(file_type="obj") if meshes else "# no volumes: every caster was culled\n"
        data = text.encode("utf-8") if isinstance(text, str) else text
    else:
        from trimesh.exchange.ply import export_ply

        if meshes:
            mesh = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
            mesh.face_attributes["caster"] = np.repeat(np.arange(len(meshes), dtype=np.int32),
                                                       [len(m.faces) for m in meshes])
        else:
            mesh = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
        data = export_ply(mesh, encoding="binary", include_attributes=True)
        comments = "".join(f"comment caster {k} {c.name}\n" for k, c in enumerate(kept)).encode("utf-8")
        head = data.index(b"\n", data.index(b"format")) + 1
        data = data[:head] + comments + data[head:]
    return write_atomically(target, lambda fp: fp.write(data))
