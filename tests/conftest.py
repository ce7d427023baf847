"""Shared fixtures. GL contexts are created here and nowhere else in the tests."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator

import pytest
from click.testing import CliRunner
from hypothesis import settings

# The memory checks read the kernel's MemAvailable, which moves with whatever else the machine
# runs: the tests give them a fixed budget instead (tests of a refusal set their own).
os.environ["SLICEMAP_MEMORY_MIB"] = "8192"

# Property tests draw the same examples on every run (the suite passes on every run, not on
# most), and keep no example database between runs. HYPOTHESIS_PROFILE=explore draws new ones.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SAMPLE_SCENES = REPO / "sample_scenes"
SHARED_SCENES = REPO.parent / "shared" / "scenes"


@pytest.fixture(scope="session")
def gl_ctx() -> Iterator[Any]:
    """One headless EGL context for the whole session; skips GL tests where there is none."""
    from slicemap_cli import gl
    from slicemap_cli.errors import GLUnavailable

    try:
        ctx = gl.create_context()
    except GLUnavailable as exc:
        pytest.skip(f"no EGL OpenGL context: {exc}")
    assert ctx.error == "GL_NO_ERROR"
    yield ctx
    assert ctx.error == "GL_NO_ERROR"
    ctx.release()


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def invoke(runner: CliRunner) -> Any:
    """``invoke(args...)`` runs the ``slicemap`` group in-process and returns click's Result."""
    from slicemap_cli.cli.main import cli

    def run(*args: str, input: bytes | None = None) -> Any:
        return runner.invoke(cli, [str(a) for a in args], input=input, catch_exceptions=False)

    return run


@pytest.fixture(scope="session")
def sample_scenes() -> Path:
    return SAMPLE_SCENES


@pytest.fixture(scope="session")
def shared_scenes() -> Path:
    if not SHARED_SCENES.is_dir():
        pytest.skip("../shared/scenes is not present")
    return SHARED_SCENES


@pytest.fixture(params=["raster", "compute"])
def scan(request: Any, gl_ctx: Any) -> Iterator[str]:
    """Runs the test with the session context's voxelizer on either surface/solid GL path
    (``GLVoxelizer.scan``): the rasterizer, or the compute-shader scan."""
    from slicemap_cli.voxelize import GLVoxelizer

    voxelizer = GLVoxelizer.of(gl_ctx)
    if request.param == "compute" and not voxelizer.compute:
        pytest.skip("no compute shaders on this GL")
    before = voxelizer.scan
    voxelizer.scan = request.param
    yield request.param
    voxelizer.scan = before
