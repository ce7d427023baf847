"""Progress of the foreign-format writers (exchange.Options.progress) and of ``slicemap convert``.

The writers build their bytes in blocks; the oracle for "blocks change nothing" is the sha256 of
each writer's output on these slicemaps as computed by the single-shot writers of main before
blocks were added (``GOLDEN``), with blocks of the default size and with blocks of 7 values.
"""
from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from slicemap_cli import exchange
from slicemap_cli.exchange import base
from slicemap_cli.grid import Grid
from slicemap_cli.slicemap import Slicemap

from terminal import stderr_on_a_terminal

SLICEMAP = [sys.executable, "-m", "slicemap_cli.cli.main"]

#: sha256 of the writers' bytes, made by main's single-shot writers (commit f4f04a2).
GOLDEN = {
    "aligned/obj": "943d525df9af257608f4b478adcbeff7ddc0745f9bd297dc76ce92618843664f",
    "aligned/ply": "f6f41d1284cb38f60329fa0efb1fa4e98da7ab2f6f919db4087032bf377e978c",
    "aligned/ply-mesh": "3ea29fb49d56f5d5365fa17ec69a8a31d80bf4e0fd752e0ac34a27ba70a96745",
    "aligned/vox": "6d7914497457d6406ea264289522cff89e12df0e64a55bb071a3984857f59fd4",
    "aligned/binvox": "6b93fae749afb7c56995adfe4a7da8cf7f3252b0d7dfc8dede1a49b1d39b4640",
    "aligned/dense": "4b06a8732269b30ab79eb22e84934b7b9372599c7f3a12496bf7b93f288261af",
    "aligned/npz": "8df64c1a7409e21435b4f59dc42a4201593400035a98ab143f3c56fd23af2fad",
    "rotated/obj": "27d957adc681966dea15880b36c99b82b47f0711061ad7a7a0f020557db49248",
    "rotated/ply": "9decee1692a99e7e6d1cf8724050ef495ca0fba1e8a9680ecdaa0bb9f8df908c",
    "rotated/ply-mesh": "4744255f08008772134b71131f8993d1566c8dc8c2dd2fbe4cc630c4ffb9aad0",
    "rotated/npz": "fd1bee58493ce45aec6b080234b59d4213bffe6ea68dbab84053584d9de0a334",
}


def _slicemaps() -> dict[str, Slicemap]:
    rng = np.random.default_rng(5)
    grid = Grid.for_bounds([[-1.0, 0.5, 2.0], [9.0, 8.0, 10.0]], axis="z", voxel_size=0.25)
    aligned = Slicemap.from_dense(rng.random(grid.shape) < 0.35, grid, "solid")
    corners = np.array([[0, 0, 0], [1, 0.6, 0.4], [0.2, 1, 0.3], [0.5, 0.5, 1]], dtype=float)
    grid = Grid.for_view(corners, direction=(1, 1, 0.5), resolution=24)
    return {"aligned": aligned, "rotated": Slicemap.from_dense(rng.random(grid.shape) < 0.3, grid)}


SLICEMAPS = _slicemaps()
WRITERS = ["obj", "glb", "ply", "ply-mesh", "vox", "binvox", "dense", "npz"]


def _options(name: str, progress=None) -> exchange.Options:
    return exchange.Options(mesh="boxes" if name == "ply-mesh" else None, progress=progress)


@pytest.mark.parametrize("name", WRITERS)
def test_progress_rises_to_its_total(name):
    calls: list[tuple[int, int]] = []
    data = exchange.writers[name](SLICEMAPS["aligned"], "x", _options(name, lambda d, t: calls.append((d, t))))
    assert len(calls) >= 2, calls
    totals = {t for _, t in calls}
    assert len(totals) == 1
    total = totals.pop()
    done = [d for d, _ in calls]
    assert all(0 <= a < b for a, b in zip(done, done[1:])), done  # strictly rising, never past total
    assert done[-1] == total
    assert data == exchange.writers[name](SLICEMAPS["aligned"], "x", _options(name))  # the callback changes nothing


@pytest.mark.parametrize("case", sorted(GOLDEN))
@pytest.mark.parametrize("block", [None, 7])
def test_blocks_give_the_single_shot_bytes(case, block, monkeypatch):
    if block is not None:
        monkeypatch.setattr(base, "BLOCK", block)
    grid_name, name = case.split("/")
    data = exchange.writers[name](SLICEMAPS[grid_name], "x", _options(name, lambda d, t: None))
    assert hashlib.sha256(data).hexdigest() == GOLDEN[case]


def test_glb_blocks_change_nothing(monkeypatch):
    whole = exchange.writers["glb"](SLICEMAPS["aligned"], "x", _options("glb"))
    monkeypatch.setattr(base, "BLOCK", 7)
    assert exchange.writers["glb"](SLICEMAPS["aligned"], "x", _options("glb", lambda d, t: None)) == whole


def test_meter_phases():
    calls: list[tuple[int, int]] = []
    meter = base.Meter(lambda d, t: calls.append((d, t)), 1, 3)
    meter(0, 0.5), meter(0, 0.25), meter(0), meter(1, 0.5), meter(1, 2.0), meter.done()
    assert calls == [(125, 1000), (250, 1000), (625, 1000), (1000, 1000)]
    base.Meter(None, 1)(0)  # without a callback: nothing to call


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_convert_bar_advances_and_is_cleared(tmp_path):
    rng = np.random.default_rng(2)
    grid = Grid.for_bounds([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], axis="z", voxel_size=1 / 24)
    source = tmp_path / "a.exr"
    from slicemap_cli import formats

    formats.write(Slicemap.from_dense(rng.random(grid.shape) < 0.3, grid), source)
    code, shown = stderr_on_a_terminal(SLICEMAP + ["convert", str(source), str(tmp_path / "a.obj")])
    assert code == 0, shown
    percents = [int(p) for p in re.findall(r"converting a\.exr +\[[#-]*\] +(\d+)%", shown)]
    assert percents[0] == 0 and percents[-1] == 100
    assert len(set(percents)) >= 4 and percents == sorted(percents), percents  # it advances
    # the bar is erased before the summary line, which then starts at column 0 with no bar text
    last_bar = shown.rindex("100%")
    summary = shown.index("slicemap: ", last_bar)
    assert "\r\x1b[K" in shown[last_bar:summary]
    assert "%" not in shown[summary:] and "[#" not in shown[summary:]
    assert shown.rstrip().endswith("voxels set")
    # not on a pipe, and not with -q
    piped = subprocess.run(SLICEMAP + ["convert", str(source), str(tmp_path / "b.obj")],
                           capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and "converting" not in piped.stderr and "%" not in piped.stderr
    code, quiet = stderr_on_a_terminal(SLICEMAP + ["-q", "convert", str(source), str(tmp_path / "c.obj")])
    assert code == 0 and quiet == ""
