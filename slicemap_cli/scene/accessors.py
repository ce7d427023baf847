"""glTF accessors decoded for the animated scenes: any accessor, sparse ones included.

``accessor_reader`` returns ``read(index) -> (values, componentType)``: the accessor's elements
(count, components) in its own dtype, with ``byteStride`` honoured (``gltf_direct``'s decoding)
and the ``sparse`` substitution applied (glTF 2.0 spec 3.6.2.3: the listed elements replace
those of the bufferView, or of zeros without one). Bytes come only from the buffers the checks
in ``gltf`` allowed. Errors are one-line SceneErrors naming the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from .messages import fail, short_error

_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def accessor_reader(path: Path, header: dict, binary: bytes | None,
                    allowed: dict[str, list[str]]) -> Callable[[int], tuple[np.ndarray, int]]:
    from .gltf_direct import _accessor, _buffer_views

    views: list[Any] = []
    accessors = header.get("accessors", [])

    def read(index: int) -> tuple[np.ndarray, int]:
        if not (isinstance(index, int) and 0 <= index < len(accessors)):
            raise fail(path, f"accessor {index!r} does not exist (the file has {len(accessors)})")
        try:
            if not views:
                views.extend(_buffer_views(header, binary, allowed))
            acc = accessors[index]
            width = _WIDTH[acc["type"]]
            values = np.array(_accessor(header, views, index)).reshape(acc["count"], width)
            if "sparse" in acc:
                values = _apply_sparse(header, views, acc, values, width)
            return values, acc["componentType"]
        except Exception as exc:
            raise fail(path, f"accessor {index} cannot be read ({short_error(exc)})") from None

    return read


def _apply_sparse(header: dict, views: list, acc: dict, values: np.ndarray, width: int) -> np.ndarray:
    sparse = acc["sparse"]
    count = int(sparse["count"])
    idx, val = sparse["indices"], sparse["values"]
    indices = np.frombuffer(views[idx["bufferView"]], dtype=_DTYPES[idx["componentType"]],
                            count=count, offset=idx.get("byteOffset", 0)).astype(np.int64)
    subst = np.frombuffer(views[val["bufferView"]], dtype=_DTYPES[acc["componentType"]],
                          count=count * width, offset=val.get("byteOffset", 0)).reshape(count, width)
    if len(indices) and (indices.min() < 0 or indices.max() >= len(values)):
        raise ValueError(f"sparse indices past the accessor's {len(values)} elements")
    values = values.copy()
    values[indices] = subst
    return values
