"""The scene file extensions ``load_scene`` reads: the one table the CLI imports too.

It imports nothing, so a command that only asks "is this path a scene?" does not pay for trimesh.
(``sample_scenes/Makefile`` keeps its own list: make cannot import Python.)
"""

#: Extension -> human name; the formats ``load_scene`` reads.
EXTENSIONS = {".glb": "glTF binary", ".gltf": "glTF", ".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".off": "OFF"}
