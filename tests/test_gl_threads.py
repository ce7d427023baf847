"""What gl.py does so that the process's other threads can run beside GL: ``dispatch`` and
``finish`` through ctypes (which lets go of the GIL), and the EGL ``warm_up`` on a thread. Their
results must be moderngl's own; how much time they save is measured in ``make bench``."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from slicemap_cli import gl

pytestmark = pytest.mark.gl

SQUARES = ("#version 430\nlayout(local_size_x=8) in;\nlayout(std430, binding=0) buffer B { uint v[]; };\n"
           "uniform uint u_add;\n"
           "void main() { uint i = gl_GlobalInvocationID.x + 64u * gl_GlobalInvocationID.y;"
           " v[i] = i * i + u_add; }")


def _run(gl_ctx, launch) -> list[int]:
    buffer = gl_ctx.buffer(reserve=4 * 64 * 3)
    program = gl_ctx.compute_shader(SQUARES)
    try:
        buffer.bind_to_storage_buffer(0)
        program["u_add"].value = 5
        launch(program)
        gl_ctx.memory_barrier()
        return np.frombuffer(buffer.read(), dtype=np.uint32).tolist()
    finally:
        program.release()
        buffer.release()


def test_dispatch_and_finish_give_what_moderngl_run_gives(gl_ctx):
    def ours(program):
        gl.dispatch(program, 8, 3)
        gl.finish(gl_ctx)

    theirs = _run(gl_ctx, lambda program: (program.run(8, 3), gl_ctx.finish()))
    assert _run(gl_ctx, ours) == theirs == [i * i + 5 for i in range(64 * 3)]
    # moderngl's next draw or dispatch binds its own program again: nothing of ours is left bound
    assert _run(gl_ctx, lambda program: program.run(8, 3)) == theirs
    assert gl_ctx.error == "GL_NO_ERROR"


def test_dispatch_falls_back_to_moderngl_without_the_entry_points(gl_ctx, monkeypatch):
    monkeypatch.setattr(gl, "_gl_entry_points", lambda: None)
    assert _run(gl_ctx, lambda program: (gl.dispatch(program, 8, 3), gl.finish(gl_ctx))) == [
        i * i + 5 for i in range(64 * 3)]


def test_warm_up_never_raises_and_leaves_errors_to_create_context(monkeypatch):
    monkeypatch.setattr(gl, "LIBEGL", "libno-such-egl.so.9")
    assert gl._initialize_display() is None
    monkeypatch.undo()
    monkeypatch.setenv("GLCONTEXT_DEVICE_INDEX", "99")
    assert gl._initialize_display() is None


def _fresh(code: str, **env: str) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, **env), timeout=120)


def test_a_context_made_after_the_warm_up_works():
    code = ("import numpy as np\nfrom slicemap_cli import gl\ngl.warm_up()\nctx = gl.create_context()\n"
            "assert gl._warm_up is not None and not gl._warm_up.is_alive()\n"
            "b = ctx.buffer(np.arange(4, dtype='f4'))\nprint(np.frombuffer(b.read(), 'f4').tolist(), ctx.error)\n")
    out = _fresh(code)
    assert out.returncode == 0 and out.stdout.split("\n")[0] == "[0.0, 1.0, 2.0, 3.0] GL_NO_ERROR", out.stderr
    # a device that is not there: the warm-up says nothing, create_context says one line
    bad = _fresh("from slicemap_cli import gl\ngl.warm_up()\ngl.create_context()\n", GLCONTEXT_DEVICE_INDEX="99")
    assert bad.returncode != 0 and "GLUnavailable: cannot create an EGL OpenGL 3.3 context" in bad.stderr
