"""`slicemap check` and the check library: claims that hold pass, broken voxelizations fail."""
from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from slicemap_cli import formats
from slicemap_cli.voxelize.check import check, check_conservative, check_rules, first_voxels, surface_holes
from slicemap_cli.errors import SlicemapError
from slicemap_cli.grid import Grid
from slicemap_cli.voxelize.cpu import voxelize_cpu
from slicemap_cli.scene import Scene, load_scene

from scenes import box_scene

vox = importlib.import_module("slicemap_cli.voxelize")  # the module, not the re-exported function


def triangles(scene: Scene, grid: Grid) -> np.ndarray:
    vertices, faces = vox.grid_triangles(scene, grid)
    return vertices.astype(np.float64)[faces]


def set_bit(words: np.ndarray, i: int, j: int, k: int, value: bool) -> np.ndarray:
    words = words.copy()
    bit = np.uint32(1 << (k % 32))
    if value:
        words[k // 32, j, i] |= bit
    else:
        words[k // 32, j, i] &= ~bit
    return words


# -- the library, on CPU words (no GL needed) -----------------------------------------------


def test_first_voxels_are_ordered_by_slice_then_row_then_column():
    words = np.zeros((2, 4, 5), np.uint32)
    for i, j, k in [(4, 0, 40), (1, 3, 2), (3, 1, 2), (0, 0, 33), (2, 2, 0)]:
        words = set_bit(words, i, j, k, True)
    assert first_voxels(words, 10).tolist() == [[2, 2, 0], [3, 1, 2], [1, 3, 2], [0, 0, 33], [4, 0, 40]]
    assert first_voxels(words, 2).tolist() == [[2, 2, 0], [3, 1, 2]]
    assert first_voxels(np.zeros_like(words), 3).shape == (0, 3)


def test_box_surface_holes_are_its_edge_on_sides():
    # Faces on voxel boundaries touch the voxels on both sides: the exact set is i 1..10,
    # j 2..7, k 3..20 minus the voxels clear of every face, i 3..8, j 4..5, k 5..18
    # (1080 - 168 = 912); the paper's surface mode sets only the two faces seen face-on,
    # 2 x 8 x 4 = 64 voxels.
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    scene = box_scene([2, 3, 4], [10, 7, 20])
    tris = triangles(scene, grid)
    surface = voxelize_cpu(tris, 16, 16, 32, "surface")
    holes = surface_holes(tris, grid, surface)
    assert holes == {"set_exact": 912, "holes": 848, "recall": 64 / 912, "outside_exact": 0}


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_rules_check_passes_on_the_cpu_words_and_lists_a_flipped_voxel(sample_scenes, mode):
    scene = load_scene(sample_scenes / "creature.obj")
    grid = Grid.for_bounds(scene.bounds(), resolution=40)
    tris = triangles(scene, grid)
    words = voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode)
    report = check(tris, grid, words, mode)
    assert report["ok"] and report["disagreements"] == 0 and report["first_disagreements"] == []
    assert report["voxels"] == grid.width * grid.height * grid.depth and report["set"] == report["set_cpu"] > 0
    # Voxel (0, 0, 0) is a corner of the bounds: empty and no tie on this mesh.
    broken = set_bit(words, 0, 0, 0, True)
    report = check(tris, grid, broken, mode)
    assert not report["ok"] and report["disagreements"] == 1
    (voxel,) = report["first_disagreements"]
    assert (voxel["i"], voxel["j"], voxel["k"], voxel["gl"], voxel["cpu"]) == (0, 0, 0, 1, 0)
    assert np.allclose(voxel["world"], scene.bounds()[0] + 0.5 * grid.voxel_size)


def test_conservative_check_counts_missed_and_extra_voxels():
    grid = Grid.for_bounds([[0, 0, 0], [16, 16, 32]], size=(16, 16, 32))
    tris = triangles(box_scene([2, 3, 4], [10, 7, 20]), grid)
    surface = voxelize_cpu(tris, 16, 16, 32, "surface")
    # The paper's surface voxels plus one stray voxel: recall 64/912, precision 64/65.
    words = set_bit(surface, 15, 15, 31, True)
    report = check_conservative(tris, grid, words, show=3)
    assert not report["ok"]
    assert (report["set"], report["set_exact"], report["missed"], report["extra"]) == (65, 912, 848, 1)
    assert report["recall"] == 64 / 912 and report["precision"] == 64 / 65
    # first missed by slice: k = 3 is the shell layer below the near face, i 1..10 x j 2..7
    assert [(v["i"], v["j"], v["k"], v["gl"], v["exact"]) for v in report["first_missed"]] == [
        (1, 2, 3, 0, 1), (2, 2, 3, 0, 1), (3, 2, 3, 0, 1)]
    assert [(v["i"], v["j"], v["k"]) for v in report["first_extra"]] == [(15, 15, 31)]
    assert np.allclose(report["first_extra"][0]["world"], [15.5, 15.5, 31.5])


def test_check_rejects_words_of_another_grid_and_unknown_modes():
    grid = Grid.for_bounds([[0, 0, 0], [8, 8, 32]], size=(8, 8, 32))
    tris = np.zeros((0, 3, 3))
    with pytest.raises(SlicemapError, match="shape"):
        check_rules(tris, grid, np.zeros((1, 8, 9), np.uint32), "surface")
    with pytest.raises(SlicemapError, match="unknown mode"):
        check(tris, grid, np.zeros((1, 8, 8), np.uint32), "volume")


# -- the command, on GL ------------------------------------------------------------------------


@pytest.mark.gl
@pytest.mark.parametrize("name", ["tree.glb", "creature.obj", "room.gltf"])
@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
def test_check_passes_on_sample_scenes(invoke, sample_scenes, gl_ctx, name, mode):
    result = invoke("check", sample_scenes / name, "-r", "40", "--mode", mode)
    assert result.exit_code == 0, result.output
    if mode == "conservative":
        assert "recall:        1.000000 (0 missed)" in result.output
    else:
        assert "disagreements: 0 outside the ties" in result.output
    assert "result:        ok" in result.output
    assert ("holes:" in result.output) == (mode == "surface")


@pytest.mark.gl
def test_check_json_agrees_with_voxelize_output_files(invoke, sample_scenes, tmp_path, gl_ctx):
    # The numbers check prints, against files `voxelize` writes on each backend.
    scene_path = sample_scenes / "creature.obj"
    result = invoke("check", scene_path, "-r", "48", "--mode", "conservative", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["ok"] and report["recall"] == 1.0 and report["missed"] == 0
    counts = {}
    for backend in ("gl", "cpu"):
        out = tmp_path / f"{backend}.npy"
        made = invoke("voxelize", scene_path, "-r", "48", "--mode", "conservative", "--backend", backend, "-o", out)
        assert made.exit_code == 0, made.output
        counts[backend] = formats.read(out)
    assert report["grid"] == [counts["gl"].grid.width, counts["gl"].grid.height, counts["gl"].grid.depth]
    assert report["set"] == counts["gl"].count() and report["set_exact"] == counts["cpu"].count()
    both = int(np.unpackbits((counts["gl"].words & counts["cpu"].words).view(np.uint8)).sum())
    assert report["precision"] == both / report["set"] >= 0.98


@pytest.mark.gl
def test_check_fails_with_exit_1_and_lists_the_missed_voxel(invoke, sample_scenes, gl_ctx, monkeypatch):
    # A GL result with one voxel dropped: the first touched voxel (by slice, row, column).
    scene_path = sample_scenes / "creature.obj"
    real = vox.voxelize
    dropped = {}

    def lossy(scene, grid, **kwargs):
        slicemap = real(scene, grid, **kwargs)
        i, j, k = first_voxels(slicemap.words, 1)[0]
        dropped.update(ijk=(int(i), int(j), int(k)), grid=grid)
        slicemap.words[:] = set_bit(slicemap.words, i, j, k, False)
        return slicemap

    monkeypatch.setattr(vox, "voxelize", lossy)
    result = invoke("check", scene_path, "-r", "32", "--mode", "conservative", "--json")
    assert result.exit_code == 1
    assert "check failed: 1 voxels touched by a triangle are not set" in result.stderr
    report = json.loads(result.stdout)
    assert not report["ok"] and report["missed"] == 1 and report["recall"] < 1.0
    (missed,) = report["first_missed"]
    assert (missed["i"], missed["j"], missed["k"]) == dropped["ijk"] and (missed["gl"], missed["exact"]) == (0, 1)
    centre = dropped["grid"].to_world(np.array([dropped["ijk"]]) + 0.5)[0]
    assert np.allclose(missed["world"], centre)

    text = invoke("check", scene_path, "-r", "32", "--mode", "conservative")
    assert text.exit_code == 1
    assert "first missed voxels (i, j, k):\n  ({}, {}, {}) at".format(*dropped["ijk"]) in text.stdout
    assert "result:        FAILED" in text.stdout


@pytest.mark.gl
def test_check_surface_fails_on_a_stray_voxel(invoke, sample_scenes, gl_ctx, monkeypatch):
    real = vox.voxelize

    def stray(scene, grid, **kwargs):
        slicemap = real(scene, grid, **kwargs)
        slicemap.words[:] = set_bit(slicemap.words, 0, 0, 0, True)
        return slicemap

    monkeypatch.setattr(vox, "voxelize", stray)
    result = invoke("check", sample_scenes / "creature.obj", "-r", "32")
    assert result.exit_code == 1
    assert "check failed: 1 voxels differ from the CPU rules outside the tie mask" in result.stderr
    assert "  (0, 0, 0) at" in result.stdout and "gl 1, cpu 0" in result.stdout


@pytest.mark.gl
def test_check_conservative_on_the_stanford_bunny(invoke, shared_scenes, gl_ctx):
    result = invoke("check", shared_scenes / "classic" / "stanford-bunny.obj", "-r", "64",
                    "--mode", "conservative", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["recall"] == 1.0 and report["precision"] >= 0.98 and report["set_exact"] > 10000


def test_check_usage_errors(invoke, sample_scenes):
    result = invoke("check", sample_scenes / "creature.obj", "-n", "-1")
    assert result.exit_code == 2 and "must be >= 0" in result.output
    result = invoke("check", sample_scenes / "creature.obj", "--mode", "volume")
    assert result.exit_code == 2 and "Invalid value for '--mode'" in result.output


@pytest.mark.gl
def test_check_conservative_refuses_perspective_grids(invoke, sample_scenes, gl_ctx):
    result = invoke("check", sample_scenes / "creature.obj", "--mode", "conservative",
                    "--eye", "3", "3", "3", "--look-at", "0", "0", "0", "-r", "32")
    assert result.exit_code == 1 and "orthographic" in result.output


@pytest.mark.gl
@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
def test_cli_checks_a_fitted_grid(invoke, sample_scenes, mode):
    """--grid fitted: the same claims on a grid fitted to the mode (conservative against the
    exact clipping method on the fitted voxels)."""
    result = invoke("check", sample_scenes / "creature.obj", "-r", "48", "--mode", mode, "--grid", "fitted", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["ok"] and report["fitted"]["mean_depth_gain"] > 2
    if mode == "conservative":
        assert report["recall"] == 1.0 and report["precision"] >= 0.98
    else:
        assert report["disagreements"] == 0
