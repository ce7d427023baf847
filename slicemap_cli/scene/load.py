"""``load_scene``: read a scene file, hand it to its parser, join what it returns into a Scene.

The parsers (``gltf``, ``obj``, ``ply``) each return a list of ``Instance``s: meshes in their
local coordinates with a transform, a name and a material. Joining them is the same for every
format: transform, check indices and finiteness, count zero-area triangles, make the names
unique, and flag watertight objects.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .checks import count_zero_area, is_watertight
from .messages import fail
from .model import Instance, Scene, SceneObject
from .source import read_source, sha256_beside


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
    data = read_source(path)
    return load_scene_bytes(path, data, sha256_beside(data), allow_external_uris=allow_external_uris,
                            compute_watertight=compute_watertight, attributes=attributes)


def load_scene_bytes(path: Path, data: bytes, digest: Callable[[], str], *, allow_external_uris: bool = False,
                     compute_watertight: bool = True, attributes: bool = False,
                     count_degenerate: bool = True) -> Scene:
    """``load_scene`` of the file's bytes ``data`` (``source.read_source``) and ``digest`` (their
    ``source.sha256_beside``), read already. ``count_degenerate=False`` leaves out the zero-area
    count and its warning, for a caller that counts later (``zero_area_warning``)."""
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
    scene = _assemble(path, instances, warnings, compute_watertight, count_degenerate)
    if attributes:
        from .surface import surface_of

        scene.surface = surface_of(instances, scene, ext)
    scene.source = str(path)
    scene.sha256 = digest()
    return scene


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


def _assemble(path: Path, instances: list[Instance], warnings: list[str], compute_watertight: bool,
              count_degenerate: bool = True) -> Scene:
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

    if count_degenerate:
        warning = zero_area_warning(vertices, faces)
        if warning:
            warnings.append(warning)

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


def zero_area_warning(vertices: np.ndarray, faces: np.ndarray) -> str | None:
    """The warning for the triangles of zero area (``count_zero_area``), or None when none is."""
    degenerate = count_zero_area(vertices, faces)
    if not degenerate:
        return None
    return (f"{degenerate} zero-area triangles kept (surface and solid modes skip them; conservative mode sets "
            "the voxels they touch)")
