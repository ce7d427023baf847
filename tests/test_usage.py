"""Usage errors, -v/-q and the messages a new user meets first (issue 15, items 11-13, 15).

A usage error is one ``Error: ...`` line and exit status 2; a bad input is exit status 1; no
library's warning text reaches stderr unless -v.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scenes import write_box_obj

REPO = Path(__file__).resolve().parents[1]


def one_error_line(stderr: str, phrase: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("Error: ") and phrase in lines[0], stderr
    return lines[0]


# -- item 11: usage errors exit 2 ----------------------------------------------------------------


@pytest.mark.parametrize("args, phrase", [
    (["--view-dir", "0", "0", "0"], "not all zero"),
    (["--view-dir", "nan", "0", "1"], "not all zero"),
    (["--eye", "1", "1", "1", "--look-at", "1", "1", "1"], "--eye and --look-at must be two different points"),
    (["--look-at", "1", "1", "1", "--eye", "1", "1", "1"], "--eye and --look-at must be two different points"),
    (["--eye", "2", "2", "2", "--look-at", "0", "0", "0", "--fov", "0"], "'--fov': must be between 0 and 179"),
    (["--eye", "2", "2", "2", "--look-at", "0", "0", "0", "--fov", "200"], "'--fov': must be between 0 and 179"),
])
def test_grid_view_mistakes_are_usage_errors(invoke, tmp_path, args, phrase):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke("voxelize", box, "--backend", "cpu", *args, "-o", tmp_path / "o.exr")
    assert result.exit_code == 2, result.output
    one_error_line(result.stderr, phrase)
    assert result.stderr.rstrip().endswith(" voxelize --help')")
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("command", ["view", "shadow", "refract"])
def test_camera_eye_on_its_look_at_is_a_usage_error(invoke, tmp_path, command):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke(command, box, "--eye", "3", "2", "1", "--look-at", "3", "2", "1", "-o", tmp_path / "o.png")
    assert result.exit_code == 2, result.output
    one_error_line(result.stderr, "--eye and --look-at must be two different points")
    assert not (tmp_path / "o.png").exists()


def test_a_receiver_pattern_that_matches_nothing_is_a_usage_error(invoke, sample_scenes, tmp_path):
    result = invoke("cull", sample_scenes / "room.gltf", "--receivers", "flor", "--report", tmp_path / "r.json")
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr, "no object matches --receivers flor (objects: floor, ")
    assert line.endswith(" cull --help')")
    assert not (tmp_path / "r.json").exists()


# -- item 12: -v and -q after the subcommand; no bare 'details' line --------------------------------


def test_verbose_and_quiet_after_the_subcommand(invoke, tmp_path):
    box = write_box_obj(tmp_path / "box.obj")
    plain = invoke("voxelize", box, "--backend", "cpu", "-r", "8", "-o", tmp_path / "a.exr")
    after = invoke("voxelize", box, "--backend", "cpu", "-r", "8", "-o", tmp_path / "b.exr", "-v")
    before = invoke("-v", "voxelize", box, "--backend", "cpu", "-r", "8", "-o", tmp_path / "c.exr")
    assert plain.exit_code == after.exit_code == before.exit_code == 0, after.output
    assert "peak RSS" not in plain.stderr
    assert "peak RSS" in after.stderr and "peak RSS" in before.stderr  # a debug line: -v only
    quiet = invoke("voxelize", box, "--backend", "cpu", "-r", "8", "-o", tmp_path / "d.exr", "-q")
    assert quiet.exit_code == 0 and quiet.stderr == ""
    assert invoke("info", tmp_path / "a.exr", "--verbose").exit_code == 0
    # the hidden options stay out of each command's help; the group's help documents them
    assert "--verbose" not in invoke("voxelize", "--help").output


@pytest.mark.parametrize("where", ["before", "after"])
def test_verbose_adds_no_line_before_an_error(invoke, tmp_path, where):
    args = ["info", str(tmp_path / "nothing.exr")]
    args = ["-v", *args] if where == "before" else [*args, "-v"]
    result = invoke(*args)
    assert result.exit_code == 1
    one_error_line(result.stderr, "nothing.exr: no such file")
    assert "details" not in result.stderr
    traced = invoke("-vv", *args[1:] if where == "before" else args[:-1])  # -vv: where it was raised
    assert "Traceback" in traced.stderr and traced.stderr.rstrip().splitlines()[-1].startswith("Error: ")


# -- item 15: no library warning text on stderr unless -v ------------------------------------------


def _glb_with_an_infinite_vertex(path: Path) -> Path:
    """One triangle with an infinite x under a rotated node: NumPy warns ('invalid value
    encountered in matmul') while the vertices are placed, before the load refuses them."""
    pos = np.array([[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]], "<f4")
    idx = np.array([0, 1, 2], "<u4")
    blob = pos.tobytes() + idx.tobytes()
    header = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "rotation": [0, 0, 0.38268343, 0.92387953]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
                      {"bufferView": 1, "componentType": 5125, "count": 3, "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
                        {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": idx.nbytes}],
        "buffers": [{"byteLength": len(blob)}],
    }
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 4)
    body = struct.pack("<II", len(raw), 0x4E4F534A) + raw + struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def _slicemap(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "SLICEMAP_MEMORY_MIB": "8192"}
    env.update({k: v for k, v in os.environ.items() if k.startswith(("NUMBA_", "HOME"))})
    return subprocess.run([sys.executable, "-m", "slicemap_cli.cli.main", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def test_no_library_warning_reaches_stderr_unless_verbose(tmp_path):
    glb = _glb_with_an_infinite_vertex(tmp_path / "inf.glb")
    plain = _slicemap("voxelize", "inf.glb", "--backend", "cpu", "-o", "o.exr", cwd=tmp_path)
    assert plain.returncode == 1
    assert plain.stderr == "Error: inf.glb: 1 vertices are not finite (NaN or inf)\n"
    assert not (tmp_path / "o.exr").exists()
    verbose = _slicemap("voxelize", glb.name, "--backend", "cpu", "-o", "o.exr", "-v", cwd=tmp_path)
    assert "RuntimeWarning" in verbose.stderr  # -v: a debug line naming it, not Python's two lines
    assert "v = v @" not in verbose.stderr
    assert verbose.stderr.rstrip().splitlines()[-1] == "Error: inf.glb: 1 vertices are not finite (NaN or inf)"


# -- item 13: messages that say what is wrong, in the words of the command line -------------------


@pytest.mark.parametrize("command, phrase", [
    (["info"], "is a folder, not a slicemap or scene file"),
    (["view", "-o", "OUT/v.png"], "is a folder, not a slicemap file"),
    (["volume"], "is a folder, not a slicemap file"),
])
def test_a_folder_is_called_a_folder(invoke, tmp_path, command, phrase):
    folder = tmp_path / "adir"
    folder.mkdir()
    args = [command[0], folder, *[a.replace("OUT", str(tmp_path)) for a in command[1:]]]
    result = invoke(*args)
    assert result.exit_code == 1
    one_error_line(result.stderr, phrase)


def test_info_of_an_unknown_type_lists_scenes_too(invoke, tmp_path):
    (tmp_path / "fake.txt").write_text("hello")
    result = invoke("info", tmp_path / "fake.txt")
    assert result.exit_code == 1
    line = one_error_line(result.stderr, "unknown file type '.txt'")
    assert "slicemaps: .exr, .npy, .u32" in line and "scenes: .glb, .gltf, .obj, .off, .ply, .stl" in line


def test_an_outside_buffer_uri_names_the_option(invoke, tmp_path):
    folder = tmp_path / "scene"
    folder.mkdir()
    header = {"asset": {"version": "2.0"}, "buffers": [{"uri": "../outside.bin", "byteLength": 4}]}
    (folder / "x.gltf").write_text(json.dumps(header))
    result = invoke("info", folder / "x.gltf")
    assert result.exit_code == 1
    line = one_error_line(result.stderr, "resolves outside the scene's folder (--allow-external-uris allows it)")
    assert "allow_external_uris" not in line


def test_light_resolution_over_the_limit_blames_light_resolution(invoke, sample_scenes, tmp_path):
    for command in ("shadow", "cull"):
        result = invoke(command, sample_scenes / "tree.glb", "--light-resolution", "100000",
                        *(["-o", tmp_path / "s.png"] if command == "shadow" else []))
        assert result.exit_code == 2, result.output
        line = one_error_line(result.stderr, "'--light-resolution': 100000 exceeds the limit of 65536")
        assert "--resolution " not in line


def test_refract_words_a_missing_folder_like_every_output(invoke, tmp_path):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke("refract", box, "--backend", "cpu", "-o", tmp_path / "r.png", "--thickness",
                    tmp_path / "nodir" / "t.exr")
    assert result.exit_code == 1
    one_error_line(result.stderr, f"t.exr: cannot write: folder '{tmp_path / 'nodir'}' does not exist")
    assert not (tmp_path / "r.png").exists()
