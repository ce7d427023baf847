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
from .extensions import EXTENSIONS
from .load import load_scene
from .model import Scene, SceneObject

__all__ = ["EXTENSIONS", "Scene", "SceneObject", "load_scene"]
