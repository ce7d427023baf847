"""The fullscreen pass the view and refract renderers share: one triangle that covers the
viewport (``fullscreen.vert.glsl``), so that their fragment shaders run once per pixel and work
from ``gl_FragCoord``. No vertex buffer: draw 3 vertices from an empty vertex array."""
from __future__ import annotations

from pathlib import Path

from .. import gl


def vertex_shader() -> str:
    """Text of the fullscreen triangle's vertex shader."""
    return gl.shader_source(Path(__file__).parent, "fullscreen.vert.glsl")
