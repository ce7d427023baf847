"""How the scene loaders word a problem: one-line ``SceneError``s that name the file.

Shared by the parsers, the URI sandbox and the joining step, so that every message has the
same shape (``<path>: <reason>``) and an exception or URI never floods the line.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import SceneError


def fail(path: Path, reason: str) -> SceneError:
    """A one-line SceneError naming the file."""
    return SceneError(f"{path}: {' '.join(str(reason).split())}")


def short_error(exc: BaseException, limit: int = 200) -> str:
    """``Type: message`` of an exception, on one line and at most ``limit`` characters."""
    text = " ".join(str(exc).split()) or "no details"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}"


def quote_uri(uri: object, limit: int = 60) -> str:
    """A URI quoted for a message, cut short (data URIs and hostile names can be huge)."""
    text = str(uri)
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")
