"""No command writes over one of its own inputs: the one check every command runs first.

A command names its inputs (the scene, a slicemap it reads, their side files) and its outputs
(every file it will write, with their side files), each with the option or argument that gave
it. ``refuse_overwrite`` resolves them (symbolic links, ``..``, hard links through
``os.path.samefile``) and refuses, before any work, an output that is one of the inputs, naming
both, and two outputs that are the same file. ``-`` (stdin/stdout) and unset options are
skipped.

    refuse_overwrite([("IN", "statue.exr")], [("OUT", "statue.obj")])   # fine
    refuse_overwrite([("SCENE", "statue.obj")], [("-o", "./statue.obj")])
    # OverwriteError: -o './statue.obj' is the input SCENE 'statue.obj': ...
"""
from __future__ import annotations

import os
from typing import Iterable, Optional, Tuple, Union

from ..errors import SlicemapError
from .registry import is_stdio

PathLike = Union[str, "os.PathLike[str]"]

#: (what names it on the command line, the path); the path may be None (option not given).
Named = Tuple[str, Optional[PathLike]]


class OverwriteError(SlicemapError):
    """An output of a command is one of its inputs, or two outputs are the same file."""


def _given(named: Iterable[Named]) -> list[tuple[str, str]]:
    return [(label, os.fspath(path)) for label, path in named
            if path is not None and os.fspath(path) != "" and not is_stdio(path)]


def _keys(path: str) -> tuple[str, Optional[tuple[int, int]]]:
    """What makes two paths one file: the resolved path, and (device, inode) when it exists
    (hard links, bind mounts, case-folding file systems, through ``os.stat`` as
    ``os.path.samefile`` does)."""
    try:
        st = os.stat(path)
        inode: Optional[tuple[int, int]] = (st.st_dev, st.st_ino)
    except (OSError, ValueError):
        inode = None
    return os.path.realpath(path), inode


def _first_matches(keys: list[tuple[str, Optional[tuple[int, int]]]],
                   among: list[tuple[str, Optional[tuple[int, int]]]] | None) -> list[Optional[int]]:
    """For each key, the index of the first entry of ``among`` (or of ``keys`` before it, when
    ``among`` is None) that is the same file; one pass, each path resolved once."""
    by_path: dict[str, int] = {}
    by_inode: dict[tuple[int, int], int] = {}

    def add(i: int, key: tuple[str, Optional[tuple[int, int]]]) -> None:
        by_path.setdefault(key[0], i)
        if key[1] is not None:
            by_inode.setdefault(key[1], i)

    for i, key in enumerate(among or []):
        add(i, key)
    found: list[Optional[int]] = []
    for j, key in enumerate(keys):
        hits = [h for h in (by_path.get(key[0]), by_inode.get(key[1]) if key[1] is not None else None)
                if h is not None]
        found.append(min(hits) if hits else None)
        if among is None:
            add(j, key)
    return found


def refuse_overwrite(inputs: Iterable[Named], outputs: Iterable[Named]) -> None:
    """Raise ``OverwriteError`` when an output is an input or two outputs are one file.

    The message names both sides, ``OUT 'statue.obj' is the input IN 'statue.obj'``, so a
    link or a ``..`` path that reaches the input is recognisable. The first clash in command-line
    order is the one named (each path is resolved once: a batch of thousands stays linear).
    """
    ins, outs = _given(inputs), _given(outputs)
    out_keys = [_keys(out) for _, out in outs]
    for (out_label, out), hit in zip(outs, _first_matches(out_keys, [_keys(p) for _, p in ins])):
        if hit is not None:
            in_label, source = ins[hit]
            raise OverwriteError(
                f"{out_label} {out!r} is the input {in_label} {source!r}: a command never "
                f"writes over its own input; choose another output name")
    pairs = [(hit, j) for j, hit in enumerate(_first_matches(out_keys, None)) if hit is not None]
    if pairs:
        i, j = min(pairs)
        (label_a, a), (label_b, b) = outs[i], outs[j]
        raise OverwriteError(
            f"{label_a} {a!r} and {label_b} {b!r} are the same file; give each output its own name")


def refuse_recorded_source(out_label: str, out: Optional[PathLike], made_from: str, sha256: str,
                           what: str) -> None:
    """Refuse writing ``out`` when it is the scene a slicemap was voxelized from.

    A slicemap records its scene's file name and SHA-256 (``source``, ``source_sha256``), so
    ``convert statue.exr statue.obj`` is refused when ``statue.obj`` is still the mesh that
    ``statue.exr`` was made from, though it is not named on this command line. ``what`` names
    the slicemap in the message.
    """
    if out is None or is_stdio(out) or not sha256 or not os.path.isfile(out):
        return
    import hashlib

    digest = hashlib.sha256()
    try:
        with open(out, "rb") as fp:
            for block in iter(lambda: fp.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return  # unreadable: the write reports it
    if digest.hexdigest() == sha256:
        shown = f" ({made_from})" if made_from else ""
        raise OverwriteError(
            f"{out_label} {os.fspath(out)!r} is the scene{shown} that {what} was voxelized from "
            f"(same SHA-256): a command never writes over its input's source; choose another "
            f"output name")
