"""Issue 15's rules for every command's files: no command writes over its own inputs, -o
folders are made, '-' streams where it can and is refused by name where it cannot, the
extension decides the format, binary never goes to a terminal.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from slicemap_cli.grid import Grid
from slicemap_cli.slicemap import Slicemap


def small_slicemap(**meta: str) -> Slicemap:
    grid = Grid.for_bounds([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], axis="z", resolution=8)
    dense = np.zeros(grid.shape, dtype=bool)
    dense[2:5, 1:6, 3:7] = True
    sm = Slicemap.from_dense(dense, grid)
    sm.meta.update(meta)
    return sm


@pytest.fixture
def creature(tmp_path: Path, sample_scenes: Path) -> Path:
    for name in ("creature.obj", "creature.mtl"):
        shutil.copy(sample_scenes / name, tmp_path / name)
    return tmp_path / "creature.obj"


def assert_refused(result, *names: str) -> None:
    assert result.exit_code == 1, result.output
    line = result.output.strip().splitlines()[-1]
    assert line.startswith("Error: "), line
    assert "own input" in line or "input's source" in line or "buffer" in line, line
    for name in names:
        assert name in line, (name, line)
    assert "Traceback" not in result.output


# -- item 1: no command writes over one of its own inputs ------------------------------------


def test_refuse_overwrite_resolves_links_and_dot_paths(tmp_path: Path) -> None:
    from slicemap_cli.io.paths import OverwriteError, refuse_overwrite

    source = tmp_path / "in.exr"
    source.write_bytes(b"x")
    (tmp_path / "link.exr").symlink_to(source)
    os.link(source, tmp_path / "hard.exr")
    refuse_overwrite([("IN", source)], [("OUT", tmp_path / "other.exr"), ("JSON", "-")])
    for alias in (tmp_path / "." / "in.exr", tmp_path / "link.exr", tmp_path / "hard.exr"):
        with pytest.raises(OverwriteError, match="is the input IN"):
            refuse_overwrite([("IN", source)], [("OUT", alias)])
    with pytest.raises(OverwriteError, match="same file"):
        refuse_overwrite([], [("-o", tmp_path / "a.png"), ("--maps", tmp_path / "a.png")])


def test_convert_refuses_to_write_over_its_input(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    small_slicemap().write("statue.exr")
    before = Path("statue.exr").read_bytes()
    assert_refused(invoke("convert", "statue.exr", "./statue.exr", "-f", "exr"), "statue.exr", "IN", "OUT")
    assert Path("statue.exr").read_bytes() == before


def test_convert_refuses_to_write_over_a_sidecar_input(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    small_slicemap().write("statue.npy")
    before = Path("statue.npy.json").read_bytes()
    assert_refused(invoke("convert", "statue.npy", "statue.npy.json", "-f", "ply"), "statue.npy.json")
    assert Path("statue.npy.json").read_bytes() == before


def test_readme_convert_example_does_not_destroy_the_scene(invoke, creature: Path, monkeypatch) -> None:
    """The README case: the .exr was voxelized from statue.obj, and convert's OUT is statue.obj."""
    monkeypatch.chdir(creature.parent)
    before = creature.read_bytes()
    assert invoke("voxelize", "creature.obj", "-r", "16", "-o", "creature.exr", "--backend", "cpu").exit_code == 0
    result = invoke("convert", "creature.exr", "creature.obj")
    assert_refused(result, "creature.obj", "creature.exr")
    assert creature.read_bytes() == before


def test_voxelize_refuses_to_write_over_its_scene(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    before = creature.read_bytes()
    assert_refused(invoke("voxelize", "creature.obj", "-o", "creature.obj", "-f", "exr"), "SCENE", "-o")
    assert creature.read_bytes() == before


def test_voxelize_batch_refuses_two_scenes_onto_one_file(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    os.mkdir("more")
    shutil.copy("creature.obj", "more/creature.obj")
    result = invoke("voxelize", "creature.obj", "more/creature.obj", "-o", "out/")
    assert result.exit_code == 1 and "same file" in result.output
    assert not Path("out/creature.exr").exists()


def test_view_refuses_to_write_over_its_input(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("pic.png").write_bytes(b"not a slicemap")
    assert_refused(invoke("view", "pic.png", "-o", "pic.png", "-f", "exr"), "IN", "-o")
    assert Path("pic.png").read_bytes() == b"not a slicemap"


def test_shadow_refuses_to_write_over_its_slicemap(invoke, tmp_path: Path, monkeypatch, sample_scenes) -> None:
    monkeypatch.chdir(tmp_path)
    shutil.copy(sample_scenes / "tree.glb", "tree.glb")
    Path("light.exr").write_bytes(b"saved maps")
    result = invoke("shadow", "tree.glb", "--slicemap", "light.exr", "--maps", "light.exr")
    assert_refused(result, "--maps", "--slicemap")
    assert Path("light.exr").read_bytes() == b"saved maps"


def test_gltf_buffers_count_as_inputs(invoke, tmp_path: Path, monkeypatch, sample_scenes) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("room.gltf", "room.bin"):
        shutil.copy(sample_scenes / name, name)
    before = Path("room.bin").read_bytes()
    result = invoke("voxelize", "room.gltf", "-o", "room.bin", "-f", "exr")
    assert_refused(result, "room.bin", "buffer")
    assert Path("room.bin").read_bytes() == before


def test_obj_material_library_and_textures_count_as_inputs(invoke, tmp_path: Path, monkeypatch, sample_scenes) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("creature.obj", "creature.mtl"):
        shutil.copy(sample_scenes / name, name)
    with open("creature.mtl", "a") as mtl:
        mtl.write("map_Kd -s 1 1 1 skin.png\n")
    Path("skin.png").write_bytes(b"a texture")
    before = Path("creature.mtl").read_bytes()
    assert_refused(invoke("voxelize", "creature.obj", "-o", "creature.mtl", "-f", "exr"), "creature.mtl", "material library")
    assert Path("creature.mtl").read_bytes() == before
    assert_refused(invoke("voxelize", "creature.obj", "-o", "skin.png", "-f", "exr"), "skin.png", "texture")
    assert Path("skin.png").read_bytes() == b"a texture"


# -- item 4: -o FOLDER is made like mkdir -p ---------------------------------------------------


def test_voxelize_batch_makes_the_output_folder(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    shutil.copy("creature.obj", "second.obj")
    result = invoke("voxelize", "creature.obj", "second.obj", "-r", "16", "--backend", "cpu", "-o", "out/deep/")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in Path("out/deep").iterdir()) == ["creature.exr", "second.exr"]


def test_voxelize_one_scene_into_a_new_folder(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    result = invoke("voxelize", "creature.obj", "-r", "16", "--backend", "cpu", "-o", "new/")
    assert result.exit_code == 0, result.output
    assert Path("new/creature.exr").is_file()


def test_voxelize_batch_refuses_a_file_as_the_folder(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    Path("taken").write_bytes(b"mine")
    result = invoke("voxelize", "creature.obj", "creature.obj", "-o", "taken")
    assert result.exit_code == 2 and "this is a file" in result.output
    assert Path("taken").read_bytes() == b"mine"


# -- item 3: '-' and extensions, the same rule for every command ------------------------------

EXR_MAGIC = b"\x76\x2f\x31\x01"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"


@pytest.fixture
def creature_exr(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    small_slicemap().write("creature.exr")
    return tmp_path / "creature.exr"


def test_voxelize_to_stdout_needs_no_format(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    result = invoke("voxelize", "creature.obj", "-r", "16", "--backend", "cpu", "-o", "-")
    assert result.exit_code == 0, result.output
    assert result.stdout_bytes.startswith(EXR_MAGIC)
    assert not Path("-").exists()


def test_voxelize_refuses_a_sidecar_format_on_stdout_at_once(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    result = invoke("voxelize", "creature.obj", "-f", "npy", "-o", "-")
    assert result.exit_code == 2
    assert ".npy cannot be streamed" in result.output and "streams: .exr" in result.output


def test_view_writes_png_to_stdout_and_jpeg_by_extension(invoke, creature_exr: Path) -> None:
    result = invoke("view", "creature.exr", "-o", "-", "--size", "64", "48")
    assert result.exit_code == 0, result.output
    assert result.stdout_bytes.startswith(PNG_MAGIC)
    assert not Path("-").exists()
    assert invoke("view", "creature.exr", "-o", "v.jpg", "--size", "64", "48").exit_code == 0
    assert Path("v.jpg").read_bytes().startswith(JPEG_MAGIC)


def test_shadow_writes_jpeg_for_a_jpg_name_and_png_to_stdout(invoke, tmp_path: Path, monkeypatch,
                                                             sample_scenes: Path) -> None:
    monkeypatch.chdir(tmp_path)
    shutil.copy(sample_scenes / "tree.glb", "tree.glb")
    small = ("--size", "64", "48", "--light-resolution", "64")
    assert invoke("shadow", "tree.glb", "-o", "s.jpg", *small).exit_code == 0
    assert Path("s.jpg").read_bytes().startswith(JPEG_MAGIC)
    result = invoke("shadow", "tree.glb", "-o", "-", *small)
    assert result.exit_code == 0, result.output
    assert result.stdout_bytes.startswith(PNG_MAGIC) and not Path("-").exists()


@pytest.mark.parametrize("args, option", [
    (("view", "creature.exr", "-o", "v.bmp"), "-o"),
    (("shadow", "creature.exr", "-o", "s.tif"), "-o"),
    (("cull", "creature.exr", "--render", "c.gif"), "--render"),
])
def test_pictures_of_an_unknown_kind_are_refused_naming_the_kinds(invoke, creature_exr, args, option) -> None:
    result = invoke(*args)
    assert result.exit_code == 2
    assert option in result.output and ".png, .jpg, .jpeg" in result.output


@pytest.mark.parametrize("args, option", [
    (("shadow", "tree.glb", "--maps", "-"), "--maps"),
    (("shadow", "tree.glb", "--save-slicemap", "-"), "--save-slicemap"),
    (("refract", "tree.glb", "-o", "r.png", "--thickness", "-"), "--thickness"),
    (("cull", "tree.glb", "--report", "-"), "--report"),
    (("cull", "tree.glb", "--volumes", "-"), "--volumes"),
])
def test_outputs_that_cannot_stream_refuse_dash_by_name(invoke, tmp_path, monkeypatch, args, option) -> None:
    monkeypatch.chdir(tmp_path)
    result = invoke(*args)
    assert result.exit_code == 2, result.output
    assert option in result.output and "'-' (stdout) is not supported" in result.output
    assert not Path("-").exists()


def test_two_things_on_stdout_are_a_usage_error(invoke, creature_exr: Path) -> None:
    result = invoke("view", "creature.exr", "-o", "-", "--json")
    assert result.exit_code == 2 and "both write to stdout" in result.output


@pytest.fixture
def terminal(monkeypatch):
    """stdin and stdout look like a terminal to the stdio rule."""
    from slicemap_cli.io import registry

    monkeypatch.setattr(registry, "_isatty", lambda stream: True)
    yield
    registry.allow_terminal(False)


@pytest.mark.parametrize("args", [
    ("voxelize", "creature.obj", "-o", "-"),
    ("convert", "creature.exr", "-", "-f", "binvox"),
    ("view", "creature.exr", "-o", "-"),
])
def test_binary_is_not_written_to_a_terminal(invoke, creature_exr: Path, terminal, args) -> None:
    result = invoke(*args)
    assert result.exit_code == 1
    assert "<stdout>: is a terminal" in result.output and "--force-tty" in result.output
    assert result.stdout_bytes == b""


def test_force_tty_writes_to_a_terminal_after_all(invoke, creature_exr: Path, terminal) -> None:
    result = invoke("convert", "creature.exr", "-", "-f", "binvox", "--force-tty")
    assert result.exit_code == 0, result.output
    assert result.stdout_bytes.startswith(b"#binvox")


@pytest.mark.parametrize("command", ["info", "view", "volume", "convert"])
def test_dash_from_a_terminal_is_refused_at_once(invoke, tmp_path, monkeypatch, terminal, command) -> None:
    monkeypatch.chdir(tmp_path)
    args = {"info": ("info", "-"), "view": ("view", "-", "-o", "v.png"), "volume": ("volume", "-"),
            "convert": ("convert", "-", "x.exr")}[command]
    result = invoke(*args)
    assert result.exit_code == 1
    assert "<stdin>: is a terminal" in result.output and "--force-tty" in result.output


# -- item 5: voxelize writes every format convert writes ---------------------------------------


@pytest.mark.parametrize("ext", [".binvox", ".vox", ".npz", ".ply", ".obj", ".glb"])
def test_voxelize_writes_convert_formats_as_convert_does(invoke, creature: Path, monkeypatch, ext) -> None:
    monkeypatch.chdir(creature.parent)
    common = ("-r", "24", "--backend", "cpu")
    assert invoke("voxelize", "creature.obj", *common, "-o", f"direct{ext}").exit_code == 0
    assert invoke("voxelize", "creature.obj", *common, "-o", "via.exr").exit_code == 0
    assert invoke("convert", "via.exr", f"via{ext}").exit_code == 0
    assert Path(f"direct{ext}").read_bytes() == Path(f"via{ext}").read_bytes()


def test_voxelize_writes_a_dense_array(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    assert invoke("voxelize", "creature.obj", "-r", "24", "--backend", "cpu", "-f", "dense").exit_code == 0
    dense = np.load("creature.npy")
    assert dense.dtype == bool and dense.any() and not Path("creature.npy.json").exists()


def test_voxelize_refuses_an_unknown_extension_before_work(invoke, creature: Path, monkeypatch) -> None:
    monkeypatch.chdir(creature.parent)
    result = invoke("voxelize", "creature.obj", "-o", "c.txt")
    assert result.exit_code == 1 and "'.txt'" in result.output and ".binvox" in result.output
    assert "voxels set" not in result.output


def test_convert_of_a_scene_says_how_to_voxelize_it(invoke, tmp_path: Path, monkeypatch, sample_scenes) -> None:
    monkeypatch.chdir(tmp_path)
    shutil.copy(sample_scenes / "tree.glb", "tree.glb")
    result = invoke("convert", "tree.glb", "x.binvox")
    assert result.exit_code == 1
    assert "slicemap voxelize tree.glb -o x.binvox" in result.output
    assert "unknown input format" not in result.output


# -- item 6: our own .npy told apart from a dense array; a perspective grid's frame ----------


def test_convert_refuses_our_npy_read_as_dense(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    small_slicemap().write("c.npy")
    result = invoke("convert", "c.npy", "x.exr", "--from", "dense")
    assert result.exit_code == 1
    assert "is a slicemap file" in result.output and "without --from dense" in result.output
    assert not Path("x.exr").exists()


def test_a_dense_npy_without_sidecar_points_to_from_dense(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    np.save("d.npy", np.ones((4, 4, 4), dtype=bool))
    result = invoke("convert", "d.npy", "x.exr")
    assert result.exit_code == 1 and "--from dense" in result.output
    assert invoke("convert", "d.npy", "x.exr", "--from", "dense").exit_code == 0


def test_perspective_to_dense_says_it_loses_the_frame(invoke, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    grid = Grid.for_perspective((2.0, 2.0, 2.0), (0.0, 0.0, 0.0), 60.0, near=1.0, far=4.0, resolution=8)
    dense = np.zeros(grid.shape, dtype=bool)
    dense[3:5, 2:6, 2:6] = True
    Slicemap.from_dense(dense, grid).write("p.exr")
    result = invoke("convert", "p.exr", "p.npy", "-f", "dense")
    assert result.exit_code == 0, result.output
    assert "keeps no frame" in result.output and "perspective" in result.output and ".npz" in result.output
    kept = invoke("convert", "p.exr", "p.npz")
    assert kept.exit_code == 0 and "keeps no frame" not in kept.output


# -- item 14: summaries say what was written and what was read ---------------------------------


@pytest.mark.parametrize("out", ["r.binvox", "r.exr"])
def test_convert_resample_summary_counts_what_the_file_holds(invoke, tmp_path: Path, monkeypatch, out) -> None:
    from slicemap_cli import exchange, formats

    monkeypatch.chdir(tmp_path)
    grid = Grid.for_perspective((2.0, 2.0, 2.0), (0.0, 0.0, 0.0), 60.0, near=1.0, far=4.0, resolution=8)
    dense = np.zeros(grid.shape, dtype=bool)
    dense[3:5, 2:6, 2:6] = True
    source = Slicemap.from_dense(dense, grid)
    source.write("p.exr")
    result = invoke("convert", "p.exr", out, "--resample")
    assert result.exit_code == 0, result.output
    held = (formats.read(out) if out.endswith(".exr") else exchange.read(out)).count()
    assert held != source.count()
    summary = [line for line in result.output.splitlines() if "-> " + out in line][-1]
    assert f"{held} voxels set ({source.count()} in p.exr)" in summary


def test_shadow_from_saved_maps_says_so(invoke, tmp_path: Path, monkeypatch, sample_scenes) -> None:
    import json

    monkeypatch.chdir(tmp_path)
    shutil.copy(sample_scenes / "tree.glb", "tree.glb")
    small = ("--size", "64", "48")
    saved = invoke("shadow", "tree.glb", "--save-slicemap", "light.exr", "--light-resolution", "64", "-o", "a.png",
                   *small, "--json")
    assert saved.exit_code == 0, saved.output
    assert json.loads(saved.stdout)["slicemaps_read"] == []
    result = invoke("shadow", "tree.glb", "--slicemap", "light.exr", "-o", "b.png", *small, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["slicemaps_read"] == ["light.exr", "light.layer1.exr"]
    assert "light maps read from light.exr, light.layer1.exr" in result.stderr


# -- item 16: the progress bar gives its line back; long conversions show one -----------------


def on_terminal(args: list[str], cwd: Path) -> bytes:
    """Run ``slicemap ARGS`` with stdin, stdout and stderr on a pseudo-terminal; all it wrote."""
    import pty
    import subprocess
    import sys

    master, slave = pty.openpty()
    process = subprocess.Popen([sys.executable, "-m", "slicemap_cli.cli.main", *args], cwd=cwd,
                               stdin=slave, stdout=slave, stderr=slave, env=dict(os.environ))
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the terminal is closed once the process ends
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    assert process.wait(timeout=300) == 0, b"".join(chunks).decode(errors="replace")
    return b"".join(chunks)


def visible_lines(raw: bytes) -> list[str]:
    """What a terminal shows: per line, the text after the last carriage return or erase."""
    import re

    text = re.sub(r"\x1b\[\?25[hl]", "", raw.decode(errors="replace")).replace("\r\n", "\n")
    lines = []
    for line in text.split("\n"):
        line = re.split(r"\r|\x1b\[K", line)[-1]
        lines.append(line)
    return [line for line in lines if line.strip()]


def test_bar_is_erased_before_log_lines(monkeypatch) -> None:
    import io
    import logging

    from slicemap_cli.cli import options

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    screen = Terminal()
    monkeypatch.setattr("sys.stderr", screen)
    logger = logging.getLogger("slicemap")
    handler = logging.StreamHandler(screen)
    logger.addHandler(handler)
    before = logger.level
    logger.setLevel(logging.INFO)
    try:
        with options.progress_bar("working") as progress:
            progress(1, 4)
            logger.info("slicemap: in the middle")
            progress(4, 4)
        logger.info("slicemap: after")
    finally:
        logger.removeHandler(handler)
        logger.setLevel(before)
    shown = visible_lines(screen.getvalue().encode())
    assert shown == ["slicemap: in the middle", "slicemap: after"], shown


def test_convert_shows_progress_on_a_terminal_and_leaves_none(tmp_path: Path) -> None:
    small_slicemap().write(str(tmp_path / "c.exr"))
    raw = on_terminal(["convert", "c.exr", "c.obj"], tmp_path)
    assert b"converting c.exr" in raw and b"100%" in raw  # the writer reports as it goes (exchange.base.Meter)
    shown = visible_lines(raw)
    assert len(shown) == 1 and shown[0].startswith("slicemap: c.exr (exr) -> c.obj (obj)"), shown
