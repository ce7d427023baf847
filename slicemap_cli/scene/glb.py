"""A .glb's chunks and a glTF's JSON, checked; plain Python (no numpy).

``gltf`` reads scenes through ``parse_glb``/``parse_json`` and ``gltf_attrs`` images through
``data_uri_bytes``; ``texture_ahead`` walks the same chunk table (``glb_chunks``) over a mapped
file before the command has imported numpy, taking only the JSON and the images' bytes.
"""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from typing import Any

from .messages import fail, short_error

GLB_MAGIC, GLB_JSON, GLB_BIN = b"glTF", 0x4E4F534A, 0x004E4942


def glb_chunks(path: Path, data: Any) -> list[tuple[int, int, int]]:
    """(type, first byte, length) of each chunk of the .glb bytes ``data`` (bytes or mmap), the
    JSON chunk first; SceneError (via ``messages.fail``) for anything malformed."""
    if len(data) < 12:
        raise fail(path, f"truncated .glb: {len(data)} bytes, shorter than the 12-byte header")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise fail(path, f"not a .glb file (starts with {magic!r}, expected b'glTF')")
    if version != 2:
        raise fail(path, f"glTF binary version {version} is not supported (only 2)")
    if length > len(data):
        raise fail(path, f"truncated .glb: the header says {length} bytes, the file has {len(data)}")
    chunks, offset = [], 12
    while offset < length:
        if offset + 8 > length:
            raise fail(path, f"truncated .glb: chunk header at byte {offset} runs past the end ({length})")
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        offset += 8
        if offset + chunk_length > length:
            raise fail(
                path, f"truncated .glb: chunk {len(chunks)} needs {chunk_length} bytes at byte "
                f"{offset}, the file ends at {length}"
            )
        chunks.append((chunk_type, offset, chunk_length))
        offset += chunk_length
    if not chunks or chunks[0][0] != GLB_JSON:
        raise fail(path, "malformed .glb: the first chunk is not JSON")
    return chunks


def parse_glb(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    """The JSON chunk (parsed) and the BIN chunk of a .glb."""
    chunks = glb_chunks(path, data)
    _, start, length = chunks[0]
    header = parse_json(path, data[start:start + length])
    binary = None
    if len(chunks) > 1 and chunks[1][0] == GLB_BIN:
        _, start, length = chunks[1]
        binary = data[start:start + length]
    return header, binary


def parse_json(path: Path, raw: bytes) -> dict:
    """A glTF's JSON (an optional UTF-8 byte-order mark allowed), checked to be a 2.x asset."""
    try:
        header = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise fail(path, f"invalid JSON: not UTF-8 (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise fail(path, f"invalid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    except (ValueError, RecursionError) as exc:
        raise fail(path, f"invalid JSON ({short_error(exc)})") from None
    if not isinstance(header, dict):
        raise fail(path, "invalid glTF: the JSON is not an object")
    asset = header.get("asset", {})
    version = asset.get("version", "2.0") if isinstance(asset, dict) else "2.0"
    if not str(version).startswith("2"):
        raise fail(path, f"glTF version {version} is not supported (only 2.x)")
    return header


def data_uri_bytes(uri: str) -> bytes:
    """The bytes of a base64 data: URI (an image's); ValueError for any other data: URI."""
    head, sep, payload = uri.partition(",")
    if not sep or not head.lower().endswith(";base64"):
        raise ValueError("only base64 data: URIs are supported")
    return base64.b64decode(payload)
