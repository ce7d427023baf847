"""Where a run's time goes, and how it reports progress.

``Timings`` collects seconds per stage (``with timings.timed("raster"):``) and, when asked, the
GPU's own time per draw or dispatch; ``Progress`` is the ``progress(done, total)`` callback the
voxelizers and effects call after each step. Both are shared by ``voxelize``, ``effects`` and
``cli``, so they live here, below all three. No GL import: a GPU timer takes its query from
``gl.session(ctx)``.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from . import gl

Progress = Callable[[int, int], None]


@dataclass
class Timings:
    """Seconds per stage, filled in as a run goes.

    With ``gpu=True`` the GL voxelizer also times each draw and dispatch with a GL timer query
    (GL_TIME_ELAPSED: the GPU's own time for it) into ``gpu_passes``, as {'what', 'seconds'}.
    Reading a query waits for the GPU, so this is for measuring, not for production runs.
    """

    stages: dict[str, float] = field(default_factory=dict)
    gpu: bool = False
    gpu_passes: list[dict[str, Any]] = field(default_factory=list)

    def add(self, stage: str, seconds: float) -> None:
        self.stages[stage] = self.stages.get(stage, 0.0) + seconds

    def timed(self, stage: str) -> "_Timer":
        return _Timer(self, stage)

    def gpu_timed(self, ctx: Any, what: str) -> Any:
        """Context manager around GL work: its GPU time goes to ``gpu_passes`` (when ``gpu``)."""
        return _GPUTimer(self, ctx, what) if self.gpu else contextlib.nullcontext()

    def summary(self) -> str:
        return ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in self.stages.items())


class _Timer:
    def __init__(self, timings: Timings, stage: str) -> None:
        self.timings, self.stage = timings, stage

    def __enter__(self) -> "_Timer":
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.timings.add(self.stage, time.perf_counter() - self.start)


class _GPUTimer:
    def __init__(self, timings: Timings, ctx: Any, what: str) -> None:
        self.timings, self.what = timings, what
        # one query object per context, reused (moderngl gives queries no release)
        session = gl.session(ctx)
        if session.timer is None:
            session.timer = ctx.query(time=True)
        self.query = session.timer

    def __enter__(self) -> "_GPUTimer":
        self.query.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.query.__exit__(*exc)
        self.timings.gpu_passes.append({"what": self.what, "seconds": self.query.elapsed / 1e9})
