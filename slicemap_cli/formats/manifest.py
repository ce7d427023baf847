"""Sequence manifests: one JSON file that lists the frames of an animated voxelization.

``slicemap voxelize SCENE --frames ... -o 'walk_{frame:04d}.exr'`` writes one file per frame
(any format voxelize writes) and ``walk.json`` beside them::

    {"format": "slicemap-sequence", "version": 1,
     "source": "CesiumMan.glb", "source_sha256": "...",
     "animation": {"index": 0, "name": "walk", "start": 0.0, "end": 2.0},
     "mode": "surface", "fps": 24.0, "pattern": "walk_{frame:04d}.exr",
     "grid": {... Grid.to_metadata() ...},
     "planned": 49, "complete": true,
     "frames": [{"frame": 0, "time": 0.0, "file": "walk_0000.exr", "voxels": 1234}, ...]}

``file`` is relative to the manifest's folder. Every frame uses the one grid (a fitted grid's
column ranges are in the frames' files, the manifest's grid says ``"fitted": true``). The manifest is
rewritten (atomically) after each frame, so after an interruption it lists exactly the frames
whose files are whole, with ``complete: false``. See docs/FORMAT.md.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import FormatError
from ..io.atomic import write_atomically
from ..io.jsonvalues import json_default

SEQUENCE_FORMAT = "slicemap-sequence"
VERSION = 1


@dataclass
class Sequence:
    """A read manifest: its document and each frame's file resolved against its folder."""

    path: Path
    doc: dict[str, Any]

    @property
    def frames(self) -> list[dict[str, Any]]:
        return self.doc["frames"]

    def frame_path(self, frame: dict[str, Any]) -> Path:
        return self.path.parent / frame["file"]

    def grid(self):
        """The sequence's grid; a fitted one (``"fitted": true``, from ``--grid fitted``) with the
        column ranges its frames' files carry (the first frame's: every frame has the same)."""
        from ..grid import Grid

        meta = self.doc["grid"]
        if meta.get("fitted"):
            if self.frames:
                from . import read

                return read(self.frame_path(self.frames[0])).grid
            meta = {k: v for k, v in meta.items() if k != "fitted"}  # no frame yet: the grid it was fitted on
        return Grid.from_metadata(meta)


def manifest_path(pattern: str) -> Path:
    """walk_{frame:04d}.exr -> walk.json: the pattern with its fields and the separators next to
    them taken out (frames.json when nothing is left)."""
    path = Path(pattern)
    name = path.name
    out, depth = [], 0
    for ch in name.split(".")[0] if "." in name else name:
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif depth == 0:
            out.append(ch)
    stem = "".join(out).strip("_-. ") or "frames"
    return path.with_name(stem + ".json")


def looks_like_manifest(path: str | os.PathLike[str]) -> bool:
    """A .json file whose first bytes name the sequence format."""
    p = Path(path)
    if p.suffix.lower() != ".json" or not p.is_file():
        return False
    try:
        with open(p, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return SEQUENCE_FORMAT.encode() in head


def write_manifest(path: Path, doc: dict[str, Any]) -> Path:
    """Write ``doc`` atomically (a temporary sibling, then a rename)."""
    data = (json.dumps(doc, indent=1, default=json_default) + "\n").encode()
    return write_atomically(Path(path), lambda f: f.write(data))


def read_manifest(path: str | os.PathLike[str]) -> Sequence:
    """Read and check a manifest; FormatError (one line) when it is not one."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise FormatError(f"{p}: not a sequence manifest (invalid JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != SEQUENCE_FORMAT:
        raise FormatError(f"{p}: not a sequence manifest (no \"format\": \"{SEQUENCE_FORMAT}\")")
    if doc.get("version") != VERSION:
        raise FormatError(f"{p}: sequence manifest version {doc.get('version')!r} (this reads {VERSION})")
    frames = doc.get("frames")
    if not isinstance(frames, list) or not all(isinstance(f, dict) and isinstance(f.get("file"), str)
                                               and "time" in f and "frame" in f for f in frames):
        raise FormatError(f"{p}: the manifest's frames must be objects with frame, time and file")
    if not isinstance(doc.get("grid"), dict):
        raise FormatError(f"{p}: the manifest has no grid")
    return Sequence(p, doc)
