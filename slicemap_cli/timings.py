"""Where a run's time (and memory: ``peak_rss_mib``) goes, and how it reports progress.

``Timings`` collects seconds per stage (``with timings.timed("raster"):``) and, when asked, the
GPU's own time per draw or dispatch; ``Progress`` is the ``progress(done, total)`` callback the
voxelizers and effects call after each step. Both are shared by ``voxelize``, ``effects`` and
``cli``, so they live here, below all three. No GL import: a GPU timer takes its query from
``gl.session(ctx)``.
"""
from __future__ import annotations

import contextlib
import resource
import time
from dataclasses import dataclass, field
from typing import Any, Callable, TypeVar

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
        from . import gl  # only a GPU timer needs the GL module (start-up time)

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


# -- named stages of an effect's pipeline -----------------------------------------------------
#
# Each ``run_<effect>`` function goes through a few stages (load, voxelize or read, render,
# write, ...) and reports their seconds through a ``Stages``: this plain one only times them; the
# command line passes one that also advances a progress bar on each stage
# (``cli.options.StageTimer``), so a command's bar and its ``seconds`` come from one place.

T = TypeVar("T")


class Stages:
    """Seconds per stage of a pipeline.

    ``stages(name, work)`` runs ``work()`` and adds its time to ``seconds[name]``, then marks the
    stage done (``step``); an error in ``work`` ends the display first (``close``).
    ``step(name)`` marks a stage done without timing it; ``close()`` ends the display. Both do
    nothing here: subclasses show progress.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def __call__(self, stage: str, work: Callable[[], T]) -> T:
        begin = time.perf_counter()
        try:
            return work()
        except BaseException:
            self.close()
            raise
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - begin
            self.step(stage)

    def step(self, stage: str) -> None:
        """Mark ``stage`` done."""

    def close(self) -> None:
        """End the display (idempotent)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.seconds!r})"


def stages_or_default(stages: Stages | None) -> Stages:
    """``stages``, or a plain ``Stages`` when None."""
    return stages if stages is not None else Stages()


def peak_rss_mib() -> float:
    """The process's peak resident set so far, in MiB.

    /proc's VmHWM belongs to this program's memory map; ru_maxrss would also count the parent's
    resident set at fork time (Linux keeps it across exec), so a run started from a big
    process would report that process's size.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
