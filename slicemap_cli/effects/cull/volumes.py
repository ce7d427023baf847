"""Shadow volumes: a caster's light-facing chain S, and the unclamped volume swept from it.

See the package docstring ("Volumes") for what a chain is and why its sweep away from the light
has the winding number of the caster's shadow. ``clamp`` cuts these volumes to the receivers.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import SlicemapError
from ..light import Light
from .geometry import boundary_edges, planes_through, split_triangles, triangle_planes

VOLUME_KINDS = ("silhouette", "per-triangle")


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
    ids, points = _weld_by_caster(face_owner, corners, np.round(corners.reshape(-1, 3) * 1e8))
    tris = points[ids]
    kinds, chosen, flip = _light_facing(tris, ids, face_owner, n, light)
    tris, ids, flip, owner = tris[chosen], ids[chosen], flip[chosen], face_owner[chosen]
    tris[flip] = tris[flip][:, ::-1]
    ids[flip] = ids[flip][:, ::-1]
    if clip_plane is not None and len(tris):
        _, (tris, parent, _) = split_triangles(tris, np.asarray(clip_plane, np.float64))
        owner = owner[parent]
        order = np.argsort(owner, kind="stable")
        tris, owner = tris[order], owner[order]
        ids, points = _weld_by_caster(owner, tris, tris.reshape(-1, 3))
    face_planes = triangle_planes(tris)
    edge_planes = planes_through(tris.reshape(-1, 3), np.roll(tris, -1, axis=1).reshape(-1, 3), light)
    edges, edge_labels = boundary_edges(ids, np.arange(len(tris) * 3, dtype=np.int64).reshape(-1, 3))
    return _split_by_caster(n, kinds, owner, tris, ids, points, face_planes, edge_planes, edges, edge_labels)


def _weld_by_caster(owner: np.ndarray, corners: np.ndarray, key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Welded ids (T, 3) and points (U, 3) of the corners (T, 3, 3) of triangles of casters
    ``owner`` (T,): corners whose ``key`` rows (3 T, 3) are equal get one id. The key starts with
    the caster, so each caster's ids are one contiguous run."""
    keys = np.concatenate([np.repeat(owner, 3)[:, None].astype(np.float64), key], axis=1)
    if not len(keys):
        return np.zeros((0, 3), np.int64), np.zeros((0, 3))
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return inverse.reshape(-1, 3), corners.reshape(-1, 3)[first]


def _light_facing(tris: np.ndarray, ids: np.ndarray, face_owner: np.ndarray, n: int,
                  light: Light) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Each caster's chain kind, and per triangle whether it is in its chain and must be flipped
    to face the light: closed casters keep the faces with n . L > 0, the others every face that
    is not edge-on or degenerate."""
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
    return kinds, chosen, flip


def _split_by_caster(n: int, kinds: list[str], owner: np.ndarray, tris: np.ndarray, ids: np.ndarray,
                     points: np.ndarray, face_planes: np.ndarray, edge_planes: np.ndarray, edges: np.ndarray,
                     edge_labels: np.ndarray) -> list[Chain]:
    """The chains of all casters (triangles sorted by ``owner``) cut back into one per caster;
    the welded ids of caster k are the run first_id[k]..first_id[k + 1]."""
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
