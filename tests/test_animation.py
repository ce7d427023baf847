"""Animated glTF (issue 17): poses against the reference evaluator in anim_reference.py (numpy,
from the spec, no slicemap code), vertex for vertex at sampled times, on the shared animated
scenes (all LINEAR) and on generated STEP / CUBICSPLINE / skin / morph scenes; bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anim_reference import canonical, posed
from anim_scenes import add_accessor, animated_gltf

_REPO = Path(__file__).resolve().parents[1]
# ../shared beside the checkout (or beside the folder of worktrees it sits in)
ANIMATED = next((p for p in (_REPO.parent / "shared" / "scenes" / "animated",
                             _REPO.parent.parent / "shared" / "scenes" / "animated") if p.is_dir()),
                _REPO.parent / "shared" / "scenes" / "animated")
SHARED_FILES = sorted(str(p.relative_to(ANIMATED)) for p in ANIMATED.rglob("*.gl*")) if ANIMATED.is_dir() else []


def _times(anim, n=6):
    if anim is None:
        return [0.0]
    span = anim.end - anim.start
    return list(np.linspace(anim.start, anim.end, n)) + [anim.start + 0.37 * span, anim.end + 0.5, anim.start - 0.5]


def _compare(path, animation):
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(path)
    anim = rig.animations[animation] if animation is not None else None
    for t in _times(anim):
        expected, faces = posed(path, t, animation)
        pose = rig.pose(t, animation)
        got = rig.posed_vertices(pose)
        assert np.array_equal(canonical(faces), canonical(rig.faces_at(pose)))
        scale = max(1.0, float(np.abs(expected).max()))
        assert np.abs(got - expected).max() <= 1e-9 * scale, (path, t)


@pytest.mark.skipif(not SHARED_FILES, reason="../shared/scenes/animated is not present")
@pytest.mark.parametrize("name", SHARED_FILES)
def test_poses_match_the_reference_on_shared_scenes(name):
    from slicemap_cli.scene.rig import load_rig

    path = ANIMATED / name
    rig = load_rig(path)
    for animation in range(len(rig.animations)) or [None]:
        _compare(path, animation)


@pytest.mark.parametrize("animation", [0, 1])
def test_step_and_cubicspline_match_the_reference(tmp_path, animation):
    _compare(animated_gltf(tmp_path / "gen.gltf"), animation)


def test_generated_scene_moves_and_skinned_node_transform_is_ignored(tmp_path):
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(animated_gltf(tmp_path / "gen.gltf"))
    assert [a.name for a in rig.animations] == ["wobble", "spin"]
    a = rig.posed_vertices(rig.pose(0.3))
    b = rig.posed_vertices(rig.pose(1.0))
    assert np.abs(a - b).max() > 0.05
    tube = rig.objects[1]
    rows = np.unique(rig.faces[tube.first_face:tube.first_face + tube.face_count])
    assert np.abs(a[rows]).max() < 3.0  # the tube node's translation (9, 9, 9) plays no part
    # STEP: constant between keyframes
    t1 = rig.pose(0.6).node_world[0][:3, 3]
    t2 = rig.pose(1.2).node_world[0][:3, 3]
    assert np.array_equal(t1, t2) and np.allclose(t1, [-1.5, 0.4, 0])


def _tube_attribute(name, array, ctype):
    def edit(doc):
        doc["meshes"][1]["primitives"][0]["attributes"][name] = add_accessor(doc, array, ctype, "VEC4")
    return edit


def _sampler_input(values):
    def edit(doc):
        doc["animations"][0]["samplers"][0]["input"] = add_accessor(doc, np.asarray(values, float))
    return edit


_TUBE = 50  # vertices of anim_scenes.column()
_ZERO = np.tile([1.0, 0, 0, 0], (_TUBE, 1))
_ZERO[7] = 0
_NAN = np.tile([1.0, 0, 0, 0], (_TUBE, 1))
_NAN[3, 1] = np.nan
_PAST = np.tile([0, 1, 0, 0], (_TUBE, 1))
_PAST[45, 1] = 7  # a vertex of the top ring, weighted to joint 1
BAD = {
    "missing node": (lambda d: d["animations"][0]["channels"][0]["target"].update(node=42), "targets node 42, which does not exist"),
    "not increasing": (_sampler_input([0.0, 0.5, 0.5, 2.0]), "not strictly increasing"),
    "count mismatch": (_sampler_input([0.0, 0.5, 1.0]), "output has 12 values, 3 keyframes"),
    "morph count": (lambda d: d["meshes"][2].update(weights=[0.1, 0.2, 0.3]), "morph target count mismatch"),
    "node morph count": (lambda d: d["nodes"][4].update(weights=[0.1]), "morph target count mismatch"),
    "weights sum to zero": (_tube_attribute("WEIGHTS_0", _ZERO, 5126), "vertex 7's joint weights sum to 0"),
    "NaN weight": (_tube_attribute("WEIGHTS_0", _NAN, 5126), "vertex 3 has a NaN"),
    "joint past the skin": (_tube_attribute("JOINTS_0", _PAST, 5123), "joint index 7 is past the skin's 2 joints"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_animation_input_is_one_line(tmp_path, case):
    from slicemap_cli.errors import SceneError
    from slicemap_cli.scene.rig import load_rig

    edit, message = BAD[case]
    path = animated_gltf(tmp_path / "bad.gltf", edit)
    with pytest.raises(SceneError, match=message) as info:
        load_rig(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def _static_reference(vertices, faces, grid, mode):
    """CPU rules and tie mask of the reference-posed mesh voxelized as a static scene."""
    from slicemap_cli.scene import Scene
    from slicemap_cli.voxelize import grid_triangles
    from slicemap_cli.voxelize.cpu import voxelize_cpu
    from slicemap_cli.voxelize.ties import ambiguous_cpu

    v, f = grid_triangles(Scene.from_arrays(vertices, faces), grid)
    tris = v.astype(np.float64)[f]
    ratio = grid.eye_linear_ratio  # the slice mapping of a perspective grid (1 on orthographic ones)
    ranges = grid.column_range  # a fitted grid's (None on regular ones)
    return voxelize_cpu(tris, grid.width, grid.height, grid.depth, mode, ratio, ranges), ambiguous_cpu(
        tris, grid.width, grid.height, grid.depth, mode, eye_linear_ratio=ratio, column_range=ranges)


def _frames_case(path, times, backend, mode, gl_ctx, scan=None):
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize import GLVoxelizer
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate(times)]
    union, extents = sequence_bounds(rig, 0, frames)
    grid = Grid.for_bounds(union, resolution=48)
    voxelizer = FrameVoxelizer(rig, grid, mode, backend, gl_ctx if backend == "gl" else None)
    gl_voxelizer = GLVoxelizer.of(gl_ctx)
    saved = gl_voxelizer.scan
    if scan:
        gl_voxelizer.scan = scan
    try:
        for k, (f, extent) in enumerate(zip(frames, extents)):
            # on GL every other frame without its extent: the pose pass reduces the box on the GPU
            known = extent if backend == "cpu" or k % 2 == 0 else None
            got = voxelizer.frame(rig.pose(f.time), known).words
            expected, ties = _static_reference(*posed(path, f.time), grid, mode)
            assert expected.any()
            assert not ((got ^ expected) & ~ties).any(), (path, f.time, backend, mode)
        if backend == "gl":
            assert gl_voxelizer.last_path == (scan or saved)
    finally:
        gl_voxelizer.scan = saved
        voxelizer.release()
    assert voxelizer.resident_frames == len(frames)
    return voxelizer


@pytest.mark.parametrize("backend,scan", [("gl", None), ("gl", "raster"), ("cpu", None)])
@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_frames_equal_the_posed_mesh_voxelized_statically(tmp_path, gl_ctx, backend, scan, mode):
    path = animated_gltf(tmp_path / "gen.gltf")
    voxelizer = _frames_case(path, [0.2, 0.9, 1.7], backend, mode, gl_ctx, scan)
    if backend == "gl":  # per frame only the matrix table (3 rows of 4 float32) and the morph weights (the
        # last frame's box was known; the others' also reset the 24-byte box the pose pass reduces)
        assert voxelizer.bytes_per_frame == 48 * len(voxelizer.rig.slots) + 4 * voxelizer.rig.morph_target_count


@pytest.mark.skipif(not SHARED_FILES, reason="../shared/scenes/animated is not present")
@pytest.mark.parametrize("backend", ["gl", "cpu"])
def test_skinned_walk_frames_equal_static_voxelization(gl_ctx, backend):
    _frames_case(ANIMATED / "khronos" / "CesiumMan.glb", [0.3, 1.1], backend, "surface", gl_ctx)


def test_cli_sequence_manifest_info_convert_view(tmp_path, invoke, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = animated_gltf(tmp_path / "gen.gltf")
    result = invoke("voxelize", scene, "--frames", "0:12:6f", "-r", "32", "-o", "gen_{frame:03d}.exr", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "gen.json").read_text())
    assert doc["complete"] and [f["frame"] for f in doc["frames"]] == [0, 6, 12]
    assert [f["time"] for f in doc["frames"]] == [0.0, 0.25, 0.5]
    from slicemap_cli import formats

    grids = [formats.read(tmp_path / f["file"]).grid for f in doc["frames"]]
    assert all(g.same_as(grids[0]) for g in grids)  # one grid for the sequence
    counts = [formats.read(tmp_path / f["file"]).count() for f in doc["frames"]]
    assert counts == [f["voxels"] for f in doc["frames"]] and len(set(counts)) > 1
    info = invoke("info", "gen.json", "--json")
    assert info.exit_code == 0 and json.loads(info.output)["frames"][2]["exists"]
    scene_info = invoke("info", scene)
    assert "'wobble'" in scene_info.output and "skin:        0: 2 joints" in scene_info.output
    converted = invoke("convert", "gen.json", "out_{frame}.binvox")
    assert converted.exit_code == 0 and sorted(p.name for p in tmp_path.glob("out_*")) == [
        "out_0.binvox", "out_12.binvox", "out_6.binvox"]
    viewed = invoke("view", "gen.json", "-o", "gen.png", "--size", "64", "48", "--samples", "1")
    assert viewed.exit_code == 0, viewed.output
    from PIL import Image

    assert Image.open(tmp_path / "gen.png").n_frames == 3 and (tmp_path / "gen_0012.png").is_file()


def test_cli_time_clamps_with_a_warning_and_bad_input_is_one_line(tmp_path, invoke, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    scene = animated_gltf(tmp_path / "gen.gltf")
    result = invoke("voxelize", scene, "--time", "9", "-r", "32", "-o", "late.exr", "--backend", "cpu")
    assert result.exit_code == 0 and "clamped" in result.output + caplog.text
    from slicemap_cli import formats

    end = invoke("voxelize", scene, "--time", "2", "-r", "32", "-o", "end.exr", "--backend", "cpu")
    assert end.exit_code == 0
    assert np.array_equal(formats.read("late.exr").words, formats.read("end.exr").words)
    bad = animated_gltf(tmp_path / "bad.gltf", BAD["missing node"][0])
    failed = invoke("voxelize", bad, "--time", "1", "-o", "x.exr")
    assert failed.exit_code == 1 and "targets node 42" in failed.output and "Traceback" not in failed.output
    usage = invoke("voxelize", scene, "--frames", "0:1:0.5", "-o", "one.exr")
    assert usage.exit_code == 2 and "{frame}" in usage.output
    missing = invoke("voxelize", scene, "--time", "1", "--animation", "nope", "-o", "x.exr")
    assert missing.exit_code == 1 and "no animation 'nope'" in missing.output
    refused = invoke("voxelize", scene, "--frames", "0:1:0.5", "--mode", "solid", "--robust", "-o", "r_{frame}.exr")
    lines = refused.output.strip().splitlines()
    assert refused.exit_code == 2 and "not with --robust" in refused.output and len(lines) == 1, refused.output
    assert not list(tmp_path.glob("r_*.exr"))
    fitted = invoke("voxelize", scene, "--frames", "0:1:0.5", "--grid", "fitted", "-r", "32", "-o", "f_{frame}.exr",
                    "--json")
    assert fitted.exit_code == 0, fitted.output
    doc = json.loads(fitted.output[fitted.output.index("{"):])
    assert doc["resident_frames"] == 3
    grids = [formats.read(f"f_{k}.exr").grid for k in range(3)]
    assert all(g.is_fitted and g.same_as(grids[0]) for g in grids)  # one fitted grid for the sequence
    shown = invoke("info", "f.json")  # the manifest's grid: its ranges from the frames' files
    assert shown.exit_code == 0 and "fitted" in shown.output and "f_2.exr" in shown.output, shown.output


def test_interrupted_sequence_leaves_whole_frames_and_a_truthful_manifest(tmp_path, monkeypatch):
    from slicemap_cli import formats
    from slicemap_cli.effects.sequence import FrameTime, run_sequence, sequence_bounds
    from slicemap_cli.formats.manifest import read_manifest
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(animated_gltf(tmp_path / "gen.gltf"))
    frames = [FrameTime(k, 0.3 * k) for k in range(4)]
    union, extents = sequence_bounds(rig, 0, frames)
    grid = Grid.for_bounds(union, resolution=32)
    written = []

    def write(slicemap, name):
        if len(written) == 2:
            raise KeyboardInterrupt
        written.append(formats.write(slicemap, name))

    with pytest.raises(KeyboardInterrupt):
        run_sequence(rig, 0, frames, grid, "surface", "cpu", str(tmp_path / "f_{frame}.exr"), write,
                     extents=extents, manifest=tmp_path / "f.json")
    seq = read_manifest(tmp_path / "f.json")
    assert not seq.doc["complete"] and seq.doc["planned"] == 4
    assert [f["frame"] for f in seq.frames] == [0, 1]
    assert all(formats.read(seq.frame_path(f)).count() == f["voxels"] for f in seq.frames)
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("scan", ["compute", "raster"])
def test_object_subset_on_a_grid_per_frame_equals_the_static_sub_scene(tmp_path, gl_ctx, scan):
    """What animated shadow/refract ask of the resident rig: only some objects (an opacity layer,
    out of order), on a light grid that changes per frame (a light turning with its node)."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize import GLVoxelizer
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    path = animated_gltf(tmp_path / "gen.gltf")
    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate([0.2, 1.3])]
    union, _ = sequence_bounds(rig, 0, frames)
    corners = np.array([[x, y, z] for x in union[:, 0] for y in union[:, 1] for z in union[:, 2]])
    subset = [len(rig.objects) - 1, 0]
    gl_voxelizer = GLVoxelizer.of(gl_ctx)
    saved, gl_voxelizer.scan = gl_voxelizer.scan, scan
    voxelizer = None
    try:
        for f, direction in zip(frames, [(-0.4, -1.0, -0.3), (0.5, -1.0, 0.2)]):
            grid = Grid.for_view(corners, direction, resolution=40)
            if voxelizer is None:
                voxelizer = FrameVoxelizer(rig, grid, "surface", "gl", gl_ctx, objects=subset)
            got = voxelizer.frame(rig.pose(f.time), grid=grid)
            assert got.grid is grid
            vertices, faces = posed(path, f.time)
            rows = [faces[o.first_face:o.first_face + o.face_count] for o in (rig.objects[k] for k in subset)]
            expected, ties = _static_reference(vertices, np.concatenate(rows), grid, "surface")
            assert expected.any()
            assert not ((got.words ^ expected) & ~ties).any(), (f.time, scan)
        assert gl_voxelizer.last_path == scan
        assert voxelizer.resident_frames == len(frames)
        # only the subset's faces went up once; per frame the matrices, weights and the box reset
        assert voxelizer.bytes_per_frame == 48 * len(rig.slots) + 4 * rig.morph_target_count + 24
    finally:
        gl_voxelizer.scan = saved
        if voxelizer is not None:
            voxelizer.release()


@pytest.mark.parametrize("scan,mode", [("compute", "surface"), ("raster", "surface"), ("compute", "solid")])
def test_perspective_frames_are_resident_and_equal_the_static_voxels(tmp_path, gl_ctx, scan, mode):
    """A perspective grid (--eye/--look-at, a spot light's grid): the pose pass divides by q;
    each frame equals the reference-posed mesh voxelized statically on that grid."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize import GLVoxelizer
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    path = animated_gltf(tmp_path / "gen.gltf")
    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate([0.2, 0.9, 1.7])]
    union, extents = sequence_bounds(rig, 0, frames)
    corners = np.array([[x, y, z] for x in union[:, 0] for y in union[:, 1] for z in union[:, 2]])
    centre = union.mean(axis=0)
    grid = Grid.for_perspective(centre + [1.5, 2.0, 6.0], centre, 50.0, points=corners, size=(40, 40, 64))
    assert not grid.is_affine
    gl_voxelizer = GLVoxelizer.of(gl_ctx)
    saved, gl_voxelizer.scan = gl_voxelizer.scan, scan
    voxelizer = FrameVoxelizer(rig, grid, mode, "gl", gl_ctx)
    try:
        for f, extent in zip(frames, extents):
            got = voxelizer.frame(rig.pose(f.time), extent).words
            expected, ties = _static_reference(*posed(path, f.time), grid, mode)
            assert expected.any()
            assert not ((got ^ expected) & ~ties).any(), (f.time, scan, mode)
        assert gl_voxelizer.last_path == scan
        assert voxelizer.resident_frames == len(frames)
        assert voxelizer.bytes_per_frame == 64 * len(rig.slots) + 4 * rig.morph_target_count  # 4 rows per matrix
        # without the extent the pose pass reduces the box and the least q on the GPU
        got = voxelizer.frame(rig.pose(0.5)).words
        expected, ties = _static_reference(*posed(path, 0.5), grid, mode)
        assert not ((got ^ expected) & ~ties).any()
        assert voxelizer.resident_frames == len(frames) + 1
        assert voxelizer.bytes_per_frame == 64 * len(rig.slots) + 4 * rig.morph_target_count + 28
        # an eye amid the geometry (some vertices behind it): that frame is clipped by the static route
        inside = Grid.for_perspective(centre, centre + [1.0, 0.0, 0.0], 50.0, points=corners[corners[:, 0] > centre[0]],
                                      size=(40, 40, 64))
        clipped = voxelizer.frame(rig.pose(0.5), grid=inside)
        assert voxelizer.resident_frames == len(frames) + 1 and clipped.grid is inside
    finally:
        gl_voxelizer.scan = saved
        voxelizer.release()


@pytest.mark.parametrize("scan,mode", [("compute", "surface"), ("raster", "surface"), ("raster", "solid")])
def test_fitted_sequence_grid_holds_every_frame_and_frames_are_resident(tmp_path, gl_ctx, scan, mode):
    """One fitted grid for the sequence (each column's range the union of the frames' own fits);
    each frame, voxelized from the resident rig, equals the reference-posed mesh voxelized
    statically on that fitted grid, whose ranges hold each frame's own fitted ranges."""
    from slicemap_cli.effects.sequence import FrameTime, fit_sequence_grid, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.voxelize import GLVoxelizer, fit_grid
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    path = animated_gltf(tmp_path / "gen.gltf")
    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate([0.2, 0.9, 1.7])]
    union, extents = sequence_bounds(rig, 0, frames)
    grid = fit_sequence_grid(rig, 0, frames, Grid.for_bounds(union, resolution=40), mode)
    assert grid.is_fitted and grid.empty_columns.any() and not grid.empty_columns.all()
    gl_voxelizer = GLVoxelizer.of(gl_ctx)
    saved, gl_voxelizer.scan = gl_voxelizer.scan, scan
    voxelizer = FrameVoxelizer(rig, grid, mode, "gl", gl_ctx)
    try:
        for f, extent in zip(frames, extents):
            got = voxelizer.frame(rig.pose(f.time), extent)
            expected, ties = _static_reference(*posed(path, f.time), grid, mode)
            assert expected.any()
            assert not ((got.words ^ expected) & ~ties).any(), (f.time, scan, mode)
            own = fit_grid(rig.scene_at(rig.pose(f.time)), grid.base(), mode).column_range
            full = ~np.isnan(own[0])  # the sequence's range holds the frame's own wherever it has one
            assert not np.isnan(grid.column_range[0][full]).any()
            assert (grid.column_range[0][full] <= own[0][full]).all() and (grid.column_range[1][full] >= own[1][full]).all()
        assert gl_voxelizer.last_path == scan
        assert voxelizer.resident_frames == len(frames)
    finally:
        gl_voxelizer.scan = saved
        voxelizer.release()


def test_conservative_frames_are_resident_and_miss_no_voxel(tmp_path, gl_ctx):
    """Conservative mode (GL compute): each resident frame holds every voxel the exact
    triangle/box test gives the reference-posed mesh, and matches the static GL run of the
    posed scene but for voxels the float32 posing puts on the other side of a box face."""
    from slicemap_cli.effects.sequence import FrameTime, sequence_bounds
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import Scene
    from slicemap_cli.scene.rig import load_rig
    from slicemap_cli.slicemap import popcount
    from slicemap_cli.voxelize import grid_triangles, voxelize
    from slicemap_cli.voxelize.conservative_cpu import conservative_cpu
    from slicemap_cli.voxelize.sequence import FrameVoxelizer

    path = animated_gltf(tmp_path / "gen.gltf")
    rig = load_rig(path)
    frames = [FrameTime(k, t) for k, t in enumerate([0.4, 1.4])]
    union, extents = sequence_bounds(rig, 0, frames)
    grid = Grid.for_bounds(union, resolution=40)
    voxelizer = FrameVoxelizer(rig, grid, "conservative", "gl", gl_ctx)
    try:
        for f, extent in zip(frames, extents):
            got = voxelizer.frame(rig.pose(f.time), extent).words
            v, faces = grid_triangles(Scene.from_arrays(*posed(path, f.time)), grid)
            exact = conservative_cpu(v.astype(np.float64)[faces], grid.width, grid.height, grid.depth)
            assert exact.any() and not (exact & ~got).any(), f.time
            static = voxelize(rig.scene_at(rig.pose(f.time)), grid, "conservative", "gl", gl_ctx).words
            assert int(popcount(got ^ static).sum()) <= 0.002 * int(popcount(static).sum()), f.time
        assert voxelizer.resident_frames == len(frames)
    finally:
        voxelizer.release()
