"""Issue 15, items 7-10: warnings that say what went wrong, and default pictures worth showing.

Each test fails on the behaviour the issue reported: the 'not watertight' warning without
``--robust``; 0 voxels set, or a blank ``view``, without a word; an empty ``--bounds`` box
accepted; ``--opacity`` on an all-opaque scene ignored silently; the room's far balloon and
satellite stretching its box; default cameras framing the tree's 12 m ground (``shadow``) or the
grid's empty box (``view`` of a piped ``voxelize``) instead of what is there.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from slicemap_cli.effects import view
from slicemap_cli.effects.camera import Camera
from slicemap_cli.effects.light import Light
from slicemap_cli.effects.shadow.framing import framed_points
from slicemap_cli.grid import Grid
from slicemap_cli.scene import load_scene
from slicemap_cli.slicemap import Slicemap

BACKGROUND_U8 = np.round(255 * np.asarray(view.BACKGROUND) ** (1 / 2.2)).astype(np.uint8)


@pytest.mark.gl
def test_not_watertight_warning_names_robust(invoke, sample_scenes, tmp_path, gl_ctx):
    result = invoke("voxelize", sample_scenes / "tree.glb", "--mode", "solid", "-r", "32", "-o", tmp_path / "t.exr")
    assert result.exit_code == 0
    assert "not watertight" in result.stderr and "--robust" in result.stderr


@pytest.mark.gl
def test_zero_voxels_set_warns(invoke, sample_scenes, tmp_path, gl_ctx):
    out = tmp_path / "far.exr"
    result = invoke("voxelize", sample_scenes / "tree.glb", "--bounds", 100, 100, 100, 101, 101, 101,
                    "-r", "16", "-o", out)
    assert result.exit_code == 0 and out.exists()
    assert "warning" in result.stderr and "0 voxels set" in result.stderr and "--bounds" in result.stderr
    inside = invoke("voxelize", sample_scenes / "tree.glb", "-r", "16", "-o", tmp_path / "in.exr")
    assert "0 voxels set" not in inside.stderr


@pytest.mark.parametrize("box", [[0, 0, 0, 0, 0, 0], [0, 0, 0, 1, 1, 0], [0, 2, 0, 1, 2, 1]])
def test_empty_bounds_box_is_a_usage_error(invoke, sample_scenes, tmp_path, box):
    out = tmp_path / "empty.exr"
    result = invoke("voxelize", sample_scenes / "tree.glb", "--bounds", *box, "-o", out)
    assert result.exit_code == 2
    assert "empty box" in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_view_of_an_empty_slicemap_warns(invoke, tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(8, 8, 32))
    Slicemap.empty(grid).write(tmp_path / "empty.npy")
    result = invoke("view", tmp_path / "empty.npy", "--montage", "-o", tmp_path / "empty.png")
    assert result.exit_code == 0
    assert "warning" in result.stderr and "no voxel is set" in result.stderr


@pytest.mark.gl
def test_opacity_on_an_all_opaque_scene_names_opacity_for_all(invoke, sample_scenes, tmp_path, gl_ctx):
    args = ["--size", 48, 36, "--light-resolution", 64]
    opaque = invoke("shadow", sample_scenes / "creature.obj", "--opacity", 0.5, "-o", tmp_path / "c.png", *args)
    assert opaque.exit_code == 0
    assert "--opacity-for all" in opaque.stderr and "opaque" in opaque.stderr
    # where --opacity does something, or where it applies to all, nothing to say
    for extra, scene in ([], "tree.glb"), (["--opacity-for", "all"], "creature.obj"):
        quiet = invoke("shadow", sample_scenes / scene, "--opacity", 0.5, *extra, "-o", tmp_path / "q.png", *args)
        assert quiet.exit_code == 0 and "--opacity-for all" not in quiet.stderr


def test_room_is_compact(sample_scenes):
    bounds = load_scene(sample_scenes / "room.gltf").bounds()
    assert (bounds[1] - bounds[0]).max() < 15.0  # was about 150 m with the far balloon and satellite


def _projected_fraction(camera: Camera, points: np.ndarray) -> float:
    """The share of the picture covered by the screen box of ``points`` (all in front)."""
    right, up, forward = camera.frame()
    rel = points - camera.eye
    depth = rel @ forward
    assert (depth > 0).all()
    x = (rel @ right) / depth / (camera.tan_half_fov * camera.aspect)
    y = (rel @ up) / depth / camera.tan_half_fov
    x, y = np.clip(x, -1, 1), np.clip(y, -1, 1)
    return float((x.max() - x.min()) * (y.max() - y.min()) / 4)


def test_default_shadow_camera_frames_the_tree_not_the_ground(sample_scenes):
    scene = load_scene(sample_scenes / "tree.glb")
    light = Light.directional((-0.4, -1.0, -0.3))
    points = framed_points(scene, light)
    span = points.max(axis=0) - points.min(axis=0)
    assert span[0] < 8.0 and span[2] < 8.0  # not the 12 m ground
    camera = Camera.framing_points(points, 800, 600)
    tree = scene.select([n for n in scene.object_names() if n != "ground"]).used_vertices()
    assert _projected_fraction(camera, tree) > 0.3  # the old sphere framing of the ground: ~0.12


@pytest.mark.gl
def test_view_of_a_piped_tree_frames_the_tree(invoke, sample_scenes, tmp_path, gl_ctx):
    voxels = invoke("voxelize", sample_scenes / "tree.glb", "-r", "128", "-f", "exr", "-o", tmp_path / "t.exr")
    assert voxels.exit_code == 0
    out = tmp_path / "tree.png"
    result = invoke("view", tmp_path / "t.exr", "-o", out, "--size", 200, 150, "--json")
    assert result.exit_code == 0
    assert json.loads(result.stdout)["pixels"]["covered"] > 0.1  # 1.1% with the grid's box framed
    image = np.asarray(Image.open(out).convert("RGB"))
    rows = np.flatnonzero(np.any(image != BACKGROUND_U8, axis=-1).any(axis=1))
    assert rows[-1] - rows[0] > 0.7 * image.shape[0]  # the tree stands the height of the picture


# -- 10b: supersampling ------------------------------------------------------------------------


def _speckles(image: np.ndarray) -> int:
    """Pixels that differ from each of their 8 neighbours by more than 48 levels (isolated dots)."""
    img = image.astype(np.int32)
    centre = img[1:-1, 1:-1]
    lone = np.ones(centre.shape[:2], bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                other = img[1 + dy:img.shape[0] - 1 + dy, 1 + dx:img.shape[1] - 1 + dx]
                lone &= np.abs(centre - other).max(axis=-1) > 48
    return int(lone.sum())


@pytest.mark.parametrize("command", ["refract", "shadow", "view"])
def test_samples_must_be_a_square(invoke, sample_scenes, tmp_path, command):
    out = tmp_path / "x.png"
    result = invoke(command, sample_scenes / "creature.obj", "-o", out, "--samples", 3)
    assert result.exit_code == 2 and "square number" in result.stderr and not out.exists()


def test_supersample_averages_blocks_in_linear_light():
    from slicemap_cli.effects.supersample import block_gamma_mean, block_mean, samples_side

    assert [samples_side(n) for n in (1, 4, 9, 16)] == [1, 2, 3, 4]
    fine = np.zeros((4, 4, 3), np.uint8)
    fine[:2, :2] = 255  # one pixel half white (two of its four samples), one all white
    fine[2:, 2:3] = 255
    coarse = block_gamma_mean(fine, 2)
    assert coarse.shape == (2, 2, 3)
    assert coarse[0, 0, 0] == 255 and coarse[0, 1, 0] == 0
    assert coarse[1, 1, 0] == round(255 * 0.5 ** (1 / 2.2))  # the mean of the light, not of the codes
    assert block_mean(np.arange(16.0).reshape(4, 4), 2).tolist() == [[2.5, 4.5], [10.5, 12.5]]


@pytest.mark.gl
def test_refract_samples_remove_speckles(invoke, sample_scenes, tmp_path, gl_ctx):
    args = [sample_scenes / "creature.obj", "--size", 320, 240, "-r", 192, "--absorb", 0.6, 0.25, 0.08]
    pictures = {}
    for n in (1, 4):
        out = tmp_path / f"r{n}.png"
        assert invoke("refract", *args, "--samples", n, "-o", out).exit_code == 0
        pictures[n] = np.asarray(Image.open(out).convert("RGB"))
    assert _speckles(pictures[4]) < 0.5 * _speckles(pictures[1])


@pytest.mark.gl
def test_view_and_shadow_samples_smooth_edges_and_keep_the_numbers(invoke, sample_scenes, tmp_path, gl_ctx):
    def distinct(path):
        return len(np.unique(np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3), axis=0))

    voxels = tmp_path / "c.exr"
    assert invoke("voxelize", sample_scenes / "creature.obj", "-r", 64, "-o", voxels).exit_code == 0
    for command, source, extra in (("view", voxels, ["--color-by", "fixed"]),
                                   ("shadow", sample_scenes / "creature.obj", ["--light-resolution", 64])):
        reports = {}
        for n in (1, 4):
            out = tmp_path / f"{command}{n}.png"
            result = invoke(command, source, "--size", 160, 120, "--samples", n, *extra, "-o", out, "--json")
            assert result.exit_code == 0
            reports[n] = json.loads(result.stdout)
            reports[n]["colours"] = distinct(out)
        assert reports[4]["colours"] > 1.3 * reports[1]["colours"]  # blended edge pixels
        assert reports[4]["pixels"]["covered"] == reports[1]["pixels"]["covered"]


# -- 17: the README's montage example ----------------------------------------------------------


@pytest.mark.gl
def test_readme_montage_example_shows_the_whole_creature(sample_scenes, tmp_path, gl_ctx):
    import re
    from pathlib import Path

    from slicemap_cli.effects.view.montage import parse_slices
    from slicemap_cli.voxelize import voxelize

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    spec = re.search(r"slicemap view creature\.exr --montage --slices (\S+)", readme).group(1)
    scene = load_scene(sample_scenes / "creature.obj")
    for resolution in (128, 256, 512):  # README's creature.exr: the default 256, or -r 512
        slicemap = voxelize(scene, Grid.for_bounds(scene.bounds(), axis="z", resolution=resolution), ctx=gl_ctx)
        occupied = np.flatnonzero(slicemap.to_dense().any(axis=(1, 2)))
        shown = parse_slices(spec, slicemap.grid.depth)
        assert min(shown) <= occupied[0] + 2 and max(shown) >= occupied[-1] - 2, (resolution, spec)
