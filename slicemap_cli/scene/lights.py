"""glTF punctual lights (``KHR_lights_punctual``): the scene's first light, placed by its node.

The extension lists lights in ``extensions.KHR_lights_punctual.lights`` (``type`` directional,
spot or point; a spot's ``spot.outerConeAngle``, default pi/4) and a node carries one with
``extensions.KHR_lights_punctual.light``. A light sits at its node's world origin and shines
along the node's local -Z axis (the extension's convention). ``first_light(header, world)``
gives the light of the lowest-numbered node that carries one, with ``world`` (N, 4, 4) the nodes'
world matrices (``Rig.pose(t).node_world``: a light on an animated node moves with it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError

EXTENSION = "KHR_lights_punctual"
KINDS = ("directional", "spot", "point")


@dataclass(frozen=True)
class PunctualLight:
    """One placed light: ``kind``, world ``position`` (3,), unit ``direction`` (3,) it shines
    along, a spot's ``outer_cone`` half-angle in radians, its ``name`` and ``node``."""

    kind: str
    position: np.ndarray
    direction: np.ndarray
    outer_cone: float
    name: str
    node: int


def light_nodes(header: dict) -> list[tuple[int, int]]:
    """[(node, light index)] of the nodes carrying a punctual light, in node order."""
    out = []
    for n, node in enumerate(header.get("nodes", []) or []):
        ext = node.get("extensions", {}) if isinstance(node, dict) else {}
        entry = ext.get(EXTENSION) if isinstance(ext, dict) else None
        if isinstance(entry, dict) and "light" in entry:
            out.append((n, entry["light"]))
    return out


def first_light(header: dict, world: np.ndarray) -> PunctualLight:
    """The first node's punctual light at the node world matrices ``world``; SceneError (one
    line, without the file name) when the file has none or it is malformed."""
    ext = header.get("extensions", {}) if isinstance(header.get("extensions"), dict) else {}
    lights = ext.get(EXTENSION, {}).get("lights", []) if isinstance(ext.get(EXTENSION), dict) else []
    placed = light_nodes(header)
    if not placed:
        raise SceneError(f"no node carries a {EXTENSION} light")
    node, index = placed[0]
    if not (isinstance(index, int) and isinstance(lights, list) and 0 <= index < len(lights)):
        raise SceneError(f"node {node}: {EXTENSION} light {index!r} does not exist (the file has "
                         f"{len(lights) if isinstance(lights, list) else 0})")
    light = lights[index] if isinstance(lights[index], dict) else {}
    kind = light.get("type")
    if kind not in KINDS:
        raise SceneError(f"{EXTENSION} light {index}: type {kind!r} is not one of {', '.join(KINDS)}")
    m = np.asarray(world[node], dtype=np.float64)
    direction = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
    length = float(np.linalg.norm(direction))
    if not (np.isfinite(m).all() and length > 0):
        raise SceneError(f"node {node}: the light's node transform is degenerate")
    spot = light.get("spot", {}) if isinstance(light.get("spot"), dict) else {}
    outer = spot.get("outerConeAngle", math.pi / 4)
    if not isinstance(outer, (int, float)) or not 0 < outer <= math.pi / 2:
        raise SceneError(f"{EXTENSION} light {index}: outerConeAngle must be in (0, pi/2], got {outer!r}")
    name = str(light.get("name") or f"light {index}")
    return PunctualLight(kind, m[:3, 3].copy(), direction / length, float(outer), name, node)
