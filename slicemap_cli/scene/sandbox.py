"""What a scene file may make us read, and the call that has trimesh read it.

A scene from a stranger names side files (glTF buffers and images, an OBJ's ``mtllib``).
``uri_paths`` decides which of them may be read: ``data:`` URIs and relative names inside the
scene's folder, never a scheme or a network path. ``trimesh_scene`` then hands trimesh the
scene's bytes with a resolver that serves exactly the side files that passed, turns whatever
trimesh raises into a SceneError, and ``mesh_nodes`` walks the result.

trimesh is imported only when a scene is parsed, never when this module is imported.
"""
from __future__ import annotations

import functools
import io
import os
import re
import urllib.parse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import SceneError
from .extensions import EXTENSIONS
from .messages import fail, short_error

if TYPE_CHECKING:
    import trimesh

#: ``scheme:`` at the start of a URI reference (RFC 3986); also catches Windows drive letters.
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")


def is_inside(target: str, folder: str) -> bool:
    try:
        return os.path.commonpath([target, folder]) == folder
    except ValueError:  # different drives on Windows
        return False


def uri_paths(uri: object, folder: str, allow_external: bool) -> list[str]:
    """Local candidate paths of a non-data URI, or ValueError saying why it is refused.

    Both the URI as written and its percent-decoded form are checked (and tried, in that order),
    so ``%2e%2e/`` cannot sneak past. Nothing is opened here.
    """
    if not isinstance(uri, str):
        raise ValueError("is not a string")
    forms = [uri]
    decoded = urllib.parse.unquote(uri)
    if decoded != uri:
        forms.append(decoded)
    paths = []
    for text in forms:
        if "\x00" in text:
            raise ValueError("contains a NUL byte")
        scheme = _SCHEME.match(text)
        if scheme:
            raise ValueError(
                f"has a scheme ('{scheme.group(0)}'); only relative file names and data: URIs are read"
            )
        if text.startswith(("//", "\\\\")):
            raise ValueError("is a network path")
        if text.startswith(("/", "\\")) or os.path.isabs(text):
            if not allow_external:
                raise ValueError("is an absolute path (--allow-external-uris allows it)")
        # glTF URIs use '/', but Windows exporters write '\': treat both as separators
        target = os.path.normpath(os.path.join(folder, text.replace("\\", "/")))
        if not allow_external and not is_inside(target, folder):
            raise ValueError(
                "resolves outside the scene's folder (--allow-external-uris allows it)"
            )
        paths.append(target)
    return paths


@functools.lru_cache(maxsize=None)
def _side_files_class() -> type:
    """The resolver class, built on first use so that importing this module needs no trimesh."""
    import trimesh

    class SideFiles(trimesh.resolvers.Resolver):
        """Serves trimesh exactly the side files that were checked, and nothing else.

        trimesh's own FilePathResolver falls back to the base name of a missing file and would
        open any path it is handed; this one only knows the names in ``allowed``. Everything else
        (textures above all: they are never needed) raises OSError, which trimesh tolerates.
        """

        def __init__(self, file_name: str, allowed: dict[str, list[str]]):
            self.file_name = file_name
            self.allowed = allowed

        def get(self, key):
            for candidate in self.allowed.get(key, ()):
                if os.path.isfile(candidate):
                    with open(candidate, "rb") as f:
                        return f.read()
            raise FileNotFoundError(f"'{key}' is not a checked side file")

        def write(self, name, data):
            raise OSError("read-only")

        def namespaced(self, namespace):
            return SideFiles(self.file_name, {})

        def keys(self):
            return iter(self.allowed)

    return SideFiles


def trimesh_scene(path: Path, data: bytes, allowed: dict[str, list[str]], **kwargs) -> "trimesh.Scene":
    """trimesh's Scene for the bytes; any exception it raises becomes a SceneError.

    ``allowed`` maps each side-file name the scene uses to its checked paths (``uri_paths``);
    trimesh can read those and nothing else.
    """
    import trimesh

    resolver = _side_files_class()(path.name, allowed)
    fmt = EXTENSIONS[path.suffix.lower()]
    file_type = path.suffix.lower()[1:]
    try:
        if hasattr(trimesh, "load_scene"):
            return trimesh.load_scene(
                file_obj=io.BytesIO(data), file_type=file_type, resolver=resolver, process=False, **kwargs
            )
        # trimesh < 4.6 has only the catch-all loader
        return trimesh.load(
            io.BytesIO(data), file_type=file_type, resolver=resolver, force="scene", process=False, **kwargs
        )
    except SceneError:
        raise
    except IndexError as exc:
        if "out of bounds" in str(exc):  # numpy's words: a face named a vertex that isn't there
            raise fail(path, f"malformed {fmt}: a face index is out of range ({short_error(exc)})") from None
        raise fail(path, f"malformed {fmt} ({short_error(exc)})") from None
    except Exception as exc:  # trimesh, json, struct, numpy ...: all mean "malformed"
        raise fail(path, f"malformed {fmt} ({short_error(exc)})") from None


def mesh_nodes(tscene: "trimesh.Scene", warnings: list[str]) -> list[tuple[str, np.ndarray, str, object]]:
    """(frame, world transform, geometry name, Trimesh) per mesh node, in graph order.

    Points and lines are dropped with one warning per kind.
    """
    import trimesh

    out, skipped = [], {}
    graph = tscene.graph
    for frame in graph.nodes_geometry:
        transform, geom_name = graph[frame]
        geom = tscene.geometry[geom_name]
        if isinstance(geom, trimesh.Trimesh):
            out.append((frame, np.asarray(transform, dtype=np.float64), geom_name, geom))
            continue
        if isinstance(geom, trimesh.PointCloud):
            kind = "point cloud"
        elif hasattr(geom, "entities"):  # Path2D / Path3D (trimesh.path may not import)
            kind = "line set"
        else:
            kind = type(geom).__name__
        skipped.setdefault(kind, []).append(str(geom_name))
    for kind, names in skipped.items():
        shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
        plural = "s" if len(names) > 1 else ""
        warnings.append(f"skipped {len(names)} {kind}{plural} (only triangles are kept): {shown}")
    return out
