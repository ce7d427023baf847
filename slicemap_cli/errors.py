"""Exceptions raised by the slicemap library.

The library never imports click; ``slicemap_cli.cli.main`` turns every ``SlicemapError`` into a
one-line message on stderr and exit status 1 (an ``OptionError``: exit status 2, a usage error).
"""


class SlicemapError(Exception):
    """Base class: a failure the user can act on, reported without a traceback."""


class OptionError(SlicemapError):
    """An option that does not fit the input it is used with, found only once the input is read
    (a name pattern that matches no object): a usage error."""


class SceneError(SlicemapError):
    """A scene file is missing, unreadable, malformed or has no usable triangles."""


class FormatError(SlicemapError):
    """A slicemap file is unreadable, truncated, foreign or inconsistent with its metadata."""


class GridError(SlicemapError):
    """A grid request that cannot be honoured (empty bounds, absurd sizes, limits exceeded)."""


class GLUnavailable(SlicemapError):
    """No usable EGL/OpenGL 3.3 context could be created."""
