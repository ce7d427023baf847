"""``SceneAhead``: ``load_scene`` on a thread, then the watertight check, while the caller goes on.

A command's start-up is the scene's load and the GL context's creation, one after the other;
reading the file lets go of the GIL and numpy lets go of it inside each large operation, so on
two cores the load of a 1M-triangle scene (0.1 s) hides the context's creation (0.05 s). The
watertight check (0.05-0.1 s of such a scene) and the zero-area count (0.03 s) are needed only
for a warning or a flag reported at the end, so they follow on the same thread beside the
caller's voxelization; so does the decode of the textures that ``voxelize --attributes color``
samples after the voxels are made.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .model import Scene, SceneObject


class SceneAhead:
    """Load ``path`` (``load_scene``'s options; its objects' ``watertight`` left False) on a
    thread started here; with ``textures`` (and ``attributes``) the same thread then decodes the
    scene's textures into ``textures``' cache, and with ``check_watertight`` tests each object.

    The thread reads the file before it imports the parsers (and numpy), so a caller that starts
    this before its own imports has the bytes read and hashed beside them. The zero-area count
    runs on the thread after the load too: its warning is in ``late_warnings`` once
    ``watertight()`` has returned, not in the scene's ``warnings``.
    """

    def __init__(self, path: str | Path, *, allow_external_uris: bool = False, attributes: bool = False,
                 check_watertight: bool = False, textures: bool = False) -> None:
        self.started = time.perf_counter()
        self.load_seconds = 0.0  # the load's own time (read + parse), once it is done
        self.late_warnings: list[str] = []
        self._options = {"allow_external_uris": allow_external_uris, "attributes": attributes}
        self._path, self._check, self._textures = Path(path), check_watertight, textures and attributes
        self._scene: "Scene | None" = None
        self._tight: list[bool] | None = None
        self._failure: BaseException | None = None
        self._loaded = threading.Event()
        self._worker = threading.Thread(target=self._run, name="scene-ahead", daemon=True)
        self._worker.start()

    def _run(self) -> None:
        try:
            from .source import read_source, sha256_beside  # no numpy: the read goes first

            reading = time.perf_counter()
            data = read_source(self._path)
            read = time.perf_counter() - reading
            digest = sha256_beside(data)
            # imported here, on the thread: the parser's modules load beside the caller's own imports
            from .load import load_scene_bytes

            parsing = time.perf_counter()
            self._scene = load_scene_bytes(self._path, data, digest, compute_watertight=False,
                                           count_degenerate=False, **self._options)
            del data
            # the read and the parse, not the wait for numpy's import between them
            self.load_seconds = read + time.perf_counter() - parsing
        except BaseException as exc:  # re-raised in the caller's thread
            self._failure = exc
            return
        finally:
            self._loaded.set()
        try:
            if self._textures and self._scene.surface is not None:
                from .textures import prefetch

                prefetch(self._scene.surface.materials, self._scene.source or str(self._path))
            from .load import zero_area_warning

            warning = zero_area_warning(self._scene.vertices, self._scene.faces)
            if warning:
                self.late_warnings.append(warning)
            if self._check:
                from .checks import is_watertight

                self._tight = [is_watertight(*object_mesh(self._scene, o)) for o in self._scene.objects]
        except BaseException as exc:
            self._failure = exc

    def scene(self) -> "Scene":
        """The loaded Scene, waiting for it; the load's error (a SceneError ...) raises here."""
        self._loaded.wait()
        if self._scene is None:
            assert self._failure is not None
            raise self._failure
        return self._scene

    def watertight(self) -> list[bool] | None:
        """Each object's flag in object order, waiting for the thread (and so for
        ``late_warnings``); None when not asked for."""
        self._worker.join()
        if self._failure is not None:
            raise self._failure
        return self._tight if self._check else None


def object_mesh(scene: "Scene", obj: "SceneObject") -> tuple[Any, Any]:
    """(vertices, faces) of one object, the faces renumbered into its vertices: an object's
    vertices are one contiguous run of the joined array (``load``)."""
    faces = scene.faces[obj.first_face:obj.first_face + obj.face_count]
    if len(faces) == 0:
        return scene.vertices[:0], faces
    low, high = int(faces.min()), int(faces.max())
    return scene.vertices[low:high + 1], faces - low if low else faces
