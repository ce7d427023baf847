"""Scenes: world-space triangles with named objects and materials. No GL.

``load_scene(path)`` reads glTF 2.0 (.gltf, .glb), OBJ (+.mtl) and PLY through trimesh, applies
every node transform and returns a ``Scene``: plain numpy arrays plus one ``SceneObject`` per
named mesh instance.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import SceneError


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
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    objects: list[SceneObject]
    source: str = ""
    sha256: str = ""
    warnings: list[str] = field(default_factory=list)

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
        if len(self.faces) == 0:
            raise SceneError(f"{self.source or 'scene'}: no triangles")
        used = self.vertices[np.unique(self.faces)]
        return np.stack([used.min(axis=0), used.max(axis=0)])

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
        return Scene(self.vertices, self.faces[rows], self.face_object[rows], objects, self.source, self.sha256, list(self.warnings))


def load_scene(path: str | Path) -> Scene:
    """Read a scene file into world-space arrays. Raises ``SceneError`` naming file and problem."""
    raise NotImplementedError  # filled in by the loader work (see tests/test_scene.py)
