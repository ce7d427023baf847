"""What a process loads before it does any work: ``slicemap --version``, ``--help`` and every
command's ``--help`` import none of the heavy libraries, so the start-up gain cannot quietly
regress (the times themselves are measured in ``make bench``, never here)."""
from __future__ import annotations

import os
import subprocess
import sys

import click
import pytest

from slicemap_cli.cli.main import COMMANDS, cli

HEAVY = ("trimesh", "scipy", "numba", "moderngl", "OpenEXR", "PIL", "numpy")


def _loaded_after(args: list[str]) -> set[str]:
    """The heavy modules in sys.modules after running ``slicemap ARGS`` in a fresh interpreter."""
    code = (
        "import sys\n"
        "from slicemap_cli.cli.main import cli\n"
        "try:\n"
        f"    cli({args!r}, prog_name='slicemap')\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        f"print('loaded:', *(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    last = out.stdout.splitlines()[-1]
    assert last.startswith("loaded:"), out.stdout
    return set(last.split()[1:])


@pytest.mark.parametrize("args", [["--version"], ["--help"]])
def test_version_and_help_import_nothing_heavy(args):
    assert _loaded_after(args) == set()


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_command_help_imports_nothing_heavy(name):
    """A command's options are declared without the library: it is imported when the command runs."""
    assert _loaded_after([name, "--help"]) == set()


def test_option_values_written_in_the_cli_are_the_librarys():
    """Defaults and choices the CLI cannot import at declaration time (their modules load numpy)
    are written there; they must stay the library's."""
    from slicemap_cli import exchange
    from slicemap_cli.cli import check, convert, voxelize
    from slicemap_cli.voxelize import check as oracle, stream

    assert voxelize.BAND_MEMORY_MIB * 2**20 == stream.DEFAULT_BAND_BYTES
    assert check.SHOW == oracle.SHOW
    assert convert.MESH_KINDS == exchange.MESH_KINDS


def test_effect_option_values_are_the_effects_own():
    """``effects.defaults`` holds what the effect commands declare options with; each effect reads
    the same objects under its own names."""
    from slicemap_cli.effects import cull, defaults, refract, shadow

    assert refract.DEFAULT_FOV is defaults.REFRACT_FOV
    assert refract.DEFAULT_KERNEL_RADIUS is defaults.REFRACT_KERNEL_RADIUS
    assert (refract.DEFAULT_LAYERS, refract.MAX_LAYERS) == (defaults.REFRACT_LAYERS, defaults.REFRACT_MAX_LAYERS)
    assert shadow.LIGHT_FITS is defaults.SHADOW_LIGHT_FITS
    assert shadow.OPACITY_SCOPES is defaults.SHADOW_OPACITY_SCOPES
    assert cull.DEFAULT_LIGHT_DIRECTION is defaults.CULL_LIGHT_DIRECTION
    assert cull.RECEIVER_GRIDS is defaults.CULL_RECEIVER_GRIDS


def test_import_of_the_package_is_light():
    code = f"import sys, slicemap_cli; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []


def test_package_names_resolve_on_first_use():
    import slicemap_cli

    for name in slicemap_cli.__all__:
        assert getattr(slicemap_cli, name) is not None
    with pytest.raises(AttributeError):
        slicemap_cli.no_such_name  # noqa: B018


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_listed_help_is_the_commands_own(name):
    command = cli.get_command(click.Context(cli), name)
    assert command.get_short_help_str(limit=1000) == COMMANDS[name][1]


@pytest.mark.slow
def test_numba_cache_goes_to_the_user_cache_when_the_package_is_read_only(tmp_path):
    """Installed read-only (a system site-packages), the kernels still cache, in the user's
    cache folder: numba's own fallback, checked here on a read-only bind mount of the package."""
    import shutil
    from pathlib import Path

    import slicemap_cli

    source = tmp_path / "source"
    shutil.copytree(Path(slicemap_cli.__file__).parent, source / "slicemap_cli",
                    ignore=shutil.ignore_patterns("__pycache__"))
    mounted = tmp_path / "readonly"
    mounted.mkdir()
    bind = subprocess.run(["mount", "--bind", str(source), str(mounted)], capture_output=True)
    if bind.returncode != 0:
        pytest.skip("cannot bind-mount here (needs root): " + bind.stderr.decode().strip())
    try:
        remount = subprocess.run(["mount", "-o", "remount,ro,bind", str(mounted)], capture_output=True)
        if remount.returncode != 0:
            pytest.skip("cannot remount read-only here: " + remount.stderr.decode().strip())
        cache = tmp_path / "cache"
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env.update(PYTHONPATH=str(mounted), XDG_CACHE_HOME=str(cache), HOME=str(tmp_path))
        scene = Path(__file__).resolve().parents[1] / "sample_scenes" / "creature.obj"
        # numba imported first: a job this small would otherwise run in numpy (voxelize/cpu_numpy.py)
        run_with_kernels = ("import sys, slicemap_cli.jit\nfrom slicemap_cli.cli.main import cli\n"
                            "cli(sys.argv[1:], prog_name='slicemap')")
        subprocess.run([sys.executable, "-c", run_with_kernels, "-q", "voxelize", str(scene), "-r", "16",
                        "--backend", "cpu", "-o", str(tmp_path / "c.npy")], env=env, check=True, cwd=tmp_path)
        assert list((cache / "numba").rglob("*.nbi")), "no kernel cached in the user cache folder"
        assert not list(mounted.rglob("*.nbi"))
    finally:
        subprocess.run(["umount", str(mounted)], capture_output=True)


def test_installed_version_answers_without_click():
    """The installed program (cli/entry.py) prints the version line before importing click, and
    the line is the one click's --version prints."""
    from click.testing import CliRunner

    from slicemap_cli.cli.entry import VERSION_LINE

    code = (
        "import sys\n"
        "sys.argv = ['slicemap', '--version']\n"
        "from slicemap_cli.cli.entry import main\n"
        "main()\n"
        "print('loaded:', *(m for m in ('click',) + " + repr(HEAVY) + " if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == [VERSION_LINE, "loaded:"]
    assert CliRunner().invoke(cli, ["--version"], prog_name="slicemap").output == VERSION_LINE + "\n"


def _entry(args: list[str], extra: str = "", **kwargs) -> subprocess.CompletedProcess:
    """The installed program's main() in a fresh interpreter (``extra`` runs before it)."""
    code = ("import sys\n" + extra + f"sys.argv = ['slicemap'] + {args!r}\n"
            "from slicemap_cli.cli.entry import main\nmain()\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, **kwargs)


def test_installed_program_exits_without_teardown_but_flushes_and_runs_atexit(tmp_path):
    """entry.main ends the process with os._exit after a command: the exit codes scripts read
    (0, 1 for bad input, 2 for usage), the whole of stdout, and atexit handlers still run."""
    marker = tmp_path / "atexit-ran"
    extra = f"import atexit, pathlib\natexit.register(pathlib.Path({str(marker)!r}).touch)\n"
    ok = _entry(["--help"], extra)
    assert ok.returncode == 0 and "Commands:" in ok.stdout and marker.exists()
    marker.unlink()
    bad = _entry(["info", str(tmp_path / "missing.npy")], extra)
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1 and marker.exists()
    usage = _entry(["voxelize", "--no-such-option"])
    assert usage.returncode == 2
    # a long stdout through a pipe arrives whole: the text of the normal exit (cli.main's)
    listing = _entry(["voxelize", "--help"])
    normal = subprocess.run([sys.executable, "-m", "slicemap_cli.cli.main", "voxelize", "--help"],
                            capture_output=True, text=True)
    assert listing.returncode == 0 and len(normal.stdout) > 2000 and listing.stdout == normal.stdout


def test_installed_program_exits_normally_while_threads_run(tmp_path):
    """With another Python thread alive the interpreter's own exit runs (it waits for it)."""
    marker = tmp_path / "thread-done"
    extra = ("import threading, time, pathlib\n"
             f"threading.Thread(target=lambda: (time.sleep(0.5), pathlib.Path({str(marker)!r}).touch())).start()\n")
    out = _entry(["--help"], extra)
    assert out.returncode == 0 and marker.exists()


def test_installed_program_ends_at_once_beside_helper_threads(tmp_path):
    """Daemon threads (the scene read ahead, its hash, the EGL warm-up) only read: the program
    ends with its code and whole output while one still runs, without waiting for it."""
    extra = "import threading, time\nthreading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n"
    out = _entry(["--help"], extra, timeout=30)
    assert out.returncode == 0 and "Commands:" in out.stdout and out.stderr == ""
    usage = _entry(["voxelize", "--no-such-option"], extra, timeout=30)
    assert usage.returncode == 2 and len(usage.stderr.strip().splitlines()) >= 1


def test_installed_program_holds_openblas_to_one_thread_unless_told():
    """OPENBLAS_NUM_THREADS is set before numpy is imported (its spinning pool would take the
    core the scene's load and llvmpipe use), and a user's own value is kept."""
    extra = ("import os, slicemap_cli.cli.main as m\n"
             "m.cli = lambda **k: print('threads', os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    assert _entry(["voxelize"], extra, env=env).stdout.split() == ["threads", "1"]
    assert _entry(["voxelize"], extra, env=dict(env, OPENBLAS_NUM_THREADS="3")).stdout.split() == ["threads", "3"]
