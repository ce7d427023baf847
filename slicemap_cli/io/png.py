"""PNG pictures, written atomically: the one ``write_png`` of the effects and the CLI.

Pillow is imported when a picture is written, not with the package (start-up time).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import write_atomically


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image (row 0 at the top) as an 8-bit PNG, atomically.

    Float pictures are converted by their owner first (``RefractResult.to_uint8``): a
    ``TypeError`` here for any other dtype, rather than a silent cast.
    """
    from PIL import Image

    if image.dtype != np.uint8:
        raise TypeError(f"write_png needs a uint8 image, got {image.dtype}")
    picture = Image.fromarray(np.ascontiguousarray(image), mode="RGB")
    return write_atomically(Path(path), lambda fp: picture.save(fp, format="PNG"))
