"""Counting a batch as it goes: assets done, up to date and failed; assets/s and the ETA.

``Tally.add(row)`` after each asset; ``text()`` is what the progress bar shows beside itself
(``draw(steps, text)``, a terminal bar the CLI passes in, or nothing); ``summary(seconds)`` is
the ``--json`` summary's counts.
"""
from __future__ import annotations

import time
from typing import Any, Callable


class Tally:
    def __init__(self, total: int, draw: Callable[[int, str], None] | None = None) -> None:
        self.total = total
        self.draw = draw
        self.counts = {"done": 0, "skipped": 0, "failed": 0, "timeout": 0}
        self.first: float | None = None  # when the first asset that needed work finished
        self.worked_since_first = 0
        self.worked_failed = 0  # failures this run (not the ones recorded before)

    def add(self, row: dict[str, Any]) -> None:
        if row.get("skipped") and row.get("status") == "ok":
            self.counts["skipped"] += 1
        elif row.get("skipped"):  # a failure recorded before, same input and options
            self.counts["timeout" if row.get("status") == "timeout" else "failed"] += 1
        else:
            status = row.get("status")
            self.worked_failed += status != "ok"
            self.counts["done" if status == "ok" else "timeout" if status == "timeout" else "failed"] += 1
            if self.first is None:
                self.first = time.perf_counter()
            else:
                self.worked_since_first += 1
        if self.draw is not None:
            self.draw(1, self.text())

    def rate(self) -> float:
        if self.first is None or not self.worked_since_first:
            return 0.0
        return self.worked_since_first / max(time.perf_counter() - self.first, 1e-9)

    def text(self) -> str:
        rate = self.rate()
        left = self.total - sum(self.counts.values())
        eta = f", ETA {left / rate:.0f} s" if rate > 0 and left else ""
        bad = self.counts["failed"] + self.counts["timeout"]
        return f"{rate:.1f} assets/s{eta}" + (f", {bad} failed" if bad else "")

    def summary(self, seconds: float) -> dict[str, Any]:
        worked = self.counts["done"] + self.worked_failed
        before = self.counts["failed"] + self.counts["timeout"] - self.worked_failed
        return {"assets": self.total, **self.counts, "failed_before": before, "seconds": round(seconds, 3),
                "assets_per_second": round(worked / seconds, 3) if seconds > 0 else 0.0}
