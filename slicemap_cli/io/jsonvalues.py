"""JSON for the values our metadata, sidecars and reports hold: numpy scalars and arrays, paths.

Commands and effects build dicts with numpy numbers and ``Path`` objects in them; every
``json.dumps`` that writes such a dict (a sidecar, an .npz's metadata, a ``--json`` line, a
report) passes ``default=json_default`` so they all store the same plain values.
"""
from __future__ import annotations

import os
import sys
from typing import Any


def json_default(value: Any) -> Any:
    """``json.dumps``'s ``default=``: numpy scalars -> Python numbers, arrays -> lists,
    paths -> strings; anything else raises ``TypeError`` ('X is not JSON serialisable')."""
    np = sys.modules.get("numpy")  # a numpy value exists only once numpy is loaded: never import it here
    if np is not None and isinstance(value, np.generic):
        return value.item()
    if np is not None and isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
