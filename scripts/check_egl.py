"""Tell whether a headless EGL OpenGL 3.3 context works on this machine.

Run with the project's interpreter (``.venv/bin/python scripts/check_egl.py``).
Exit status:

    0  a context was created and a framebuffer cleared and read back;
       prints "RENDERER (OpenGL X.Y, VENDOR)" on stdout
    1  libEGL.so.1 itself cannot be loaded (the GL dispatch library is missing)
    2  libEGL loads but no driver gives a 3.3 context (no Mesa/vendor driver)
    3  moderngl is not importable (the venv is not bootstrapped)

On failure one line on stderr says why. This is a build helper, not part of the
library: it is allowed to print.
"""

import ctypes
import sys


def main() -> int:
    # Load libEGL first: a missing dispatch library and a missing driver need
    # different packages, and glcontext's own error does not tell them apart.
    try:
        ctypes.CDLL("libEGL.so.1")
    except OSError as exc:
        print(f"libEGL.so.1 not loadable: {exc}", file=sys.stderr)
        return 1

    try:
        import moderngl
    except ImportError as exc:
        print(f"moderngl not importable: {exc}", file=sys.stderr)
        return 3

    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # glcontext raises bare Exception subclasses
        print(f"no EGL OpenGL 3.3 context: {exc}", file=sys.stderr)
        return 2

    try:
        # A context alone can come from a half-installed driver; a clear and a
        # read-back proves that rendering actually reaches memory.
        fbo = ctx.simple_framebuffer((4, 4), components=4)
        fbo.use()
        fbo.clear(1.0, 0.0, 0.0, 1.0)
        data = fbo.read(components=4)
        if data[:4] != b"\xff\x00\x00\xff":
            print(f"EGL context renders wrong pixels: {data[:4]!r}", file=sys.stderr)
            return 2
        info = ctx.info
        major, minor = divmod(ctx.version_code, 100)
        print(f"{info['GL_RENDERER']} (OpenGL {major}.{minor // 10}, {info['GL_VENDOR']})")
        fbo.release()
    finally:
        ctx.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
