"""Occluders for rule (b): a light-space depth map of every caster's chain, and where it cannot
be trusted, to tell whether other casters cover a caster's whole footprint nearer the light."""
from __future__ import annotations

import math

import numpy as np

from .lightspace import centre_depths, gradients

#: Chain faces whose light depth changes faster than this (s units per column) count as steep
#: for rule (b): the columns they touch are not trusted to be covered smoothly.
STEEP_SLOPE = 4.0


class Occluders:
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
        inside, s = centre_depths(tris, tri, col, width)
        np.minimum.at(self.nearest, col[inside], s[inside])
        slope, _extent = gradients(tris)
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
