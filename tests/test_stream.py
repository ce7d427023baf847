"""Streaming big grids: band plans, band writers byte-identical to formats.write, streamed
voxelization equal to the in-memory one, refusals with the numbers, bounded memory, and
interrupted runs that leave nothing behind.

Oracles: the bytes formats.write produces (through the OpenEXR library and numpy.save) for the
same words; hand-computed band layouts; a box whose voxels are known analytically.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from slicemap_cli import formats
from slicemap_cli.formats import exr_stream
from slicemap_cli.errors import FormatError, GridError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.slicemap import Slicemap, popcount
from slicemap_cli.voxelize import stream, voxelize

from scenes import box_scene, write_box_obj

SLICEMAP = [sys.executable, "-m", "slicemap_cli.cli.main"]


def random_slicemap(width: int, height: int, depth: int, seed: int = 0, mode: str = "solid") -> Slicemap:
    grid = Grid.for_bounds([[0, 0, 0], [1, 2, 3]], size=(width, height, depth))
    rng = np.random.default_rng(seed)
    shape = (grid.words, grid.height, grid.width)
    # mostly-zero words with some dense ones: ZIP chunks that shrink and chunks stored raw
    words = np.where(rng.random(shape) < 0.1, rng.integers(0, 2**32, size=shape, dtype=np.uint32), 0).astype(np.uint32)
    words[:, : max(1, height // 5)] = rng.integers(0, 2**32, size=(grid.words, max(1, height // 5), width), dtype=np.uint32)
    return Slicemap(words, grid, mode, {"source": "caf\u00e9.glb", "source_sha256": "ab" * 32, "objects": ["a", "b\u00fc"]})


def write_streamed(slicemap: Slicemap, path: Path, rows: int) -> None:
    with stream.open_writer(path, slicemap.grid, slicemap.mode, slicemap.meta) as writer:
        for v0, v1 in stream.plan_bands(slicemap.grid, rows):
            writer.write_band(v0, slicemap.words[:, v0:v1])


def dyadic_sphere() -> Scene:
    """A closed icosphere whose vertices are multiples of 1/1024 inside [0, 1]^3: with a grid
    of power-of-two voxels every grid coordinate is exact, in every band's frame too."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.37)
    vertices = np.round((mesh.vertices + 0.5) * 1024) / 1024
    return Scene.from_arrays(vertices, mesh.faces, name="sphere")


# -- band plans ------------------------------------------------------------------------------------


@pytest.mark.parametrize("height, rows", [(1, 16), (16, 16), (17, 16), (100, 32), (53, 1), (48, 7)])
def test_bands_cover_every_row_once_from_the_top(height, rows):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(3, height, 32))
    bands = stream.plan_bands(grid, rows)
    assert bands[0][1] == height and bands[-1][0] == 0
    covered = np.concatenate([np.arange(v0, v1) for v0, v1 in bands])
    assert sorted(covered.tolist()) == list(range(height))
    # every band but the last (the bottom rows) is exactly `rows` tall
    assert all(v1 - v0 == rows for v0, v1 in bands[:-1])
    # so in image rows (r = H-1-j) every band but the last starts on a multiple of `rows`
    assert [height - v1 for v0, v1 in bands] == [rows * b for b in range(len(bands))]


def test_band_rows_follow_the_budget():
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(1000, 5000, 320))  # 10 words: 40000 bytes a row
    assert stream.band_rows(grid, 40000 * 100, multiple=1) == 100
    assert stream.band_rows(grid, 40000 * 100, multiple=16) == 96
    assert stream.band_rows(grid, 10, multiple=16) == 16  # never less than one chunk
    assert stream.band_rows(grid, 10**12, multiple=16) == 5008  # never (much) more than the grid
    assert stream.should_stream(Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(2048, 2048, 2048)))
    assert not stream.should_stream(Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(1024, 1024, 1024)))


@pytest.mark.parametrize("perspective", [False, True])
def test_band_grid_is_the_parent_shifted_by_v0_rows(perspective):
    if perspective:
        grid = Grid.for_perspective([3, 2, 1], [0, 0, 0], 50, near=1, far=6, size=(40, 30, 64))
    else:
        grid = Grid.for_view(np.array([[0, 0, 0], [1, 2, 3]]), [1, -2, 0.5], size=(40, 30, 64))
    sub = stream.band_grid(grid, 12, 20)
    assert (sub.width, sub.height, sub.depth) == (40, 8, 64)
    uvw = np.array([[0.5, 0.5, 3.25], [39.5, 7.9, 60.0], [10, 0, 0]])
    np.testing.assert_allclose(sub.to_world(uvw), grid.to_world(uvw + [0, 12, 0]), rtol=1e-12, atol=1e-12)
    with pytest.raises(GridError):
        stream.band_grid(grid, 20, 31)


# -- band writers: the same bytes as formats.write --------------------------------------------------


@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
@pytest.mark.parametrize("shape, rows", [
    ((40, 40, 64), 16), ((7, 53, 160), 32), ((33, 16, 32), 16), ((5, 1, 32), 16), ((100, 37, 96), 48),
])
def test_band_writer_bytes_equal_formats_write(tmp_path, ext, shape, rows):
    slicemap = random_slicemap(*shape, seed=sum(shape))
    reference, streamed = tmp_path / f"ref.{ext}", tmp_path / f"str.{ext}"
    formats.write(slicemap, reference)
    write_streamed(slicemap, streamed, rows)
    assert streamed.read_bytes() == reference.read_bytes()
    if ext != "exr":  # the sidecars differ only in the data file's name
        ref_side = json.loads(Path(f"{reference}.json").read_text())
        str_side = json.loads(Path(f"{streamed}.json").read_text())
        assert str_side.pop("data") == streamed.name and ref_side.pop("data") == reference.name
        assert str_side == ref_side
    assert formats.read(streamed).equals(slicemap)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_exr_header_matches_the_openexr_header_byte_for_byte():
    slicemap = random_slicemap(9, 20, 288, seed=3)  # 9 words: layers s000..s002, a partial last one
    data = formats.exr.write_bytes(slicemap)
    header = exr_stream.header_bytes(slicemap, "x.exr")
    assert data.startswith(header)
    parsed = formats.exr.parse_header(data, "x.exr")
    assert parsed.end == len(header)


def test_array_bands_may_come_in_any_order(tmp_path):
    slicemap = random_slicemap(6, 20, 64, seed=5)
    with stream.open_writer(tmp_path / "x.npy", slicemap.grid, slicemap.mode, slicemap.meta) as writer:
        for v0, v1 in [(5, 9), (0, 5), (15, 20), (9, 15)]:
            writer.write_band(v0, slicemap.words[:, v0:v1])
    assert formats.read(tmp_path / "x.npy").equals(slicemap)
    assert writer.voxels_set == slicemap.count()


def test_exr_bands_out_of_order_are_refused_and_leave_nothing(tmp_path):
    slicemap = random_slicemap(6, 40, 32, seed=6)
    with pytest.raises(FormatError, match="top row down"):
        with stream.open_writer(tmp_path / "x.exr", slicemap.grid, slicemap.mode, slicemap.meta) as writer:
            writer.write_band(0, slicemap.words[:, 0:16])  # the bottom first
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", ["exr", "npy"])
def test_a_failure_mid_stream_keeps_the_old_file_and_leaves_no_temp(tmp_path, ext):
    target = tmp_path / f"old.{ext}"
    old = random_slicemap(4, 4, 32, seed=1)
    formats.write(old, target)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    slicemap = random_slicemap(8, 64, 64, seed=2)
    with pytest.raises(RuntimeError, match="boom"):
        with stream.open_writer(target, slicemap.grid, slicemap.mode, slicemap.meta) as writer:
            for n, (v0, v1) in enumerate(stream.plan_bands(slicemap.grid, 16)):
                if n == 2:
                    raise RuntimeError("boom")
                writer.write_band(v0, slicemap.words[:, v0:v1])
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_stdout_and_foreign_formats_cannot_be_streamed(tmp_path):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4, 4, 32))
    with pytest.raises(FormatError, match="needs a file"):
        stream.open_writer("-", grid, "surface")
    with pytest.raises(FormatError, match="unknown slicemap format"):
        stream.open_writer(tmp_path / "x.binvox", grid, "surface")
    with pytest.raises(FormatError, match="does not exist"):
        stream.open_writer(tmp_path / "missing" / "x.npy", grid, "surface")


# -- refusals before anything is allocated -------------------------------------------------------


def test_check_stream_refuses_a_band_that_does_not_fit_in_memory(tmp_path, monkeypatch):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4096, 4096, 4096))
    monkeypatch.setattr(stream, "available_memory", lambda: 300 * 2**20)
    with pytest.raises(GridError) as info:
        stream.check_stream(grid, tmp_path / "x.npy")
    msg = str(info.value)
    assert "4096x4096x4096" in msg and "0.29 GiB available" in msg and "--band-memory" in msg
    # a band of 16 MiB fits: 8 rows of 2 MiB
    assert stream.check_stream(grid, tmp_path / "x.npy", band_bytes=16 * 2**20) == 8


def test_check_stream_refuses_a_file_that_does_not_fit_on_disk(tmp_path, monkeypatch, caplog):
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(2048, 2048, 2048))  # 1 GiB of words
    usage = type("Usage", (), {"free": 2**29, "total": 2**40, "used": 0})()
    monkeypatch.setattr(stream.shutil, "disk_usage", lambda path: usage)
    for ext in ("npy", "u32", "exr"):
        with pytest.raises(FormatError) as info:
            stream.check_stream(grid, tmp_path / f"x.{ext}")
        assert "1.0 GiB" in str(info.value) and "0.5 GiB available" in str(info.value)
    assert "pass --stream" in str(info.value)  # an EXR may still fit compressed
    with caplog.at_level("WARNING", logger="slicemap_cli"):
        stream.check_stream(grid, tmp_path / "x.exr", assume_compression=True)
    assert "do not compress" in caplog.text
    assert list(tmp_path.iterdir()) == []


# -- voxelizing into a file ----------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["surface", "solid"])
@pytest.mark.parametrize("ext", ["exr", "npy"])
def test_streamed_voxelize_gives_the_in_memory_file(tmp_path, mode, ext):
    scene = dyadic_sphere()
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=64)  # voxels of 1/64: exact
    whole = voxelize(scene, grid, mode=mode, backend="cpu")
    reference = tmp_path / f"ref.{ext}"
    formats.write(whole, reference)
    out = tmp_path / f"streamed.{ext}"
    ticks = []
    result = stream.voxelize_to_file(scene, grid, out, mode=mode, backend="cpu",
                                     band_bytes=16 * grid.words * 64 * 4, progress=lambda d, t: ticks.append((d, t)))
    assert result.bands == 4 and result.band_rows == 16
    assert out.read_bytes() == reference.read_bytes()
    assert result.voxels_set == whole.count() > 0
    assert ticks[-1][0] == ticks[-1][1]


@pytest.mark.gl
def test_streamed_gl_voxelize_matches_in_memory(tmp_path, gl_ctx):
    scene = dyadic_sphere()
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=64)
    for mode in ("surface", "solid", "conservative"):
        whole = voxelize(scene, grid, mode=mode, backend="gl", ctx=gl_ctx)
        out = tmp_path / f"{mode}.exr"
        result = stream.voxelize_to_file(scene, grid, out, mode=mode, ctx=gl_ctx, band_bytes=16 * 2 * 64 * 4)
        assert result.bands == 4
        assert formats.read(out).equals(whole), mode


def test_streamed_box_has_the_analytic_voxels(tmp_path):
    # [0.25, 0.75]^3 in [0, 1]^3 at 32^3: voxel centres (i + 0.5) / 32 inside for i in 8..23
    out = tmp_path / "box.u32"
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=32)
    stream.voxelize_to_file(box_scene(), grid, out, mode="solid", backend="cpu", band_bytes=5 * 4 * 32)
    expected = np.zeros((32, 32, 32), bool)
    expected[8:24, 8:24, 8:24] = True
    assert np.array_equal(formats.read(out).to_dense(), expected)


# -- the command line --------------------------------------------------------------------------------


def test_cli_stream_flag_gives_the_same_file(invoke, tmp_path):
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    args = ["voxelize", box, "--backend", "cpu", "--mode", "solid", "--bounds", "0", "0", "0", "1", "1", "1", "-r", "48"]
    plain = invoke(*args, "-o", tmp_path / "plain.exr", "--json")
    streamed = invoke(*args, "-o", tmp_path / "streamed.exr", "--json", "--stream", "--band-memory", "1")
    assert plain.exit_code == 0 and streamed.exit_code == 0, streamed.output
    assert (tmp_path / "plain.exr").read_bytes() == (tmp_path / "streamed.exr").read_bytes()
    summary = json.loads(streamed.stdout)
    assert summary["streamed"] == {"bands": 1, "band_rows": 48} and json.loads(plain.stdout)["streamed"] is None
    assert summary["voxels_set"] == 24**3 and summary["peak_rss_mib"] > 10


def test_cli_streams_by_itself_above_the_threshold(invoke, tmp_path, monkeypatch):
    monkeypatch.setattr(stream, "STREAM_THRESHOLD", 1000)
    monkeypatch.setattr(stream, "DEFAULT_BAND_BYTES", 1000)  # not the CLI default: --band-memory is
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    result = invoke("voxelize", box, "--backend", "cpu", "-r", "40", "--band-memory", "1", "-o", tmp_path / "b.npy", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["streamed"]["bands"] == 1
    # stdout cannot be streamed: the in-memory path is taken
    piped = invoke("voxelize", box, "--backend", "cpu", "-r", "40", "-f", "exr", "-o", "-")
    assert piped.exit_code == 0 and piped.stdout_bytes.startswith(b"\x76\x2f\x31\x01")


@pytest.mark.parametrize("args, phrase", [
    (["--stream", "-o", "-", "-f", "exr"], "cannot write to stdout"),
    (["--stream", "--mode", "solid", "--robust", "-o", "x.exr"], "cannot be combined with --stream"),
    (["--band-memory", "0", "-o", "x.exr"], "positive integer"),
])
def test_cli_stream_usage_errors(invoke, tmp_path, monkeypatch, args, phrase):
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    monkeypatch.chdir(tmp_path)
    result = invoke("voxelize", box, "--backend", "cpu", *args)
    assert result.exit_code == 2 and phrase in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.obj"]


def test_verbose_prints_peak_rss(invoke, tmp_path):
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    result = invoke("-v", "voxelize", box, "--backend", "cpu", "-r", "16", "-o", tmp_path / "b.exr")
    assert result.exit_code == 0
    line = next(line for line in result.stderr.splitlines() if "peak RSS" in line)
    assert float(line.split("peak RSS")[1].split()[0]) > 10


def test_streaming_bounds_peak_memory(tmp_path):
    """A 1024 x 1024 x 2048 grid (256 MiB of words) in bands of 8 MiB: the process's peak RSS
    stays well under what the in-memory run needs. Solid mode, so that the in-memory run
    touches every page of its words (a surface touches a few planes only)."""
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)

    def peak(*extra: str) -> float:
        out = tmp_path / "o.npy"
        proc = subprocess.run(SLICEMAP + ["voxelize", str(box), "--backend", "cpu", "--mode", "solid",
                                          "--size", "1024", "1024", "2048",
                                          "-o", str(out), "--json", *extra], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert out.stat().st_size == 1024 * 1024 * 2048 // 8 + 128
        return json.loads(proc.stdout)["peak_rss_mib"]

    # Compile (and cache) whatever kernels the runs use first: LLVM's memory would otherwise
    # land in whichever run comes first (a fresh checkout has no cache).
    subprocess.run(SLICEMAP + ["voxelize", str(box), "--backend", "cpu", "--mode", "solid", "-r", "8",
                               "-o", str(tmp_path / "w.npy")], capture_output=True, check=True)
    streamed = peak("--stream", "--band-memory", "8")
    in_memory = peak()
    assert in_memory - streamed > 200, (in_memory, streamed)


# -- interrupted runs ----------------------------------------------------------------------------------


def _interrupt(tmp_path: Path, sig: int, backend: str) -> subprocess.CompletedProcess:
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    out = tmp_path / "big.npy"
    proc = subprocess.Popen(SLICEMAP + ["voxelize", str(box), "--backend", backend, "--mode", "solid",
                                        "--size", "2048", "2048", "1024", "--stream", "--band-memory", "4",
                                        "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # wait until the temporary file exists and has grown past the header: bands are being written
    while time.monotonic() < deadline and proc.poll() is None:
        temps = list(tmp_path.glob(".big.npy.*.tmp"))
        if temps and any(os.stat(t).st_blocks > 8 for t in temps if t.exists()):
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_interrupted_stream_leaves_nothing(tmp_path, sig, code, word):
    result = _interrupt(tmp_path, sig, "cpu")
    assert result.returncode == code, result.stderr
    assert result.stderr.strip().splitlines()[-1] == f"slicemap: {word}"
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.obj"]


@pytest.mark.gl
def test_sigterm_during_gl_raster_leaves_nothing(tmp_path, gl_ctx):
    result = _interrupt(tmp_path, signal.SIGTERM, "gl")
    assert result.returncode == 143, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.obj"]


# -- fitted grids ----------------------------------------------------------------------------------


def random_fitted(width: int, height: int, depth: int, seed: int = 0) -> Slicemap:
    """``random_slicemap`` on a fitted grid: random ranges, some columns empty (and clear)."""
    plain = random_slicemap(width, height, depth, seed)
    rng = np.random.default_rng(seed + 1)
    near = rng.uniform(0, depth / 2, (height, width)).astype(np.float32)
    far = (near + rng.uniform(1, depth / 2, (height, width))).astype(np.float32)
    empty = rng.random((height, width)) < 0.2
    near[empty] = far[empty] = np.nan
    words = plain.words.copy()
    words[:, empty] = 0
    return Slicemap(words, plain.grid.fitted(np.stack([near, far])), plain.mode, plain.meta)


@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
@pytest.mark.parametrize("shape, rows", [((40, 40, 64), 16), ((7, 53, 160), 32), ((5, 1, 32), 16)])
def test_fitted_band_writer_bytes_equal_formats_write(tmp_path, ext, shape, rows):
    slicemap = random_fitted(*shape, seed=sum(shape))
    reference, streamed = tmp_path / f"ref.{ext}", tmp_path / f"str.{ext}"
    formats.write(slicemap, reference)
    write_streamed(slicemap, streamed, rows)
    assert streamed.read_bytes() == reference.read_bytes()
    if ext != "exr":
        assert Path(f"{streamed}.range").read_bytes() == Path(f"{reference}.range").read_bytes()
        ref_side = json.loads(Path(f"{reference}.json").read_text())
        str_side = json.loads(Path(f"{streamed}.json").read_text())
        assert str_side.pop("data") == streamed.name and ref_side.pop("data") == reference.name
        assert str_side["column_range"].pop("data") == streamed.name + ".range"
        assert ref_side["column_range"].pop("data") == reference.name + ".range"
        assert str_side == ref_side
    again = formats.read(streamed)
    assert again.equals(slicemap) and again.grid.same_as(slicemap.grid)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_fitted_exr_stream_is_read_by_openexr(tmp_path):
    import OpenEXR

    slicemap = random_fitted(9, 37, 96, seed=5)
    write_streamed(slicemap, tmp_path / "f.exr", 16)
    channels = OpenEXR.File(str(tmp_path / "f.exr"), separate_channels=True).channels()
    near, far = (np.asarray(channels[n].pixels)[::-1] for n in ("near", "far"))
    assert channels["near"].pixels.dtype == np.float32
    assert np.array_equal(np.stack([near, far]), slicemap.grid.column_range, equal_nan=True)


@pytest.mark.parametrize("mode", ["surface", "solid", "conservative"])
@pytest.mark.parametrize("ext", ["exr", "npy", "u32"])
def test_streamed_fitted_voxelize_gives_the_in_memory_file(tmp_path, mode, ext):
    from slicemap_cli.voxelize import fit_grid

    scene = dyadic_sphere()
    grid = fit_grid(scene, Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=64), mode)
    whole = voxelize(scene, grid, mode=mode, backend="cpu")
    reference = tmp_path / f"ref.{ext}"
    formats.write(whole, reference)
    out = tmp_path / f"streamed.{ext}"
    result = stream.voxelize_to_file(scene, grid, out, mode=mode, backend="cpu", band_bytes=16 * grid.words * 64 * 4)
    assert result.bands == 4 and result.voxels_set == whole.count() > 0
    assert out.read_bytes() == reference.read_bytes()
    if ext != "exr":
        assert Path(f"{out}.range").read_bytes() == Path(f"{reference}.range").read_bytes()
    assert formats.read(out).grid.same_as(grid)


@pytest.mark.gl
def test_streamed_fitted_gl_voxelize_matches_in_memory(tmp_path, gl_ctx):
    from slicemap_cli.voxelize import fit_grid

    scene = dyadic_sphere()
    for mode in ("surface", "solid", "conservative"):
        grid = fit_grid(scene, Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=64), mode)
        whole = voxelize(scene, grid, mode=mode, backend="gl", ctx=gl_ctx)
        out = tmp_path / f"{mode}.exr"
        result = stream.voxelize_to_file(scene, grid, out, mode=mode, ctx=gl_ctx, band_bytes=16 * 2 * 64 * 4)
        assert result.bands == 4
        again = formats.read(out)
        assert again.grid.same_as(grid), mode
        if mode != "conservative":
            assert again.equals(whole), mode
            continue
        # GL conservative widens each test by a float32 margin relative to the band's own
        # coordinates, so a band may settle a tie voxel differently: both hold every exact voxel
        exact = voxelize(scene, grid, mode=mode, backend="cpu").words
        for words in (again.words, whole.words):
            assert not (exact & ~words).any()
        assert popcount(again.words ^ whole.words).sum() <= 1e-3 * popcount(exact).sum()


@pytest.mark.parametrize("ext", ["exr", "npy"])
def test_cli_stream_fitted_gives_the_same_files(invoke, tmp_path, ext):
    box = write_box_obj(tmp_path / "box.obj", 0.25, 0.75)
    args = ["voxelize", box, "--backend", "cpu", "--mode", "solid", "--grid", "fitted",
            "--bounds", "0", "0", "0", "1", "1", "1", "-r", "48"]
    plain = invoke(*args, "-o", tmp_path / f"plain.{ext}", "--json")
    streamed = invoke(*args, "-o", tmp_path / f"streamed.{ext}", "--json", "--stream", "--band-memory", "1")
    assert plain.exit_code == 0 and streamed.exit_code == 0, streamed.output
    assert (tmp_path / f"plain.{ext}").read_bytes() == (tmp_path / f"streamed.{ext}").read_bytes()
    if ext == "npy":
        assert (tmp_path / "plain.npy.range").read_bytes() == (tmp_path / "streamed.npy.range").read_bytes()
    summary = json.loads(streamed.stdout)
    assert summary["streamed"] is not None and summary["grid"] == "fitted"
    assert summary["fitted"] == json.loads(plain.stdout)["fitted"]
