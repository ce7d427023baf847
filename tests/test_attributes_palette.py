"""The .vox palette error in --json (issue 19): voxelize and convert report the quantizer's CIE76
error, and it is what the file holds: each voxel's colour (from the slicemap's records) against
its palette entry (read back by pyvox), in CIELAB computed here from the sRGB and CIE specs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_attributes import png_bytes, quad_front, write_gltf


def lab(rgb8) -> np.ndarray:
    c = np.asarray(rgb8, np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = lin @ np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                          [0.0193339, 0.1191920, 0.9503041]]).T / [0.95047, 1.0, 1.08883]
    f = np.where(xyz > 216 / 24389, np.cbrt(xyz), (24389 / 27 * xyz + 16) / 116)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)


def rainbow_quad(folder):
    """A quad with a smooth 16 x 16 texture of many colours (bilinear: thousands of voxel colours)."""
    y, x = np.mgrid[0:16, 0:16]
    img = np.stack([x * 17, y * 17, (x * y) % 256, np.full_like(x, 255)], -1).astype(np.uint8)
    (folder / "rainbow.png").write_bytes(png_bytes(img))
    pos = quad_front(0.5)
    return write_gltf(folder, pos, uvs=np.stack([pos[:, 0], 1.0 - pos[:, 1]], axis=1), image="rainbow.png")


def test_vox_palette_error_in_json_is_the_files_error(tmp_path, invoke):
    pyvox = pytest.importorskip("pyvox.parser")
    from slicemap_cli.formats import read

    scene = rainbow_quad(tmp_path)
    bounds = ("--bounds", "0", "0", "0", "1", "1", "1")
    out = tmp_path / "q.npy"
    result = invoke("voxelize", scene, "-o", out, "--backend", "cpu", "-r", "64", *bounds, "--attributes", "color")
    assert result.exit_code == 0, result.output
    vox = tmp_path / "q.vox"
    direct = invoke("voxelize", scene, "-o", vox, "--backend", "cpu", "-r", "64", *bounds, "--attributes", "color",
                    "--json")
    assert direct.exit_code == 0, direct.output
    error = json.loads(direct.output.strip().splitlines()[-1])["palette"]
    assert "palette of" in direct.stderr and "delta E" in direct.stderr  # the human line
    converted = invoke("convert", out, tmp_path / "c.vox", "--json")
    assert converted.exit_code == 0, converted.output
    assert json.loads(converted.output.strip().splitlines()[-1])["palette"] == error
    sm = read(out)
    colors = sm.attributes.color
    assert error["colors"] == len({tuple(c) for c in colors.tolist()}) > 255 and error["entries"] <= 255
    # pair each .vox voxel with its record: the set voxels' world cells, the box's corner at 0
    from slicemap_cli.slicemap import record_voxels

    cells = np.floor(sm.grid.to_world(record_voxels(sm.words) + 0.5) / sm.grid.voxel_size).astype(int)
    cells -= cells.min(axis=0)
    parsed = pyvox.VoxParser(str(vox)).parse()
    found = {(v.x, v.y, v.z): v.c for v in parsed.models[0].voxels}
    assert len(found) == len(cells)
    entry = np.array([parsed.palette[found[tuple(c)] - 1] for c in cells.tolist()])
    delta = np.linalg.norm(lab(colors[:, :3]) - lab(entry[:, :3]), axis=1)
    assert delta.mean() == pytest.approx(error["mean_delta_e"], abs=1e-6)
    assert delta.max() == pytest.approx(error["max_delta_e"], abs=1e-6)
    assert 0 < error["mean_delta_e"] < 3 and error["max_delta_e"] < 15  # a smooth gradient quantizes well


def test_no_palette_key_without_colour(tmp_path, invoke):
    result = invoke("voxelize", rainbow_quad(tmp_path), "-o", tmp_path / "p.vox", "--backend", "cpu", "-r", "16",
                    "--json")
    assert result.exit_code == 0, result.output
    assert "palette" not in json.loads(result.output.strip().splitlines()[-1])
