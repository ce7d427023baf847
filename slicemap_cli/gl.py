"""The one place that talks to OpenGL.

Creates headless EGL contexts through moderngl, reaches the two GL entry points moderngl does not
wrap (``glEnable(GL_COLOR_LOGIC_OP)`` and ``glLogicOp``) through ``eglGetProcAddress``, keeps
what the library caches per context in one ``Session`` (``session(ctx)``), and loads the
``.glsl`` files from the shader folders of the modules that use them. Nothing else in the
library imports moderngl.
"""
from __future__ import annotations

import ctypes
import functools
import logging
import os
import threading
import weakref
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

from .errors import GLUnavailable

log = logging.getLogger(__name__)

GL_COLOR_LOGIC_OP = 0x0BF2
GL_DEPTH_CLAMP = 0x864F
LOGIC_OPS = {"or": 0x1507, "xor": 0x1506, "copy": 0x1503}

#: What to install when EGL is missing (Debian/Ubuntu names).
EGL_PACKAGES = "libegl1 libgl1-mesa-dri libegl-mesa0"

#: The EGL vendor library (driver) libEGL.so.1 dispatches to on Mesa (package libegl-mesa0).
EGL_DRIVER = "libEGL_mesa.so.0"


#: The sonames of libglvnd's dispatch libraries, behind which both Mesa's and NVIDIA's EGL sit.
#: Naming them spares ``ctypes.util.find_library``: importing it (subprocess, shutil, tempfile,
#: bz2, lzma ...) and its ldconfig runs cost 30-45 ms of every GL command's start. It stays the
#: fallback where these names do not load.
LIBEGL, LIBGL = "libEGL.so.1", "libGL.so.1"


@functools.lru_cache(maxsize=1)
def _egl_library() -> ctypes.CDLL:
    try:
        return ctypes.CDLL(LIBEGL)
    except OSError as exc:
        from ctypes.util import find_library

        name = find_library("EGL")
        try:
            if name:
                return ctypes.CDLL(name)
        except OSError as again:
            exc = again
        raise GLUnavailable(
            f"libEGL.so.1 not found ({exc}); install it with: apt-get install {EGL_PACKAGES}, "
            "or use --backend cpu"
        ) from None


def _proc(name: str, restype: Any, *argtypes: Any, egl: ctypes.CDLL | None = None) -> Any:
    """The GL or EGL entry point ``name`` from ``eglGetProcAddress`` (of ``egl``, else of
    ``_egl_library()``) as a ctypes function, or None where EGL has none. ctypes calls let go
    of the GIL."""
    egl = egl if egl is not None else _egl_library()
    lookup = egl.eglGetProcAddress
    lookup.restype, lookup.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
    address = lookup(name.encode())
    return ctypes.CFUNCTYPE(restype, *argtypes)(address) if address else None


def _required(name: str, *argtypes: Any, advice: str = "; use --backend cpu") -> Any:
    """``_proc(name, None, *argtypes)``; GLUnavailable (``advice`` after the name) where EGL has none."""
    function = _proc(name, None, *argtypes)
    if function is None:
        raise GLUnavailable(f"EGL does not provide {name}{advice}")
    return function


class LogicOp:
    """``glEnable(GL_COLOR_LOGIC_OP)`` / ``glLogicOp`` for the current context, via EGL."""

    def __init__(self) -> None:
        self._enable = _required("glEnable", ctypes.c_uint)
        self._disable = _required("glDisable", ctypes.c_uint)
        self._logic_op = _required("glLogicOp", ctypes.c_uint)

    def set(self, op: str) -> None:
        """Combine fragments with ``op`` ('or', 'xor', 'copy') on every draw buffer."""
        self._enable(GL_COLOR_LOGIC_OP)
        self._logic_op(LOGIC_OPS[op])

    def off(self) -> None:
        self._disable(GL_COLOR_LOGIC_OP)

    def depth_clamp(self, on: bool = True) -> None:
        (self._enable if on else self._disable)(GL_DEPTH_CLAMP)


GL_RED_INTEGER = 0x8D94
GL_UNSIGNED_INT = 0x1405


def clear_texture(texture: Any) -> None:
    """Zero a 32-bit unsigned integer texture (``glClearTexImage``, GL 4.4), without uploading."""
    global _clear_tex_image
    if _clear_tex_image is None:
        _clear_tex_image = _required("glClearTexImage", ctypes.c_uint, ctypes.c_int, ctypes.c_uint, ctypes.c_uint,
                                     ctypes.c_void_p, advice="")
    _clear_tex_image(texture.glo, 0, GL_RED_INTEGER, GL_UNSIGNED_INT, None)


_clear_tex_image: Any = None


def dispatch(program: Any, x: int, y: int = 1, z: int = 1) -> None:
    """``program.run(x, y, z)`` (glUseProgram + glDispatchCompute) with the GIL let go.

    llvmpipe runs a dispatch to its end inside glDispatchCompute, on its own threads, while the
    calling thread waits; moderngl waits holding the GIL, so the process's other Python threads
    (the scene checks on a 1M-triangle solid, 0.05-0.1 s) stop for the whole scan. ctypes calls
    let go of it. A vendor driver returns at once either way.
    """
    entry = _gl_entry_points()
    if entry is None:
        program.run(x, y, z)
        return
    entry["glUseProgram"](program.glo)
    entry["glDispatchCompute"](x, y, z)


def finish(ctx: Any) -> None:
    """``ctx.finish()`` with the GIL let go (see ``dispatch``): a draw queued on llvmpipe is
    rasterized while this waits."""
    entry = _gl_entry_points()
    if entry is None:
        ctx.finish()
    else:
        entry["glFinish"]()


@functools.lru_cache(maxsize=1)
def _gl_entry_points() -> dict[str, Any] | None:
    """glUseProgram, glDispatchCompute and glFinish as ctypes functions (libglvnd's entry
    points dispatch to whichever context is current), or None where EGL lacks one."""
    entry = {name: _proc(name, None, *argtypes) for name, argtypes in (
        ("glUseProgram", [ctypes.c_uint]), ("glFinish", []),
        ("glDispatchCompute", [ctypes.c_uint, ctypes.c_uint, ctypes.c_uint]))}
    return entry if all(entry.values()) else None


@dataclass(eq=False)
class Session:
    """What the library keeps with one GL context, in named slots: ``session(ctx)`` makes it on
    first use, ``release_context`` drops it with the context (the GL objects in it die with the
    context). This module names the slots; the modules that fill them own what goes in."""

    #: (display, draw, read, context) of EGL current before ``create_context`` made this one
    previous: tuple[int, int, int, int] | None = None
    #: the context's own voxelizer (``voxelize.GLVoxelizer.of``)
    voxelizer: Any = None
    #: the render targets every voxelizer of the context shares (``voxelize.gl_raster``)
    targets: Any = None
    #: the GL_TIME_ELAPSED query ``Timings.gpu_timed`` reuses (moderngl gives queries no release)
    timer: Any = None
    #: the programs of ``voxelize --attributes`` on GL, by key (``voxelize.attributes_gl``)
    attribute_programs: dict = field(default_factory=dict)


#: Sessions by context. The keys are weak, so this table alone keeps no context alive; but a
#: session's slots refer back to its context, so ``release_context`` drops the session
#: explicitly (a context released some other way keeps its session until the process ends).
_sessions: "weakref.WeakKeyDictionary[Any, Session]" = weakref.WeakKeyDictionary()


def session(ctx: Any) -> Session:
    """The ``Session`` of ``ctx`` (made on first use)."""
    found = _sessions.get(ctx)
    if found is None:
        found = _sessions[ctx] = Session()
    return found


def create_context() -> Any:
    """A headless OpenGL 3.3+ core context on EGL (llvmpipe or a vendor driver)."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - moderngl is a hard dependency
        raise GLUnavailable(f"moderngl is not installed ({exc}); use --backend cpu") from None
    finish_warm_up()
    _egl_library()
    previous = _current_egl()
    try:
        ctx = _egl_context(moderngl)
    except Exception as exc:  # moderngl/glcontext raise plain Exceptions with driver text
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise GLUnavailable(
            f"cannot create an EGL OpenGL 3.3 context ({reason}): no usable EGL driver (Mesa's is "
            f"{EGL_DRIVER}); install one with apt-get install {EGL_PACKAGES}, or use --backend cpu"
        ) from None
    session(ctx).previous = previous  # for release_context
    if log.isEnabledFor(logging.DEBUG):  # ctx.info queries ~100 GL values
        log.debug("GL: %s, %s", ctx.info.get("GL_RENDERER"), ctx.info.get("GL_VERSION"))
    return ctx


EGL_PLATFORM_DEVICE_EXT = 0x313F

_warm_up: threading.Thread | None = None


def warm_up() -> None:
    """Start initialising the EGL display that ``create_context`` will use, on a thread.

    ``eglInitialize`` loads and starts the driver (llvmpipe: ~30 ms; a vendor driver more).
    glcontext calls it with the GIL held, so nothing else in the process runs meanwhile;
    through ctypes the GIL is let go, and a command that calls this before its own imports
    (numpy's 0.1 s) gets the driver started beside them. The display is the one glcontext's
    EGL backend opens (the device platform, device GLCONTEXT_DEVICE_INDEX or 0); initialising
    it again there is a no-op (EGL 1.5, 3.2). Any failure is left for ``create_context`` to
    report, so this never raises.
    """
    global _warm_up
    if _warm_up is None:
        _warm_up = threading.Thread(target=_initialize_display, name="egl-warm-up", daemon=True)
        _warm_up.start()


def finish_warm_up() -> None:
    """Wait for ``warm_up``'s thread, when one was started (before the process exits, too:
    a driver still starting must not meet its own exit handlers)."""
    if _warm_up is not None:
        _warm_up.join()


def _initialize_display() -> None:
    try:
        egl = ctypes.CDLL(LIBEGL)  # its own handle: no find_library fallback on this thread
        query_devices = _proc("eglQueryDevicesEXT", ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                              ctypes.POINTER(ctypes.c_int), egl=egl)
        platform_display = _proc("eglGetPlatformDisplayEXT", ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                                 ctypes.c_void_p, egl=egl)
        if query_devices is None or platform_display is None:
            return
        index = int(os.environ.get("GLCONTEXT_DEVICE_INDEX") or 0)
        devices, count = (ctypes.c_void_p * 32)(), ctypes.c_int(0)
        if not query_devices(32, devices, ctypes.byref(count)) or not 0 <= index < count.value:
            return
        display = platform_display(EGL_PLATFORM_DEVICE_EXT, devices[index], None)
        if display:
            egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
            egl.eglInitialize(display, None, None)
    except Exception:  # no libEGL, no device extension, a bad index: create_context says what is wrong
        return


#: glcontext's environment overrides of its EGL backend (applied as its own backend does).
_GLCONTEXT_ENV = (("device_index", "GLCONTEXT_DEVICE_INDEX", int), ("glversion", "GLCONTEXT_GLVERSION", int),
                  ("libgl", "GLCONTEXT_LINUX_LIBGL", str), ("libegl", "GLCONTEXT_LINUX_LIBEGL", str))


def _egl_context(moderngl: Any) -> Any:
    """``moderngl.create_standalone_context(backend="egl", require=330)`` with the libraries named.

    moderngl's own path asks glcontext's EGL backend, which looks both libraries up with
    ``find_library`` (see LIBEGL). This makes the same glcontext context with the sonames and
    hands it to moderngl as its ``context`` loader, then fills in the Context as
    ``moderngl.create_context`` does (tests/test_gl.py compares the two). Where that fails
    (no glcontext module, other names), moderngl's own path runs.
    """
    try:
        from glcontext import egl
        from moderngl import mgl
    except ImportError:
        return moderngl.create_standalone_context(backend="egl", require=330)
    settings: dict[str, Any] = {"glversion": 330, "mode": "standalone", "libgl": LIBGL, "libegl": LIBEGL}
    for key, name, kind in _GLCONTEXT_ENV:
        if os.environ.get(name):
            settings[key] = kind(os.environ[name])
    try:
        raw = egl.create_context(**settings)
    except Exception:  # e.g. no libGL.so.1 by that name: glcontext's own lookup
        return moderngl.create_standalone_context(backend="egl", require=330)
    ctx = moderngl.Context.__new__(moderngl.Context)
    ctx.mglo, ctx.version_code = mgl.create_context(glversion=330, mode="standalone", context=raw)
    ctx._info, ctx._extensions, ctx.extra, ctx._gc_mode = None, None, None, None
    ctx._objects = deque()
    ctx._screen, ctx.fbo = None, None
    if ctx.version_code < 330:
        version = ctx.version_code
        ctx.release()
        raise ValueError(f"Requested OpenGL version 330, got version {version}")
    return ctx


EGL_DRAW, EGL_READ = 0x3059, 0x305A


def _current_egl() -> tuple[int, int, int, int]:
    """(display, draw surface, read surface, context) current on this thread (0s: none)."""
    egl = _egl_library()
    for name in ("eglGetCurrentDisplay", "eglGetCurrentSurface", "eglGetCurrentContext"):
        getattr(egl, name).restype = ctypes.c_void_p
    egl.eglGetCurrentSurface.argtypes = [ctypes.c_int]
    return (egl.eglGetCurrentDisplay() or 0, egl.eglGetCurrentSurface(EGL_DRAW) or 0,
            egl.eglGetCurrentSurface(EGL_READ) or 0, egl.eglGetCurrentContext() or 0)


def release_context(ctx: Any) -> None:
    """Release a context from ``create_context`` and make current again the one that was current
    before it was made. Creating a context makes it current, and Mesa leaves a destroyed one
    current: without this, the older context's later calls reach the dead one, where the
    objects it made earlier do not exist (GL_INVALID_OPERATION, wrong results). The context's
    ``Session`` goes with it."""
    dropped = _sessions.pop(ctx, None)
    previous = dropped.previous if dropped is not None else None
    ctx.release()
    if previous and previous[3]:
        egl = _egl_library()
        egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
        egl.eglMakeCurrent(*previous)


@contextmanager
def context() -> Iterator[Any]:
    """``with gl.context() as ctx:`` — created here, released on exit (``release_context``)."""
    ctx = create_context()
    try:
        yield ctx
    finally:
        release_context(ctx)


def available() -> bool:
    """True when a headless context can be created on this machine."""
    try:
        with context():
            return True
    except GLUnavailable:
        return False


def limits(ctx: Any) -> dict[str, int]:
    """The limits voxelization plans around."""
    viewport = ctx.info.get("GL_MAX_VIEWPORT_DIMS", (4096, 4096))
    return {
        "max_draw_buffers": int(ctx.info.get("GL_MAX_DRAW_BUFFERS", 8)),
        "max_texture_size": int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 4096)),
        "max_viewport": int(min(viewport)),
    }


def shader_source(folder: str | os.PathLike[str], name: str, defines: dict[str, Any] | None = None) -> str:
    """Text of the ``.glsl`` file ``name`` in ``folder``, with ``#define``s inserted after its
    ``#version`` line and each ``#include "file"`` line replaced by that file's text (from the
    same folder; an included file's own includes too, each file once)."""
    folder = Path(folder)
    text = _included(folder, name, set()) + "\n"
    if not defines:
        return text
    lines = text.splitlines()
    block = [f"#define {key} {value}" for key, value in defines.items()]
    version_at = next((n for n, line in enumerate(lines) if line.startswith("#version")), -1)
    return "\n".join(lines[: version_at + 1] + block + lines[version_at + 1 :]) + "\n"


def _included(folder: Path, name: str, seen: set[str]) -> str:
    """``name``'s text with its includes expanded; a file already included is left out (a
    common file that two others include is declared once)."""
    seen.add(name)
    lines = []
    for line in (folder / name).read_text().rstrip("\n").splitlines():
        if line.startswith('#include "'):
            other = line.split('"')[1]
            if other not in seen:
                lines.append(_included(folder, other, seen))
        else:
            lines.append(line)
    return "\n".join(lines)


#: Renderer names of software rasterizers (Mesa's llvmpipe, softpipe, swrast; SwiftShader).
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "swiftshader")


def is_software(ctx: Any) -> bool:
    """True when the context renders on the CPU."""
    name = str(ctx.info.get("GL_RENDERER", "")).lower()
    return any(word in name for word in SOFTWARE_RENDERERS)


def word_texture_data(words: Any) -> tuple[Any, int]:
    """Slicemap words (D/32, H, W) -> ((layers, H, W, 4) uint32, layers) for an RGBA32UI array
    texture: texel (i, j) of layer l holds words 4l..4l+3 of column (i, j) in R, G, B, A, so word
    q is component q % 4 of layer q // 4; the last layer is padded with zero words."""
    import numpy as np

    q, h, w = words.shape
    layers = -(-q // 4)
    padded = np.zeros((layers * 4, h, w), dtype=np.uint32)
    padded[:q] = words
    return np.ascontiguousarray(padded.reshape(layers, 4, h, w).transpose(0, 2, 3, 1)), layers


def column_range_texture(ctx: Any, column_range: Any, empty: tuple[float, float] | None = None) -> Any:
    """A fitted grid's column ranges (2, H, W) as an RG32F texture, texel (i, j) = (near, far) of
    column (i, j), nearest filtering; a 1 x 1 placeholder when ``column_range`` is None (shaders
    that declare the sampler need something bound). ``empty`` replaces the NaN pair of empty
    columns (e.g. (0, -1), so that 'far > near' fails without relying on NaN handling)."""
    import numpy as np

    if column_range is None:
        texture = ctx.texture((1, 1), 2, np.zeros(2, np.float32), dtype="f4")
    else:
        ranges = np.array(column_range, dtype=np.float32)
        if empty is not None:
            blank = np.isnan(ranges[0])
            ranges[0][blank], ranges[1][blank] = empty
        height, width = ranges.shape[1:]
        texture = ctx.texture((width, height), 2, np.ascontiguousarray(np.moveaxis(ranges, 0, -1)), dtype="f4")
    texture.filter = (ctx.NEAREST, ctx.NEAREST)
    return texture


def bind_default_framebuffer(ctx: Any) -> None:
    """Bind framebuffer 0. moderngl re-binds the last used framebuffer when it creates the next
    one; if that one was released meanwhile, the re-bind is GL_INVALID_OPERATION. Call this
    before releasing a framebuffer that may still be bound."""
    ctx.detect_framebuffer(0).use()


def release(ctx: Any, resources: Iterable[Any]) -> None:
    """Release GL objects, newest first, after binding framebuffer 0 (see above)."""
    bind_default_framebuffer(ctx)
    for resource in reversed(list(resources)):
        resource.release()


def renderer(ctx: Any) -> str:
    return f"{ctx.info.get('GL_RENDERER', '?')} ({ctx.info.get('GL_VERSION', '?')})"
