"""Slicemap file formats: round trips, determinism, atomic writes, validation, outside readers.

The oracles are independent of the code under test where it matters: plain ``numpy.load`` and
``numpy.fromfile``, OpenEXR's own python API, the ``exrheader`` tool, and EXR headers built
byte by byte here from the OpenEXR file layout.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slicemap_cli import formats
from slicemap_cli.errors import FormatError
from slicemap_cli.formats import exr
from slicemap_cli.grid import Grid
from slicemap_cli.io import atomic
from slicemap_cli.slicemap import Slicemap

OpenEXR = pytest.importorskip("OpenEXR")

EXTENSIONS = [".exr", ".npy", ".u32"]
META = {"source": "tree.glb", "source_sha256": "0123abcd" * 8, "objects": ["trunk", "leaves"], "passes": 3}


def make_grid(width: int, height: int, depth: int, axis: str = "z") -> Grid:
    return Grid.for_bounds([[-1.0, 0.5, 2.0], [1.0, 2.0, 3.5]], axis=axis, size=(width, height, depth))


def random_slicemap(width: int, height: int, depth: int, *, seed: int = 0, sparse: bool = False,
                    mode: str = "solid", meta: dict[str, Any] | None = None) -> Slicemap:
    grid = make_grid(width, height, depth)
    rng = np.random.default_rng(seed)
    words = rng.integers(0, 2**32, size=(grid.words, height, width), dtype=np.uint32)
    if sparse:  # compressible: ZIP chunks are then really deflated, not stored
        words &= rng.integers(0, 2**32, size=words.shape, dtype=np.uint32) < 2**28
    return Slicemap(words, grid, mode, dict(META if meta is None else meta))


def assert_same(a: Slicemap, b: Slicemap) -> None:
    assert b.words.dtype == np.uint32 and b.words.shape == a.words.shape
    assert np.array_equal(a.words, b.words)
    assert a.grid.same_as(b.grid)
    assert np.array_equal(a.grid.grid_to_world, b.grid.grid_to_world)  # bit-exact, not allclose
    assert b.grid.view == a.grid.view
    assert b.mode == a.mode
    assert b.meta == a.meta


def error_of(call: Any, *args: Any, **kwargs: Any) -> str:
    with pytest.raises(FormatError) as info:
        call(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# -- round trips ------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", EXTENSIONS)
@pytest.mark.parametrize("shape", [(1, 1, 32), (7, 5, 160), (3, 11, 64), (33, 17, 256), (40, 33, 96)])
@pytest.mark.parametrize("sparse", [False, True])
def test_round_trip_is_bit_exact(tmp_path: Path, ext: str, shape: tuple[int, int, int], sparse: bool) -> None:
    original = random_slicemap(*shape, seed=sum(shape), sparse=sparse)
    path = formats.write(original, tmp_path / f"map{ext}")
    assert path == tmp_path / f"map{ext}"
    assert_same(original, formats.read(path))


@settings(max_examples=25, deadline=None)
@given(
    width=st.integers(1, 24), height=st.integers(1, 24), words=st.integers(1, 6),
    ext=st.sampled_from(EXTENSIONS), seed=st.integers(0, 2**31), sparse=st.booleans(),
)
def test_round_trip_random_shapes(width: int, height: int, words: int, ext: str, seed: int, sparse: bool) -> None:
    original = random_slicemap(width, height, 32 * words, seed=seed, sparse=sparse)
    with tempfile.TemporaryDirectory() as folder:
        path = formats.write(original, Path(folder) / f"m{ext}")
        assert_same(original, formats.read(path))


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_round_trip_keeps_empty_meta_and_other_modes(tmp_path: Path, ext: str) -> None:
    original = random_slicemap(4, 3, 32, mode="conservative", meta={})
    again = formats.read(formats.write(original, tmp_path / f"m{ext}"))
    assert again.meta == {} and again.mode == "conservative"


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_perspective_grid_and_view_survive(tmp_path: Path, ext: str) -> None:
    matrix = np.array([[0.1, 0.0, 0.3, -1.0], [0.0, 0.2, 0.1, 0.5], [0.0, 0.0, 0.05, 2.0], [0.0, 0.0, 0.01, 1.0]])
    view = {"kind": "perspective", "eye": [0.0, 1.5, -3.0], "fov_deg": 47.5, "fitted": {"near": [0.25]}}
    grid = Grid(6, 4, 64, matrix, view)
    words = np.random.default_rng(7).integers(0, 2**32, size=(2, 4, 6), dtype=np.uint32)
    original = Slicemap(words, grid, "surface", {"note": "é ☃ unicode"})
    assert_same(original, formats.read(formats.write(original, tmp_path / f"p{ext}")))


def test_slicemap_read_and_write_delegate(tmp_path: Path) -> None:
    original = random_slicemap(5, 4, 64)
    assert original.write(tmp_path / "d.exr") == tmp_path / "d.exr"
    assert_same(original, Slicemap.read(tmp_path / "d.exr"))
    original.write(tmp_path / "d.bin", format="u32")
    assert_same(original, Slicemap.read(tmp_path / "d.bin", format=".U32"))


def test_known_and_registry() -> None:
    assert formats.known() == [".exr", ".npy", ".u32"]
    assert sorted(formats.registry) == ["exr", "npy", "u32"]
    for name, fmt in formats.registry.items():
        assert fmt.name == name and fmt.extension == "." + name
        assert callable(fmt.read) and callable(fmt.write) and callable(fmt.probe)


def test_extension_case_and_explicit_format(tmp_path: Path) -> None:
    original = random_slicemap(3, 2, 32)
    formats.write(original, tmp_path / "UPPER.EXR")
    assert formats.read(tmp_path / "UPPER.EXR").words.tobytes() == original.words.tobytes()
    formats.write(original, tmp_path / "words.dat", format="npy")
    assert (tmp_path / "words.dat.json").is_file()
    assert_same(original, formats.read(tmp_path / "words.dat", format="npy"))
    assert formats.format_for("x.npy").name == "npy"
    assert formats.format_for("x.whatever", format="exr").name == "exr"


def test_probe_magic_numbers(tmp_path: Path) -> None:
    original = random_slicemap(2, 2, 32)
    formats.write(original, tmp_path / "m.exr")
    formats.write(original, tmp_path / "m.npy")
    exr_head = (tmp_path / "m.exr").read_bytes()[:16]
    npy_head = (tmp_path / "m.npy").read_bytes()[:16]
    assert exr_head[:4] == bytes([0x76, 0x2F, 0x31, 0x01])
    assert formats.registry["exr"].probe(exr_head) and not formats.registry["exr"].probe(npy_head)
    assert formats.registry["npy"].probe(npy_head) and not formats.registry["npy"].probe(exr_head)
    assert not formats.registry["u32"].probe(exr_head)


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_read_metadata_without_words(tmp_path: Path, ext: str) -> None:
    original = random_slicemap(9, 4, 96)
    path = formats.write(original, tmp_path / f"m{ext}")
    md = formats.read_metadata(path)
    assert (md["width"], md["height"], md["slices"]) == (9, 4, 96)
    assert md["mode"] == "solid" and md["version"] == 1 and md["slice_mapping"] == "linear"
    assert np.array_equal(np.array(md["grid_to_world"]), original.grid.grid_to_world)
    assert md["source"] == META["source"] and md["source_sha256"] == META["source_sha256"]
    assert md["meta"] == {"objects": ["trunk", "leaves"], "passes": 3}
    assert md["tool_version"] == "0.1.0"


def test_numpy_values_in_meta_are_stored_plainly(tmp_path: Path) -> None:
    original = random_slicemap(2, 2, 32, meta={"count": np.int64(12), "box": np.array([1.5, 2.0]), "p": Path("a/b")})
    again = formats.read(formats.write(original, tmp_path / "m.exr"))
    assert again.meta == {"count": 12, "box": [1.5, 2.0], "p": "a/b"}


# -- the documented layout ------------------------------------------------------------------


def test_worked_example_of_format_md(tmp_path: Path) -> None:
    matrix = np.array([[0.5, 0, 0, 1], [0, 0.5, 0, 2], [0, 0, 0.5, 3], [0, 0, 0, 1]], dtype=float)
    grid = Grid(2, 1, 32, matrix, {"kind": "axis", "axis": "z"})
    dense = np.zeros(grid.shape, dtype=bool)
    dense[0, 0, 0] = dense[2, 0, 0] = dense[31, 0, 1] = True  # voxels (0,0,0), (0,0,2), (1,0,31)
    tiny = Slicemap.from_dense(dense, grid, "surface", {"source": "tiny.obj"})
    formats.write(tiny, tmp_path / "tiny.u32")
    formats.write(tiny, tmp_path / "tiny.npy")
    formats.write(tiny, tmp_path / "tiny.exr")
    assert (tmp_path / "tiny.u32").read_bytes() == bytes.fromhex("05 00 00 00 00 00 00 80")
    npy = (tmp_path / "tiny.npy").read_bytes()
    assert len(npy) == 136 and npy[127:128] == b"\n" and npy[128:] == bytes.fromhex("0500000000000080")
    assert b"{'descr': '<u4', 'fortran_order': False, 'shape': (1, 1, 2), }" in npy[:128]
    side = json.loads((tmp_path / "tiny.u32.json").read_text())
    assert side["grid_to_world"] == matrix.tolist() and side["data"] == "tiny.u32"
    assert side["source"] == "tiny.obj" and side["source_sha256"] is None and side["meta"] == {}
    image = OpenEXR.File(str(tmp_path / "tiny.exr"), separate_channels=True)
    assert sorted(image.channels()) == ["s000.R"]
    assert image.channels()["s000.R"].pixels.tolist() == [[5, 2147483648]]
    points = np.array([[1.3, 2.2, 4.1], [1.3, 2.2, 3.6], [2.0, 2.5, 18.5], [2.01, 2.5, 18.5]])
    assert formats.read(tmp_path / "tiny.exr").occupied_at(points).tolist() == [True, False, True, False]


def test_channel_names_follow_rgba_layers() -> None:
    assert exr.channel_names(5) == ["s000.R", "s000.G", "s000.B", "s000.A", "s001.R"]
    assert exr.channel_name(511) == "s127.A" and exr.channel_name(2047) == "s511.A"


def test_exr_rows_are_flipped_and_one_voxel_lands_where_documented(tmp_path: Path) -> None:
    grid = make_grid(6, 4, 160)
    dense = np.zeros(grid.shape, dtype=bool)
    i, j, k = 5, 0, 133  # word q = 4 -> channel s001.R, bit 5
    dense[k, j, i] = True
    formats.write(Slicemap.from_dense(dense, grid), tmp_path / "one.exr")
    channels = OpenEXR.File(str(tmp_path / "one.exr"), separate_channels=True).channels()
    assert sorted(channels) == ["s000.A", "s000.B", "s000.G", "s000.R", "s001.R"]
    for name, channel in channels.items():
        expected = np.zeros((4, 6), dtype=np.uint32)
        if name == "s001.R":
            expected[4 - 1 - j, i] = 1 << 5  # grid row j is image row H-1-j
        assert channel.pixels.dtype == np.uint32
        assert np.array_equal(channel.pixels, expected), name


# -- outside readers ---------------------------------------------------------------------------


def test_plain_numpy_load_reads_npy(tmp_path: Path) -> None:
    grid = make_grid(7, 5, 96)
    dense = np.zeros(grid.shape, dtype=bool)
    dense[70, 3, 6] = True
    formats.write(Slicemap.from_dense(dense, grid), tmp_path / "one.npy")
    words = np.load(tmp_path / "one.npy")
    assert words.dtype == np.dtype("<u4") and words.shape == (3, 5, 7) and words.flags.c_contiguous
    assert (int(words[70 // 32, 3, 6]) >> (70 % 32)) & 1 == 1
    assert sum(bin(int(x)).count("1") for x in words.ravel()) == 1
    side = json.loads((tmp_path / "one.npy.json").read_text())
    assert side["format"] == "slicemap" and side["version"] == 1 and side["data"] == "one.npy"
    assert side["layout"] == "words[q, j, i], bit b of word is voxel (i, j, 32q+b)"
    assert (side["width"], side["height"], side["slices"]) == (7, 5, 96)


def test_plain_fromfile_reads_u32(tmp_path: Path) -> None:
    original = random_slicemap(5, 3, 64)
    formats.write(original, tmp_path / "m.u32")
    raw = np.fromfile(tmp_path / "m.u32", dtype="<u4")
    assert raw.size == 2 * 3 * 5
    assert np.array_equal(raw.reshape(2, 3, 5), original.words)
    q, j, i = 1, 2, 4  # the documented byte offset 4 * ((q * H + j) * W + i)
    data = (tmp_path / "m.u32").read_bytes()
    offset = 4 * ((q * 3 + j) * 5 + i)
    assert struct.unpack_from("<I", data, offset)[0] == original.words[q, j, i]


def test_openexr_api_reads_our_exr(tmp_path: Path) -> None:
    original = random_slicemap(13, 9, 160, sparse=True)
    formats.write(original, tmp_path / "m.exr")
    image = OpenEXR.File(str(tmp_path / "m.exr"), separate_channels=True)
    header, channels = image.header(), image.channels()
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    assert header["slicemapVersion"] == 1 and header["slicemapSlices"] == 160
    assert (header["slicemapWidth"], header["slicemapHeight"]) == (13, 9)
    assert header["slicemapMode"] == "solid" and header["slicemapSliceMapping"] == "linear"
    assert header["slicemapSource"] == "tree.glb" and header["slicemapSourceSha256"] == META["source_sha256"]
    assert np.array_equal(header["slicemapGridToWorld"], original.grid.grid_to_world)
    assert json.loads(header["slicemapView"]) == original.grid.view
    assert json.loads(header["slicemapMeta"]) == {"objects": ["trunk", "leaves"], "passes": 3}
    for q in range(5):
        pixels = channels[f"s{q // 4:03d}.{'RGBA'[q % 4]}"].pixels
        assert np.array_equal(pixels[::-1], original.words[q])


@pytest.mark.skipif(shutil.which("exrheader") is None, reason="exrheader (Debian package openexr) not installed")
def test_exrheader_lists_uint_channels_and_slicemap_attributes(tmp_path: Path) -> None:
    formats.write(random_slicemap(6, 4, 160), tmp_path / "m.exr")
    out = subprocess.run(["exrheader", str(tmp_path / "m.exr")], capture_output=True, text=True, check=True).stdout
    for name in ["s000.R", "s000.G", "s000.B", "s000.A", "s001.R"]:
        assert f"{name}, 32-bit unsigned integer, sampling 1 1" in out
    assert "s001.G" not in out
    assert "compression (type compression): zip" in out
    assert "dataWindow (type box2i): (0 0) - (5 3)" in out
    assert "slicemapVersion (type int): 1" in out
    assert "slicemapWidth (type int): 6" in out and "slicemapHeight (type int): 4" in out
    assert "slicemapSlices (type int): 160" in out
    assert 'slicemapMode (type string): "solid"' in out
    assert "slicemapGridToWorld (type m44d)" in out
    assert 'slicemapSource (type string): "tree.glb"' in out
    assert 'slicemapToolVersion (type string): "0.1.0"' in out


def openexr_file(path: Path, words: np.ndarray, attributes: dict[str, Any], compression: Any = None,
                 names: list[str] | None = None) -> None:
    """An EXR written by OpenEXR's API with hand-written attributes (not our writer)."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION if compression is None else compression,
              "type": OpenEXR.scanlineimage}
    header.update(attributes)
    names = names or [f"s{q // 4:03d}.{'RGBA'[q % 4]}" for q in range(words.shape[0])]
    channels = {name: np.ascontiguousarray(words[q, ::-1]) for q, name in enumerate(names)}
    OpenEXR.File(header, channels).write(str(path))


def hand_attributes(width: int, height: int, slices: int, matrix: np.ndarray) -> dict[str, Any]:
    return {
        "slicemapVersion": 1, "slicemapWidth": width, "slicemapHeight": height, "slicemapSlices": slices,
        "slicemapMode": "surface", "slicemapView": '{"kind": "axis", "axis": "x"}',
        "slicemapGridToWorld": np.array(matrix, dtype=np.float64),
    }


@pytest.mark.parametrize("compression", ["NO_COMPRESSION", "ZIPS_COMPRESSION", "RLE_COMPRESSION", "PIZ_COMPRESSION"])
def test_reads_exr_written_by_openexr_with_other_compressions(tmp_path: Path, compression: str) -> None:
    grid = make_grid(11, 19, 160, axis="x")
    rng = np.random.default_rng(3)
    words = rng.integers(0, 2**32, size=(5, 19, 11), dtype=np.uint32)
    words[:, 4:12] = 0
    openexr_file(tmp_path / "f.exr", words, hand_attributes(11, 19, 160, grid.grid_to_world),
                 getattr(OpenEXR, compression))
    again = formats.read(tmp_path / "f.exr")
    assert np.array_equal(again.words, words)
    assert again.grid.same_as(grid) and again.grid.view == {"kind": "axis", "axis": "x"}
    assert again.mode == "surface" and again.meta == {}


# -- determinism and atomic writes ----------------------------------------------------------


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_same_input_gives_identical_bytes(tmp_path: Path, ext: str) -> None:
    original = random_slicemap(37, 21, 160, sparse=True)
    first = formats.write(original, tmp_path / f"m{ext}").read_bytes()
    first_side = (tmp_path / f"m{ext}.json").read_bytes() if ext != ".exr" else b""
    again = random_slicemap(37, 21, 160, sparse=True)  # equal content, fresh objects
    assert formats.write(again, tmp_path / f"m{ext}").read_bytes() == first
    if ext != ".exr":
        assert (tmp_path / f"m{ext}.json").read_bytes() == first_side
    other = tmp_path / "sub"
    other.mkdir()
    assert formats.write(original, other / f"m{ext}").read_bytes() == first


def test_exr_bytes_identical_across_processes(tmp_path: Path) -> None:
    script = (
        "import sys, numpy as np\n"
        "from slicemap_cli.grid import Grid\nfrom slicemap_cli.slicemap import Slicemap\n"
        "from slicemap_cli import formats\n"
        "g = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(64, 48, 96))\n"
        "w = np.random.default_rng(5).integers(0, 2**32, size=(3, 48, 64), dtype=np.uint32)\n"
        "w[:, :20] = 0\n"
        "formats.write(Slicemap(w, g, 'surface', {'source': 's.glb'}), sys.argv[1])\n"
    )
    for name in ("a.exr", "b.exr"):
        subprocess.run([sys.executable, "-c", script, str(tmp_path / name)], check=True)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_failed_npy_write_leaves_no_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def half_then_fail(fp: Any, array: Any, **kwargs: Any) -> None:
        fp.write(b"\x93NUMPY partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np.lib.format, "write_array", half_then_fail)
    message = error_of(formats.write, random_slicemap(4, 4, 32), tmp_path / "m.npy")
    assert "m.npy" in message and "No space left on device" in message
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_failed_exr_write_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "m.exr"
    old = random_slicemap(4, 4, 32, seed=1)
    formats.write(old, target)
    before = target.read_bytes()

    class BrokenFile:
        def __init__(self, *args: Any) -> None:
            pass

        def write(self, fp: Any) -> None:
            fp.write(b"\x76\x2f\x31\x01 half an image")
            raise RuntimeError("simulated OpenEXR failure")

    fake = SimpleNamespace(File=BrokenFile, ZIP_COMPRESSION=OpenEXR.ZIP_COMPRESSION, scanlineimage=OpenEXR.scanlineimage)
    monkeypatch.setattr(exr, "openexr_module", lambda where: fake)
    message = error_of(formats.write, random_slicemap(4, 4, 32, seed=2), target)
    assert "m.exr" in message and "simulated OpenEXR failure" in message
    assert target.read_bytes() == before
    assert leftovers(tmp_path) == []
    monkeypatch.undo()
    assert_same(old, formats.read(target))


def test_failed_sidecar_write_leaves_neither_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real_fsync = os.fsync

    def fsync_fails_second_time(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 2:  # the data temp is complete; the sidecar's is not
            raise OSError(5, "Input/output error")
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync_fails_second_time)
    message = error_of(formats.write, random_slicemap(4, 4, 32), tmp_path / "m.u32")
    assert "m.u32.json" in message and "Input/output error" in message
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_written_files_get_normal_permissions(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    os.umask(mask)
    formats.write(random_slicemap(2, 2, 32), tmp_path / "m.npy")
    for name in ("m.npy", "m.npy.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~mask


def test_missing_parent_folder_is_an_error(tmp_path: Path) -> None:
    message = error_of(formats.write, random_slicemap(2, 2, 32), tmp_path / "no" / "such" / "m.exr")
    assert "does not exist" in message and str(tmp_path / "no" / "such") in message
    assert not (tmp_path / "no").exists()


def test_target_that_is_a_folder_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "d.npy").mkdir()
    assert "is a folder" in error_of(formats.write, random_slicemap(2, 2, 32), tmp_path / "d.npy")


def test_meta_that_cannot_be_json_is_refused_before_writing(tmp_path: Path) -> None:
    bad = random_slicemap(2, 2, 32, meta={"thing": object()})
    for ext in EXTENSIONS:
        assert "cannot be stored as JSON" in error_of(formats.write, bad, tmp_path / f"m{ext}")
    assert list(tmp_path.iterdir()) == []


# -- format selection -------------------------------------------------------------------------


def test_unknown_extension_names_the_known_ones(tmp_path: Path) -> None:
    message = error_of(formats.read, tmp_path / "scene.vxl")
    assert "unknown slicemap format '.vxl' (known: .exr, .npy, .u32); pass --format" in message
    assert "scene.vxl" in message
    assert "unknown slicemap format '.vxl'" in error_of(formats.write, random_slicemap(2, 2, 32), tmp_path / "s.vxl")
    assert "no file extension" in error_of(formats.read, tmp_path / "noext")
    assert "unknown slicemap format 'tiff'" in error_of(formats.read, tmp_path / "m.exr", format="tiff")


# -- stdin / stdout -----------------------------------------------------------------------


def fake_stream(data: bytes = b"") -> SimpleNamespace:
    return SimpleNamespace(buffer=io.BytesIO(data))


def test_exr_to_stdout_and_back_from_stdin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    original = random_slicemap(9, 7, 160, sparse=True)
    out = fake_stream()
    monkeypatch.setattr(sys, "stdout", out)
    assert formats.write(original, "-", format="exr") == Path("-")
    streamed = out.buffer.getvalue()
    assert streamed == formats.write(original, tmp_path / "m.exr").read_bytes()
    monkeypatch.setattr(sys, "stdin", fake_stream(streamed))
    assert_same(original, formats.read("-"))  # sniffed from the magic number
    monkeypatch.setattr(sys, "stdin", fake_stream(streamed))
    assert_same(original, formats.read("-", format="exr"))


def test_stream_refusals(monkeypatch: pytest.MonkeyPatch) -> None:
    sm = random_slicemap(2, 2, 32)
    monkeypatch.setattr(sys, "stdout", fake_stream())
    assert "pass --format" in error_of(formats.write, sm, "-")
    for name in ("npy", "u32"):
        message = error_of(formats.write, sm, "-", format=name)
        assert f".{name} cannot be streamed" in message and "sidecar" in message
    assert sys.stdout.buffer.getvalue() == b""
    monkeypatch.setattr(sys, "stdin", fake_stream(b"\x93NUMPY\x01\x00 whatever"))
    assert ".npy cannot be streamed" in error_of(formats.read, "-")
    monkeypatch.setattr(sys, "stdin", fake_stream(b"hello, not a slicemap"))
    assert "not a slicemap stream" in error_of(formats.read, "-")
    monkeypatch.setattr(sys, "stdin", fake_stream(b"\x76\x2f\x31\x01\x02\x00"))
    assert "<stdin>: truncated" in error_of(formats.read, "-", format="exr")


def test_real_pipe_through_stdin_and_stdout(tmp_path: Path) -> None:
    path = formats.write(random_slicemap(16, 8, 64, sparse=True), tmp_path / "m.exr")
    script = "from slicemap_cli import formats; formats.write(formats.read('-'), '-', format='exr')"
    with open(path, "rb") as stdin:  # a pipe-like, non-seekable stdin via cat
        cat = subprocess.Popen(["cat"], stdin=stdin, stdout=subprocess.PIPE)
        done = subprocess.run([sys.executable, "-c", script], stdin=cat.stdout, capture_output=True, check=True)
        cat.wait()
    assert done.stdout == path.read_bytes()
    assert done.stderr == b""


# -- sidecar validation -------------------------------------------------------------------


@pytest.fixture(params=[".npy", ".u32"])
def sidecar_file(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    return formats.write(random_slicemap(5, 3, 64), tmp_path / f"m{request.param}")


def edit_sidecar(path: Path, **changes: Any) -> None:
    side = path.with_name(path.name + ".json")
    md = json.loads(side.read_text())
    for key, value in changes.items():
        if value is KeyError:
            del md[key]
        else:
            md[key] = value
    side.write_text(json.dumps(md))


def test_missing_sidecar(sidecar_file: Path) -> None:
    sidecar_file.with_name(sidecar_file.name + ".json").unlink()
    message = error_of(formats.read, sidecar_file)
    assert f"sidecar {sidecar_file.name}.json is missing" in message and str(sidecar_file) in message


def test_unparsable_sidecar(sidecar_file: Path) -> None:
    sidecar_file.with_name(sidecar_file.name + ".json").write_text('{"format": "slicemap", "version": 1,')
    assert "is not valid JSON" in error_of(formats.read, sidecar_file)


def test_sidecar_that_is_not_an_object(sidecar_file: Path) -> None:
    sidecar_file.with_name(sidecar_file.name + ".json").write_text("[1, 2, 3]")
    assert "JSON object" in error_of(formats.read, sidecar_file)


@pytest.mark.parametrize(
    "changes, phrase",
    [
        ({"format": "voxels"}, "not a slicemap sidecar"),
        ({"version": 2}, "unsupported slicemap version 2"),
        ({"slice_mapping": "log"}, "unsupported slice mapping 'log'"),
        ({"width": KeyError}, "'width' must be an integer"),
        ({"slices": "64"}, "'slices' must be an integer"),
        ({"slices": 48}, "multiple of 32"),
        ({"mode": "fuzzy"}, "unknown slicemap mode 'fuzzy'"),
        ({"grid_to_world": [[1, 0, 0], [0, 1, 0]]}, "4 rows of 4"),
        ({"grid_to_world": KeyError}, "'grid_to_world' is missing"),
        ({"grid_to_world": [[0] * 4] * 4}, "singular"),
        ({"view": [1]}, "'view' must be a JSON object"),
        ({"meta": "x"}, "'meta' must be a JSON object"),
        ({"source": 5}, "'source' must be a string"),
    ],
)
def test_bad_sidecar_fields(sidecar_file: Path, changes: dict[str, Any], phrase: str) -> None:
    edit_sidecar(sidecar_file, **changes)
    message = error_of(formats.read, sidecar_file)
    assert phrase in message and sidecar_file.name in message


def test_sidecar_shape_disagrees_with_data(sidecar_file: Path) -> None:
    edit_sidecar(sidecar_file, width=6)
    message = error_of(formats.read, sidecar_file)
    assert ("does not match the sidecar" if sidecar_file.suffix == ".npy" else "truncated") in message


@pytest.mark.parametrize("ext", EXTENSIONS)
def test_reading_a_folder_is_an_error(tmp_path: Path, ext: str) -> None:
    (tmp_path / f"d{ext}").mkdir()
    assert "is a folder" in error_of(formats.read, tmp_path / f"d{ext}")


def test_missing_data_file_is_reported_before_its_sidecar(tmp_path: Path) -> None:
    assert "no such file" in error_of(formats.read, tmp_path / "nothing.npy")
    assert "no such file" in error_of(formats.read, tmp_path / "nothing.u32")
    assert "no such file" in error_of(formats.read, tmp_path / "nothing.exr")


# -- .npy / .u32 data validation -------------------------------------------------------------


def npy_with_sidecar(tmp_path: Path, array: np.ndarray, width: int = 5, height: int = 3, slices: int = 64) -> Path:
    path = formats.write(random_slicemap(width, height, slices), tmp_path / "m.npy")
    np.save(path, array)
    return path


@pytest.mark.parametrize(
    "array, phrase",
    [
        (np.zeros((2, 3, 5), dtype=np.float32), "dtype is <f4"),
        (np.zeros((2, 3, 5), dtype=">u4"), "dtype is >u4"),
        (np.zeros((2, 3, 5), dtype=np.int32), "dtype is <i4"),
        (np.asfortranarray(np.zeros((2, 3, 5), dtype=np.uint32)), "Fortran order"),
        (np.zeros((2, 5, 3), dtype=np.uint32), "shape (2, 5, 3) does not match the sidecar"),
        (np.zeros((3, 5), dtype=np.uint32), "does not match the sidecar"),
    ],
)
def test_npy_array_must_match(tmp_path: Path, array: np.ndarray, phrase: str) -> None:
    assert phrase in error_of(formats.read, npy_with_sidecar(tmp_path, array))


def test_npy_truncated_and_trailing_bytes(tmp_path: Path) -> None:
    path = formats.write(random_slicemap(5, 3, 64), tmp_path / "m.npy")
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    assert "truncated: 115 bytes of data, the header needs 120" in error_of(formats.read, path)
    path.write_bytes(data + b"\0\0\0\0")
    assert "4 unexpected bytes after the array data" in error_of(formats.read, path)
    path.write_bytes(b"PK\x03\x04 a zip, not npy" + data[20:])
    assert "not a .npy file" in error_of(formats.read, path)
    path.write_bytes(data[:8])
    assert "malformed .npy header" in error_of(formats.read, path)


def test_u32_size_must_match(tmp_path: Path) -> None:
    path = formats.write(random_slicemap(5, 3, 64), tmp_path / "m.u32")
    data = path.read_bytes()
    path.write_bytes(data[:-1])
    assert "truncated: 119 bytes" in error_of(formats.read, path)
    path.write_bytes(data + b"\0" * 4)
    assert "124 bytes, more than the 120" in error_of(formats.read, path)


def test_small_file_claiming_a_huge_grid_is_refused_at_once(tmp_path: Path) -> None:
    claim = {"width": 60000, "height": 60000, "slices": 64}
    u32 = formats.write(random_slicemap(2, 2, 32), tmp_path / "big.u32")
    u32.write_bytes(b"\0" * 1024)
    edit_sidecar(u32, **claim)
    npy = formats.write(random_slicemap(2, 2, 32), tmp_path / "big.npy")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<u4", "fortran_order": False, "shape": (2, 60000, 60000)})
    npy.write_bytes(header.getvalue() + b"\0" * 1024)
    edit_sidecar(npy, **claim)
    tracemalloc.start()
    try:
        for path in (u32, npy):
            assert "truncated" in error_of(formats.read, path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * 2**20  # the claimed grid is 28.8 GB


# -- EXR validation ---------------------------------------------------------------------------


def test_exr_without_slicemap_attributes(tmp_path: Path) -> None:
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"R": np.zeros((4, 4), np.float32)}).write(str(tmp_path / "photo.exr"))
    message = error_of(formats.read, tmp_path / "photo.exr")
    assert "not a slicemap EXR: no slicemapVersion attribute" in message and "photo.exr" in message


def exr_case(tmp_path: Path, attributes: dict[str, Any] | None = None, names: list[str] | None = None,
             dtype: Any = np.uint32, words: int = 5) -> Path:
    grid = make_grid(6, 4, 160)
    attrs = hand_attributes(6, 4, 160, grid.grid_to_world)
    attrs.update(attributes or {})
    data = np.arange(words * 4 * 6, dtype=np.uint32).reshape(words, 4, 6)
    path = tmp_path / "case.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **attrs}
    names = names or [f"s{q // 4:03d}.{'RGBA'[q % 4]}" for q in range(words)]
    OpenEXR.File(header, {n: np.ascontiguousarray(data[q].astype(dtype)) for q, n in enumerate(names)}).write(str(path))
    return path


def test_hand_made_exr_case_is_valid(tmp_path: Path) -> None:
    assert formats.read(exr_case(tmp_path)).words.shape == (5, 4, 6)


@pytest.mark.parametrize(
    "kwargs, phrase",
    [
        ({"attributes": {"slicemapVersion": 2}}, "unsupported slicemap version 2"),
        ({"attributes": {"slicemapWidth": "6"}}, "attribute slicemapWidth has type string, expected int"),
        ({"attributes": {"slicemapWidth": 7}}, "image is 6x4 pixels but slicemapWidth x slicemapHeight is 7x4"),
        ({"attributes": {"slicemapSlices": 128}}, "unexpected s001.R"),
        ({"attributes": {"slicemapSlices": 100}}, "multiple of 32"),
        ({"attributes": {"slicemapMode": "fuzzy"}}, "unknown slicemap mode 'fuzzy'"),
        ({"attributes": {"slicemapView": "{not json"}}, "slicemapView is not valid JSON"),
        ({"attributes": {"slicemapMeta": "[1]"}}, "slicemapMeta must hold a JSON object"),
        ({"attributes": {"slicemapSliceMapping": "log"}}, "unsupported slice mapping 'log'"),
        ({"attributes": {"slicemapGridToWorld": np.zeros((4, 4))}}, "singular"),
        ({"words": 4}, "missing s001.R"),
        ({"names": ["s000.R", "s000.G", "s000.B", "s000.A", "s001.G"]}, "missing s001.R"),
        ({"names": ["s000.R", "s000.G", "s000.B", "s000.A", "s001.R", "extra"], "words": 6}, "unexpected extra"),
        ({"dtype": np.float32}, "is FLOAT, slicemap channels are UINT"),
        ({"dtype": np.float16}, "is HALF, slicemap channels are UINT"),
    ],
)
def test_bad_exr(tmp_path: Path, kwargs: dict[str, Any], phrase: str) -> None:
    message = error_of(formats.read, exr_case(tmp_path, **kwargs))
    assert phrase in message and "case.exr" in message


def test_exr_missing_required_attribute(tmp_path: Path) -> None:
    path = exr_case(tmp_path)
    data = path.read_bytes().replace(b"slicemapMode\0", b"slicemapMood\0")
    path.write_bytes(data)
    assert "without its slicemapMode attribute" in error_of(formats.read, path)


def test_truncated_and_damaged_exr(tmp_path: Path) -> None:
    path = formats.write(random_slicemap(40, 33, 160, sparse=True), tmp_path / "m.exr")
    data = path.read_bytes()
    for cut in (3, 8, 200, len(data) // 2, len(data) - 1):
        path.write_bytes(data[:cut])
        assert "truncated" in error_of(formats.read, path), cut
    damaged = bytearray(data)
    damaged[len(data) * 3 // 4] ^= 0xFF
    path.write_bytes(bytes(damaged))
    assert "damaged" in error_of(formats.read, path)
    path.write_bytes(b"\x93NUMPY" + data[6:])
    assert "not an OpenEXR file" in error_of(formats.read, path)


def test_exr_validation_prints_nothing(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path = formats.write(random_slicemap(40, 33, 160, sparse=True), tmp_path / "m.exr")
    path.write_bytes(path.read_bytes()[:-100])
    error_of(formats.read, path)
    assert capfd.readouterr() == ("", "")


# Hand-built EXR headers, from the OpenEXR file layout, for claims no real writer would make.


def _attr(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def forged_exr(width: int, height: int, slices: int, body: bytes) -> bytes:
    names = [f"s{q // 4:03d}.{'RGBA'[q % 4]}" for q in range(slices // 32)]
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", 0, 0, 1, 1) for n in sorted(names)) + b"\0"
    box = struct.pack("<4i", 0, 0, width - 1, height - 1)
    matrix = struct.pack("<16d", *np.eye(4).ravel())
    header = b"".join([
        _attr("channels", "chlist", chlist), _attr("compression", "compression", b"\x03"),
        _attr("dataWindow", "box2i", box), _attr("displayWindow", "box2i", box),
        _attr("lineOrder", "lineOrder", b"\0"), _attr("pixelAspectRatio", "float", struct.pack("<f", 1)),
        _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0, 0)),
        _attr("screenWindowWidth", "float", struct.pack("<f", 1)),
        _attr("slicemapGridToWorld", "m44d", matrix), _attr("slicemapHeight", "int", struct.pack("<i", height)),
        _attr("slicemapMode", "string", b"surface"), _attr("slicemapSlices", "int", struct.pack("<i", slices)),
        _attr("slicemapVersion", "int", struct.pack("<i", 1)), _attr("slicemapView", "string", b"{}"),
        _attr("slicemapWidth", "int", struct.pack("<i", width)),
    ])
    return b"\x76\x2f\x31\x01" + struct.pack("<I", 2) + header + b"\0" + body


def test_forged_exr_headers_are_refused_before_allocating(tmp_path: Path) -> None:
    path = tmp_path / "forged.exr"
    tracemalloc.start()
    try:
        path.write_bytes(forged_exr(60000, 60000, 64, b"\0" * 1024))
        assert "ends inside the table of 3750 chunk offsets" in error_of(formats.read, path)
        # One 16-row chunk of 65536 x 16 UINT pixels (4 MiB) said to fit in 100 bytes.
        table_end = len(forged_exr(65536, 16, 32, b"")) + 8
        chunk = struct.pack("<ii", 0, 100) + b"\0" * 100
        path.write_bytes(forged_exr(65536, 16, 32, struct.pack("<Q", table_end) + chunk))
        assert "holds 100 bytes for 4194304 bytes of pixels" in error_of(formats.read, path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 * 2**20


def test_hand_encoded_zip_exr_decodes_like_openexr(tmp_path: Path) -> None:
    # A file ZIP-encoded here by hand from the steps in docs/FORMAT.md, read by both our
    # reader and OpenEXR's: the byte layout documented is the one they agree on.
    import zlib

    width, height = 64, 16  # one 16-scanline ZIP chunk
    pixels = (np.arange(width * height, dtype=np.uint64).reshape(height, width) * 2654435761 % 2**32).astype("<u4")
    pixels[3:9] = 0  # compressible
    raw = np.frombuffer(pixels.tobytes(), np.uint8)  # one channel: per scanline, W words
    split = np.concatenate([raw[0::2], raw[1::2]])
    predicted = split.copy()
    predicted[1:] = (split[1:].astype(np.int64) - split[:-1].astype(np.int64) + 128) % 256
    packed = zlib.compress(predicted.tobytes())
    assert len(packed) < raw.size
    prefix = forged_exr(width, height, 32, b"")
    body = struct.pack("<Q", len(prefix) + 8) + struct.pack("<ii", 0, len(packed)) + packed
    path = tmp_path / "hand.exr"
    path.write_bytes(prefix + body)
    theirs = OpenEXR.File(str(path), separate_channels=True).channels()["s000.R"].pixels
    assert np.array_equal(theirs, pixels)
    assert np.array_equal(formats.read(path).words[0], pixels[::-1])
