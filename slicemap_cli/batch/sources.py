"""What ``slicemap batch`` runs over: folders, globs and manifests, as ``Asset``s.

* a folder: every scene file below it (recursive, by extension), mirrored below OUT_DIR;
* a glob (``'assets/**/*.stl'``, quoted so the shell leaves it): the files it matches, mirrored
  from the pattern's first folder without wildcards;
* a manifest, ``.csv`` (a header row with ``path`` and any option columns) or ``.jsonl`` /
  ``.ndjson`` (one object per line with ``path``): paths relative to the manifest's folder, mirrored
  from there; the other columns are per-row options (``ROW_OPTIONS``), empty cells meaning "the
  command's value".

Output names keep the source's relative folder and stem and take the format's extension; two
sources that would write the same output are refused, naming both.
"""
from __future__ import annotations

import csv
import glob
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import OptionError
from ..scene.extensions import EXTENSIONS

#: Per-row manifest options: name -> how a CSV cell becomes the value (JSON values are taken as is).
ROW_OPTIONS: dict[str, Any] = {
    "resolution": int, "mode": str, "axis": str, "format": str, "backend": str, "grid": str,
    "voxel_size": float, "robust": lambda text: text.strip().lower() in ("1", "true", "yes"),
}
MANIFEST_SUFFIXES = (".csv", ".jsonl", ".ndjson")
_MAGIC = set("*?[")


@dataclass
class Asset:
    """One scene of a batch: where it is, its path below the mirrored root, its row's options."""

    path: Path
    relative: Path
    options: dict[str, Any] = field(default_factory=dict)
    origin: str = ""  # the SOURCE (and manifest line) it came from, for messages

    def output(self, out_dir: Path, extension: str) -> Path:
        return out_dir / self.relative.with_suffix(extension)


def collect(sources: list[str]) -> list[Asset]:
    """The assets of every SOURCE, in order (folders sorted), each scene once."""
    assets: list[Asset] = []
    seen: set[Path] = set()
    for source in sources:
        for asset in _expand(source):
            key = asset.path.resolve()
            if key not in seen:
                seen.add(key)
                assets.append(asset)
    return assets


def _expand(source: str) -> list[Asset]:
    path = Path(source)
    if _MAGIC & set(source):
        root = _glob_root(source)
        found = sorted(Path(p) for p in glob.glob(source, recursive=True))
        found = [p for p in found if p.is_file() and p.suffix.lower() in EXTENSIONS]
        if not found:
            raise OptionError(f"{source}: the pattern matches no scene file ({', '.join(sorted(EXTENSIONS))})")
        return [Asset(p, p.relative_to(root), origin=source) for p in found]
    if path.is_dir():
        found = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in EXTENSIONS)
        if not found:
            raise OptionError(f"{source}: the folder holds no scene file ({', '.join(sorted(EXTENSIONS))})")
        return [Asset(p, p.relative_to(path), origin=source) for p in found]
    if path.suffix.lower() in MANIFEST_SUFFIXES:
        return _manifest(path)
    if not path.exists():
        raise OptionError(f"{source}: no such file, folder or pattern")
    # a single scene file (a bad one fails as its own row, like any other asset)
    return [Asset(path, Path(path.name), origin=source)]


def _glob_root(pattern: str) -> Path:
    parts = Path(pattern).parts
    plain = [p for p in parts[: next(i for i, p in enumerate(parts) if _MAGIC & set(p))]]
    return Path(*plain) if plain else Path(".")


def _manifest(path: Path) -> list[Asset]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise OptionError(f"{path}: cannot read the manifest ({getattr(exc, 'strerror', None) or exc})") from None
    rows = _csv_rows(path, text) if path.suffix.lower() == ".csv" else _json_rows(path, text)
    base = path.parent
    assets = []
    for line, row in rows:
        where = f"{path}:{line}"
        if "path" not in row or not str(row["path"]).strip():
            raise OptionError(f"{where}: the row has no 'path'")
        unknown = sorted(set(row) - {"path"} - set(ROW_OPTIONS))
        if unknown:
            raise OptionError(f"{where}: unknown column {', '.join(map(repr, unknown))} (options a row may "
                              f"set: {', '.join(ROW_OPTIONS)})")
        options = {k: _cell(where, k, v) for k, v in row.items() if k != "path" and v not in ("", None)}
        scene = Path(str(row["path"]).strip())
        full = scene if scene.is_absolute() else base / scene
        relative = Path(os.path.relpath(full, base))
        if relative.parts and relative.parts[0] == "..":
            relative = Path(full.name)
        assets.append(Asset(full, relative, options, origin=where))
    return assets


def _csv_rows(path: Path, text: str) -> list[tuple[int, dict[str, Any]]]:
    reader = csv.DictReader(io.StringIO(text))
    if not reader.fieldnames or "path" not in [f.strip() for f in reader.fieldnames]:
        raise OptionError(f"{path}: a CSV manifest needs a header row with a 'path' column")
    return [(reader.line_num, {k.strip(): (v or "").strip() for k, v in row.items() if k is not None})
            for row in reader]


def _json_rows(path: Path, text: str) -> list[tuple[int, dict[str, Any]]]:
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise OptionError(f"{path}:{number}: not JSON ({exc.msg})") from None
        if not isinstance(row, dict):
            raise OptionError(f"{path}:{number}: a JSON lines manifest holds one object per line")
        rows.append((number, row))
    return rows


def _cell(where: str, name: str, value: Any) -> Any:
    if not isinstance(value, str):
        return value
    try:
        return ROW_OPTIONS[name](value)
    except ValueError:
        raise OptionError(f"{where}: {name} {value!r} is not a valid value") from None


def check_unique_outputs(assets: list[Asset], outputs: list[Path]) -> None:
    """Refuse two assets that would write the same file (chair.obj and chair.stl in one folder)."""
    first: dict[Path, Asset] = {}
    for asset, output in zip(assets, outputs):
        other = first.setdefault(output, asset)
        if other is not asset:
            raise OptionError(f"{other.path} and {asset.path} would both write {output}; rename one, "
                              f"or batch them into different output folders")
