"""`slicemap voxelize` and `slicemap info` from the command line, on real files."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from slicemap_cli import formats
from slicemap_cli.cli.main import COMMANDS

from scenes import write_box_obj
from terminal import stderr_on_a_terminal

SLICEMAP = [sys.executable, "-m", "slicemap_cli.cli.main"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_has_help(invoke, command):
    result = invoke(command, "--help")
    assert result.exit_code == 0
    assert "Usage: " in result.output and "Examples" in result.output


def test_group_help_lists_commands_and_exit_codes(invoke):
    result = invoke("--help")
    assert result.exit_code == 0
    for command in COMMANDS:
        assert command in result.output
    assert "Exit codes" in result.output


@pytest.mark.gl
@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
def test_voxelize_sample_scene_to_each_format(invoke, sample_scenes, tmp_path, ext, gl_ctx):
    out = tmp_path / f"tree.{ext}"
    result = invoke("voxelize", sample_scenes / "tree.glb", "-r", "64", "-o", out)
    assert result.exit_code == 0, result.output
    slicemap = formats.read(out)
    assert slicemap.grid.width == 64 or slicemap.grid.height == 64
    assert slicemap.count() > 0
    assert slicemap.meta["source"] == "tree.glb"
    assert set(slicemap.meta["objects"]) >= {"trunk", "ground", "leaves_0"}


@pytest.mark.gl
def test_exact_bounds_give_exactly_n_cubed(invoke, tmp_path, gl_ctx):
    box = write_box_obj(tmp_path / "box.obj", (0.25, 0.25, 0.25), (0.75, 0.75, 0.75))
    out = tmp_path / "b.npy"
    result = invoke("voxelize", box, "--bounds", "0", "0", "0", "1", "1", "1", "-r", "64", "--mode", "solid", "-o", out)
    assert result.exit_code == 0, result.output
    slicemap = formats.read(out)
    assert slicemap.grid.shape == (64, 64, 64)
    assert np.allclose(slicemap.grid.world_bounds(), [[0, 0, 0], [1, 1, 1]])
    dense = slicemap.to_dense()
    # The box [0.25, 0.75]^3 holds exactly the voxel centres of indices 16..47.
    expected = np.zeros((64, 64, 64), bool)
    expected[16:48, 16:48, 16:48] = True
    assert np.array_equal(dense, expected)


@pytest.mark.gl
def test_depth_rounding_is_announced(invoke, tmp_path, gl_ctx):
    box = write_box_obj(tmp_path / "flat.obj", (0, 0, 0), (1, 1, 0.1))
    result = invoke("voxelize", box, "-r", "100", "-o", tmp_path / "f.exr")
    assert result.exit_code == 0
    assert "depth rounded up from 10 to 32 slices" in result.stderr


@pytest.mark.gl
def test_solid_on_an_open_mesh_warns_and_still_writes(invoke, sample_scenes, tmp_path, gl_ctx):
    out = tmp_path / "room.exr"
    result = invoke("voxelize", sample_scenes / "room.gltf", "--mode", "solid", "-r", "32", "-o", out)
    assert result.exit_code == 0
    assert "not watertight" in result.stderr
    assert out.exists()


@pytest.mark.gl
def test_json_summary(invoke, sample_scenes, tmp_path, gl_ctx):
    out = tmp_path / "c.exr"
    result = invoke("voxelize", sample_scenes / "creature.obj", "--mode", "solid", "-r", "48", "-o", out, "--json")
    assert result.exit_code == 0
    summary = json.loads(result.stdout)
    assert summary["output"] == str(out) and summary["mode"] == "solid"
    assert summary["voxels_set"] == formats.read(out).count() > 0
    assert set(summary["seconds"]) >= {"load", "raster", "write", "total"}


@pytest.mark.gl
def test_cpu_and_gl_backends_write_the_same_bits(invoke, sample_scenes, tmp_path, gl_ctx):
    for backend in ("gl", "cpu"):
        assert invoke("voxelize", sample_scenes / "creature.obj", "-r", "40", "--backend", backend,
                      "-o", tmp_path / f"{backend}.npy").exit_code == 0
    gl_words = formats.read(tmp_path / "gl.npy").words
    cpu_words = formats.read(tmp_path / "cpu.npy").words
    # A handful of tie voxels may differ (see raster_cpu); the bulk must not.
    assert np.count_nonzero(gl_words != cpu_words) <= 0.01 * np.count_nonzero(cpu_words)


@pytest.mark.gl
def test_batch_reports_failures_and_does_the_rest(invoke, sample_scenes, tmp_path, gl_ctx):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    result = invoke("voxelize", sample_scenes / "creature.obj", bad, sample_scenes / "tree.glb",
                    "-r", "32", "-o", out_dir, "--json")
    assert result.exit_code == 1
    summary = json.loads(result.stdout)
    assert summary["failed"] == 1
    assert sorted(p.name for p in out_dir.iterdir()) == ["creature.exr", "tree.exr"]
    assert "broken.glb" in result.stderr and "2 of 3 scenes voxelized" in result.stderr


@pytest.mark.gl
def test_a_broken_first_scene_is_reported_like_the_others(invoke, sample_scenes, tmp_path, gl_ctx):
    """The first scene is read on a thread while the GL context is made: its failure must still
    be one line, in a batch the rest done; alone, exit 1 with no traceback."""
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    out_dir = tmp_path / "out"
    result = invoke("voxelize", bad, sample_scenes / "room.gltf", "--mode", "solid", "-r", "32", "-o", out_dir)
    assert result.exit_code == 1
    assert sorted(p.name for p in out_dir.iterdir()) == ["room.exr"]
    assert "broken.glb" in result.stderr and "1 of 2 scenes voxelized" in result.stderr
    assert "not watertight" in result.stderr  # the second scene's check, done beside its voxelization
    alone = invoke("voxelize", bad, "-r", "32", "-o", tmp_path / "b.npy")
    assert alone.exit_code == 1 and "Traceback" not in alone.stderr
    assert len(alone.stderr.strip().splitlines()) == 1 and "broken.glb" in alone.stderr
    assert not (tmp_path / "b.npy").exists()


@pytest.mark.gl
def test_pipe_exr_through_stdout_into_info(sample_scenes, tmp_path, gl_ctx):
    producer = subprocess.run(SLICEMAP + ["-q", "voxelize", str(sample_scenes / "creature.obj"), "-r", "32",
                                          "-f", "exr", "-o", "-"], capture_output=True, check=True)
    assert producer.stdout[:4] == b"\x76\x2f\x31\x01"
    consumer = subprocess.run(SLICEMAP + ["info", "-", "--json"], input=producer.stdout, capture_output=True, check=True)
    report = json.loads(consumer.stdout)
    assert report["kind"] == "slicemap" and report["voxels_set"] > 0


def test_info_on_a_scene(invoke, sample_scenes):
    result = invoke("info", sample_scenes / "room.gltf", "--json")
    assert result.exit_code == 0
    report = json.loads(result.stdout)
    names = [o["name"] for o in report["objects"]]
    assert {"floor", "table", "lamp", "balloon", "satellite"} <= set(names)
    assert report["triangles"] == sum(o["triangles"] for o in report["objects"])
    text = invoke("info", sample_scenes / "creature.obj")
    assert "watertight:  yes" in text.output


def test_info_on_a_slicemap_counts_independently(invoke, tmp_path):
    from slicemap_cli.grid import Grid
    from slicemap_cli.slicemap import Slicemap

    rng = np.random.default_rng(3)
    dense = rng.random((64, 5, 7)) < 0.3
    grid = Grid.for_bounds([[0, 0, 0], [7, 5, 64]], size=(7, 5, 64))
    Slicemap.from_dense(dense, grid).write(tmp_path / "r.exr")
    report = json.loads(invoke("info", tmp_path / "r.exr", "--json").stdout)
    assert report["voxels_set"] == int(dense.sum())
    assert (report["width"], report["height"], report["slices"]) == (7, 5, 64)


# -- bad input: one line on stderr, documented exit code, no traceback, no output file --------

BAD_SCENES = {
    "missing.obj": None,
    "scene.xyz": b"solid nothing",
    "truncated.glb": b"glTF\x02\x00\x00\x00\xff\x00\x00\x00JSON",
    "bad.gltf": b"{ this is not json",
    "nan.obj": b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "points.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\n",
    "index.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
}


@pytest.mark.parametrize("name", sorted(BAD_SCENES))
def test_bad_scene_gives_one_clean_line(tmp_path, name):
    scene = tmp_path / name
    if BAD_SCENES[name] is not None:
        scene.write_bytes(BAD_SCENES[name])
    out = tmp_path / "out.exr"
    proc = subprocess.run(SLICEMAP + ["voxelize", str(scene), "--backend", "cpu", "-o", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and name in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and list(tmp_path.glob(".*tmp")) == []


@pytest.mark.parametrize("args, phrase", [
    (["-r", "0"], "positive integer"),
    (["--size", "0", "4", "4"], "positive integers"),
    (["--voxel-size", "-1"], "positive number"),
    (["--bounds", "1", "0", "0", "0", "1", "1"], "max >= its min"),
    (["--mode", "fuzzy"], "fuzzy"),
])
def test_absurd_options_are_usage_errors(invoke, tmp_path, args, phrase):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke("voxelize", box, *args, "-o", tmp_path / "o.exr")
    assert result.exit_code == 2
    assert phrase in result.stderr
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("args, phrase", [
    (["--size", "4", "4", "1000000000"], "limit of 65536"),
    (["-r", "60000"], "GiB available"),
])
def test_huge_grids_are_refused_before_allocating(invoke, tmp_path, args, phrase):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke("voxelize", box, "--backend", "cpu", *args, "-o", tmp_path / "o.exr")
    assert result.exit_code == 1
    assert phrase in result.stderr
    assert not (tmp_path / "o.exr").exists()


def test_unreadable_slicemap_is_one_line(tmp_path):
    fake = tmp_path / "fake.exr"
    fake.write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * 20)
    proc = subprocess.run(SLICEMAP + ["info", str(fake)], capture_output=True, text=True)
    assert proc.returncode == 1
    assert len(proc.stderr.strip().splitlines()) == 1 and "fake.exr" in proc.stderr


@pytest.mark.gl
def test_view_dir_and_perspective_grids_from_the_cli(invoke, sample_scenes, tmp_path, gl_ctx):
    out = tmp_path / "light.exr"
    result = invoke("voxelize", sample_scenes / "tree.glb", "--view-dir", "-0.4", "-1", "-0.3", "-r", "64", "-o", out)
    assert result.exit_code == 0, result.output
    grid = formats.read(out).grid
    w_axis = grid.grid_to_world[:3, 2] / np.linalg.norm(grid.grid_to_world[:3, 2])
    assert np.allclose(w_axis, np.array([-0.4, -1, -0.3]) / np.linalg.norm([-0.4, -1, -0.3]))
    out = tmp_path / "spot.npy"
    result = invoke("voxelize", sample_scenes / "room.gltf", "--eye", "2", "3", "1", "--look-at", "0", "0", "0",
                    "--fov", "70", "-r", "64", "-o", out)
    assert result.exit_code == 0, result.output
    spot = formats.read(out)
    assert spot.grid.view["kind"] == "perspective" and spot.count() > 0
    assert "perspective frustum" in invoke("info", out).output


@pytest.mark.parametrize("args, phrase", [
    (["--eye", "1", "1", "1"], "--eye and --look-at go together"),
    (["--near", "1"], "apply to perspective"),
    (["--up", "0", "0", "1"], "--up applies"),
    (["--view-dir", "0", "0", "0"], "not all zero"),
])
def test_view_option_mistakes(invoke, tmp_path, args, phrase):
    box = write_box_obj(tmp_path / "box.obj")
    result = invoke("voxelize", box, "--backend", "cpu", *args, "-o", tmp_path / "o.exr")
    assert result.exit_code in (1, 2)
    assert phrase in result.stderr
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.gl
def test_robust_flag_reports_odd_columns(invoke, tmp_path, gl_ctx):
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.update_faces(np.arange(len(mesh.faces)) >= 4)
    path = tmp_path / "holey.obj"
    mesh.export(path)
    out = tmp_path / "h.exr"
    result = invoke("voxelize", path, "--mode", "solid", "--robust", "-r", "48", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert sum(summary["robust"]["odd_columns"].values()) > 0
    assert "odd number of crossings" in result.stderr
    assert invoke("voxelize", path, "--robust", "-o", out).exit_code == 2


@pytest.mark.gl
def test_jobs_run_a_batch_in_worker_processes(sample_scenes, tmp_path, gl_ctx):
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.run(SLICEMAP + ["voxelize", str(sample_scenes / "tree.glb"), str(sample_scenes / "creature.obj"),
                                      str(tmp_path / "missing.obj"), "-r", "32", "-o", str(out), "--jobs", "2", "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    summary = json.loads(proc.stdout)
    assert [r["input"].rsplit("/", 1)[-1] for r in summary["results"]] == ["tree.glb", "creature.obj", "missing.obj"]
    assert summary["failed"] == 1 and "error" in summary["results"][2]
    assert sorted(p.name for p in out.iterdir()) == ["creature.exr", "tree.exr"]
    # The workers' files are the same bits as a serial run's.
    serial = tmp_path / "serial.exr"
    subprocess.run(SLICEMAP + ["-q", "voxelize", str(sample_scenes / "creature.obj"), "-r", "32", "-o", str(serial)], check=True)
    assert (out / "creature.exr").read_bytes() == serial.read_bytes()


@pytest.mark.gl
@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
def test_same_input_and_options_give_byte_identical_files(sample_scenes, tmp_path, ext, gl_ctx):
    paths = []
    for n in range(2):
        target = tmp_path / f"run{n}" / f"tree.{ext}"
        target.parent.mkdir()
        subprocess.run(SLICEMAP + ["-q", "voxelize", str(sample_scenes / "tree.glb"), "--mode", "solid", "-r", "64",
                                   "-o", str(target)], check=True)
        paths.append(target)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    if ext != "exr":
        sidecars = [p.with_name(p.name + ".json").read_bytes() for p in paths]
        assert sidecars[0] == sidecars[1]


@pytest.mark.gl
def test_backend_auto_picks_cpu_on_a_software_rasterizer(invoke, sample_scenes, tmp_path, gl_ctx):
    from slicemap_cli import gl

    out = tmp_path / "a.exr"
    result = invoke("voxelize", sample_scenes / "creature.obj", "--backend", "auto", "-r", "32", "-o", out, "--json")
    assert result.exit_code == 0
    expected = "cpu" if gl.is_software(gl_ctx) else "gl"
    assert json.loads(result.stdout)["backend"] == expected


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the worker processes")
def test_a_killed_worker_fails_its_scene_and_leaves_no_partial_file(tmp_path):
    import signal
    import time

    box = write_box_obj(tmp_path / "box.obj")
    scenes = []
    for n in range(2):
        scene = tmp_path / f"s{n}.obj"
        scene.write_bytes(box.read_bytes())
        scenes.append(str(scene))
    out = tmp_path / "out"
    out.mkdir()
    # Big enough grids that the workers are still busy when one is killed.
    proc = subprocess.Popen(SLICEMAP + ["-q", "voxelize", *scenes, "--backend", "cpu", "--size", "1024", "1024", "1024",
                                        "-f", "npy", "-o", str(out), "--jobs", "2", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    workers: list[int] = []
    while time.time() < deadline and len(workers) < 2:
        workers = [c for c in _children(proc.pid) if "spawn" in Path(f"/proc/{c}/cmdline").read_text()]
        time.sleep(0.05)
    assert workers, "no worker process appeared"
    time.sleep(0.5)
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr
    summary = json.loads(stdout)
    assert summary["failed"] >= 1 and any("worker process died" in r.get("error", "") for r in summary["results"])
    for result in summary["results"]:
        target = out / (Path(result["input"]).stem + ".npy")
        if "error" in result:
            assert not target.exists()
        else:  # a finished scene is whole
            assert target.stat().st_size == 1024 * 1024 * 1024 // 8 + 128
    assert list(out.glob(".*.tmp")) == []


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_progress_bars_only_on_a_terminal(sample_scenes, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    args = SLICEMAP + ["voxelize", str(sample_scenes / "creature.obj"), str(sample_scenes / "tree.glb"),
                       "--backend", "cpu", "-r", "16", "-o", str(out)]
    code, on_terminal = stderr_on_a_terminal(args)
    assert code == 0
    assert "voxelizing 2 scenes" in on_terminal and "100%" in on_terminal
    piped = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert piped.returncode == 0 and "voxelizing 2 scenes" not in piped.stderr
    quiet = subprocess.run(SLICEMAP[:3] + ["-q"] + args[3:], capture_output=True, text=True, timeout=120)
    assert quiet.returncode == 0 and quiet.stderr == ""


@pytest.mark.gl
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
@pytest.mark.parametrize("command", ["shadow", "refract", "view", "cull"])
def test_renders_show_their_stages_on_a_terminal(sample_scenes, tmp_path, command, gl_ctx):
    png = str(tmp_path / "r.png")
    args = {
        "shadow": ["shadow", str(sample_scenes / "tree.glb"), "-o", png, "--size", "64", "48", "--light-resolution", "64"],
        "refract": ["refract", str(sample_scenes / "creature.obj"), "-o", png, "--size", "64", "48", "-r", "48"],
        "view": ["view", str(sample_scenes / "creature.obj"), "-o", png, "--size", "64", "48"],
        "cull": ["cull", str(sample_scenes / "room.gltf"), "--receivers", "floor,wall_*", "--size", "64", "48",
                 "--light-resolution", "64", "--render", png],
    }[command]
    code, on_terminal = stderr_on_a_terminal(SLICEMAP + args)
    assert code == 0, on_terminal
    assert f"{command}  [" in on_terminal and "100%" in on_terminal
    piped = subprocess.run(SLICEMAP + args, capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and "100%" not in piped.stderr


@pytest.mark.gl
def test_json_names_the_gl_path(invoke, sample_scenes, tmp_path, monkeypatch):
    from slicemap_cli.voxelize import SCAN_ENV

    seen = {}
    for path in ("raster", "compute"):
        monkeypatch.setenv(SCAN_ENV, path)
        for mode in ("solid", "conservative"):
            out = tmp_path / f"{path}-{mode}.exr"
            result = invoke("voxelize", sample_scenes / "creature.obj", "--mode", mode, "-r", "32", "-o", out, "--json")
            assert result.exit_code == 0, result.output
            seen[path, mode] = json.loads(result.stdout)["gl_path"]
    # conservative mode takes its compute shader whatever the variable says
    assert seen == {("raster", "solid"): "raster", ("compute", "solid"): "compute",
                    ("raster", "conservative"): "compute", ("compute", "conservative"): "compute"}
    result = invoke("voxelize", sample_scenes / "creature.obj", "--backend", "cpu", "-r", "32", "-o",
                    tmp_path / "cpu.exr", "--json")
    assert json.loads(result.stdout)["gl_path"] is None


def test_memory_budget_from_the_environment_refuses_a_grid_beyond_it(invoke, sample_scenes, tmp_path, monkeypatch):
    monkeypatch.setenv("SLICEMAP_MEMORY_MIB", "1")
    out = tmp_path / "big.npy"
    result = invoke("voxelize", sample_scenes / "creature.obj", "-r", "512", "--backend", "cpu", "-o", out)
    assert result.exit_code == 1
    assert "GiB available" in result.stderr and "smaller --resolution" in result.stderr
    assert not out.exists()
    monkeypatch.setenv("SLICEMAP_MEMORY_MIB", "lots")
    result = invoke("voxelize", sample_scenes / "creature.obj", "-r", "16", "--backend", "cpu", "-o", out)
    assert result.exit_code == 1 and "SLICEMAP_MEMORY_MIB" in result.stderr and not out.exists()
