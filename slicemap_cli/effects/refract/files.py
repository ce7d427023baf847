"""Refraction files: the thickness map as OpenEXR, written atomically (the render goes through
``io.png.write_picture``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ...io.atomic import write_atomically


def write_thickness_exr(path: str | Path, thickness: np.ndarray, meta: dict[str, Any] | None = None) -> Path:
    """(H, W) float32 -> an OpenEXR file with one FLOAT channel 'thickness', written atomically.

    ``meta`` (strings) goes into the header, e.g. the camera and the world unit.
    """
    return write_channels_exr(path, {"thickness": thickness}, meta)


def write_channels_exr(path: str | Path, channels: dict[str, np.ndarray], meta: dict[str, Any] | None = None) -> Path:
    """Named (H, W) arrays -> FLOAT channels of one OpenEXR file (ZIP, scanlines, row 0 at the
    top), written atomically; ``meta`` values go into the header as strings."""
    import OpenEXR

    data = {name: np.ascontiguousarray(values, dtype=np.float32) for name, values in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (meta or {}).items():
        header[key] = str(value)

    def fill(fp: BinaryIO) -> None:
        with OpenEXR.File(header, data) as exr:
            exr.write(fp)

    return write_atomically(Path(path), fill)
