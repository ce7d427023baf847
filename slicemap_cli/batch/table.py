"""``OUT_DIR/manifest.jsonl``: one row per asset, what a rerun may skip, and ``--table`` files.

While a batch runs, each finished asset's row is appended to the manifest as one line (a single
``write`` of a complete line, flushed), so a batch stopped at any moment, even killed, leaves a
manifest that says what finished; a reader takes the last line of each output as current and
ignores a torn last line. At the end of every run (Ctrl-C included) the manifest is rewritten
atomically with one line per output, in the batch's order, rows of outputs this run did not
touch kept.

A row is JSON: ``input`` (as given), ``sha256`` (of its bytes), ``options`` (every option that
shapes the output), ``version``, ``status`` (``ok``, ``failed``, ``timeout``), ``error`` (one
line or null), ``skipped`` (true: up to date, not redone this run), ``output`` and ``preview``
(relative to OUT_DIR), ``output_bytes``, ``grid`` (``WxHxD``), ``width``/``height``/``slices``,
``voxels_set``, ``triangles``, ``objects``, ``watertight``, ``seconds`` (per stage: ``hash``,
``load``, the voxelizer's stages, ``write``, ``preview``, ``total``), ``worker``, ``attempts``,
``finished`` (UTC, ISO 8601). docs/batch.md lists the table's columns.
"""
from __future__ import annotations

import csv
import datetime
import hashlib
import io
import json
from pathlib import Path
from typing import Any, Iterable

from ..io.atomic import write_atomically
from ..io.jsonvalues import json_default

MANIFEST = "manifest.jsonl"

#: ``--table`` columns, in order (nested values flattened: options as JSON, seconds per stage).
COLUMNS = [
    "input", "sha256", "status", "error", "skipped", "output", "output_bytes", "preview", "mode", "format",
    "resolution", "options", "grid", "width", "height", "slices", "voxels_set", "triangles", "objects",
    "watertight", "seconds_hash", "seconds_load", "seconds_voxelize", "seconds_write", "seconds_preview",
    "seconds_total", "worker", "attempts", "version", "finished",
]


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def read_manifest(out_dir: Path) -> dict[str, dict[str, Any]]:
    """output -> its current row (the last line naming it); a torn or foreign line is skipped."""
    rows: dict[str, dict[str, Any]] = {}
    try:
        text = (out_dir / MANIFEST).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return rows
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("output"), str):
            rows[row["output"]] = row
    return rows


def up_to_date(previous: dict[str, Any] | None, sha256: str, options: dict[str, Any], version: str,
               out_dir: Path, retry_failed: bool = False) -> bool:
    """True when the recorded row is for the same input bytes, options and version, and either
    finished with its output (and preview) still there at the recorded size, or failed (a
    malformed file fails again; ``retry_failed`` redoes failures and timeouts)."""
    if not previous or previous.get("status") not in ("ok", "failed", "timeout"):
        return False
    if previous.get("sha256") != sha256 or previous.get("version") != version:
        return False
    if canonical(previous.get("options")) != canonical(options):
        return False
    if previous["status"] != "ok":
        return not retry_failed
    output = out_dir / previous["output"]
    if not output.is_file() or output.stat().st_size != previous.get("output_bytes"):
        return False
    preview = previous.get("preview")
    return preview is None or (out_dir / preview).is_file()


def canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=json_default)


class Log:
    """The manifest while a batch runs: ``append`` one finished row, ``close`` compacts."""

    def __init__(self, out_dir: Path, previous: dict[str, dict[str, Any]]) -> None:
        self.out_dir = out_dir
        self.rows = dict(previous)
        self.order: list[str] = []
        self._file = open(out_dir / MANIFEST, "a", encoding="utf-8")

    def append(self, row: dict[str, Any]) -> None:
        self.rows[row["output"]] = row
        self._file.write(json.dumps(row, default=json_default) + "\n")
        self._file.flush()

    def plan(self, outputs: Iterable[str]) -> None:
        """The batch's outputs in order: the compacted manifest lists them first."""
        self.order = list(outputs)

    def current(self) -> list[dict[str, Any]]:
        first = [self.rows[o] for o in self.order if o in self.rows]
        listed = set(self.order)
        return first + [row for key, row in self.rows.items() if key not in listed]

    def close(self) -> list[dict[str, Any]]:
        self._file.close()
        rows = self.current()
        text = "".join(json.dumps(row, default=json_default) + "\n" for row in rows)
        write_atomically(self.out_dir / MANIFEST, lambda fp: fp.write(text.encode("utf-8")))
        return rows


def flat(row: dict[str, Any]) -> dict[str, Any]:
    """One ``--table`` row: the columns above, nested values flattened."""
    options = row.get("options") or {}
    seconds = row.get("seconds") or {}
    out = {k: row.get(k) for k in COLUMNS}
    out.update(mode=options.get("mode"), format=options.get("format"), resolution=options.get("resolution"),
               options=canonical(options))
    known = {"hash", "load", "write", "preview", "total"}
    for stage in known:
        out[f"seconds_{stage}"] = seconds.get(stage)
    voxelize = [v for k, v in seconds.items() if k not in known]
    out["seconds_voxelize"] = round(sum(voxelize), 6) if voxelize else None
    return out


def write_table(path: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """``path`` as CSV (or Parquet when it ends in .parquet); beside a CSV also ``.parquet``
    when pyarrow imports. Returns the files written."""
    table = [flat(r) for r in rows]
    written = []
    if path.suffix.lower() != ".parquet":
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
        write_atomically(path, lambda fp: fp.write(buffer.getvalue().encode("utf-8")))
        written.append(path)
    parquet = path if path.suffix.lower() == ".parquet" else path.with_suffix(".parquet")
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        return written
    arrow = pyarrow.Table.from_pylist(table, schema=_schema(pyarrow))
    sink = pyarrow.BufferOutputStream()
    pyarrow.parquet.write_table(arrow, sink)
    data = sink.getvalue().to_pybytes()
    write_atomically(parquet, lambda fp: fp.write(data))
    return written + [parquet]


def _schema(pa: Any) -> Any:
    ints = {"output_bytes", "resolution", "width", "height", "slices", "voxels_set", "triangles", "objects",
            "attempts"}
    bools = {"skipped", "watertight"}
    fields = []
    for name in COLUMNS:
        kind = pa.int64() if name in ints else pa.bool_() if name in bools else (
            pa.float64() if name.startswith("seconds_") else pa.string())
        fields.append(pa.field(name, kind))
    return pa.schema(fields)
