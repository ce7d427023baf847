"""Usage errors, -v/-q and the messages a new user meets first (issue 15, items 11-13, 15).

A usage error is one ``Error: ...`` line and exit status 2; a bad input is exit status 1; no
library's warning text reaches stderr unless -v.
"""
from __future__ import annotations

import json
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
