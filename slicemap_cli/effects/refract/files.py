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
    import OpenEXR

    data = np.ascontiguousarray(thickness, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (meta or {}).items():
        header[key] = str(value)

    def fill(fp: BinaryIO) -> None:
        with OpenEXR.File(header, {"thickness": data}) as exr:
            exr.write(fp)

    return write_atomically(Path(path), fill)
