"""Triangle soups: planes, splitting at a plane, closing a cut, boundaries.

The geometry the shadow volumes are made of (``volumes``, ``clamp``), numpy and vectorized over
triangles. Splits are written so that two triangles sharing an edge get bit-identical new
corners on it, which keeps cut surfaces closed.
"""
from __future__ import annotations

import numpy as np

from ..light import Light

#: Label of a triangle edge that is not on the boundary of its chain (it cancels).
INTERIOR = -1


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


def planes_through(a: np.ndarray, b: np.ndarray, light: Light) -> np.ndarray:
    """(E, 4) planes holding segments a-b (E, 3) and the light (a side face of the volume)."""
    if light.kind == "directional":
        n = np.cross(b - a, np.broadcast_to(light.direction, a.shape))
    else:
        n = np.cross(a - light.position, b - light.position)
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
    cut_label: int = INTERIOR,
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
        all ``INTERIOR``), the new edge along the plane gets ``cut_label``, and the diagonal of
        a quad split in two gets ``INTERIOR``.
    """
    tris = np.asarray(tris, dtype=np.float64)
    m = len(tris)
    labels = np.full((m, 3), INTERIOR, np.int64) if edge_labels is None else np.asarray(edge_labels, np.int64)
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
        inner = np.full(len(sel), INTERIOR, np.int64)
        if n_below == 1:  # a below, b and c above
            x_ab, x_ca = _cut(a, da, b, db, plane, snap_axis), _cut(a, da, c, dc, plane, snap_axis)
        else:  # a above, b and c below
            x_ab, x_ca = _cut(b, db, a, da, plane, snap_axis), _cut(c, dc, a, da, plane, snap_axis)
        lone = (np.stack([a, x_ab, x_ca], axis=1), par, np.stack([lab_ab, cut_col, lab_ca], axis=1))
        quad1 = (np.stack([x_ab, b, c], axis=1), par, np.stack([lab_ab, lab_bc, inner], axis=1))
        quad2 = (np.stack([x_ab, c, x_ca], axis=1), par, np.stack([inner, lab_ca, cut_col], axis=1))
        if n_below == 1:
            out_below.append(lone)
            out_above += [quad1, quad2]
        else:
            out_above.append(lone)
            out_below += [quad1, quad2]

    return _join(out_below), _join(out_above)


def _cut(p: np.ndarray, dp: np.ndarray, q: np.ndarray, dq: np.ndarray, plane: np.ndarray,
         snap_axis: int | None) -> np.ndarray:
    """Where edges p-q cross ``plane``: p below (dp < 0), q above (dq >= 0), always computed in
    this order so that both triangles of an edge get the same bits."""
    t = dp / (dp - dq)
    x = p + t[:, None] * (q - p)
    x = np.where((dq == 0)[:, None], q, x)
    if snap_axis is not None:
        x[:, snap_axis] = -plane[3] / plane[snap_axis]
    return x


def _join(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One (triangles, parents, edge labels) of the pieces, degenerate triangles dropped."""
    t = np.concatenate([p[0] for p in parts]).reshape(-1, 3, 3)
    return _drop_degenerate(t, np.concatenate([p[1] for p in parts]).astype(np.int64),
                            np.concatenate([p[2] for p in parts]).reshape(-1, 3).astype(np.int64))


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


def weld(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
