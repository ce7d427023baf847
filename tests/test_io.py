"""slicemap_cli.io: the temporary-file machinery, write_png, the registry base, json_default.

The formats' own tests (test_formats.py) cover atomic writes through ``formats.write``; these
check the pieces the band writers, the effects and both registries use directly.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from slicemap_cli.errors import FormatError
from slicemap_cli.io import (
    STDIO, TempFile, display, fail, is_stdio, json_default, merge, new_temp, read_failure, write_png,
)


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_temp_file_commits_complete_with_normal_permissions(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    temps: list[TempFile] = []
    temp = new_temp(target, temps)
    assert temps == [temp] and Path(temp.name).parent == tmp_path
    assert Path(temp.name).name.startswith(".out.bin.") and temp.name.endswith(".tmp")
    temp.fp.write(b"new content")
    temp.finish()
    assert target.read_bytes() == b"old"  # nothing replaced before commit
    temp.commit()
    temp.discard()  # harmless after commit
    assert target.read_bytes() == b"new content" and leftovers(tmp_path) == []
    mask = os.umask(0o022)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


def test_temp_file_discard_removes_it(tmp_path: Path) -> None:
    temp = TempFile(tmp_path / "out.bin")
    temp.fp.write(b"half")
    temp.discard()
    temp.discard()
    assert list(tmp_path.iterdir()) == []


def test_write_png_bytes_are_pillows(tmp_path: Path) -> None:
    from PIL import Image

    image = np.random.default_rng(1).integers(0, 256, size=(7, 9, 3), dtype=np.uint8)
    path = write_png(tmp_path / "a.png", image[::-1])  # a view: made contiguous
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image[::-1]), mode="RGB").save(buffer, format="PNG")
    assert path == tmp_path / "a.png" and path.read_bytes() == buffer.getvalue()
    with Image.open(path) as again:
        assert np.array_equal(np.asarray(again), image[::-1])


def test_write_png_refuses_a_float_image(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="uint8"):
        write_png(tmp_path / "a.png", np.zeros((2, 2, 3), np.float32))
    assert list(tmp_path.iterdir()) == []


def test_write_png_names_a_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="does not exist"):
        write_png(tmp_path / "no" / "a.png", np.zeros((2, 2, 3), np.uint8))


def test_merge_sorts_and_refuses_a_name_twice() -> None:
    assert list(merge("slicemap", {"b": 1}, {"a": 2})) == ["a", "b"]
    with pytest.raises(RuntimeError, match="exchange format 'a' registered twice"):
        merge("exchange", {"a": 1}, {"a": 2})


def test_stdio_names_and_one_line_errors() -> None:
    assert is_stdio(STDIO) and not is_stdio("a.exr")
    assert display("-", writing=True) == "<stdout>" and display("-", writing=False) == "<stdin>"
    assert display(Path("a.exr"), writing=True) == "a.exr"
    assert str(fail(Path("a.exr"), "bad\n  header")) == "a.exr: bad header"
    assert str(read_failure("a.exr", FileNotFoundError(2, "No such file or directory"))) == "a.exr: no such file"
    assert str(read_failure("a.exr", PermissionError(13, "Permission denied"))) == "a.exr: cannot read (Permission denied)"


def test_json_default_stores_numpy_values_and_paths_plainly() -> None:
    value = {"n": np.int64(3), "x": np.float32(0.5), "a": np.arange(3), "p": Path("d/f.exr")}
    assert json.loads(json.dumps(value, default=json_default)) == {"n": 3, "x": 0.5, "a": [0, 1, 2], "p": "d/f.exr"}
    with pytest.raises(TypeError, match="set is not JSON serialisable"):
        json.dumps({1, 2}, default=json_default)
