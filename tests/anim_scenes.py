"""Generated animated glTF scenes for the tests: STEP and CUBICSPLINE samplers (the shared scenes
are all LINEAR), a skin and morph targets, written as one .gltf with a data: URI buffer.

``animated_gltf(path, **changes)`` writes the scene; ``changes`` edit the JSON afterwards (bad
input cases): a callable taking the dict and changing it in place.
"""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np


class _Builder:
    def __init__(self):
        self.blob = bytearray()
        self.views, self.accessors = [], []

    def add(self, array, ctype=5126, kind=None):
        array = np.asarray(array)
        dtype = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "<u1"}[ctype]
        data = np.ascontiguousarray(array, dtype=dtype).tobytes()
        while len(self.blob) % 4:
            self.blob.append(0)
        self.views.append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)})
        self.blob += data
        width = 1 if array.ndim == 1 else array.shape[1]
        kind = kind or {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}[width]
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype, "count": len(array), "type": kind}
        if ctype == 5126 and array.ndim == 2 and kind == "VEC3":
            acc["min"], acc["max"] = array.min(0).tolist(), array.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    v = lo + corners * (hi - lo)
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, f


def column(n_rings=6, height=2.0, radius=0.3, sides=8):
    """A closed tube along y (rings of ``sides`` vertices, capped), for skinning."""
    rings = []
    for r in range(n_rings):
        y = height * r / (n_rings - 1)
        a = np.arange(sides) * 2 * np.pi / sides
        rings.append(np.stack([radius * np.cos(a), np.full(sides, y), radius * np.sin(a)], 1))
    v = np.vstack(rings + [[[0, 0, 0]], [[0, height, 0]]])
    faces = []
    for r in range(n_rings - 1):
        for s in range(sides):
            a, b = r * sides + s, r * sides + (s + 1) % sides
            c, d = a + sides, b + sides
            faces += [[a, c, b], [b, c, d]]
    bottom, top = len(v) - 2, len(v) - 1
    for s in range(sides):
        faces.append([bottom, s, (s + 1) % sides])
        top_ring = (n_rings - 1) * sides
        faces.append([top, top_ring + (s + 1) % sides, top_ring + s])
    return v, np.array(faces)


def animated_gltf(path: Path, edit=None) -> Path:
    """Three meshes: a box whose node moves by STEP translation and CUBICSPLINE rotation; a tube
    skinned to two joints (the upper one bends by CUBICSPLINE rotation, the root scales LINEAR);
    a box with two morph targets animated by CUBICSPLINE weights."""
    b = _Builder()
    meshes, nodes = [], []
    # 0: rigid box
    v, f = box([-0.3, -0.3, -0.3], [0.3, 0.3, 0.3])
    meshes.append({"primitives": [{"attributes": {"POSITION": b.add(v)}, "indices": b.add(f.ravel(), 5125)}]})
    nodes.append({"name": "rigid", "mesh": 0, "translation": [-1.5, 0, 0]})
    # 1: skinned tube; joints are nodes 2 (root) and 3 (upper)
    v, f = column()
    w1 = np.clip(v[:, 1] - 0.5, 0, 1)
    weights = np.stack([1 - w1, w1, 0 * w1, 0 * w1], 1)
    joints = np.tile([0, 1, 0, 0], (len(v), 1))
    meshes.append({"primitives": [{"attributes": {"POSITION": b.add(v), "JOINTS_0": b.add(joints, 5123),
                                                  "WEIGHTS_0": b.add(weights)},
                                   "indices": b.add(f.ravel(), 5125)}]})
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1][1, 3] = -1.0  # joint 3 sits at y = 1
    skin_ibm = b.add(ibm.transpose(0, 2, 1).reshape(2, 16), kind="MAT4")
    nodes.append({"name": "tube", "mesh": 1, "skin": 0, "translation": [9, 9, 9]})  # ignored (skinned)
    nodes.append({"name": "root", "children": [3], "translation": [0.2, 0, 0]})
    nodes.append({"name": "upper", "translation": [0, 1, 0]})
    # 2: morph box
    v, f = box([-0.25, -0.25, -0.25], [0.25, 0.25, 0.25])
    up, side = np.zeros_like(v), np.zeros_like(v)
    up[v[:, 1] > 0, 1] = 0.6
    side[v[:, 0] > 0, 0] = 0.4
    meshes.append({"weights": [0.25, 0.0], "primitives": [{"attributes": {"POSITION": b.add(v)},
                   "indices": b.add(f.ravel(), 5125), "targets": [{"POSITION": b.add(up)}, {"POSITION": b.add(side)}]}]})
    nodes.append({"name": "morph", "mesh": 2, "translation": [1.5, 0, 0], "weights": [0.5, 0.1]})
    # animations
    times = np.array([0.0, 0.5, 1.25, 2.0])
    step_t = b.add(times)
    step_v = b.add(np.array([[-1.5, 0, 0], [-1.5, 0.4, 0], [-1.2, 0.4, 0.3], [-1.5, 0, 0]]))
    half = np.sqrt(0.5)
    keys = np.array([[0, 0, 0, 1], [0, 0, half, half], [0, 0, 1, 0], [half, 0, 0, half]])
    tangents = np.array([[0, 0, 0.3, 0], [0.1, 0, 0.2, -0.1], [0, 0.2, 0, 0], [0, 0, 0, 0]])
    cubic_rot = np.stack([-tangents, keys, tangents], 1).reshape(-1, 4)
    bend_keys = np.array([[0, 0, 0, 1], [0, 0, 0.38268343, 0.92387953], [0.3, 0, 0.2, 0.93273791], [0, 0, 0, 1]])
    bend = np.stack([tangents * 0.5, bend_keys, -tangents * 0.5], 1).reshape(-1, 4)
    scale_v = np.array([[1, 1, 1], [1.2, 0.9, 1.2], [1, 1.1, 1], [1, 1, 1]])
    mw_keys = np.array([[0, 0], [1, 0.2], [0.3, 1], [0, 0]])
    mw_tan = np.array([[0.5, 0], [0, 1], [-1, 0], [0, 0]])
    morph_w = np.stack([mw_tan, mw_keys, mw_tan * 0.5], 1).reshape(-1)
    samplers = [
        {"input": step_t, "output": step_v, "interpolation": "STEP"},
        {"input": step_t, "output": b.add(cubic_rot), "interpolation": "CUBICSPLINE"},
        {"input": step_t, "output": b.add(bend), "interpolation": "CUBICSPLINE"},
        {"input": step_t, "output": b.add(scale_v), "interpolation": "LINEAR"},
        {"input": step_t, "output": b.add(morph_w), "interpolation": "CUBICSPLINE"},
        {"input": step_t, "output": b.add(keys), "interpolation": "STEP"},
    ]
    channels = [
        {"sampler": 0, "target": {"node": 0, "path": "translation"}},
        {"sampler": 1, "target": {"node": 0, "path": "rotation"}},
        {"sampler": 2, "target": {"node": 3, "path": "rotation"}},
        {"sampler": 3, "target": {"node": 2, "path": "scale"}},
        {"sampler": 4, "target": {"node": 4, "path": "weights"}},
    ]
    second = {"name": "spin", "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}],
              "samplers": [{"input": step_t, "output": samplers[5]["output"], "interpolation": "STEP"}]}
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1, 2, 4]}],
        "nodes": nodes, "meshes": meshes, "skins": [{"joints": [2, 3], "inverseBindMatrices": skin_ibm}],
        "animations": [{"name": "wobble", "channels": channels, "samplers": samplers[:5]}, second],
        "accessors": b.accessors, "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(bytes(b.blob)).decode()}],
    }
    if edit is not None:
        edit(doc)
    path = Path(path)
    path.write_text(json.dumps(doc))
    return path


def add_accessor(doc: dict, array, ctype=5126, kind="SCALAR") -> int:
    """Append an accessor over a new data: URI buffer holding ``array``; returns its index."""
    dtype = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "<u1"}[ctype]
    data = np.ascontiguousarray(array, dtype=dtype).tobytes()
    doc["buffers"].append({"byteLength": len(data),
                           "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()})
    doc["bufferViews"].append({"buffer": len(doc["buffers"]) - 1, "byteLength": len(data)})
    count = len(np.asarray(array).reshape(len(array), -1))
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": ctype,
                             "count": count, "type": kind})
    return len(doc["accessors"]) - 1
