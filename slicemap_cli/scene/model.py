"""The scene value type: world-space triangles with named objects and materials. No GL.

``Scene`` and ``SceneObject`` are what ``load_scene`` returns and every effect takes;
``Instance`` is what the parsers (``gltf``, ``obj``, ``ply``) hand to the joining step in
``load``: one mesh placed in the world, before the arrays are joined.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..bounds import column_bounds
from ..errors import SceneError

#: (base_color, opacity, alpha_mode) of a mesh without a material (OBJ without .mtl, PLY).
DEFAULT_MATERIAL = ((0.8, 0.8, 0.8, 1.0), 1.0, "OPAQUE")


@dataclass
class SceneObject:
    """One named mesh instance of a scene.

    ``first_face`` and ``face_count`` select its rows in ``Scene.faces``. ``opacity`` is the
    alpha the effects use (glTF baseColorFactor alpha and alphaMode, OBJ ``d``/``Tr``);
    1.0 is opaque.
    """

    id: int
    name: str
    first_face: int
    face_count: int
    base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    opacity: float = 1.0
    alpha_mode: str = "OPAQUE"
    watertight: bool = False


@dataclass
class Scene:
    """Triangles in world space.

    Attributes
    ----------
    vertices : (V, 3) float64
        World positions, every node transform applied.
    faces : (F, 3) int64
        Vertex indices; the faces of each object are contiguous.
    face_object : (F,) int32
        ``SceneObject.id`` of each face.
    objects : list of SceneObject
    source : str
        The file it came from ('' for generated scenes).
    sha256 : str
        Hex digest of the file's bytes ('' for generated scenes).
    warnings : list of str
        What was skipped or repaired while loading (points, lines, degenerate faces).
    surface : SurfaceAttributes or None
        Materials, UVs and vertex colours per face (``scene.materials``), only when
        ``load_scene(..., attributes=True)`` asked for them.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    objects: list[SceneObject]
    source: str = ""
    sha256: str = ""
    warnings: list[str] = field(default_factory=list)
    surface: Any = None
    # (vertices, faces, used vertices) of the last used_vertices(): a grid asks for it twice
    _used: Any = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_arrays(cls, vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> "Scene":
        """A one-object scene from a vertex and a face array (for tests and the library)."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        obj = SceneObject(id=0, name=name, first_face=0, face_count=len(faces))
        return cls(vertices, faces, np.zeros(len(faces), np.int32), [obj])

    @property
    def triangle_count(self) -> int:
        return int(len(self.faces))

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner positions."""
        return self.vertices[self.faces]

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 axis-aligned world bounds of the vertices the faces use."""
        used = self.used_vertices()
        return np.stack(column_bounds(used))

    def used_vertices(self) -> np.ndarray:
        """(N, 3) float64: the vertices some face refers to (in vertex order)."""
        if len(self.faces) == 0:
            raise SceneError(f"{self.source or 'scene'}: no triangles")
        cached = self._used
        if cached is not None and cached[0] is self.vertices and cached[1] is self.faces:
            return cached[2]
        # A mask, not np.unique: no sort of the 3F indices (0.7 s on a 1M-triangle scene).
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        result = self.vertices if used.all() else self.vertices[used]
        self._used = (self.vertices, self.faces, result)
        return result

    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    def select(self, patterns: Sequence[str] | None) -> "Scene":
        """The sub-scene of objects whose name matches any glob in ``patterns`` (None: all)."""
        if not patterns:
            return self
        keep = [o for o in self.objects if any(fnmatch.fnmatchcase(o.name, p) for p in patterns)]
        if not keep:
            raise SceneError(
                f"{self.source or 'scene'}: no object matches {', '.join(patterns)} "
                f"(objects: {', '.join(self.object_names()[:20])})"
            )
        rows = np.concatenate([np.arange(o.first_face, o.first_face + o.face_count) for o in keep])
        objects, start = [], 0
        for o in keep:
            objects.append(SceneObject(o.id, o.name, start, o.face_count, o.base_color, o.opacity, o.alpha_mode, o.watertight))
            start += o.face_count
        surface = self.surface.select(rows) if self.surface is not None else None
        return Scene(self.vertices, self.faces[rows], self.face_object[rows], objects, self.source, self.sha256,
                     list(self.warnings), surface)


@dataclass
class Instance:
    """One mesh placed in the world, before the arrays are joined."""

    name: str
    transform: np.ndarray  # (4, 4) local -> world
    vertices: np.ndarray  # (V, 3) local
    faces: np.ndarray  # (F, 3)
    material: tuple  # (base_color, opacity, alpha_mode)
    # Only with load_scene(attributes=True): where the mesh came from ((mesh, primitive) of a
    # glTF; an OBJ material name), and its UVs (V, 2), linear vertex colours (V, 4), Material.
    source: object = None
    uv: np.ndarray | None = None
    color: np.ndarray | None = None
    surface_material: object = None
