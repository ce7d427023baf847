#!/usr/bin/env bash
# Bring up what `make demo|test|bench` need, from nothing or incrementally.
#
#   scripts/bootstrap.sh            .venv with slicemap installed editable, EGL checked
#   scripts/bootstrap.sh --dev      ... with the [dev] extras, and exrheader (Debian: openexr)
#   scripts/bootstrap.sh --bench    ... plus .venv-bench (slicemap, open3d, vtk, matplotlib) and
#                                   .venv-cudavox (cuda_voxelizer's CudaVox wheel, numpy 1.x)
#
# Idempotent: pip runs only when pyproject.toml or this script changed (stamp
# files .venv/.stamp-<kind>-<hash>), the numba kernels compile only into an empty
# cache; a run with nothing to do takes well under a second, most of it the EGL
# check, which is repeated each time because system packages can change under a venv.
#
# System packages (EGL driver, exrheader, libusb for open3d) are installed with
# apt-get only when running as root on Debian/Ubuntu; elsewhere one line says
# what to install and the bootstrap goes on: the CPU backend works without EGL,
# and the tests marked `gl` skip themselves.
#
# Environment: PYTHON (default python3), VENV (.venv), BENCH_VENV (.venv-bench),
# BENCH_PACKAGES (what goes into the bench venv besides slicemap), CUDAVOX_VENV
# (.venv-cudavox), CUDAVOX_PACKAGES.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
BENCH_VENV=${BENCH_VENV:-.venv-bench}
# open3d-cpu, not open3d: the same `import open3d` API in a 105 MB wheel instead
# of the 400 MB CUDA build, and the comparisons run on the CPU anyway.
# vtk: vtkPolyDataToImageStencil, the solid-voxelization peer; matplotlib: bench/scaling.png;
# embreex: Embree for trimesh's ray module, the shadow bench's CPU ray-casting peer.
# rtree: trimesh.proximity.closest_point, the nearest-face colour lookup of bench/attributes.py (issue 19)
# adobe-lagrange (OpenVDB mesh-to-volume) and libigl (signed_distance): bench/sdf.py's SDF peers
# (pysdf has no wheel and does not build; mesh-to-sdf needs pyrender and a window system).
BENCH_PACKAGES=${BENCH_PACKAGES:-open3d-cpu>=0.19 vtk>=9.3 matplotlib>=3.7 embreex>=4.3 rtree>=1.0 adobe-lagrange>=6.49 libigl>=2.5}
# cuda_voxelizer's CPU path ships as the CudaVox wheel (cp310/cp311 only), built against
# numpy 1.x: it gets its own venv, without its declared dependencies (meshio, pandas, cmake,
# ...), which the bench does not use: the bench only calls CudaVox.run on numpy arrays.
CUDAVOX_VENV=${CUDAVOX_VENV:-.venv-cudavox}
CUDAVOX_PACKAGES=${CUDAVOX_PACKAGES:-CudaVox==1.7.0 numpy<2}

dev=0
bench=0
for arg in "$@"; do
    case $arg in
        --dev) dev=1 ;;
        --bench) bench=1 ;;
        -h | --help) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "bootstrap.sh: unknown argument '$arg' (try --help)" >&2; exit 2 ;;
    esac
done

say() { printf 'slicemap: %s\n' "$*"; }

# pip on this kind of machine warns about every configured find-links/index
# location that a venv's pip ignores; those lines are noise, not errors.
pip_noise='(WARNING: Location .* is ignored|is ignored\.$)'

on_debian_as_root() {
    [[ -f /etc/debian_version && $(id -u) -eq 0 ]] && command -v apt-get >/dev/null
}

# ---------------------------------------------------------------- 1. Python
if ! command -v "$PYTHON" >/dev/null 2>&1; then
    say "Python >= 3.10 is needed and '$PYTHON' was not found; run with PYTHON=/path/to/python3.1x"
    exit 1
fi
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 10))' >/dev/null 2>&1; then
    say "Python >= 3.10 is needed; '$PYTHON' is $("$PYTHON" -V 2>&1); run with PYTHON=/path/to/python3.1x"
    exit 1
fi

# The stamp hash covers everything that decides what pip installs.
stamp_hash=$( { cat pyproject.toml "$0"; printf '%s' "$BENCH_PACKAGES" "$CUDAVOX_PACKAGES"; } | sha256sum | cut -c1-12)

# ---------------------------------------------------------------- 2. venvs and pip
make_venv() {  # DIR
    local dir=$1
    if [[ -x $dir/bin/python ]] && "$dir/bin/python" -c 'import sys; sys.exit(sys.version_info < (3, 10))' >/dev/null 2>&1; then
        return 0
    fi
    if [[ -e $dir ]]; then
        say "$dir is broken (its python does not run); recreating it"
        rm -rf "$dir"
    fi
    say "creating $dir with $PYTHON ($("$PYTHON" -V 2>&1))"
    if ! "$PYTHON" -m venv "$dir"; then
        say "'$PYTHON -m venv' failed; on Debian/Ubuntu install python3-venv (apt-get install python3-venv)"
        exit 1
    fi
}

pip_install() {  # DIR ARGS...
    local dir=$1
    shift
    local log=$dir/pip-install.log
    if ! "$dir/bin/python" -m pip install --disable-pip-version-check -q "$@" >"$log" 2>&1; then
        say "pip install $* failed; the end of its output (all of it is in $log):"
        grep -Ev "$pip_noise" "$log" | tail -n 40 >&2 || true
        exit 1
    fi
}

make_venv "$VENV"
if ((dev)); then kind=dev; spec='.[dev]'; else kind=base; spec='.'; fi
# A dev install is a superset of a base install.
if ! [[ -f $VENV/.stamp-$kind-$stamp_hash || ($kind == base && -f $VENV/.stamp-dev-$stamp_hash) ]]; then
    say "installing slicemap${spec#.} into $VENV (editable; pip output in $VENV/pip-install.log)"
    # compat: the editable install is one path line in a .pth file; the default finder hook
    # imports pathlib, inspect and more at every interpreter start (~20 ms of each command).
    pip_install "$VENV" -e "$spec" --config-settings editable_mode=compat
    rm -f "$VENV"/.stamp-*
    touch "$VENV/.stamp-$kind-$stamp_hash"
fi

if ((bench)); then
    make_venv "$BENCH_VENV"
    if [[ ! -f $BENCH_VENV/.stamp-bench-$stamp_hash ]]; then
        say "installing slicemap and $BENCH_PACKAGES into $BENCH_VENV (the open3d wheel is ~100 MB)"
        # Word splitting of BENCH_PACKAGES is wanted: it may name several packages.
        # shellcheck disable=SC2086
        pip_install "$BENCH_VENV" -e . $BENCH_PACKAGES
        rm -f "$BENCH_VENV"/.stamp-*
        touch "$BENCH_VENV/.stamp-bench-$stamp_hash"
    fi
    # Optional: without it the bench prints why and skips the cuda_voxelizer rows.
    if [[ ! -f $CUDAVOX_VENV/.stamp-cudavox-$stamp_hash ]]; then
        if "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] not in ((3, 10), (3, 11)))' >/dev/null 2>&1; then
            make_venv "$CUDAVOX_VENV"
            say "installing $CUDAVOX_PACKAGES into $CUDAVOX_VENV (pip output in $CUDAVOX_VENV/pip-install.log)"
            # shellcheck disable=SC2086
            if "$CUDAVOX_VENV/bin/python" -m pip install --disable-pip-version-check -q --no-deps $CUDAVOX_PACKAGES \
                >"$CUDAVOX_VENV/pip-install.log" 2>&1 &&
                "$CUDAVOX_VENV/bin/python" -c 'import CudaVox' >/dev/null 2>&1; then
                rm -f "$CUDAVOX_VENV"/.stamp-*
                touch "$CUDAVOX_VENV/.stamp-cudavox-$stamp_hash"
            else
                say "CudaVox did not install or import in $CUDAVOX_VENV (see its pip-install.log); the bench skips cuda_voxelizer"
            fi
        else
            say "CudaVox (cuda_voxelizer) has wheels for Python 3.10 and 3.11 only, not $("$PYTHON" -V 2>&1); the bench skips cuda_voxelizer"
        fi
    fi
fi

# ---------------------------------------------------------------- bytecode
# A plain pip install compiles the package's .pyc files; an editable one does not, and where
# PYTHONDONTWRITEBYTECODE is set (CI images often set it) every command would compile each
# module it imports again, ~0.1 s of every run. compileall writes only the stale ones.
"$VENV/bin/python" -m compileall -q slicemap_cli >/dev/null 2>&1 || say "compiling slicemap_cli's bytecode failed; commands start slower"

# ---------------------------------------------------------------- numba kernels
# The CPU kernels (--backend cpu, and the oracle `slicemap check` compares against) compile on
# first use, ~20 s; numba caches them in NUMBA_CACHE_DIR (the Makefile keeps it in the venv).
# Compile them here, once per empty cache, so that the first `make demo` does not stall.
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/$VENV/numba-cache}
if [[ -z $(ls -A "$NUMBA_CACHE_DIR" 2>/dev/null) ]]; then
    say "compiling the numba CPU kernels once (~20 s; cached in $NUMBA_CACHE_DIR)"
    warm_dir=$(mktemp -d)
    # numba imported first: so small a job would otherwise run in numpy (voxelize/cpu_numpy.py)
    # and compile nothing
    for mode in surface solid conservative; do
        "$VENV/bin/python" -c 'import sys, slicemap_cli.jit; from slicemap_cli.cli.main import cli; cli(sys.argv[1:], prog_name="slicemap")' \
            -q voxelize sample_scenes/creature.obj --backend cpu --mode "$mode" -r 8 -o "$warm_dir/warm.npy" ||
            say "numba warm-up ($mode) failed; the kernels will compile on first use instead"
    done
    rm -rf "$warm_dir"
fi

# ---------------------------------------------------------------- 3./4. system libraries
# Each check fills apt_wanted; one apt-get run installs them all, then the
# checks run again and whatever is still missing gets its one-line hint.
apt_wanted=()
egl_rc=0
egl_out=

check_egl() {
    egl_rc=0
    # timeout: a wedged driver must not hang CI for 90 minutes.
    egl_out=$(timeout 120 "$VENV/bin/python" scripts/check_egl.py 2>&1) || egl_rc=$?
}
check_exrheader() { command -v exrheader >/dev/null 2>&1; }
check_open3d() { "$BENCH_VENV/bin/python" -c 'import open3d' >/dev/null 2>&1; }
# OpenVDB's own Python bindings (system python3): the independent reader of our .vdb files.
check_pyopenvdb() { [[ -x /usr/bin/python3 ]] && /usr/bin/python3 -c 'import pyopenvdb' >/dev/null 2>&1; }

check_egl
if ((egl_rc != 0)); then
    apt_wanted+=(libegl1 libgl1-mesa-dri libegl-mesa0 libgbm1)
fi
if ((dev)) && ! check_exrheader; then
    apt_wanted+=(openexr)
fi
if ((dev)) && ! check_pyopenvdb; then
    apt_wanted+=(python3-openvdb)
fi
# open3d's pybind module links libusb-1.0 (for RealSense/Kinect capture) even
# in the CPU build; Debian's python image does not ship it.
if ((bench)) && ! check_open3d; then
    apt_wanted+=(libusb-1.0-0)
fi

if ((${#apt_wanted[@]})) && on_debian_as_root; then
    apt_log=$VENV/apt-get.log
    say "installing Debian packages: ${apt_wanted[*]} (apt-get output in $apt_log)"
    export DEBIAN_FRONTEND=noninteractive
    if ! { apt-get -o DPkg::Lock::Timeout=120 update -qq &&
        apt-get -o DPkg::Lock::Timeout=120 install -y -qq --no-install-recommends "${apt_wanted[@]}"; } >"$apt_log" 2>&1; then
        say "apt-get failed; the end of its output:"
        tail -n 20 "$apt_log" >&2
    fi
    check_egl
fi

# The last line is the renderer (on success) or the reason (on failure); a
# driver may print warnings before it.
egl_last=${egl_out##*$'\n'}
if ((egl_rc == 0)); then
    say "EGL OK: $egl_last"
else
    why=$egl_last
    if [[ -f /etc/debian_version ]]; then
        say "no EGL driver found; install it with: sudo apt-get install libegl1 libgl1-mesa-dri libegl-mesa0 (tests marked gl skip; the CPU backend still works) [$why]"
    else
        say "no EGL driver found; install libEGL and the Mesa EGL/DRI drivers (or your GPU vendor's driver) from your distribution (tests marked gl skip; the CPU backend still works) [$why]"
    fi
fi

if ((dev)) && ! check_exrheader; then
    if [[ -f /etc/debian_version ]]; then
        say "exrheader not found (the format tests use it as a third-party EXR reader); install it with: sudo apt-get install openexr"
    else
        say "exrheader not found (the format tests use it as a third-party EXR reader); install your distribution's OpenEXR tools package"
    fi
fi

if ((dev)) && ! check_pyopenvdb; then
    say "pyopenvdb not found for /usr/bin/python3 (tests/test_vdb.py reads our .vdb files with it); install it with: sudo apt-get install python3-openvdb"
fi

if ((bench)) && ! check_open3d; then
    reason=$("$BENCH_VENV/bin/python" -c 'import open3d' 2>&1 | tail -n 1) || true
    if [[ -f /etc/debian_version ]]; then
        say "open3d does not import in $BENCH_VENV ($reason); if libusb is missing: sudo apt-get install libusb-1.0-0"
    else
        say "open3d does not import in $BENCH_VENV ($reason); install libusb-1.0 from your distribution"
    fi
fi
exit 0
