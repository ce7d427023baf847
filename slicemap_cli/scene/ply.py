"""PLY scenes: one mesh, named after the file, with the default material."""
from __future__ import annotations

from pathlib import Path

from .messages import fail, short_error
from .model import DEFAULT_MATERIAL, Instance
from .sandbox import mesh_nodes, trimesh_scene


def ply_instances(path: Path, data: bytes, warnings: list[str]) -> list[Instance]:
    """The PLY's mesh, named after the file."""
    tscene = trimesh_scene(path, data, {})
    try:
        return [
            Instance(path.stem, transform, geom.vertices, geom.faces, DEFAULT_MATERIAL)
            for frame, transform, geom_name, geom in mesh_nodes(tscene, warnings)
        ]
    except Exception as exc:
        raise fail(path, f"malformed PLY ({short_error(exc)})") from None
