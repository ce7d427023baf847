"""Casters and receivers picked from a scene by name (globs, repeated or comma-separated)."""
from __future__ import annotations

import fnmatch
from typing import Iterable, Sequence

import numpy as np

from ...errors import OptionError
from ...scene import Scene, SceneObject


def split_patterns(patterns: Iterable[str] | None) -> list[str] | None:
    """Globs from repeated options, each possibly comma-separated; None when none were given."""
    if not patterns:
        return None
    out = [p.strip() for item in patterns for p in str(item).split(",") if p.strip()]
    return out or None


def object_faces(scene: Scene, obj: SceneObject) -> np.ndarray:
    """(F, 3) int64 faces of one object."""
    return scene.faces[obj.first_face : obj.first_face + obj.face_count]


def select_objects(scene: Scene, patterns: Sequence[str] | None, what: str) -> list[SceneObject]:
    """Objects whose name matches any glob (all when ``patterns`` is None); OptionError (a usage error) if none."""
    if not patterns:
        return list(scene.objects)
    chosen = [o for o in scene.objects if any(fnmatch.fnmatchcase(o.name, p) for p in patterns)]
    if not chosen:
        names = ", ".join(scene.object_names()[:20])
        raise OptionError(f"no object matches --{what} {','.join(patterns)} (objects: {names})")
    return chosen
