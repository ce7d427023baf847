"""Animated glTF (issue 17): mirrored nodes and strip/fan primitives in animated scenes.

A node whose world matrix mirrors (a scale channel crossing zero) has its triangles' winding
reversed in the frames where it mirrors, as the static loader does for a mirrored node (and the
reference evaluator in anim_reference.py, from the spec); TRIANGLE_STRIP and TRIANGLE_FAN
primitives are read as the static reader reads them, points and lines skipped with a warning.
"""
from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from anim_reference import canonical, posed
from anim_scenes import box


def _band(sides=10, radius=0.35, height=0.5):
    """An open ring as one TRIANGLE_STRIP (bottom, top, bottom, top ...) and a cap as a fan."""
    a = np.arange(sides) * 2 * np.pi / sides
    ring = np.stack([radius * np.cos(a), np.zeros(sides), radius * np.sin(a)], 1)
    v = np.vstack([ring, ring + [0, height, 0], [[0, height, 0]]])
    strip = np.ravel([[s % sides, s % sides + sides] for s in range(sides + 1)])
    fan = np.concatenate([[2 * sides], sides + np.arange(sides), [sides]])
    return v, strip, fan


def _scene(path):
    """Node 0: a box with rest scale (-1, 1, 1) whose LINEAR scale channel runs (1, 1, 1) ->
    (-1, 1.2, 1) over 1 s; node 1, its child: a strip band, a fan cap and a points primitive,
    turning (LINEAR rotation)."""
    blob, views, accessors = bytearray(), [], []

    def add(array, ctype, kind):
        data = np.ascontiguousarray(array, {5126: "<f4", 5125: "<u4"}[ctype]).tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
        count = len(np.asarray(array)) if kind == "SCALAR" or np.ndim(array) > 1 else len(array)
        accessors.append({"bufferView": len(views) - 1, "componentType": ctype, "count": count, "type": kind})
        if kind == "VEC3":
            accessors[-1]["min"], accessors[-1]["max"] = np.min(array, 0).tolist(), np.max(array, 0).tolist()
        return len(accessors) - 1

    bv, bf = box([-0.4, -0.3, -0.2], [0.5, 0.3, 0.3])
    band, strip, fan = _band()
    band_at = add(band, 5126, "VEC3")
    meshes = [
        {"primitives": [{"attributes": {"POSITION": add(bv, 5126, "VEC3")}, "indices": add(bf.ravel(), 5125, "SCALAR")}]},
        {"primitives": [{"attributes": {"POSITION": band_at}, "indices": add(strip, 5125, "SCALAR"), "mode": 5},
                        {"attributes": {"POSITION": band_at}, "indices": add(fan, 5125, "SCALAR"), "mode": 6},
                        {"attributes": {"POSITION": band_at}, "mode": 0}]},
    ]
    times = add(np.array([0.0, 1.0]), 5126, "SCALAR")
    scales = add(np.array([[1.0, 1.0, 1.0], [-1.0, 1.2, 1.0]]), 5126, "VEC3")
    half = np.sqrt(0.5)
    turns = add(np.array([[0, 0, 0, 1], [0, half, 0, half]]), 5126, "VEC4")
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "mirror", "mesh": 0, "scale": [-1, 1, 1], "translation": [0.3, 0, 0], "children": [1]},
                  {"name": "band", "mesh": 1, "translation": [0.1, 0.35, 0.05]}],
        "meshes": meshes,
        "animations": [{"name": "flip", "samplers": [
            {"input": times, "output": scales}, {"input": times, "output": turns}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "scale"}},
                         {"sampler": 1, "target": {"node": 1, "path": "rotation"}}]}],
        "accessors": accessors, "bufferViews": views,
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(bytes(blob)).decode()}],
    }
    path.write_text(json.dumps(doc))
    return path


TIMES = [0.2, 0.49, 0.9, 1.0]  # scale x 0.6, 0.02: no mirror; -0.8, -1: mirrored


def test_rest_pose_faces_equal_the_static_loader(tmp_path):
    """The rest pose (mirrored by the node's own scale) has the static reader's faces, strips and
    fans in its vertex order, and the points primitive is skipped with a warning."""
    from slicemap_cli.scene import load_scene
    from slicemap_cli.scene.rig import load_rig

    path = _scene(tmp_path / "flip.gltf")
    rig = load_rig(path)
    static = load_scene(path)
    scene = rig.scene_at(rig.pose(0.0, None))
    assert np.array_equal(scene.faces, static.faces)
    assert np.abs(scene.vertices - static.vertices).max() < 1e-6
    assert [o.face_count for o in rig.objects] == [12, 20, 10]
    assert rig.mirrored(rig.pose(0.0, None)).all()
    assert any("points, lines" in w for w in rig.warnings)


def test_winding_flips_per_frame_with_the_determinant(tmp_path):
    from slicemap_cli.scene.rig import load_rig

    path = _scene(tmp_path / "flip.gltf")
    rig = load_rig(path)
    for t, mirrored in zip(TIMES, [False, False, True, True]):
        pose = rig.pose(t)
        assert rig.mirrored(pose).tolist() == [mirrored] * 3
        vertices, faces = posed(path, t)
        assert np.array_equal(canonical(rig.scene_at(pose).faces), canonical(faces)), t
        assert np.abs(rig.posed_vertices(pose) - vertices).max() < 1e-9
        assert np.array_equal(rig.faces_at(pose), rig.faces) != mirrored


@pytest.mark.parametrize("backend", ["gl", "cpu"])
@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_mirrored_frames_voxels_and_resident_faces(tmp_path, gl_ctx, backend, mode):
    """Each frame's voxels equal the reference-posed mesh voxelized statically (the CPU rules,
    outside the tie mask); on GL the resident face buffer holds that frame's winding, rewritten
    only in the frames where the mirroring changes."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import Scene
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize import grid_triangles
    from slicemap_cli.voxelize.cpu import voxelize_cpu
    from slicemap_cli.voxelize.sequence import FrameVoxelizer
    from slicemap_cli.voxelize.ties import ambiguous_cpu

    path = _scene(tmp_path / "flip.gltf")
    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate(TIMES)]
    union, extents = sequence_bounds(rig, 0, frames)
    grid = Grid.for_bounds(union, resolution=32)
    voxelizer = FrameVoxelizer(rig, grid, mode, backend, gl_ctx if backend == "gl" else None)
    sent = []
    try:
        for f, extent in zip(frames, extents):
            pose = rig.pose(f.time)
            got = voxelizer.frame(pose, extent).words
            v, faces = grid_triangles(Scene.from_arrays(*posed(path, f.time)), grid)
            tris = v.astype(np.float64)[faces]
            expected = voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode)
            ties = ambiguous_cpu(tris, grid.width, grid.height, grid.depth, mode)
            assert expected.any() and not ((got ^ expected) & ~ties).any(), (f.time, backend, mode)
            if backend == "gl":
                resident = np.frombuffer(voxelizer._gl["faces"].read(), dtype=np.uint32).reshape(-1, 3)
                assert np.array_equal(resident, rig.faces_at(pose))
                sent.append(voxelizer.bytes_per_frame)
    finally:
        voxelizer.release()
    assert voxelizer.resident_frames == len(frames)
    if backend == "gl":  # the faces (12 bytes each) go up in the frame where the sign changes, only
        base = 48 * len(rig.slots)  # the frame's box is known (its extent): no 24-byte box reset
        assert sent == [base, base, base + 12 * len(rig.faces), base]


def _gif_matches_frames(gif, frames):
    """The GIF has one frame per numbered PNG, each that PNG up to GIF's palette, looping."""
    from PIL import Image, ImageSequence

    with Image.open(gif) as animation:
        assert animation.format == "GIF" and animation.n_frames == len(frames)
        assert animation.info.get("loop") == 0
        for picture, name in zip(ImageSequence.Iterator(animation), frames):
            got = np.asarray(picture.convert("RGB"), dtype=np.int16)
            with Image.open(name) as png:
                expected = np.asarray(png.convert("RGB"), dtype=np.int16)
            assert got.shape == expected.shape and np.abs(got - expected).mean() < 6.0, name


def test_sequences_write_gif_and_one_picture_refuses_it(tmp_path, invoke, monkeypatch):
    from anim_scenes import animated_gltf

    monkeypatch.chdir(tmp_path)
    scene = animated_gltf(tmp_path / "gen.gltf")
    small = ("--size", "64", "48", "--samples", "1")
    shadow = invoke("shadow", scene, "--frames", "0:1:0.5", "--light-resolution", "48", *small, "-o", "walk.gif")
    assert shadow.exit_code == 0, shadow.output
    _gif_matches_frames("walk.gif", ["walk_0000.png", "walk_0001.png", "walk_0002.png"])
    voxels = invoke("voxelize", scene, "--frames", "0:12:6f", "-r", "32", "-o", "gen_{frame:03d}.exr")
    assert voxels.exit_code == 0, voxels.output
    viewed = invoke("view", "gen.json", "-o", "seq.gif", *small)
    assert viewed.exit_code == 0, viewed.output
    _gif_matches_frames("seq.gif", ["seq_0000.png", "seq_0006.png", "seq_0012.png"])
    refused = [
        ("shadow", scene, "--time", "0.5", "-o", "one.gif"),
        ("refract", scene, "--time", "0.5", "-o", "one.gif"),
        ("view", "gen_000.exr", "-o", "one.gif"),
    ]
    for args in refused:
        result = invoke(*args)
        lines = result.output.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and ".png" in lines[0] and "one.gif" in lines[0], args
        assert not (tmp_path / "one.gif").exists()
    jpeg = invoke("shadow", scene, "--frames", "0:1:0.5", "-o", "walk.jpg")
    assert jpeg.exit_code == 2 and ".gif" in jpeg.output and not list(tmp_path.glob("walk_*.jpg"))


def _bounds_scenes(tmp_path):
    from anim_scenes import animated_gltf

    from test_animation import ANIMATED, SHARED_FILES

    return [ANIMATED / name for name in SHARED_FILES] + [animated_gltf(tmp_path / "gen.gltf"), _scene(tmp_path / "f.gltf")]


def test_gpu_sequence_bounds_equal_cpu_posing(tmp_path, gl_ctx):
    """The union (and each frame's box) from the GPU pose pass, and from the numba bounds kernel
    (what sequence_bounds uses on llvmpipe), equal posing every vertex on the CPU, exactly, so
    the sequence's grid is the same."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize.sequence import posed_bounds

    for path in _bounds_scenes(tmp_path):
        rig = load_rig(path)
        if not rig.animations:
            continue
        anim = rig.animations[0]
        frames = [FrameTime(k, t) for k, t in enumerate(np.linspace(anim.start, anim.end, 7))]
        cpu_union, cpu_extents = sequence_bounds(rig, 0, frames)
        gpu_extents = posed_bounds(rig, [rig.pose(f.time) for f in frames], gl_ctx)
        assert gpu_extents is not None  # not the fallback
        gpu_union = np.stack([np.min([e[0] for e in gpu_extents], 0), np.max([e[1] for e in gpu_extents], 0)])
        used = np.unique(rig.faces)
        full = [rig.posed_vertices(rig.pose(f.time))[used] for f in frames]
        assert all(np.array_equal(a, np.stack([v.min(0), v.max(0)])) for a, v in zip(cpu_extents, full)), path
        assert np.array_equal(cpu_union, gpu_union), path
        assert all(np.array_equal(a, b) for a, b in zip(cpu_extents, gpu_extents)), path
        assert Grid.for_bounds(gpu_union, resolution=64).same_as(Grid.for_bounds(cpu_union, resolution=64))
