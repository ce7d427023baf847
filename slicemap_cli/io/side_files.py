"""The files that travel with a file named on the command line, so that no command writes over
one of them either: a slicemap's JSON sidecar, a .gltf's external buffers and images, an .obj's
material libraries and the textures they name. Found cheaply (small reads, no parsing beyond
the names) and skipped when unreadable: the reader of the file itself reports that."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

#: Our formats that keep the grid in a ``<file>.json`` sidecar beside the data file.
_SIDECAR_SUFFIXES = (".npy", ".u32")


def side_files(label: str, path: Any, reading: bool) -> list[tuple[str, Any]]:
    """``(label, path)`` and the files that travel with it: a slicemap's JSON sidecar, a
    .gltf's external buffers and images (read from its JSON; cheap, and skipped when the JSON
    cannot be read: the scene loader reports that)."""
    if path is None or path == "-":
        return []
    named: list[tuple[str, Any]] = [(label, path)]
    suffix = Path(path).suffix.lower()
    if suffix in _SIDECAR_SUFFIXES:
        sidecar = Path(path).with_name(Path(path).name + ".json")
        if not reading or sidecar.exists():
            named.append((f"{label}'s sidecar", str(sidecar)))
        attrs = Path(path).with_name(Path(path).name + ".attrs")  # voxelize --attributes
        if not reading or attrs.exists():
            named.append((f"{label}'s attributes", str(attrs)))
    if reading and suffix == ".gltf":
        from urllib.parse import unquote

        try:
            if os.path.getsize(path) < 64 * 2**20:
                doc = json.loads(Path(path).read_text(encoding="utf-8"))
                for entry in list(doc.get("buffers", [])) + list(doc.get("images", [])):
                    uri = entry.get("uri") if isinstance(entry, dict) else None
                    if isinstance(uri, str) and uri and ":" not in uri.split("/")[0]:
                        named.append((f"{label}'s buffer", str(Path(path).parent / unquote(uri))))
        except (OSError, ValueError, AttributeError, TypeError):
            pass
    if reading and suffix == ".obj":
        named += _obj_side_files(label, Path(path))
    return named


#: Statements of a .mtl file that name an image beside it (the file name is the last word).
_MTL_MAPS = (b"map_", b"bump", b"disp", b"decal", b"refl", b"norm")


def _obj_side_files(label: str, path: Any) -> list[tuple[str, Any]]:
    """An .obj's material libraries (``mtllib``) and the images they name, beside it. Read only
    from files under 64 MiB (the first MiB of larger ones), and skipped when unreadable."""
    named: list[tuple[str, Any]] = []
    try:
        with open(path, "rb") as handle:
            text = handle.read() if path.stat().st_size < 64 * 2**20 else handle.read(2**20)
    except OSError:
        return named
    for line in text.splitlines():
        if not line.startswith(b"mtllib"):
            continue
        for name in line.split()[1:]:
            library = path.parent / name.decode("utf-8", "replace")
            named.append((f"{label}'s material library", str(library)))
            try:
                if library.stat().st_size >= 4 * 2**20:
                    continue
                for statement in library.read_bytes().splitlines():
                    words = statement.split()
                    if len(words) > 1 and words[0].lower().startswith(_MTL_MAPS):
                        named.append((f"{label}'s texture", str(library.parent / words[-1].decode("utf-8", "replace"))))
            except OSError:
                pass
    return named
