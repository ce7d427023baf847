"""The default camera of ``slicemap shadow``: what casts shadows and where they fall.

A scene with a large flat receiver (a ground quad, a floor slab) would otherwise be framed by
that receiver, and the objects that matter come out small. ``framed_points`` keeps every object
with some thickness, adds the points where their vertices' shadows meet each flat object's plane
(clipped to that object's box) and leaves the rest of the flat objects out.
"""
from __future__ import annotations

import numpy as np

from ...scene import Scene
from ..light import Light

#: An object is flat when its box is thinner than this share of its longest side.
FLAT_RATIO = 0.02


def framed_points(scene: Scene, light: Light) -> np.ndarray:
    """(N, 3) float64 world points for the default camera to frame (see the module docstring):
    all of the scene's vertices when no object is flat or every one is."""
    parts = []
    for obj in scene.objects:
        faces = scene.faces[obj.first_face:obj.first_face + obj.face_count]
        if len(faces):
            parts.append((faces, scene.vertices[np.unique(faces.ravel())]))
    extents = [p.max(axis=0) - p.min(axis=0) for _, p in parts]
    flat = [float(e.min()) <= FLAT_RATIO * float(e.max()) for e in extents]
    if not any(flat) or all(flat):
        return scene.used_vertices()
    casters = np.concatenate([p for (_, p), f in zip(parts, flat) if not f])
    points = [casters]
    for (faces, verts), is_flat in zip(parts, flat):
        if not is_flat:
            continue
        a, b, c = (scene.vertices[faces[0, k]] for k in range(3))
        normal = np.cross(b - a, c - a)
        if not np.linalg.norm(normal) > 0:
            continue
        if light.kind == "directional":
            rays = np.broadcast_to(light.direction, casters.shape)
        else:
            rays = casters - np.asarray(light.position, dtype=np.float64)
        along = rays @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((a - casters) @ normal) / along
        ok = np.isfinite(t) & (t >= 0)
        hits = casters[ok] + t[ok, None] * rays[ok]
        points.append(np.clip(hits, verts.min(axis=0), verts.max(axis=0)))
    return np.concatenate(points)
