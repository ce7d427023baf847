"""Refraction files: the render as an 8-bit PNG and the thickness map as OpenEXR, each written
through a temporary file in the target's folder."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ...errors import SlicemapError


def _write_via_temp(path: str | Path, write: Callable[[str], None]) -> Path:
    """Write through a temporary file in the target's folder, then ``os.replace`` it."""
    target = Path(path)
    if target.is_dir():
        raise SlicemapError(f"{target}: is a folder, not a file name")
    folder = target.parent
    if not folder.is_dir():
        raise SlicemapError(f"{target}: cannot write: folder '{folder}' does not exist")
    fd, temp = tempfile.mkstemp(prefix="." + target.name + ".", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        write(temp)
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(temp, 0o666 & ~mask)
        os.replace(temp, target)
    except OSError as exc:
        raise SlicemapError(f"{target}: cannot write ({exc.strerror or exc})") from None
    finally:
        if os.path.exists(temp):
            os.unlink(temp)
    return target


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """(H, W, 3) float in [0, 1] or uint8 -> an 8-bit RGB PNG (Pillow), written atomically."""
    from PIL import Image

    data = rgb if rgb.dtype == np.uint8 else np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    image = Image.fromarray(np.ascontiguousarray(data), mode="RGB")
    return _write_via_temp(path, lambda temp: image.save(temp, format="PNG"))


def write_thickness_exr(path: str | Path, thickness: np.ndarray, meta: dict[str, Any] | None = None) -> Path:
    """(H, W) float32 -> an OpenEXR file with one FLOAT channel 'thickness', written atomically.

    ``meta`` (strings) goes into the header, e.g. the camera and the world unit.
    """
    import OpenEXR

    data = np.ascontiguousarray(thickness, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (meta or {}).items():
        header[key] = str(value)

    def write(temp: str) -> None:
        with OpenEXR.File(header, {"thickness": data}) as exr:
            exr.write(temp)

    return _write_via_temp(path, write)
