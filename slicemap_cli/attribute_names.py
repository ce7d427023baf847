"""The per-voxel attributes ``voxelize --attributes`` records, and the parser of their list.

Plain Python (no numpy): the command checks its options before anything heavy is imported.
"""
from __future__ import annotations

from typing import Iterable

from .errors import SlicemapError

#: The attributes ``voxelize --attributes`` computes, in record field order after ``coverage``.
ATTRIBUTE_NAMES = ("color", "normal", "material")


def parse_attributes(text: str | Iterable[str]) -> tuple[str, ...]:
    """'color,material' -> ('color', 'material') in ``ATTRIBUTE_NAMES`` order; SlicemapError on
    an unknown name."""
    names = [n.strip().lower() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    names = ["color" if n == "colour" else n for n in names]
    unknown = [n for n in names if n not in ATTRIBUTE_NAMES]
    if unknown or not names:
        raise SlicemapError(f"unknown attribute {', '.join(unknown) or repr(text)} (known: {', '.join(ATTRIBUTE_NAMES)})")
    return tuple(n for n in ATTRIBUTE_NAMES if n in names)
