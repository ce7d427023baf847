"""Foreign voxel and mesh formats: a registry from name to encoder and decoder.

Our own files (.exr, .npy, .u32) are ``slicemap_cli.formats``; this package is for what other
tools read: .binvox, MagicaVoxel .vox, dense bool arrays (.npy as format 'dense', .npz),
voxel centres as .ply points, and .obj / .glb / .ply meshes. Each module ends with two small
dicts, ``writers`` and ``readers`` (trimesh's exchange/ style), merged here; a format is picked
by name ("binvox" or ".binvox") or else by the path's lower-cased extension. See
docs/CONVERT.md for the axis conventions of each format.

    >>> from slicemap_cli import exchange
    >>> exchange.write(slicemap, "statue.binvox")
    >>> exchange.write(slicemap, "statue.obj", options=exchange.Options(mesh="boxes"))
    >>> again = exchange.read("statue.binvox")
"""
from __future__ import annotations

import os
from pathlib import Path

from ..io.atomic import write_atomically
from ..io.registry import display, fail, is_stdio, merge, read_failure, read_stdin, write_stdout
from ..slicemap import Slicemap
from . import binvox, dense, mesh, points, vdb, vox
from .base import MESH_KINDS, VDB_KINDS, Decoder, Encoder, Options
from .grids import resample

__all__ = [
    "MESH_KINDS", "Options", "VDB_KINDS", "known_readers", "known_writers", "read", "reader_for", "resample",
    "write", "writer_for", "writers", "readers",
]

#: Extension -> format name, where they differ or are ambiguous. '.npy' is ours (uint32 words,
#: ``slicemap_cli.formats``), so the dense bool array is only reached by name; '.ply' is
#: points unless a mesh is asked for.
EXTENSIONS = {
    ".binvox": "binvox",
    ".vox": "vox",
    ".npz": "npz",
    ".ply": "ply",
    ".obj": "obj",
    ".glb": "glb",
    ".vdb": "vdb",
    ".nvdb": "nvdb",
}

#: One line per format, for --help and errors.
DESCRIPTIONS = {
    "binvox": ".binvox run-length voxels (trimesh, binvox, viewvox)",
    "vox": ".vox MagicaVoxel models (256 per axis per model)",
    "dense": ".npy dense bool array (W, H, D), chosen with --format dense",
    "npz": ".npz dense bool array with grid_to_world and metadata",
    "ply": ".ply voxel centres as points, world coordinates",
    "ply-mesh": ".ply mesh (what --mesh makes of a .ply output)",
    "obj": ".obj mesh (--mesh boxes or marching-cubes)",
    "glb": ".glb glTF binary mesh (--mesh boxes or marching-cubes)",
    "vdb": ".vdb OpenVDB fog volume or level set (--vdb; Blender, Houdini, renderers)",
    "nvdb": ".nvdb NanoVDB grid (--vdb; needs slicemap[vdb])",
}


#: Format name -> encode(slicemap, where, options) -> bytes.
writers: dict[str, Encoder] = merge("exchange", binvox.writers, vox.writers, dense.writers, points.writers, mesh.writers,
                                    vdb.writers)

#: Format name -> decode(data, where, options) -> Slicemap.
readers: dict[str, Decoder] = merge("exchange", binvox.readers, vox.readers, dense.readers, points.readers, mesh.readers,
                                    vdb.readers)


def known_writers() -> list[str]:
    """Names of every format this package writes, sorted."""
    return list(writers)


def known_readers() -> list[str]:
    """Names of every format this package reads, sorted."""
    return list(readers)


def name_for(path: str | os.PathLike[str], format: str | None = None, *, mesh: str | None = None) -> str | None:
    """The exchange format name for ``path``, or None when neither ``format`` nor the extension
    names one of this package's formats (our own formats are ``slicemap_cli.formats``')."""
    if format is not None:
        name = format.lower()
        name = EXTENSIONS.get(name if name.startswith(".") else "." + name, name.lstrip("."))
    elif is_stdio(path):
        return None
    else:
        name = EXTENSIONS.get(Path(path).suffix.lower())
    if name == "ply" and mesh is not None:
        name = "ply-mesh"
    return name if name in writers or name in readers else None


def writer_for(path: str | os.PathLike[str], format: str | None = None, *, mesh: str | None = None) -> tuple[str, Encoder]:
    """(name, encoder) for writing ``path``; raises FormatError naming what would work."""
    name = name_for(path, format, mesh=mesh)
    if name is None or name not in writers:
        asked = format if format is not None else (Path(path).suffix or "(no extension)")
        raise fail(display(path, True), f"unknown output format {asked!r} (foreign formats: {', '.join(writers)})")
    return name, writers[name]


def reader_for(path: str | os.PathLike[str], format: str | None = None) -> tuple[str, Decoder]:
    """(name, decoder) for reading ``path``; raises FormatError naming what would work."""
    name = name_for(path, format)
    if name is None or name not in readers:
        asked = format if format is not None else (Path(path).suffix or "(no extension)")
        raise fail(display(path, False), f"unknown input format {asked!r} (foreign formats read: {', '.join(readers)})")
    return name, readers[name]


def write(slicemap: Slicemap, path: str | os.PathLike[str], format: str | None = None,
          options: Options | None = None) -> Path:
    """Write ``slicemap`` in a foreign format, atomically (temporary file, then rename).

    Parameters
    ----------
    path : str or PathLike
        The file, or '-' for stdout (then ``format`` is needed).
    format : str, optional
        A name of ``known_writers()`` or an extension; default: the path's extension.
    options : Options, optional
        Resampling, mesh kind, .vox splitting.

    Raises
    ------
    FormatError
        Unknown format, a grid the format cannot carry (without ``options.resample``), a
        .vox over MagicaVoxel's limits, an unwritable target.
    """
    options = options or Options()
    # Fitted grids (a depth range per column): .ply points and box meshes are made through
    # the grid's own mapping; formats of one regular lattice refuse them without --resample.
    name, encode = writer_for(path, format, mesh=options.mesh)
    if options.mesh is not None and name not in ("obj", "glb", "ply-mesh"):
        raise fail(display(path, True), f"a mesh kind applies to .obj, .glb and .ply outputs, not {name}")
    data = encode(slicemap, display(path, True), options)
    if is_stdio(path):
        return write_stdout(data)
    return write_atomically(Path(path), lambda fp: fp.write(data))


def read(path: str | os.PathLike[str], format: str | None = None, options: Options | None = None) -> Slicemap:
    """Read a foreign voxel file (.binvox, .vox, .npz, or 'dense' .npy) into a slicemap.

    Grids come from the file where it has one (.npz); otherwise the voxels are put on a grid
    looking along ``options.axis`` (see docs/CONVERT.md).
    """
    options = options or Options()
    name, decode = reader_for(path, format)
    where = display(path, False)
    if is_stdio(path):
        data = read_stdin()
    else:
        try:
            data = Path(path).read_bytes()
        except IsADirectoryError:
            raise fail(where, "is a folder, not a file") from None
        except OSError as exc:
            raise read_failure(where, exc) from None
    return decode(data, where, options)


def _check_names() -> None:
    # Our own formats and these must not claim the same name: --format would be ambiguous.
    from .. import formats

    clash = set(formats.registry) & (set(writers) | set(readers))
    if clash:
        raise RuntimeError(f"format names claimed by both slicemap_cli.formats and exchange: {sorted(clash)}")


_check_names()
