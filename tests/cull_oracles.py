"""Oracles and scenes for the cull tests and ``bench/cull.py``, outside the library because
only they use them: ``caster_field`` (a generated scene of many casters on a large floor) and
``ray_cast_shadows`` (the shadow test by ray casting with trimesh, against which the GL shadow
mask of ``slicemap_cli.effects.cull.gl`` is checked).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from slicemap_cli.effects.cull.gl import Passes
from slicemap_cli.effects.light import Light
from slicemap_cli.scene import Scene, SceneObject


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


def ray_cast_shadows(passes: Passes, scene: Scene, casters: Sequence[Any], light: Light,
                     mask: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """Shadow test by ray casting (trimesh): (H, W) bool, True where the ray from the visible point
    towards the light hits a caster triangle; only pixels in ``mask`` are cast.

    The ray starts a little off the surface (1e-6 of the scene's size, towards the light) so
    that it does not hit the surface it starts on; for a point light only hits before the light
    count. Rays go to trimesh ``chunk`` at a time.
    """
    import trimesh

    faces = np.concatenate([scene.faces[o.first_face : o.first_face + o.face_count] for o in casters])
    mesh = trimesh.Trimesh(scene.vertices, faces, process=False)
    points = passes.points()[mask]
    out = np.zeros(mask.shape, bool)
    if len(points) == 0:
        return out
    size = float(np.linalg.norm(np.ptp(scene.used_vertices(), axis=0)))
    to_light = light.toward(points)
    distance = np.linalg.norm(to_light, axis=1)
    direction = to_light / distance[:, None]
    origins = points + direction * size * 1e-6
    intersector = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    hit = np.zeros(len(points), bool)
    for start in range(0, len(points), chunk):  # trimesh's candidate lists grow with the rays
        part = slice(start, start + chunk)
        if light.kind == "directional":
            hit[part] = intersector.intersects_any(origins[part], direction[part])
            continue
        locations, ray_index, _ = intersector.intersects_location(origins[part], direction[part],
                                                                  multiple_hits=False)
        if len(ray_index):
            reach = np.linalg.norm(locations - origins[part][ray_index], axis=1) < distance[part][ray_index]
            hit[start + ray_index[reach]] = True
    out[mask] = hit
    return out
