"""Decode the base-colour textures of a scene, for ``voxelize --attributes color`` only.

Images come from strangers, so the size an image header claims is checked before a pixel is
decoded: more than ``MAX_TEXTURE_PIXELS`` in one image, or ``MAX_TOTAL_BYTES`` of RGBA8 in all
of them, is refused with a SceneError naming the image and the numbers (a 50k x 50k PNG of a few
kilobytes, a decompression bomb). A texture that is missing or cannot be decoded is a warning and
the material's factor colour is used instead; ``strict=True`` makes it an error.

Pillow is imported here only (it is a dependency through trimesh already).
"""
from __future__ import annotations

import hashlib
import io
import threading
import warnings as pywarnings
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError
from . import texture_ahead
from .materials import Material
from .texture_ahead import MAX_TEXTURE_PIXELS  # pixels one texture may decode to (8192 x 8192)

#: RGBA8 bytes all of a scene's textures may take.
MAX_TOTAL_BYTES = 1 << 30

#: Decoded textures kept in this process, by the SHA-1 of their encoded bytes (a batch or a
#: benchmark that voxelizes one asset again skips the decode); least recently used go first
#: beyond ``CACHE_BYTES``. The arrays are read-only.
CACHE_BYTES = 256 << 20
_cache: "OrderedDict[bytes, np.ndarray]" = OrderedDict()
#: One decode at a time: ``prefetch`` on a loading thread and the caller's own decode share
#: the cache (and Pillow's MAX_IMAGE_PIXELS, which a decode sets and restores).
_lock = threading.Lock()


@dataclass
class Texture:
    """A decoded texture: (H, W, 4) uint8 sRGB RGBA, row 0 at the image's top (glTF v = 0)."""

    pixels: np.ndarray
    wrap_s: int
    wrap_t: int
    nearest: bool


def decode_textures(materials: list[Material], source: str, strict: bool = False,
                    warnings: list[str] | None = None) -> list[Texture | None]:
    """One ``Texture`` (or None: untextured, or unreadable with a warning) per material."""
    with _lock:
        return _decode_all(materials, source, strict, warnings)


def prefetch(materials: list[Material], source: str) -> None:
    """Decode ``materials``' textures into this process's cache, for a ``decode_textures`` that
    follows (``SceneAhead`` runs it on its thread, beside the voxelization: Pillow lets go of
    the GIL while it inflates). What cannot be decoded here is left for that call to report."""
    try:
        decode_textures(materials, source)
    except Exception:  # noqa: BLE001 - the caller's own decode raises or warns in its place
        pass


def _decode_all(materials: list[Material], source: str, strict: bool,
                warnings: list[str] | None) -> list[Texture | None]:
    from PIL import Image

    warnings = warnings if warnings is not None else []
    decoded: dict[str, np.ndarray | None] = {}
    total = 0
    out: list[Texture | None] = []
    for material in materials:
        ref = material.texture
        if ref is None:
            out.append(None)
            continue
        key = ref.key or ref.name
        if key not in decoded:
            pixels = _decode(Image, ref, material.name, source, strict, warnings)
            if pixels is not None:
                total += pixels.nbytes
                if total > MAX_TOTAL_BYTES:
                    raise SceneError(f"{source}: textures decode to more than {MAX_TOTAL_BYTES >> 20} MiB "
                                     f"(at {ref.name}); refused")
            decoded[key] = pixels
        pixels = decoded[key]
        out.append(None if pixels is None else Texture(pixels, ref.wrap_s, ref.wrap_t, ref.nearest))
    return out


def _decode(Image, ref, material: str, source: str, strict: bool, warnings: list[str]) -> np.ndarray | None:
    """The RGBA8 pixels of one texture, or None after a warning (SceneError with ``strict``)."""
    where = f"texture {ref.name} of material '{material}'"
    try:
        data = ref.load()
    except (OSError, ValueError) as exc:
        return _unusable(f"{where} cannot be read ({exc})", source, strict, warnings)
    digest = hashlib.sha1(data).digest()
    if digest in _cache:
        _cache.move_to_end(digest)
        return _cache[digest]
    early = texture_ahead.take(digest)  # the same bytes, opened and decoded as below
    if early is not None:
        return _keep(digest, rgba_pixels(early), where, source, strict, warnings)
    limit = Image.MAX_IMAGE_PIXELS
    try:
        with pywarnings.catch_warnings():
            pywarnings.simplefilter("ignore")  # Pillow's DecompressionBombWarning: checked here
            Image.MAX_IMAGE_PIXELS = None  # the size is checked here, with our own message
            image = Image.open(io.BytesIO(data))  # reads the header only
            width, height = image.size
            if width * height > MAX_TEXTURE_PIXELS:
                raise SceneError(
                    f"{source}: {where} is {width} x {height} pixels, over the limit of {MAX_TEXTURE_PIXELS} "
                    f"({int(MAX_TEXTURE_PIXELS ** 0.5)}^2) for a decoded texture; refused")
            Image.MAX_IMAGE_PIXELS = MAX_TEXTURE_PIXELS
            pixels = rgba_pixels(image)
    except SceneError:
        raise
    except Exception as exc:  # noqa: BLE001 - Pillow: UnidentifiedImageError, OSError, SyntaxError ...
        return _unusable(f"{where} cannot be decoded ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})",
                         source, strict, warnings)
    finally:
        Image.MAX_IMAGE_PIXELS = limit
    return _keep(digest, pixels, where, source, strict, warnings)


def rgba_pixels(image) -> np.ndarray:
    """(H, W, 4) uint8 of ``image.convert("RGBA")``. A palette image (most PNG textures) is
    looked up in numpy from its indices instead: Pillow's conversion and its copy out of the
    16 MiB RGBA image of a 2048^2 texture took 20-45 ms, the indices and the lookup ~16 ms. The lookup follows
    Pillow's rules (the palette's RGB or RGBA; tRNS as per-index alphas or one transparent index);
    any other palette goes through Pillow (tests compare the two)."""
    palette = image.palette if image.mode == "P" else None
    if palette is not None and palette.mode in ("RGB", "RGBA"):
        indices = np.asarray(image, dtype=np.uint8)
        channels = len(palette.mode)
        table = np.array(image.getpalette(palette.mode), dtype=np.uint8)
        entries = len(table) // channels
        if entries and indices.size and int(indices.max()) < entries:
            rgba = np.full((entries, 4), 255, np.uint8)
            rgba[:, :channels] = table[:entries * channels].reshape(entries, channels)
            transparency = image.info.get("transparency")
            if isinstance(transparency, bytes):
                alphas = np.frombuffer(transparency, dtype=np.uint8)[:entries]
                rgba[:len(alphas), 3] = alphas
            elif isinstance(transparency, int) and 0 <= transparency < entries:
                rgba[transparency, 3] = 0
            elif transparency is not None:
                return np.asarray(image.convert("RGBA"), dtype=np.uint8)
            # one 4-byte word a texel: numpy gathers words several times faster than (N, 4) rows
            return rgba.view(np.uint32)[:, 0][indices].view(np.uint8).reshape(*indices.shape, 4)
    return np.asarray(image.convert("RGBA"), dtype=np.uint8)


def _keep(digest: bytes, pixels: np.ndarray, where: str, source: str, strict: bool,
          warnings: list[str]) -> np.ndarray | None:
    """Decoded ``pixels`` checked, made read-only and cached by ``digest``."""
    if pixels.ndim != 3 or pixels.shape[2] != 4 or pixels.size == 0:
        return _unusable(f"{where} decoded to an empty image", source, strict, warnings)
    pixels = np.ascontiguousarray(pixels)
    pixels.setflags(write=False)
    _cache[digest] = pixels
    while sum(a.nbytes for a in _cache.values()) > CACHE_BYTES and len(_cache) > 1:
        _cache.popitem(last=False)
    return pixels


def _unusable(message: str, source: str, strict: bool, warnings: list[str]) -> None:
    if strict:
        raise SceneError(f"{source}: {message} (--strict)")
    warnings.append(f"{message}; its material's factor colour is used")
    return None
