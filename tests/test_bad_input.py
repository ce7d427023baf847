"""Bad, hostile and absurd input: one clean line, the documented exit code, nothing written.

- The malformed corpus of tests/data/bad (see tests/data/README.md) through the real command
  line: exit 1 (2 for bad options), exactly one ``Error:`` line on stderr, no traceback, no
  output or temporary file.
- Fuzzing (hypothesis) of every reader, from valid small files with bits flipped, bytes cut,
  header fields and JSON numbers changed: a value or a ``SlicemapError``, nothing else, and no
  hang (each example runs under an alarm).
- A 1 KB file claiming 100000 x 100000 pixels is refused at once, allocating nothing.
- No EGL driver: the message names the library, the packages and ``--backend cpu``.
- Hostile glTF URIs: refused, with nothing opened outside the scene's folder and no socket made;
  ``--allow-external-uris`` lifts only the folder rule; textures are never decoded.
"""
from __future__ import annotations

import base64
import builtins
import contextlib
import ctypes
import ctypes.util
import io
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tracemalloc
from datetime import timedelta
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slicemap_cli import exchange, formats
from slicemap_cli.errors import FormatError, SceneError, SlicemapError
from slicemap_cli.exchange.base import Options
from slicemap_cli.grid import Grid
from slicemap_cli.scene import load_scene
from slicemap_cli.slicemap import Slicemap

BAD = Path(__file__).resolve().parent / "data" / "bad"
SHARED_DUCK = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "gltf" / "Duck.glb"
SLICEMAP = [sys.executable, "-m", "slicemap_cli.cli.main"]
EGL_PACKAGES = "libegl1 libgl1-mesa-dri libegl-mesa0"


def one_clean_line(stderr: str, phrase: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("Error: ") and phrase in lines[0], stderr
    assert "Traceback" not in stderr
    return lines[0]


def files_in(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# -- glTF writers ----------------------------------------------------------------------------------


def gltf_doc(positions: Any, indices: Any, images: list | None = None) -> tuple[dict, bytes]:
    pos = np.asarray(positions, "<f4")
    idx = np.asarray(indices, "<u4").ravel()
    blob = pos.tobytes() + idx.tobytes()
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "thing"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": len(idx), "type": "SCALAR"},
        ],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
                        {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": idx.nbytes}],
        "buffers": [{"byteLength": len(blob)}],
    }
    return doc, blob


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    raw = json.dumps(doc).encode()
    raw += b" " * (-len(raw) % 4)
    blob = blob + b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(raw), 0x4E4F534A) + raw + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def tetra_doc() -> tuple[dict, bytes]:
    return gltf_doc([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


# -- the corpus through the command line ------------------------------------------------------------


SCENE_CASES = [
    ("truncated.glb", "truncated .glb"),
    ("invalid_json.gltf", "invalid JSON"),
    ("missing_bin.gltf", "not found"),
    ("short_bin.gltf", "byteLength says"),
    ("accessor_past_buffer.gltf", "past the end of bufferView 0"),
    ("nan_vertex.obj", "not finite"),
    ("inf_vertex.obj", "not finite"),
    ("inf_vertex.gltf", "not finite"),
    ("only_vertices.obj", "no triangles"),
    ("huge_index.gltf", "out of range"),
    ("huge_index.obj", "out of range"),
    ("index_out_of_range.ply", "out of range"),
    ("non_utf8_name.glb", "not UTF-8"),
    ("outside_uri.gltf", "resolves outside the scene's folder"),
    ("http_uri.gltf", "has a scheme ('http:')"),
]


@pytest.mark.parametrize("name, phrase", SCENE_CASES)
def test_bad_scene_through_the_cli(invoke, tmp_path, name, phrase):
    out = tmp_path / "out.npy"
    result = invoke("voxelize", BAD / name, "--backend", "cpu", "-r", "8", "-o", out)
    assert result.exit_code == 1
    assert name in one_clean_line(result.stderr, phrase)
    assert files_in(tmp_path) == []


SLICEMAP_CASES = [
    ("plain.exr", "not a slicemap EXR: no slicemapVersion attribute"),
    ("wrong_version.exr", "unsupported slicemap version 2"),
    ("wrong_exr_version.exr", "unsupported OpenEXR file version 3"),
    ("truncated.exr", "truncated"),
    ("wrong_dtype.npy", "array dtype is <f4"),
    ("wrong_shape.npy", "does not match the sidecar"),
    ("missing_sidecar.npy", "sidecar missing_sidecar.npy.json is missing"),
    ("inconsistent_sidecar.u32", "4x3x64 grid needs 96"),
]


@pytest.mark.parametrize("name, phrase", SLICEMAP_CASES)
def test_bad_slicemap_through_the_cli(invoke, tmp_path, name, phrase):
    for args in (["info", BAD / name], ["convert", BAD / name, tmp_path / "out.binvox"]):
        result = invoke(*args)
        assert result.exit_code == 1
        assert name in one_clean_line(result.stderr, phrase)
        assert files_in(tmp_path) == []


def test_corpus_in_a_real_process_is_one_line_without_traceback(tmp_path):
    """The same through ``python -m``: what a shell sees (click's runner hides nothing here)."""
    for args, phrase in (
        (["voxelize", str(BAD / "accessor_past_buffer.gltf"), "--backend", "cpu", "-o", str(tmp_path / "o.exr")],
         "past the end"),
        (["info", str(BAD / "wrong_version.exr")], "unsupported slicemap version 2"),
        (["voxelize", str(BAD / "zero_area.obj"), "--size", "0", "4", "4", "-o", str(tmp_path / "o.exr")],
         "W H D must be positive integers"),
    ):
        proc = subprocess.run(SLICEMAP + args, capture_output=True, text=True, timeout=120)
        assert proc.returncode in (1, 2)
        one_clean_line(proc.stderr, phrase)
        assert proc.stdout == ""
    assert files_in(tmp_path) == []


def test_zero_area_triangles_load_and_voxelize(invoke, tmp_path):
    # zero_area.obj: the closed box [0.25, 0.75]^3 plus a triangle with a repeated corner and
    # one through three collinear points; at 32^3 over [0, 1]^3 the voxel centres inside the
    # box are those with indices 8..23 on every axis.
    scene = load_scene(BAD / "zero_area.obj")
    assert scene.triangle_count == 14 and any("2 zero-area triangles" in w for w in scene.warnings)
    out = tmp_path / "box.npy"
    result = invoke("voxelize", BAD / "zero_area.obj", "--backend", "cpu", "--mode", "solid",
                    "--bounds", "0", "0", "0", "1", "1", "1", "-r", "32", "-o", out)
    assert result.exit_code == 0, result.output
    # counted on the load's thread after the scene is handed over: still said once, as a warning
    assert result.output.count("2 zero-area triangles kept") == 1
    assert "warning: " in result.output.split("2 zero-area triangles kept")[0].splitlines()[-1]
    expected = np.zeros((32, 32, 32), bool)
    expected[8:24, 8:24, 8:24] = True
    assert np.array_equal(formats.read(out).to_dense(), expected)
    # surface mode: the degenerate triangles add nothing to the box's own voxels
    lines = (BAD / "zero_area.obj").read_text().splitlines()
    (tmp_path / "clean.obj").write_text("\n".join(lines[:-2]) + "\n")
    for name in ("zero_area", "clean"):
        source = BAD / "zero_area.obj" if name == "zero_area" else tmp_path / "clean.obj"
        assert invoke("voxelize", source, "--backend", "cpu", "--bounds", "0", "0", "0", "1", "1", "1",
                      "-r", "32", "-o", tmp_path / f"{name}.exr").exit_code == 0
    assert formats.read(tmp_path / "zero_area.exr").equals(formats.read(tmp_path / "clean.exr"))


def test_non_utf8_obj_name_loads_with_a_readable_name(invoke, tmp_path):
    result = invoke("voxelize", BAD / "non_utf8_name.obj", "--backend", "cpu", "-r", "8",
                    "-o", tmp_path / "n.npy", "--json")
    assert result.exit_code == 0, result.output
    names = formats.read(tmp_path / "n.npy").meta["objects"]
    assert len(names) == 1 and names[0].startswith("caf")
    names[0].encode("utf-8")  # whatever the bytes were, the stored name is valid text


@pytest.mark.parametrize("args, code, phrase", [
    (["-r", "0"], 2, "must be a positive integer, got 0"),
    (["-r", "-5"], 2, "must be a positive integer, got -5"),
    (["--size", "0", "4", "4"], 2, "W H D must be positive integers"),
    (["--size", "4", "-4", "4"], 2, "W H D must be positive integers"),
    (["--voxel-size", "0"], 2, "must be a positive number"),
    (["--voxel-size", "-1"], 2, "must be a positive number"),
    (["--band-memory", "-1"], 2, "must be a positive integer"),
    (["--size", "4", "4", "1000000000"], 1, "exceeds the limit of 65536"),
    (["-r", "1000000000"], 1, "exceeds the limit of 65536"),
    (["--voxel-size", "1e-9"], 1, "over the limit of 65536"),
    (["--eye", "2", "2", "2", "--look-at", "0", "0", "0", "--fov", "0"], 2, "between 0 and 179"),
    (["--eye", "2", "2", "2", "--look-at", "0", "0", "0", "--near", "-1"], 2, "must be a positive number"),
    (["-r", "60000", "-o", "OUT.npy"], 1, "GiB available"),
])
def test_absurd_options(invoke, tmp_path, args, code, phrase):
    box = tmp_path / "box.obj"
    trimesh.creation.box(bounds=[[0, 0, 0], [1, 2, 3]]).export(box)
    args = [str(tmp_path / "o.npy") if a == "OUT.npy" else a for a in args]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "o.exr")]
    result = invoke("voxelize", box, "--backend", "cpu", *args)
    assert result.exit_code == code
    one_clean_line(result.stderr, phrase)
    assert files_in(tmp_path) == ["box.obj"]


# -- huge claims in tiny files ----------------------------------------------------------------------


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


@contextlib.contextmanager
def allocation_budget(mib: float = 50) -> Iterator[None]:
    """Fails when the block allocates (traced) or makes the resident set grow by more than
    ``mib``: a hostile file is refused before anything big is allocated. The resident peak is
    reset first (clear_refs 5), so a lazily-touched allocation counts too. (Time is measured in
    make bench, never asserted here.)"""
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")
        base = _rss_kib("VmRSS")
    except OSError:
        base = None
    tracemalloc.start()
    try:
        yield
    finally:
        _, traced = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert traced < mib * 2**20, f"allocated {traced / 2**20:.1f} MiB"
    if base is not None:
        grew = (_rss_kib("VmHWM") - base) / 1024
        assert grew < mib, f"resident set grew by {grew:.1f} MiB"


def small_slicemap() -> Slicemap:
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(4, 3, 32))
    words = np.zeros((1, 3, 4), np.uint32)
    words[0, 1, 2] = 5
    return Slicemap(words, grid, "surface", {})


def exr_claiming(data: bytes, width: int, height: int) -> bytes:
    """A valid slicemap EXR with its size attributes rewritten; nothing else changes."""
    out = bytearray(data)
    for name, kind, value in (("dataWindow", "box2i", struct.pack("<4i", 0, 0, width - 1, height - 1)),
                              ("displayWindow", "box2i", struct.pack("<4i", 0, 0, width - 1, height - 1)),
                              ("slicemapWidth", "int", struct.pack("<i", width)),
                              ("slicemapHeight", "int", struct.pack("<i", height))):
        at = out.index(name.encode() + b"\0" + kind.encode() + b"\0") + len(name) + len(kind) + 6
        out[at:at + len(value)] = value
    return bytes(out)


@pytest.mark.parametrize("side", [100000, 60000])
def test_tiny_exr_claiming_a_huge_image_is_refused_at_once(tmp_path, side):
    path = tmp_path / "huge.exr"
    path.write_bytes(exr_claiming(formats.exr.write_bytes(small_slicemap()), side, side))
    assert path.stat().st_size < 1024
    with allocation_budget():
        with pytest.raises(FormatError) as info:
            formats.read(path)
    assert "huge.exr" in str(info.value)


@pytest.mark.parametrize("side", [100000, 60000])
def test_tiny_npy_claiming_a_huge_array_is_refused_at_once(tmp_path, side):
    path = tmp_path / "huge.npy"
    formats.write(small_slicemap(), path)
    side_json = json.loads(Path(f"{path}.json").read_text())
    side_json.update(width=side, height=side)
    Path(f"{path}.json").write_text(json.dumps(side_json))
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<u4", "fortran_order": False, "shape": (1, side, side)})
    path.write_bytes(header.getvalue() + bytes(48))
    assert path.stat().st_size < 1024
    with allocation_budget():
        with pytest.raises(FormatError):
            formats.read(path)


@pytest.mark.parametrize("bufferview", [True, False])
def test_tiny_glb_claiming_a_huge_accessor_is_refused_at_once(tmp_path, bufferview):
    doc, blob = tetra_doc()
    doc["accessors"][0]["count"] = 100000 * 100000
    if not bufferview:  # an accessor without a bufferView is zeros of that size
        del doc["accessors"][0]["bufferView"]
    path = tmp_path / "huge.glb"
    path.write_bytes(glb_bytes(doc, blob))
    assert path.stat().st_size < 1024
    with allocation_budget():
        with pytest.raises(SceneError, match="accessor 0"):
            load_scene(path)


# -- fuzzing every reader ---------------------------------------------------------------------------


class Hang(BaseException):
    """A reader did not answer in time (BaseException: no reader's ``except Exception`` eats it)."""


@contextlib.contextmanager
def answer_within(seconds: float = 10.0) -> Iterator[None]:
    def on_alarm(signum: int, frame: Any) -> None:
        raise Hang(f"no answer after {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def only_clean_errors(read: Callable[[], Any]) -> str:
    """Run a reader: 'ok' or 'refused' (a one-line SlicemapError); anything else fails."""
    with answer_within():
        try:
            read()
        except SlicemapError as exc:
            assert "\n" not in str(exc), str(exc)
            return "refused"
    return "ok"


def fuzz(examples: int) -> settings:
    """Deterministic (the same cases in every CI run), a 3 s deadline per example."""
    return settings(
        max_examples=examples, deadline=timedelta(seconds=3), derandomize=True, database=None, print_blob=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
                               HealthCheck.function_scoped_fixture],
    )

#: Values a changed header field takes: the edges that break naive readers.
INTERESTING = [0, 1, -1, 2, 15, 16, 17, 31, 32, 33, 255, 256, 65535, 65536, 65537, 100000,
               2**31 - 1, -(2**31), 2**32 - 1, 2**53, 10**10]


@st.composite
def mutated(draw: Any, seed: bytes, fields: tuple[tuple[int, str], ...] = (), head: int = 0) -> bytes:
    """``seed`` with one kind of damage: bit flips, truncation, random bytes, a header field set
    to an interesting value, or bytes inserted/removed. ``head``: positions below it are chosen
    half the time (headers are where the checks are)."""
    data = bytearray(seed)

    def position() -> int:
        limit = head if head and draw(st.booleans()) else len(data)
        return draw(st.integers(0, max(0, min(limit, len(data)) - 1)))

    kind = draw(st.sampled_from(["flip", "truncate", "bytes", "field", "splice"] if fields else
                                ["flip", "truncate", "bytes", "splice"]))
    if kind == "flip":
        for _ in range(draw(st.integers(1, 6))):
            data[position()] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif kind == "bytes":
        at = position()
        chunk = draw(st.binary(min_size=1, max_size=16))
        data[at:at + len(chunk)] = chunk
    elif kind == "field":
        offset, fmt = draw(st.sampled_from(fields))
        value = draw(st.sampled_from(INTERESTING) | st.integers(-(2**31), 2**31 - 1))
        size = struct.calcsize(fmt)
        if fmt.endswith("Q"):
            value %= 2**64
        elif fmt.endswith("I"):
            value %= 2**32
        else:
            value = (value + 2**31) % 2**32 - 2**31
        data[offset:offset + size] = struct.pack(fmt, value)
    else:
        at = position()
        if draw(st.booleans()):
            data[at:at] = draw(st.binary(min_size=1, max_size=64))
        else:
            del data[at:at + draw(st.integers(1, 64))]
    return bytes(data)


def fuzz_slicemap() -> Slicemap:
    # 6 x 40 x 96: three words (channels), three ZIP chunks of 16, 16 and 8 scanlines
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], size=(6, 40, 96))
    rng = np.random.default_rng(11)
    words = np.where(rng.random((3, 40, 6)) < 0.3, rng.integers(0, 2**32, size=(3, 40, 6), dtype=np.uint32), 0)
    return Slicemap(words.astype(np.uint32), grid, "solid", {"source": "fuzz.glb", "objects": ["a"]})


def exr_fields(data: bytes) -> tuple[tuple[int, str], ...]:
    """Offsets of the EXR's int fields: sizes, versions, windows, the offset table, chunk headers."""
    fields = [(4, "<I")]
    for name, kind, count in (("dataWindow", "box2i", 4), ("displayWindow", "box2i", 4), ("slicemapWidth", "int", 1),
                              ("slicemapHeight", "int", 1), ("slicemapSlices", "int", 1), ("slicemapVersion", "int", 1),
                              ("channels", "chlist", 0), ("compression", "compression", 0)):
        tag = name.encode() + b"\0" + kind.encode() + b"\0"
        at = data.index(tag) + len(tag)
        fields.append((at, "<i"))  # the attribute's size
        fields += [(at + 4 + 4 * k, "<i") for k in range(count)]
    header = formats.exr.parse_header(data, "seed")
    offsets = struct.unpack_from("<3Q", data, header.end)
    fields += [(header.end + 8 * k, "<Q") for k in range(3)]
    fields += [(o, "<i") for o in offsets] + [(o + 4, "<i") for o in offsets]
    return tuple(fields)


EXR_SEED = formats.exr.write_bytes(fuzz_slicemap())
EXR_FIELDS = exr_fields(EXR_SEED)
EXR_HEAD = formats.exr.parse_header(EXR_SEED, "seed").end + 24


@fuzz(1000)
@given(mutated(EXR_SEED, EXR_FIELDS, EXR_HEAD))
def test_fuzz_exr_bytes(data):
    only_clean_errors(lambda: formats.exr.read_bytes(data, "<fuzz>"))


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@fuzz(200)
@given(mutated(EXR_SEED, EXR_FIELDS, EXR_HEAD))
def test_fuzz_exr_files(fuzz_dir, data):
    path = fuzz_dir / "f.exr"
    path.write_bytes(data)
    only_clean_errors(lambda: formats.read(path))
    only_clean_errors(lambda: formats.read_metadata(path))


def _array_seed(ext: str) -> tuple[bytes, dict]:
    folder = Path(__import__("tempfile").mkdtemp())
    formats.write(fuzz_slicemap(), folder / f"s.{ext}")
    return (folder / f"s.{ext}").read_bytes(), json.loads((folder / f"s.{ext}.json").read_text())


NPY_SEED, NPY_SIDECAR = _array_seed("npy")
U32_SEED, U32_SIDECAR = _array_seed("u32")
SIDECAR_KEYS = ["format", "version", "width", "height", "slices", "mode", "grid_to_world", "view",
                "slice_mapping", "source", "source_sha256", "meta"]
JSON_VALUES = st.one_of(st.sampled_from(INTERESTING), st.none(), st.booleans(), st.text(max_size=8),
                        st.floats(allow_nan=True, allow_infinity=True), st.lists(st.integers(-3, 3), max_size=5),
                        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@st.composite
def sidecar_text(draw: Any, sidecar: dict) -> bytes:
    md = json.loads(json.dumps(sidecar))
    how = draw(st.sampled_from(["keep", "value", "drop", "text"]))
    if how == "value":
        md[draw(st.sampled_from(SIDECAR_KEYS))] = draw(JSON_VALUES)
    elif how == "drop":
        md.pop(draw(st.sampled_from(SIDECAR_KEYS)), None)
    text = json.dumps(md).encode()
    if how == "text":
        text = draw(mutated(text))
    return text


@st.composite
def npy_header(draw: Any) -> bytes:
    """A .npy whose header describes another array (shape, dtype, order), data unchanged."""
    shape = draw(st.sampled_from([(3, 40, 6), (3, 6, 40), (1, 40, 6), (0, 40, 6), (3, 40, 6, 1), (),
                                  (3, 100000, 100000), (2**40, 1, 1)]))
    descr = draw(st.sampled_from(["<u4", ">u4", "<i4", "<f4", "|b1", "<u8", "O"]))
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": descr, "fortran_order": draw(st.booleans()), "shape": shape})
    data_start = len(NPY_SEED) - 3 * 40 * 6 * 4
    return header.getvalue() + NPY_SEED[data_start:]


@fuzz(500)
@given(st.one_of(mutated(NPY_SEED, head=128), npy_header()), sidecar_text(NPY_SIDECAR))
def test_fuzz_npy(fuzz_dir, data, sidecar):
    path = fuzz_dir / "f.npy"
    path.write_bytes(data)
    Path(f"{path}.json").write_bytes(sidecar)
    only_clean_errors(lambda: formats.read(path))


@fuzz(200)
@given(mutated(U32_SEED), sidecar_text(U32_SIDECAR))
def test_fuzz_u32(fuzz_dir, data, sidecar):
    path = fuzz_dir / "f.u32"
    path.write_bytes(data)
    Path(f"{path}.json").write_bytes(sidecar)
    only_clean_errors(lambda: formats.read(path))


def _exchange_seed(name: str) -> bytes:
    grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=12)  # cubic voxels: .binvox and .vox take it
    dense = np.zeros(grid.shape, bool)
    dense[2:7, 3:9, 1:5] = True
    dense[9, 9, 9] = True
    return exchange.writers[name](Slicemap.from_dense(dense, grid), "seed", Options())


BINVOX_SEED = _exchange_seed("binvox")
VOX_SEED = _exchange_seed("vox")


@fuzz(400)
@given(mutated(BINVOX_SEED, head=64))
def test_fuzz_binvox(data):
    only_clean_errors(lambda: exchange.readers["binvox"](data, "<fuzz>", Options()))


def vox_fields(data: bytes) -> tuple[tuple[int, str], ...]:
    """Every chunk's two size fields and the int32 words right after each chunk id."""
    fields = []
    for match in re.finditer(rb"MAIN|SIZE|XYZI|nTRN|nGRP|nSHP|RGBA|LAYR", data):
        at = match.start()
        fields += [(at + 4, "<i"), (at + 8, "<i"), (at + 12, "<i"), (at + 16, "<i")]
    return tuple(f for f in fields if f[0] + 4 <= len(data))


@fuzz(400)
@given(mutated(VOX_SEED, vox_fields(VOX_SEED), head=96))
def test_fuzz_vox(data):
    only_clean_errors(lambda: exchange.readers["vox"](data, "<fuzz>", Options()))


def _numbers(value: Any, path: tuple = ()) -> Iterator[tuple]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _numbers(item, path + (key,))
    elif isinstance(value, list):
        for k, item in enumerate(value):
            yield from _numbers(item, path + (k,))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path


TETRA_DOC, TETRA_BLOB = tetra_doc()
TETRA_NUMBERS = list(_numbers(TETRA_DOC))


@st.composite
def gltf_json_change(draw: Any) -> dict:
    """The tetrahedron's glTF with one JSON number (a count, offset, index, size...) changed."""
    doc = json.loads(json.dumps(TETRA_DOC))
    for _ in range(draw(st.integers(1, 2))):
        path = draw(st.sampled_from(TETRA_NUMBERS))
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = draw(st.sampled_from(INTERESTING + [3, 4, 5, 12, 36, 47, 48, 5120, 5121, 5123, 5125, 5126]))
    return doc


def _mesh_seed(ext: str, **kwargs: Any) -> bytes:
    data = trimesh.creation.icosphere(subdivisions=1).export(file_type=ext, **kwargs)
    return data if isinstance(data, bytes) else data.encode()


GLB_SEED = glb_bytes(TETRA_DOC, TETRA_BLOB)
OBJ_SEED = _mesh_seed("obj")
PLY_SEED = _mesh_seed("ply")
PLY_ASCII_SEED = _mesh_seed("ply", encoding="ascii")


@fuzz(600)
@given(st.one_of(mutated(GLB_SEED, head=200), gltf_json_change().map(lambda doc: glb_bytes(doc, TETRA_BLOB))))
def test_fuzz_glb(fuzz_dir, data):
    path = fuzz_dir / "f.glb"
    path.write_bytes(data)
    only_clean_errors(lambda: load_scene(path))


@fuzz(200)
@given(st.one_of(gltf_json_change(), st.just(TETRA_DOC)), st.binary(max_size=8), st.booleans())
def test_fuzz_gltf(fuzz_dir, doc, tail, embed):
    doc = json.loads(json.dumps(doc))
    blob = TETRA_BLOB + tail
    if embed:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    else:
        doc["buffers"][0]["uri"] = "f.bin"
        (fuzz_dir / "f.bin").write_bytes(blob)
    path = fuzz_dir / "f.gltf"
    path.write_text(json.dumps(doc))
    only_clean_errors(lambda: load_scene(path))


@fuzz(300)
@given(st.one_of(mutated(OBJ_SEED), st.sampled_from([b"nan", b"inf", b"-1", b"0", b"99999999999999999999", b"1e308",
                                                       b"-9223372036854775809", b"//", b"f 1"]).flatmap(
    lambda token: st.integers(0, len(OBJ_SEED) - 1).map(lambda at: OBJ_SEED[:at] + token + OBJ_SEED[at:]))))
def test_fuzz_obj(fuzz_dir, data):
    path = fuzz_dir / "f.obj"
    path.write_bytes(data)
    only_clean_errors(lambda: load_scene(path))


@fuzz(300)
@given(st.one_of(mutated(PLY_SEED, head=200), mutated(PLY_ASCII_SEED, head=200)))
def test_fuzz_ply(fuzz_dir, data):
    path = fuzz_dir / "f.ply"
    path.write_bytes(data)
    only_clean_errors(lambda: load_scene(path))


# -- no EGL driver ------------------------------------------------------------------------------------


def test_missing_libegl_names_library_packages_and_cpu_backend(invoke, tmp_path, monkeypatch):
    real_cdll = ctypes.CDLL

    def no_egl(name: Any, *args: Any, **kwargs: Any) -> Any:
        if name and "EGL" in str(name):
            raise OSError(f"{name}: cannot open shared object file: No such file or directory")
        return real_cdll(name, *args, **kwargs)

    from slicemap_cli import gl

    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    monkeypatch.setattr(ctypes, "CDLL", no_egl)
    # gl caches the library it found: start from none, and leave none behind for later tests
    gl._egl_library.cache_clear()
    out = tmp_path / "o.exr"
    try:
        result = invoke("voxelize", BAD / "zero_area.obj", "-o", out)
    finally:
        gl._egl_library.cache_clear()
    assert result.exit_code == 1
    line = one_clean_line(result.stderr, "libEGL.so.1")
    assert EGL_PACKAGES in line and "--backend cpu" in line
    assert files_in(tmp_path) == []


def test_no_egl_vendor_driver_in_a_real_process(tmp_path):
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "nonexistent.json"))
    out = tmp_path / "o.exr"
    proc = subprocess.run(SLICEMAP + ["voxelize", str(BAD / "zero_area.obj"), "-o", str(out)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 1
    line = one_clean_line(proc.stderr, "EGL")
    assert "libEGL_mesa.so.0" in line and EGL_PACKAGES in line and "--backend cpu" in line
    assert files_in(tmp_path) == []
    # and the advice works in that same environment
    proc = subprocess.run(SLICEMAP + ["-q", "voxelize", str(BAD / "zero_area.obj"), "--backend", "cpu", "-o", str(out)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert out.exists()


# -- hostile input ----------------------------------------------------------------------------------


class Spy:
    """Records every path opened (builtins.open, io.open, os.open) and refuses every socket."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.opened: list[str] = []
        self.sockets = 0
        real_open, real_os_open = builtins.open, os.open

        def spy_open(file: Any, *args: Any, **kwargs: Any) -> Any:
            if isinstance(file, (str, bytes, os.PathLike)):
                self.opened.append(os.path.realpath(os.fsdecode(file)))
            return real_open(file, *args, **kwargs)

        def spy_os_open(path: Any, *args: Any, **kwargs: Any) -> Any:
            self.opened.append(os.path.realpath(os.fsdecode(path)))
            return real_os_open(path, *args, **kwargs)

        def no_socket(*args: Any, **kwargs: Any) -> Any:
            self.sockets += 1
            raise AssertionError("a socket was made")

        monkeypatch.setattr(builtins, "open", spy_open)
        monkeypatch.setattr(io, "open", spy_open)
        monkeypatch.setattr(os, "open", spy_os_open)
        monkeypatch.setattr(socket.socket, "connect", no_socket)
        monkeypatch.setattr(socket.socket, "connect_ex", no_socket)
        monkeypatch.setattr(socket, "create_connection", no_socket)
        monkeypatch.setattr(socket, "getaddrinfo", no_socket)
        import urllib.request

        monkeypatch.setattr(urllib.request, "urlopen", no_socket)

    def touched(self, path: Path) -> bool:
        return os.path.realpath(path) in self.opened


def hostile_scene(tmp_path: Path, uri: str, kind: str, ext: str) -> tuple[Path, Path]:
    """A one-triangle glTF in tmp_path/scene whose buffer (or image) ``uri`` points at
    tmp_path/outside.bin (or .png), which exists and holds the right bytes."""
    doc, blob = gltf_doc([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [0, 1, 2])
    secret = tmp_path / ("outside.bin" if kind == "buffer" else "outside.png")
    secret.write_bytes(blob)
    uri = uri.replace("ABS", str(secret)).replace("FILEURI", secret.as_uri())
    folder = tmp_path / "scene"
    folder.mkdir()
    if kind == "buffer":
        doc["buffers"][0]["uri"] = uri
    else:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        doc["images"] = [{"uri": uri}]
        doc["textures"] = [{"source": 0}]
        doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        doc["meshes"][0]["primitives"][0]["material"] = 0
    path = folder / f"x.{ext}"
    if ext == "glb":
        if kind == "buffer":
            path.write_bytes(glb_bytes(doc, blob))
        else:
            doc["buffers"][0].pop("uri")
            path.write_bytes(glb_bytes(doc, blob))
    else:
        path.write_text(json.dumps(doc))
    return path, secret


HOSTILE = [
    ("../outside.bin", "resolves outside the scene's folder", True),
    ("%2e%2e/outside.bin", "resolves outside the scene's folder", True),
    ("ABS", "is an absolute path", True),
    ("FILEURI", "has a scheme ('file:')", False),
    ("http://127.0.0.1:9/outside.bin", "has a scheme ('http:')", False),
    ("https://example.com/outside.bin", "has a scheme ('https:')", False),
    ("//example.com/share/outside.bin", "network path", False),
]


@pytest.mark.parametrize("uri, phrase, lifted, ext", [case + ("gltf",) for case in HOSTILE] + [
    # in a .glb's JSON chunk the same rules apply (each URI kind: tests/test_scene.py)
    case + ("glb",) for case in HOSTILE if case[0] in ("../outside.bin", "FILEURI")])
def test_hostile_buffer_uri_is_refused_and_nothing_is_read_or_fetched(invoke, tmp_path, monkeypatch, uri, phrase,
                                                                      lifted, ext):
    scene, secret = hostile_scene(tmp_path, uri, "buffer", ext)
    out = tmp_path / "o.npy"
    spy = Spy(monkeypatch)
    for command in (["voxelize", scene, "--backend", "cpu", "-r", "8", "-o", out], ["info", scene]):
        result = invoke(*command)
        assert result.exit_code == 1
        one_clean_line(result.stderr, phrase)
    assert not spy.touched(secret) and spy.sockets == 0
    assert not out.exists()
    # --allow-external-uris lifts the folder rule only
    result = invoke("voxelize", scene, "--backend", "cpu", "-r", "8", "-o", out, "--allow-external-uris")
    info = invoke("info", scene, "--allow-external-uris", "--json")
    if lifted:
        assert result.exit_code == 0 and info.exit_code == 0, result.output
        assert spy.touched(secret) and json.loads(info.stdout)["triangles"] == 1
        assert formats.read(out).count() > 0
    else:
        assert result.exit_code == 1 and info.exit_code == 1
        one_clean_line(result.stderr, phrase)
        assert not spy.touched(secret) and not out.exists()
    assert spy.sockets == 0


@pytest.mark.parametrize("uri, phrase", [("../outside.png", "resolves outside"), ("https://example.com/t.png", "https:")])
def test_hostile_image_uri_is_refused_unread(invoke, tmp_path, monkeypatch, uri, phrase):
    scene, secret = hostile_scene(tmp_path, uri, "image", "gltf")
    spy = Spy(monkeypatch)
    result = invoke("voxelize", scene, "--backend", "cpu", "-r", "8", "-o", tmp_path / "o.exr")
    assert result.exit_code == 1
    assert "image 0 uri" in one_clean_line(result.stderr, phrase)
    assert not spy.touched(secret) and spy.sockets == 0


def _png_bytes() -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (4, 4), (200, 10, 10)).save(buffer, format="PNG")
    return buffer.getvalue()


def textured_glb(path: Path) -> Path:
    """A tetrahedron with a base-colour texture: a real PNG embedded in the BIN chunk."""
    doc, blob = tetra_doc()
    png = _png_bytes()
    blob = blob + b"\0" * (-len(blob) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(png)})
    blob += png
    doc["buffers"][0]["byteLength"] = len(blob)
    doc["images"] = [{"bufferView": 2, "mimeType": "image/png"}]
    doc["textures"] = [{"source": 0}]
    doc["samplers"] = [{}]
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    path.write_bytes(glb_bytes(doc, blob))
    return path


def test_textures_are_never_decoded(invoke, tmp_path, monkeypatch):
    from PIL import Image

    scenes = [textured_glb(tmp_path / "textured.glb")] + ([SHARED_DUCK] if SHARED_DUCK.exists() else [])
    # the oracle first: the embedded PNG is a real image PIL would decode
    assert Image.open(io.BytesIO(_png_bytes())).size == (4, 4)
    decoded: list[Any] = []
    real_open = Image.open

    def spy(*args: Any, **kwargs: Any) -> Any:
        decoded.append(args[:1])
        return real_open(*args, **kwargs)

    monkeypatch.setattr(Image, "open", spy)
    for scene in scenes:
        for command in (["voxelize", scene, "--backend", "cpu", "-r", "16", "-o", tmp_path / "o.exr"], ["info", scene]):
            result = invoke(*command)
            assert result.exit_code == 0, result.output
    assert decoded == []
