"""The ``boxes`` mesh of a slicemap on a *fitted* grid: the union of its voxel boxes.

Voxel (i, j, k) of a fitted grid is the box [i, i+1] x [j, j+1] x [near + k h, near + (k+1) h]
of the base grid, h = (far - near) / D of column (i, j) (docs/FORMAT.md, "Fitted grids"). Set
voxels that follow each other in a column make one box per run; the mesh is the boundary of
the union of those boxes:

- caps: the near and far square of every run;
- sides: on the plane between two neighbouring columns (or a column and the outside), the
  depths where exactly one of the two is set, one rectangle per such interval, owned by (and
  facing out of) the set column.

Columns have different depths, so a side rectangle's vertical edges are split at every run end
of the four columns around that vertical line (no T-junctions). Where four faces meet along an
edge (two diagonally opposite boxes touching along it: on a vertical line, or a horizontal
edge where one column's run ends and its neighbour's starts), each owner keeps its own copy of
the edge through a midpoint vertex, as ``mesh.boxes`` does, so that every edge belongs to exactly
two triangles. Faces with more than four vertices are fanned from their centre. The mesh is
closed, wound outward in base grid coordinates, and its volume is the set voxels' volume.
"""
from __future__ import annotations

import bisect
from typing import Any

import numpy as np

from ..slicemap import Slicemap


class _Mesh:
    def __init__(self) -> None:
        self.ids: dict[Any, int] = {}
        self.points: list[tuple[float, float, float]] = []
        self.triangles: list[tuple[int, int, int]] = []

    def vertex(self, key: Any, point: tuple[float, float, float]) -> int:
        found = self.ids.get(key)
        if found is None:
            found = self.ids[key] = len(self.points)
            self.points.append(point)
        return found

    def polygon(self, ring: list[int], centre: tuple[float, float, float]) -> None:
        """A convex planar polygon, counter-clockwise seen from outside."""
        if len(ring) == 4:
            a, b, c, d = ring
            self.triangles += [(a, b, c), (a, c, d)]
            return
        middle = len(self.points)
        self.points.append(centre)
        for n in range(len(ring)):
            self.triangles.append((middle, ring[n], ring[(n + 1) % len(ring)]))


def fitted_boxes(slicemap: Slicemap) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64 in *base* grid coordinates (u, v, w_b), faces (F, 3) int64).

    Map the vertices with ``grid.base().to_world``. Bits in columns marked empty are ignored.
    """
    grid = slicemap.grid
    assert grid.column_range is not None
    depth = grid.depth
    near, far = grid.column_range.astype(np.float64)
    step = (far - near) / depth
    occ = np.ascontiguousarray(slicemap.to_dense().transpose(1, 2, 0))  # (H, W, D)
    occ[np.isnan(near)] = False
    change = np.diff(np.pad(occ, ((0, 0), (0, 0), (1, 1))).astype(np.int8), axis=2)
    sj, si, sk = np.nonzero(change == 1)
    ej, ei, ek = np.nonzero(change == -1)  # same (j, i, k) order: runs pair up
    lo = near[sj, si] + sk * step[sj, si]
    hi = np.where(ek == depth, far[ej, ei], near[ej, ei] + ek * step[ej, ei])
    runs: dict[tuple[int, int], tuple[list[float], list[float]]] = {}
    for i, j, a, b in zip(si.tolist(), sj.tolist(), lo.tolist(), hi.tolist()):
        entry = runs.setdefault((i, j), ([], []))
        entry[0].append(a)
        entry[1].append(b)
    empty: tuple[list[float], list[float]] = ([], [])

    def runs_of(i: int, j: int) -> tuple[list[float], list[float]]:
        return runs.get((i, j), empty)

    def set_at(i: int, j: int, z: float, above: bool) -> bool:
        """Is column (i, j) set just above (or just below) depth z?"""
        los, his = runs_of(i, j)
        n = bisect.bisect_right(los, z) - 1 if above else bisect.bisect_left(los, z) - 1
        if n < 0:
            return False
        return z < his[n] if above else z <= his[n]

    line_cache: dict[tuple[int, int], tuple[list[float], list[bool]]] = {}

    def line(x: int, y: int) -> tuple[list[float], list[bool]]:
        """The vertical line at lattice point (x, y): its sorted breakpoints, and per segment
        between them whether it is pinched (diagonal quadrants set)."""
        found = line_cache.get((x, y))
        if found is not None:
            return found
        quads = [(x - 1, y - 1), (x, y - 1), (x - 1, y), (x, y)]
        zs: set[float] = set()
        for q in quads:
            los, his = runs_of(*q)
            zs.update(los)
            zs.update(his)
        points = sorted(zs)
        pinched = []
        for z0, z1 in zip(points, points[1:]):
            mid = 0.5 * (z0 + z1)
            a, b, c, d = (set_at(qi, qj, mid, True) for qi, qj in quads)
            pinched.append((a and d and not b and not c) or (b and c and not a and not d))
        line_cache[(x, y)] = found = (points, pinched)
        return found

    mesh = _Mesh()

    def corner(x: int, y: int, z: float) -> int:
        return mesh.vertex(("c", x, y, z), (float(x), float(y), z))

    def vertical(x: int, y: int, z0: float, z1: float, owner: tuple[int, int]) -> list[int]:
        """Vertices strictly between depths z0 and z1 on line (x, y), from z0 towards z1, with
        the owner's midpoints of pinched segments."""
        points, pinched = line(x, y)
        a, b = (z0, z1) if z0 < z1 else (z1, z0)
        first = bisect.bisect_left(points, a)
        last = bisect.bisect_left(points, b)  # points[first] == a, points[last] == b
        out: list[int] = []
        for m in range(first, last):
            if m > first:
                out.append(corner(x, y, points[m]))
            if pinched[m]:
                z = 0.5 * (points[m] + points[m + 1])
                out.append(mesh.vertex(("v", x, y, m, owner), (float(x), float(y), z)))
        return out if z0 < z1 else out[::-1]

    def horizontal_pinch(c: tuple[int, int], d: tuple[int, int], z: float) -> bool:
        """Is the edge at depth z between columns c and d shared by four faces?"""
        cb, ca = set_at(*c, z, False), set_at(*c, z, True)
        db, da = set_at(*d, z, False), set_at(*d, z, True)
        return (cb and da and not ca and not db) or (ca and db and not cb and not da)

    def edge_mid(p: tuple[int, int], q: tuple[int, int], z: float, owner: tuple[int, int]) -> int:
        key = ("h", min(p, q), max(p, q), z, owner)
        return mesh.vertex(key, (0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]), z))

    # the four sides of column (i, j): (neighbour, lattice corners p -> q counter-clockwise seen from +w)
    def sides(i: int, j: int) -> list[tuple[tuple[int, int], tuple[int, int], tuple[int, int]]]:
        return [((i, j - 1), (i, j), (i + 1, j)), ((i + 1, j), (i + 1, j), (i + 1, j + 1)),
                ((i, j + 1), (i + 1, j + 1), (i, j + 1)), ((i - 1, j), (i, j + 1), (i, j))]

    # caps
    for (i, j), (los, his) in runs.items():
        for z, top in [(a, False) for a in los] + [(b, True) for b in his]:
            ring: list[int] = []
            for neighbour, p, q in sides(i, j):
                ring.append(corner(*p, z))
                if horizontal_pinch((i, j), neighbour, z):
                    ring.append(edge_mid(p, q, z, (i, j)))
            if not top:
                ring = ring[::-1]
            mesh.polygon(ring, (i + 0.5, j + 0.5, z))

    # sides: each plane between (i, j) and its +u / +v neighbour once, and the grid's border
    planes: set[tuple[tuple[int, int], tuple[int, int]]] = set()
    for (i, j) in runs:
        for neighbour in ((i + 1, j), (i, j + 1), (i - 1, j), (i, j - 1)):
            planes.add(((i, j), neighbour) if neighbour > (i, j) else (neighbour, (i, j)))
    for c, d in sorted(planes):
        # lattice corners of the shared side, and the direction from c to d
        if d[0] == c[0] + 1:  # plane u = c.x + 1; seen from +u counter-clockwise is +v then +w
            p, q = (d[0], d[1]), (d[0], d[1] + 1)
        else:  # plane v = c.y + 1; seen from +v counter-clockwise is +w then +u: corners (x, y) -> ...
            p, q = (d[0] + 1, d[1]), (d[0], d[1])
        # p -> q runs counter-clockwise (seen from +w) around c, i.e. the face of c facing d
        # has the ring p(z0) -> q(z0) -> q(z1) -> p(z1) seen from d's side.
        zs = sorted(set(runs_of(*c)[0] + runs_of(*c)[1] + runs_of(*d)[0] + runs_of(*d)[1]))
        for z0, z1 in zip(zs, zs[1:]):
            mid = 0.5 * (z0 + z1)
            in_c, in_d = set_at(*c, mid, True), set_at(*d, mid, True)
            if in_c == in_d:
                continue
            owner, a, b = (c, p, q) if in_c else (d, q, p)
            other = d if in_c else c
            ring = [corner(*a, z0)]
            if horizontal_pinch(owner, other, z0):
                ring.append(edge_mid(a, b, z0, owner))
            ring.append(corner(*b, z0))
            ring += vertical(*b, z0, z1, owner)
            ring.append(corner(*b, z1))
            if horizontal_pinch(owner, other, z1):
                ring.append(edge_mid(b, a, z1, owner))
            ring.append(corner(*a, z1))
            ring += vertical(*a, z1, z0, owner)
            centre = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), mid)
            mesh.polygon(ring, centre)
    if not mesh.triangles:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.array(mesh.points, dtype=np.float64), np.array(mesh.triangles, dtype=np.int64)
