"""A reference glTF 2.0 pose evaluator for the tests: plain numpy, straight from the spec's formulas,
sharing no code with slicemap (its own .glb/.gltf parsing, accessor decoding, sampler
interpolation, node matrices, skinning and morphing).

``posed(path, t, animation=0)`` -> (vertices (V, 3) float64 in world space, faces (F, 3)), the
primitives in node index order, then primitive order (what slicemap's rig also uses).
"""
from __future__ import annotations

import base64
import json
import math
import struct
from pathlib import Path

import numpy as np

_CT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class Document:
    def __init__(self, path: str | Path):
        path = Path(path)
        raw = path.read_bytes()
        self.bin = None
        if raw[:4] == b"glTF":
            n = struct.unpack("<I", raw[12:16])[0]
            self.json = json.loads(raw[20:20 + n])
            rest = raw[20 + n:]
            if len(rest) >= 8:
                m = struct.unpack("<I", rest[:4])[0]
                self.bin = rest[8:8 + m]
        else:
            self.json = json.loads(raw)
        self.buffers = []
        for b in self.json.get("buffers", []):
            uri = b.get("uri")
            if uri is None:
                self.buffers.append(self.bin)
            elif uri.startswith("data:"):
                self.buffers.append(base64.b64decode(uri.split(",", 1)[1]))
            else:
                self.buffers.append((path.parent / uri).read_bytes())

    def read(self, i: int) -> np.ndarray:
        a = self.json["accessors"][i]
        nc, dt = _NC[a["type"]], np.dtype(_CT[a["componentType"]])
        out = np.zeros((a["count"], nc), dtype=np.float64)
        if "bufferView" in a:
            v = self.json["bufferViews"][a["bufferView"]]
            buf = self.buffers[v["buffer"]]
            base = v.get("byteOffset", 0) + a.get("byteOffset", 0)
            stride = v.get("byteStride", nc * dt.itemsize)
            for k in range(a["count"]):
                out[k] = np.frombuffer(buf, dtype=dt, count=nc, offset=base + k * stride)
        if "sparse" in a:
            s = a["sparse"]
            iv = self.json["bufferViews"][s["indices"]["bufferView"]]
            vv = self.json["bufferViews"][s["values"]["bufferView"]]
            idx = np.frombuffer(self.buffers[iv["buffer"]], dtype=_CT[s["indices"]["componentType"]], count=s["count"],
                                offset=iv.get("byteOffset", 0) + s["indices"].get("byteOffset", 0))
            val = np.frombuffer(self.buffers[vv["buffer"]], dtype=dt, count=s["count"] * nc,
                                offset=vv.get("byteOffset", 0) + s["values"].get("byteOffset", 0))
            out[idx.astype(int)] = val.reshape(-1, nc)
        if a.get("normalized"):
            bits = dt.itemsize * 8
            out = np.maximum(out / (2 ** (bits - 1) - 1), -1) if dt.kind == "i" else out / (2 ** bits - 1)
        return out


def hamilton(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def rotate(q, v):
    q = np.asarray(q, float) / np.linalg.norm(q)
    conj = q * np.array([-1, -1, -1, 1])
    return hamilton(hamilton(q, np.append(v, 0.0)), conj)[:3]


def trs(t, r, s):
    m = np.eye(4)
    for c in range(3):
        e = np.zeros(3)
        e[c] = s[c]
        m[:3, c] = rotate(r, e)
    m[:3, 3] = t
    return m


def interpolate(times, out, mode, t, quat):
    n = len(times)
    if mode == "CUBICSPLINE":
        a, v, b = out.reshape(n, 3, -1)[:, 0], out.reshape(n, 3, -1)[:, 1], out.reshape(n, 3, -1)[:, 2]
    else:
        v = out.reshape(n, -1)
    norm = (lambda q: q / np.linalg.norm(q)) if quat else (lambda x: x)
    if t <= times[0]:
        return norm(v[0])
    if t >= times[-1]:
        return norm(v[-1])
    k = max(i for i in range(n) if times[i] <= t)
    if mode == "STEP":
        return norm(v[k])
    d = times[k + 1] - times[k]
    s = (t - times[k]) / d
    if mode == "CUBICSPLINE":
        p = ((2 * s**3 - 3 * s**2 + 1) * v[k] + (s**3 - 2 * s**2 + s) * d * b[k]
             + (-2 * s**3 + 3 * s**2) * v[k + 1] + (s**3 - s**2) * d * a[k + 1])
        return norm(p)
    if not quat:
        return v[k] * (1 - s) + v[k + 1] * s
    q0, q1 = norm(v[k]), norm(v[k + 1])
    c = float(q0 @ q1)
    if c < 0:
        q1, c = -q1, -c
    c = min(c, 1.0)
    th = math.acos(c)
    if th < 1e-6:
        return norm(q0 * (1 - s) + q1 * s)
    return norm((math.sin((1 - s) * th) * q0 + math.sin(s * th) * q1) / math.sin(th))


def canonical(faces):
    """Each triangle rotated to start at its smallest index (the same triangle, the same winding)."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    k = np.argmin(faces, axis=1)
    return np.stack([faces[np.arange(len(faces)), (k + i) % 3] for i in range(3)], axis=1)


def triangles(idx, mode):
    """(n, 3) triangles of a primitive's index list, spec 3.7.2.1: TRIANGLES, TRIANGLE_STRIP
    (p_i = v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}), TRIANGLE_FAN (p_i = v_{i+1}, v_{i+2}, v_0)."""
    n = len(idx)
    if mode == 4:
        return idx[: n // 3 * 3].reshape(-1, 3)
    if mode == 5:
        return np.array([[idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]] for i in range(n - 2)], int).reshape(-1, 3)
    if mode == 6:
        return np.array([[idx[i + 1], idx[i + 2], idx[0]] for i in range(n - 2)], int).reshape(-1, 3)
    raise ValueError(f"mode {mode} has no triangles")


def posed(path, t: float, animation: int | None = 0):
    doc = Document(path)
    g = doc.json
    nodes = g.get("nodes", [])
    local = {}
    for i, n in enumerate(nodes):
        local[i] = {"t": n.get("translation", [0, 0, 0]), "r": n.get("rotation", [0, 0, 0, 1]),
                    "s": n.get("scale", [1, 1, 1]), "w": n.get("weights")}
    if animation is not None and g.get("animations"):
        anim = g["animations"][animation]
        for ch in anim["channels"]:
            smp = anim["samplers"][ch["sampler"]]
            times = doc.read(smp["input"]).ravel()
            value = interpolate(times, doc.read(smp["output"]), smp.get("interpolation", "LINEAR"), t,
                                ch["target"]["path"] == "rotation")
            local[ch["target"]["node"]][{"translation": "t", "rotation": "r", "scale": "s",
                                         "weights": "w"}[ch["target"]["path"]]] = value

    def matrix(i):
        n = nodes[i]
        if "matrix" in n:
            return np.array(n["matrix"], float).reshape(4, 4).T
        return trs(*(np.asarray(local[i][k], float) for k in "trs"))

    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}

    def world(i):
        return matrix(i) if i not in parent else world(parent[i]) @ matrix(i)

    verts, faces, base = [], [], 0
    for i, n in enumerate(nodes):
        if "mesh" not in n:
            continue
        mesh = g["meshes"][n["mesh"]]
        for prim in mesh["primitives"]:
            if prim.get("mode", 4) not in (4, 5, 6):
                continue  # points and lines: no triangles
            pos = doc.read(prim["attributes"]["POSITION"])
            targets = prim.get("targets", [])
            w = local[i]["w"] if local[i]["w"] is not None else mesh.get("weights", [0] * len(targets))
            for k, tgt in enumerate(targets):
                if "POSITION" in tgt:
                    pos = pos + float(w[k]) * doc.read(tgt["POSITION"])
            homog = np.hstack([pos, np.ones((len(pos), 1))])
            if "skin" in n:
                skin = g["skins"][n["skin"]]
                ibm = (doc.read(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                       if "inverseBindMatrices" in skin else np.tile(np.eye(4), (len(skin["joints"]), 1, 1)))
                jm = [world(j) @ ibm[k] for k, j in enumerate(skin["joints"])]
                out = np.zeros((len(pos), 3))
                for sset in ("0", "1"):
                    if "JOINTS_" + sset not in prim["attributes"]:
                        continue
                    J = doc.read(prim["attributes"]["JOINTS_" + sset]).astype(int)
                    W = doc.read(prim["attributes"]["WEIGHTS_" + sset])
                    total = sum(doc.read(prim["attributes"]["WEIGHTS_" + s]).sum(1)
                                for s in "01" if "WEIGHTS_" + s in prim["attributes"])
                    for vtx in range(len(pos)):
                        for c in range(4):
                            if W[vtx, c] > 0:
                                out[vtx] += W[vtx, c] / total[vtx] * (jm[J[vtx, c]] @ homog[vtx])[:3]
                p = out
            else:
                p = (world(i) @ homog.T).T[:, :3]
            idx = doc.read(prim["indices"]).ravel().astype(int) if "indices" in prim else np.arange(len(pos))
            tri = triangles(idx, prim.get("mode", 4))
            if np.linalg.det(world(i)[:3, :3]) < 0:  # spec 3.7.4: a mirror's front faces wind clockwise
                tri = tri[:, ::-1]
            verts.append(p)
            faces.append(tri + base)
            base += len(p)
    return np.vstack(verts), np.vstack(faces)
