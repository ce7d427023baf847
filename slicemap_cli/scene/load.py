"""``load_scene``: read a scene file, hand it to its parser, join what it returns into a Scene.

The parsers (``gltf``, ``obj``, ``ply``) each return a list of ``Instance``s: meshes in their
local coordinates with a transform, a name and a material. Joining them is the same for every
format: transform, check indices and finiteness, count zero-area triangles, make the names
unique, and flag watertight objects.
"""
from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .checks import count_zero_area, is_watertight
from .extensions import EXTENSIONS
from .messages import fail
from .model import Instance, Scene, SceneObject


def load_scene(
    path: str | Path,
    *,
    allow_external_uris: bool = False,
    compute_watertight: bool = True,
    attributes: bool = False,
) -> Scene:
    """Read a scene file into world-space arrays.

    Parameters
    ----------
    path : str or Path
        A ``.glb``, ``.gltf``, ``.obj`` (its ``.mtl`` is read for materials), ``.ply``, ``.stl``
        (binary or ASCII) or ``.off`` file.
    allow_external_uris : bool
        By default every glTF buffer/image ``uri`` must be a ``data:`` URI or a relative file
        name inside the scene's folder (else SceneError, before any side file is read), and an
        OBJ ``mtllib`` outside it is ignored with a warning. True also allows absolute paths and
        ``../``. URIs with a scheme (``http:``, ``file:`` ...) are refused either way: nothing
        is ever fetched from a network.
    compute_watertight : bool
        Fill ``SceneObject.watertight`` (every edge shared by exactly two triangles once
        coincident vertices are merged, as trimesh's ``is_watertight``). About 0.1 s per
        million triangles; False leaves every object ``watertight=False``.
    attributes : bool
        Also read what the surface looks like into ``Scene.surface`` (``SurfaceAttributes``:
        materials, UVs, vertex colours; ``scene.materials``). Textures are referenced, not
        decoded. False (the default) reads geometry only, as before.

    Returns
    -------
    Scene
        One ``SceneObject`` per mesh instance, in a stable order: glTF by node index (then
        primitive), OBJ in file order, PLY, binary STL and OFF one object named after the file, ASCII STL
        one per ``solid``.

    Raises
    ------
    SceneError
        One line naming the file: missing, unreadable, unknown extension, malformed, a glTF URI
        that is not allowed, no triangles, non-finite vertices, out-of-range indices.

    Notes
    -----
    Names: glTF node name, else its mesh's name, else ``node<i>``; OBJ ``o``/``g`` names as
    trimesh joins them (``object_group``), else the file stem; PLY the file stem. A name that
    repeats (an instanced mesh, a glTF mesh with several primitives, an OBJ object with several
    materials) gets ``#2``, ``#3`` ... in load order.

    Materials: glTF ``baseColorFactor`` (spec default white) and ``alphaMode``; opacity is the
    factor's alpha for BLEND, 1 for OPAQUE, and for MASK 1 where alpha >= ``alphaCutoff``
    (default 0.5) else 0, which is what a renderer's alpha test does to an untextured surface.
    OBJ: ``Kd`` and opacity ``d`` (or ``1 - Tr``); alpha_mode is BLEND below opacity 1. Textures
    are never decoded. A node transform that mirrors (negative determinant) has its triangles'
    winding reversed so that front faces stay front faces, as glTF requires.
    """
    path = Path(path)
    data = _read_source(path)
    digest = _sha256_beside(data)
    ext = path.suffix.lower()
    warnings: list[str] = []
    # each parser is imported for its own format only (start-up time of a one-file run)
    if ext in (".glb", ".gltf"):
        from .gltf import gltf_instances

        instances = gltf_instances(path, data, ext, allow_external_uris, warnings, attributes=attributes)
    elif ext == ".obj":
        from .obj import obj_instances

        instances = obj_instances(path, data, allow_external_uris, warnings, attributes=attributes)
    elif ext == ".stl":
        from .stl import stl_instances

        instances = stl_instances(path, data)
    elif ext == ".off":
        from .off import off_instances

        instances = off_instances(path, data)
    else:
        from .ply import ply_instances

        instances = ply_instances(path, data, warnings)
    scene = _assemble(path, instances, warnings, compute_watertight)
    if attributes:
        from .surface import surface_of

        scene.surface = surface_of(instances, scene, ext)
    scene.source = str(path)
    scene.sha256 = digest()
    return scene


def _sha256_beside(data: bytes) -> Callable[[], str]:
    """The file's SHA-256, hashed on another thread while the parser runs (hashlib lets go of
    the GIL for large buffers: 15-20 ms of a 9 MB scan off the critical path); call the result
    for the hex digest."""
    if len(data) < 1 << 20:
        value = hashlib.sha256(data).hexdigest()
        return lambda: value
    import threading

    box: list[str] = []
    worker = threading.Thread(target=lambda: box.append(hashlib.sha256(data).hexdigest()), daemon=True)
    worker.start()

    def result() -> str:
        worker.join()
        return box[0]

    return result



def _read_source(path: Path) -> bytes:
    """The file's bytes, after the checks that need no parsing."""
    try:
        if not path.exists():
            raise fail(path, "file not found")
        if path.is_dir():
            raise fail(path, "is a folder, not a scene file")
    except OSError as exc:  # e.g. a parent folder without search permission
        raise fail(path, f"cannot access ({exc.strerror or exc})") from None
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        known = ", ".join(sorted(EXTENSIONS))
        raise fail(path, f"unknown scene format '{ext or path.name}' (known: {known})")
    try:
        return path.read_bytes()
    except PermissionError:
        raise fail(path, "permission denied") from None
    except OSError as exc:
        raise fail(path, f"cannot read ({exc.strerror or exc})") from None



def _unique_names(names: list[str]) -> list[str]:
    """Suffix repeats with #2, #3 ... (skipping any that the file already uses)."""
    taken = set(names)
    seen: set[str] = set()
    counts: dict[str, int] = {}
    out = []
    for name in names:
        if name not in seen:
            seen.add(name)
            out.append(name)
            continue
        k = counts.get(name, 1)
        while True:
            k += 1
            candidate = f"{name}#{k}"
            if candidate not in taken and candidate not in seen:
                break
        counts[name] = k
        seen.add(candidate)
        out.append(candidate)
    return out


def _assemble(path: Path, instances: list[Instance], warnings: list[str], compute_watertight: bool) -> Scene:
    """Transform, check and join the instances into one Scene."""
    kept: list[tuple[Instance, np.ndarray, np.ndarray]] = []  # (instance, world vertices, local faces)
    for inst in instances:
        v = np.asarray(inst.vertices, dtype=np.float64)
        f = np.asarray(inst.faces, dtype=np.int64)
        if f.size == 0:
            warnings.append(f"object '{inst.name}' has no triangles; skipped")
            continue
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise fail(path, f"object '{inst.name}': vertices {v.shape} / faces {f.shape} are not (N, 3)")
        if f.min() < 0 or f.max() >= len(v):
            bad = int(np.count_nonzero((f < 0) | (f >= len(v))))
            valid = f"valid 0..{len(v) - 1}" if len(v) else "the object has no vertices"
            raise fail(
                path, f"object '{inst.name}': {bad} vertex indices out of range "
                f"({valid}, found {int(f.min())}..{int(f.max())})"
            )
        t = inst.transform
        if not np.array_equal(t, np.eye(4)):
            v = v @ t[:3, :3].T + t[:3, 3]
            if np.linalg.det(t[:3, :3]) < 0:  # a mirror: keep front faces front
                f = f[:, [0, 2, 1]]
        kept.append((inst, v, f))
        inst.faces = f  # as joined (a mirror reverses the winding): what Scene.surface follows
    if not kept:
        skipped = [w for w in warnings if w.startswith(("skipped", "object"))]
        detail = "; ".join(skipped) if skipped else "the file holds no faces"
        raise fail(path, f"no triangles ({detail})")

    if len(kept) == 1:  # one mesh (a PLY, STL, OFF, most OBJ): its arrays as they are, no copies
        vertices, faces = kept[0][1], kept[0][2]
    else:
        offsets = np.cumsum([0] + [len(v) for _, v, _ in kept])
        vertices = np.concatenate([v for _, v, _ in kept])
        faces = np.concatenate([f + offsets[i] for i, (_, _, f) in enumerate(kept)])
    if not np.isfinite(vertices).all():
        bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
        raise fail(path, f"{bad} vertices are not finite (NaN or inf)")

    degenerate = count_zero_area(vertices, faces)
    if degenerate:
        warnings.append(f"{degenerate} zero-area triangles kept (surface and solid modes skip them; conservative mode sets the voxels they touch)")

    names = _unique_names([inst.name for inst, _, _ in kept])
    counts = [len(f) for _, _, f in kept]
    face_object = np.repeat(np.arange(len(kept), dtype=np.int32), counts)
    objects, first = [], 0
    for i, ((inst, v, f), name) in enumerate(zip(kept, names)):
        color, opacity, mode = inst.material
        tight = is_watertight(v, f) if compute_watertight else False
        objects.append(SceneObject(i, name, first, len(f), tuple(color), float(opacity), mode, tight))
        first += len(f)
    return Scene(vertices, faces, face_object, objects, warnings=warnings)
