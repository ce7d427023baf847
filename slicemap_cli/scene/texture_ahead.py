"""Decode a .glb's base-colour images on a thread while the command is still importing numpy.

``voxelize --attributes color`` samples its textures after the voxels are made, and a 2048^2
PNG takes ~75 ms to inflate. Pillow lets go of the GIL while it inflates, so a thread started
before the command's first numpy import (~0.1 s of the interpreter's time) decodes beside it.
This module needs neither numpy nor the scene: it reads the file's JSON chunk, follows each
material's ``pbrMetallicRoughness.baseColorTexture`` to its image, and reads the images held in
the BIN chunk or in data: URIs (files beside a .gltf are left to the loader's rules). The decoded
images wait here, decoded, by the SHA-1 of their encoded bytes; ``textures`` takes one when it meets
the same bytes and decodes them itself otherwise. What fails here is silent: that decode says it.

Images are opened only when their header's size is within ``MAX_TEXTURE_PIXELS`` (PNG and JPEG
headers are read here), so Pillow never warns from this thread; larger ones are left to
``textures``, which refuses them with its message.
"""
from __future__ import annotations

import hashlib
import io
import mmap
import struct
import threading
from pathlib import Path
from typing import Any

from .glb import GLB_BIN, data_uri_bytes, glb_chunks, parse_json

#: Pixels one texture may decode to (8192 x 8192); ``textures`` refuses more.
MAX_TEXTURE_PIXELS = 8192 * 8192

_images: dict[bytes, Any] = {}
_worker: threading.Thread | None = None


def start(path: str | Path) -> None:
    """Begin decoding ``path``'s base-colour images (a .glb or .gltf; others: nothing), once per
    process: the first scene's start-up is what it shortens."""
    global _worker
    if _worker is not None or Path(path).suffix.lower() not in (".glb", ".gltf"):
        return
    _worker = threading.Thread(target=_run, args=(Path(path),), name="textures-ahead", daemon=True)
    _worker.start()


def take(digest: bytes) -> Any:
    """The ``PIL.Image`` decoded ahead from the bytes of SHA-1 ``digest``, or None (waits for
    the thread: it decodes nothing but the scene's images)."""
    if _worker is None:
        return None
    _worker.join()
    return _images.pop(digest, None)


def _run(path: Path) -> None:
    try:
        blobs = _base_color_images(path)
        if not blobs:
            return
        from PIL import Image

        for data in blobs:
            size = header_size(data)
            if size is None or size[0] * size[1] > MAX_TEXTURE_PIXELS:
                continue
            digest = hashlib.sha1(data).digest()
            if digest not in _images:
                image = Image.open(io.BytesIO(data))
                image.load()  # textures.rgba_pixels makes the RGBA array (numpy)
                _images[digest] = image
    except Exception:  # noqa: BLE001 - the loader's own decode reports what is wrong
        return


def _base_color_images(path: Path) -> list[bytes]:
    """The encoded bytes of the images the materials' base colours use, where the file holds
    them. A .glb is mapped, not read: only its JSON chunk and those images are copied out."""
    if path.suffix.lower() == ".gltf":
        return _images_of(parse_json(path, path.read_bytes()), None)
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        chunks = glb_chunks(path, data)
        _, start, length = chunks[0]
        binary = (data, chunks[1][1], chunks[1][2]) if len(chunks) > 1 and chunks[1][0] == GLB_BIN else None
        return _images_of(parse_json(path, data[start:start + length]), binary)


def _images_of(header: dict, binary: tuple[Any, int, int] | None) -> list[bytes]:
    """Bytes of each base-colour image in a data: URI or in the BIN chunk ((data, first byte,
    length) of it); the glTF references followed as ``gltf_attrs`` follows them."""
    textures, images = header.get("textures", []), header.get("images", [])
    wanted: list[int] = []
    for material in header.get("materials", []):
        index = material.get("pbrMetallicRoughness", {}).get("baseColorTexture", {}).get("index")
        if isinstance(index, int) and 0 <= index < len(textures):
            source = textures[index].get("source")
            if isinstance(source, int) and 0 <= source < len(images) and source not in wanted:
                wanted.append(source)
    blobs = []
    for source in wanted:
        image = images[source]
        uri = image.get("uri")
        if isinstance(uri, str) and uri[:5].lower() == "data:":
            blobs.append(data_uri_bytes(uri))
        elif uri is None and isinstance(image.get("bufferView"), int) and binary is not None:
            view = header["bufferViews"][image["bufferView"]]
            if view.get("buffer", 0) != 0 or "uri" in header["buffers"][0]:
                continue
            data, first, size = binary
            offset, length = int(view.get("byteOffset", 0)), int(view["byteLength"])
            if offset + length <= size:
                blobs.append(data[first + offset:first + offset + length])
    return blobs


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's frame header; None for anything else."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data[:2] != b"\xff\xd8":
        return None
    at = 2
    while at + 9 <= len(data):
        if data[at] != 0xFF:
            return None
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if 0xD0 <= marker <= 0xD9 or marker == 0x01:  # markers without a length
            at += 2
            continue
        length = struct.unpack(">H", data[at + 2:at + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # SOFn: P, Y, X
            height, width = struct.unpack(">HH", data[at + 5:at + 9])
            return width, height
        at += 2 + length
    return None
