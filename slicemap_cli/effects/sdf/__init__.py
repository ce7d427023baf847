"""``slicemap sdf`` as a library call: ``run_sdf`` makes the signed distance field of a scene (exact
to its triangles, ``slicemap_cli.sdf``) or of a slicemap (distance transform of the bits) and
writes it (``exchange.sdf_files``); ``report`` is what the command prints."""
from __future__ import annotations

from .run import SdfRun, report, run_sdf

__all__ = ["SdfRun", "report", "run_sdf"]
