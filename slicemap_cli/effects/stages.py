"""Named stages of an effect's pipeline, timed as they run.

Each ``run_<effect>`` function goes through a few stages (load, voxelize or read, render, write,
...) and reports their seconds. It takes a ``Stages`` to run them through: this plain one only
times them; the command line passes one that also advances a progress bar on each stage
(``cli.options.StageTimer``), so a command's bar and its ``seconds`` come from one place.
"""
from __future__ import annotations

import time
from typing import Callable, TypeVar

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

