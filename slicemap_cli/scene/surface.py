"""Join the parsers' per-instance materials, UVs and vertex colours into ``SurfaceAttributes``.

Runs after ``load._assemble`` (which skipped the instances without faces and reversed mirrored
ones in ``Instance.faces``), in the same instance order, so row f of every array is face f of
the Scene. glTF instances carry a material *index* into ``gltf_attrs.gltf_materials`` (one list
per file); OBJ instances carry their ``Material``, numbered here in order of first use.
"""
from __future__ import annotations

import numpy as np

from .materials import Material, SurfaceAttributes
from .model import DEFAULT_MATERIAL, Instance, Scene


def surface_of(instances: list[Instance], scene: Scene, ext: str) -> SurfaceAttributes:
    kept = [inst for inst in instances if np.asarray(inst.faces).size]
    materials: list[Material] = []
    index_of: dict[int, int] = {}
    gltf = ext in (".glb", ".gltf")
    if gltf:
        materials = _gltf_list(instances)
    face_material, uvs, corners, colors = [], [], [], []
    first = 0  # of this instance's vertices in the joined vertex_uv
    default = None
    for inst in kept:
        faces = np.asarray(inst.faces, dtype=np.int64)
        m = inst.surface_material
        if gltf:
            index = m[0] if m is not None else len(materials) - 1
        else:
            if m is None:
                if default is None:
                    default = len(materials)
                    color = DEFAULT_MATERIAL[0]
                    materials.append(Material("default", tuple(color), None))
                index = default
            else:
                if id(m) not in index_of:
                    same = [i for i, known in enumerate(materials) if known.name == m.name]
                    index_of[id(m)] = same[0] if same else len(materials)
                    if not same:
                        materials.append(m)
                index = index_of[id(m)]
        face_material.append(np.full(len(faces), index, dtype=np.int32))
        uvs.append(np.asarray(inst.uv, dtype=np.float64) if inst.uv is not None else np.zeros((len(inst.vertices), 2)))
        corners.append(faces + first if first else faces)
        first += len(uvs[-1])
        colors.append(None if inst.color is None else np.asarray(inst.color, dtype=np.float64)[faces])
    if any(c is not None for c in colors):
        # 1 where an instance has none (``SurfaceAttributes.corner_color``)
        vertex_color = np.concatenate([np.ones((len(f), 3, 4)) if c is None else c for f, c in zip(corners, colors)])
    else:
        vertex_color = None
    corner_index = np.concatenate(corners).astype(np.int32 if first < 2**31 else np.int64, copy=False)
    warnings: list[str] = []
    return SurfaceAttributes(materials, np.concatenate(face_material), np.concatenate(uvs), corner_index,
                             vertex_color, warnings)


def _gltf_list(instances: list[Instance]) -> list[Material]:
    """The glTF material list the instances index (built once by ``add_gltf_attributes``)."""
    for inst in instances:
        if isinstance(inst.surface_material, tuple):
            return inst.surface_material[1]
    return [Material("default", (1.0, 1.0, 1.0, 1.0), None)]
