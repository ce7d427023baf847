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
# as slicemap_cli/jit.py sets it, for the tests that import numba themselves (tests/raycast.py)
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")

# Property tests draw the same examples on every run (the suite passes on every run, not on
# most), and keep no example database between runs. HYPOTHESIS_PROFILE=explore draws new ones.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SAMPLE_SCENES = REPO / "sample_scenes"
SHARED_SCENES = Path(os.environ.get("SLICEMAP_SHARED_SCENES") or REPO.parent / "shared" / "scenes")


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


#: Left out of ``make test-fast`` (``-m "not slow"``): the tests that took 2.3 s or more each
#: (all parameters together) in ``pytest --durations=0`` on this project's 2-core machine. They
#: are ray-traced oracles on full pictures, property sweeps, big grids, whole-process runs and the
#: sample-scene Makefile. A test added later that is that slow belongs here (or carries
#: ``@pytest.mark.slow``).
SLOW_TESTS = {
    "test_bad_input.py::test_fuzz_glb",
    "test_bad_input.py::test_fuzz_npy",
    "test_bad_input.py::test_no_egl_vendor_driver_in_a_real_process",
    "test_cli_voxelize.py::test_bad_scene_gives_one_clean_line",
    "test_cli_voxelize.py::test_jobs_run_a_batch_in_worker_processes",
    "test_cli_voxelize.py::test_pipe_exr_through_stdout_into_info",
    "test_cli_voxelize.py::test_progress_bars_only_on_a_terminal",
    "test_cli_voxelize.py::test_renders_show_their_stages_on_a_terminal",
    "test_cli_voxelize.py::test_same_input_and_options_give_byte_identical_files",
    "test_conservative_shared.py::test_conservative_recall_and_precision_on_shared_meshes",
    "test_conservative_shared.py::test_fitted_conservative_recall_and_precision_on_shared_meshes",
    "test_convert.py::test_fitted_boxes_mesh_is_the_union_of_the_fitted_boxes",
    "test_cull.py::test_room_directional",
    "test_cull.py::test_room_point_light_all_objects",
    "test_exact.py::test_arbitrary_floats_differ_only_where_the_triangle_just_touches",
    "test_exact.py::test_fitted_method_with_full_ranges_is_the_separating_axis_result",
    "test_exact.py::test_fitted_voxels_hold_every_sampled_point",
    "test_exact.py::test_matches_brute_force_separating_axis_test",
    "test_exact.py::test_runs_across_words_of_a_deep_grid",
    "test_fitted.py::test_fitted_solid_voxel_centres_are_inside_iff_set",
    "test_refract.py::test_exit_points_and_colours_match_exact_tracing",
    "test_refract.py::test_fitted_refraction_matches_exact_tracing_and_the_regular_render",
    "test_refract.py::test_fitted_thickness_is_exact_over_the_fitted_boxes",
    "test_shadow.py::test_blocker_counts_match_ray_casting",
    "test_shadow.py::test_fitted_light_grid_follows_the_cpu_rule_and_the_regular_grid",
    "test_shadow.py::test_transmittance_image_matches_ray_tracing",
    "test_stream.py::test_interrupted_stream_leaves_nothing",
    "test_stream.py::test_sigterm_during_gl_raster_leaves_nothing",
    "test_stream.py::test_streaming_bounds_peak_memory",
    "test_view.py::test_sample_scenes_makefile_builds_in_parallel_and_then_has_nothing_to_do",
    "test_volume.py::test_fitted_bound_covers_every_misclassified_point",
    "test_volume.py::test_shared_watertight_meshes_within_half_a_percent",
}


def pytest_collection_modifyitems(config: Any, items: list[Any]) -> None:
    for item in items:
        if f"{item.path.name}::{getattr(item, 'originalname', item.name)}" in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
