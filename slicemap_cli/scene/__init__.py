"""Scenes: world-space triangles with named objects and materials. No GL.

``load_scene(path)`` reads glTF 2.0 (.gltf, .glb), OBJ (+.mtl) and PLY, applies every node
transform and returns a ``Scene``: plain numpy arrays plus one ``SceneObject`` per named mesh
instance. Common glTF and binary PLY files are read straight into numpy; the rest through trimesh.

Modules: ``model`` (Scene, SceneObject), ``load`` (load_scene and the joining of parsed meshes),
``gltf``, ``obj``, ``ply`` (one parser each), ``gltf_direct`` (glTF without trimesh, bitwise what
trimesh gives), ``checks`` (watertightness, zero-area count), ``sandbox`` (which side files a
scene may make us read; the trimesh call), ``extensions`` (EXTENSIONS, the formats read),
``messages`` (error wording). Importing the package does not import trimesh: the parsers import
it when a scene needs it.
"""
from __future__ import annotations

import importlib
from typing import Any

from .extensions import EXTENSIONS

__all__ = ["EXTENSIONS", "Scene", "SceneObject", "load_scene"]

# load_scene, Scene and SceneObject import numpy and the parsers: on first use (PEP 562), so that
# a command that only needs EXTENSIONS (info, view and volume deciding what a path is) skips them.
_LAZY = {"load_scene": "load", "Scene": "model", "SceneObject": "model"}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value
