"""The camera pass the shaded renderers share (``shadow``, and ``view`` of a scene): the scene's
triangles with unshared corners, so each corner carries its face's normal and its object's base
colour, drawn by ``scene_pass.vert.glsl``. Positions are world minus the scene's centre: float32
then keeps its precision on scenes far from the world origin."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import gl
from ..scene import Scene

#: Colour of a face whose object has none (every loaded face has one).
DEFAULT_COLOR = (0.8, 0.8, 0.8)

#: The vertex attributes, in ``corner_attributes``' column order.
ATTRIBUTES = ("3f 3f 3f", "in_local", "in_normal", "in_color")


def face_normals(triangles: np.ndarray) -> np.ndarray:
    """(F, 3, 3) corners -> (F, 3) float64 unit normals (zero for degenerate faces)."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def face_colors(scene: Scene) -> np.ndarray:
    """(F, 3) float64: each face's object's base colour (``DEFAULT_COLOR`` where it has none)."""
    color_of = {o.id: tuple(float(c) for c in o.base_color[:3]) for o in scene.objects}
    face_color = np.array([color_of.get(int(i), DEFAULT_COLOR) for i in range(int(scene.face_object.max()) + 1)])
    return face_color[scene.face_object]


def corner_attributes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """((F*3, 9) float32 local position, face normal, colour per corner; (3,) float64 origin:
    the centre of the scene's bounds, which local positions are relative to)."""
    bounds = scene.bounds()
    origin = (bounds[0] + bounds[1]) / 2
    triangles = scene.triangles()  # (F, 3, 3) float64
    face_color = face_colors(scene)
    # Written in place, each float64 value cast to float32 as astype would (the same bits), with
    # no (F*3, 9) float64 concatenation and repeats on the way (0.67 -> 0.43 s on 871k triangles).
    attributes = np.empty((len(triangles), 3, 9), dtype=np.float32)
    attributes[:, :, 0:3] = triangles - origin
    attributes[:, :, 3:6] = face_normals(triangles)[:, None, :]
    attributes[:, :, 6:9] = face_color[:, None, :]
    return attributes.reshape(-1, 9), origin


def vertex_shader() -> str:
    """Source of the scene pass's vertex shader."""
    return gl.shader_source(Path(__file__).parent, "scene_pass.vert.glsl")
