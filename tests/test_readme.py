"""The README's examples run as written: every line of every ```sh block, in one temporary
folder, through bash (pipes and quotes as a user's shell sees them), with ``slicemap`` on PATH.

The README names files a reader has (``statue.obj``, ``scene.obj``, ``photo.png`` ...); the
folder holds real ones under those names: copies of the sample scenes, and slicemaps, a binvox
and a picture made here first (``PLACEHOLDERS``). ``sample_scenes/`` is there as in a checkout,
and ``out/`` as ``make demo`` leaves it. Each line must exit 0 (or the code ``EXIT_CODES``
gives it) without a traceback; the lines that are not slicemap commands are listed in
``NOT_RUN`` with the reason, and a line that is neither run nor listed fails the test, so a new
example cannot slip past.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: Lines of the README's shell blocks that are not run here, and why.
NOT_RUN = {
    "make demo": "bootstraps .venv and runs scripts/demo.sh: the demo itself, not an example of a command",
    "make test": "bootstraps .venv and runs this very suite",
}

#: Example -> the exit status it documents (default 0).
EXIT_CODES: dict[str, int] = {}

#: Names the README uses for the reader's own files -> how the folder gets one.
#: ("copy", sample scene) or ("run", slicemap arguments that write it).
PLACEHOLDERS = {
    "tree.glb": ("copy", "tree.glb"),
    "walk.gltf": ("anim", None),
    "room.gltf": ("copy", "room.gltf"),
    "room.bin": ("copy", "room.bin"),
    "a.glb": ("copy", "tree.glb"),
    "b.obj": ("copy", "creature.obj"),
    "c.gltf": ("copy", "room.gltf"),  # its buffer is room.bin, beside it
    "scene.obj": ("copy", "creature.obj"),
    "statue.obj": ("copy", "creature.obj"),  # closed, as solid mode and refract need
    "creature.mtl": ("copy", "creature.mtl"),
    "statue.exr": ("run", ["voxelize", "statue.obj", "--mode", "solid", "-r", "64", "-o", "statue.exr"]),
    "creature.exr": ("run", ["voxelize", "sample_scenes/creature.obj", "-o", "creature.exr"]),  # default resolution, as a reader's
    "creature.solid.exr": ("run", ["voxelize", "sample_scenes/creature.obj", "--mode", "solid", "-r", "64",
                                   "-o", "creature.solid.exr"]),
    "chair.binvox": ("run", ["convert", "statue.exr", "chair.binvox"]),
    "statue.vdb": ("run", ["convert", "statue.exr", "statue.vdb"]),
    "photo.png": ("picture", None),
}

#: Stand-ins for the other programs a pipe example names: each reads its stdin to the end.
OTHER_TOOLS = ["other-tool"]


def shell_lines(text: str) -> list[str]:
    """Every command line of the ```sh blocks, continuation lines joined, blank lines dropped."""
    lines = []
    for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M):
        joined = re.sub(r"\\\n\s*", " ", block)
        lines += [line.strip() for line in joined.splitlines() if line.strip()]
    return lines


def command_of(line: str) -> str:
    """The line without its trailing comment (bash's rule: a '#' that starts a word, outside quotes)."""
    quote = None
    for k, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (k == 0 or line[k - 1].isspace()):
            return line[:k].strip()
    return line.strip()


def _folder(tmp: Path) -> dict[str, str]:
    """Fill ``tmp`` with the placeholders, sample_scenes/, out/; the environment to run in."""
    scenes = REPO / "sample_scenes"
    shutil.copytree(scenes, tmp / "sample_scenes", ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    (tmp / "out").mkdir()
    (tmp / "outdir").mkdir()  # until every command creates its -o folder itself (issue 15, item 4)
    bin_dir = tmp / ".bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "slicemap"
    wrapper.write_text(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -m slicemap_cli.cli.main \"$@\"\n")
    wrapper.chmod(0o755)
    for name in OTHER_TOOLS:
        tool = bin_dir / name
        tool.write_text("#!/bin/sh\nexec cat >/dev/null\n")
        tool.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    for name, (kind, what) in PLACEHOLDERS.items():  # in order: statue.exr before chair.binvox
        if kind == "copy":
            shutil.copy(scenes / what, tmp / name)
        elif kind == "anim":  # a generated animated glTF (STEP/CUBICSPLINE, a skin, morph targets)
            from anim_scenes import animated_gltf

            animated_gltf(tmp / name)
        elif kind == "run":
            subprocess.run(["slicemap", "-q", *what], cwd=tmp, env=env, check=True, capture_output=True)
        else:
            from PIL import Image

            Image.new("RGB", (64, 48), (90, 140, 200)).save(tmp / name)
    return env


def test_shell_lines_are_found():
    lines = shell_lines(README.read_text())
    assert any(line.startswith("slicemap voxelize") for line in lines)
    assert any("|" in line for line in lines)
    assert command_of("slicemap info x.exr   # a comment") == "slicemap info x.exr"
    assert command_of("slicemap cull r.gltf --receivers 'floor,wall_*' --json  # the report") == \
        "slicemap cull r.gltf --receivers 'floor,wall_*' --json"


def test_readme_links_resolve():
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README.read_text()):
        if not re.match(r"[a-z]+:", target):
            assert (REPO / target).exists(), f"README links to {target}, which is not in the checkout"


@pytest.mark.slow
@pytest.mark.gl
def test_readme_examples_run_verbatim(tmp_path, gl_ctx):
    env = _folder(tmp_path)
    failures, ran = [], 0
    for line in shell_lines(README.read_text()):
        command = command_of(line)
        if command in NOT_RUN:
            continue
        assert command.startswith("slicemap "), f"README line neither run nor listed in NOT_RUN: {line}"
        result = subprocess.run(["bash", "-o", "pipefail", "-c", command], cwd=tmp_path, env=env,
                                capture_output=True, text=True, timeout=600)
        ran += 1
        want = EXIT_CODES.get(command, 0)
        if result.returncode != want or "Traceback" in result.stderr:
            failures.append(f"{command}\n  exit {result.returncode} (want {want}): {result.stderr.strip()[-400:]}")
    assert not failures, "README examples that fail:\n" + "\n".join(failures)
    assert ran >= 30
