"""The Dask side of ``slicemap batch``: a cluster, the jobs spread over it, faults contained.

* **Cluster.** ``scheduler=None`` starts an embedded ``LocalCluster`` on 127.0.0.1: ``workers``
  processes (default: one per core), one thread each, no dashboard, each with a nanny that
  restarts it if it dies. ``scheduler='tcp://HOST:8786'`` uses an existing cluster (``dask
  scheduler`` / ``dask worker`` on many machines, dask-jobqueue ...), which must see the same
  files at the same paths.
* **Jobs.** ``task(job)`` runs on a worker and returns the job's row. With ``timeout`` at most
  one job per worker thread is submitted, so a job's time since submission is its running time;
  without, two (the second waits at the scheduler, ready for the first free worker).
* **Faults.** A job whose worker dies (killed, or a crash in a driver) is retried once on another
  worker by the scheduler (``distributed.scheduler.allowed-failures`` = 1 on the embedded
  cluster, and ``worker-saturation`` = 1.0 so that a worker holds only the job it runs: a death
  is blamed on that job alone; an external scheduler uses its own settings, see docs/batch.md),
  then becomes a failed row. A job past ``timeout`` seconds is
  cancelled, its worker restarted (when it has a nanny) and its row marked ``timeout``. Ctrl-C
  cancels what is in flight and closes the cluster: ``on_abandon(job)`` is called for each job
  that did not finish, so the caller can remove its temporary files.

Dask is imported when ``run`` is called, never when the package is imported.
"""
from __future__ import annotations

import collections
import logging
import os
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

from ..errors import SlicemapError

log = logging.getLogger("slicemap")

Row = dict[str, Any]


@dataclass
class Outcome:
    """How a job ended, beside its row: ``attempts`` (2 when its first worker died)."""

    job: dict[str, Any]
    row: Row | None = None
    error: str | None = None
    status: str = "ok"
    attempts: int = 1
    extra: dict[str, Any] = field(default_factory=dict)


def cluster_config() -> dict[str, Any]:
    """The Dask settings of an embedded cluster: one retry after a worker dies, quiet logs."""
    return {
        "distributed.scheduler.allowed-failures": 1,
        # a worker holds only the asset it runs (the rest wait at the scheduler): when it dies,
        # the scheduler blames that asset alone, not the ones queued behind it on the worker
        "distributed.scheduler.worker-saturation": 1.0,
        "distributed.worker.daemon": False,
        "distributed.logging.distributed": "error",
        "distributed.worker.multiprocessing-method": "forkserver",
        # A worker's own threads hold the GIL against the asset being voxelized: the statistical
        # profiler samples every thread each 10 ms, the event loop ticks each 20 ms. Off, and slower.
        "distributed.worker.profile.enabled": False,
        "distributed.admin.tick.interval": "500ms",
        "distributed.worker.memory.monitor-interval": "1s",
        "distributed.admin.system-monitor.interval": "2s",
        # at most two assets per worker thread are in flight: nothing to steal, and stealing's
        # periodic bookkeeping costs the scheduler (in this process) CPU the workers need
        "distributed.scheduler.work-stealing": False,
    }


def connect(scheduler: str | None, workers: int | None, verbose: bool) -> tuple[Any, Any]:
    """(client, cluster or None): an embedded LocalCluster on loopback, or the given scheduler."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise SlicemapError(f"slicemap batch needs Dask distributed ({exc}); install it with: "
                            "pip install 'dask[distributed]'") from None

    for name in ("distributed", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(logging.WARNING if verbose else logging.CRITICAL)
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise SlicemapError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    begin = time.perf_counter()
    with dask.config.set(cluster_config()):
        _preload_workers()
        cluster = LocalCluster(
            n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0",
            silence_logs=logging.WARNING if verbose else logging.CRITICAL,
            env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
        client = Client(cluster)
    log.debug("embedded Dask cluster: %d workers on %s in %.2f s", len(cluster.workers), cluster.scheduler_address,
              time.perf_counter() - begin)
    return client, cluster


#: What the embedded cluster's fork server imports once, so that every worker it forks starts
#: with them (instead of each worker importing them again: ~1 s each for trimesh and Dask).
WORKER_PRELOAD = ["distributed", "numpy", "trimesh", "slicemap_cli.cli.batch", "slicemap_cli.cli.voxelize",
                  "slicemap_cli.scene.load", "slicemap_cli.voxelize", "slicemap_cli.exchange", "slicemap_cli.gl"]


def _preload_workers() -> None:
    """Workers come from a fork server (a clean process that imported ``WORKER_PRELOAD`` once)
    rather than each being spawned and importing everything itself, nor forked from this
    process and its threads."""
    from distributed.utils import get_mp_context

    get_mp_context().set_forkserver_preload(WORKER_PRELOAD)


def run(client: Any, jobs: list[dict[str, Any]], task: Callable[[dict[str, Any]], Row], *,
        timeout: float | None, on_done: Callable[[Outcome], None],
        on_abandon: Callable[[dict[str, Any]], None]) -> None:
    """Run ``task`` on every job through ``client``; ``on_done`` gets each Outcome as it ends."""
    from distributed import wait

    pending = collections.deque(jobs)
    running: dict[Any, tuple[dict[str, Any], float]] = {}
    token = uuid.uuid4().hex[:8]
    workers = Workers(client)
    try:
        while pending or running:
            capacity = max(1, workers.threads()) * (1 if timeout else 2)
            while pending and len(running) < capacity:
                job = pending.popleft()
                key = f"slicemap-{job['index']}-{token}"
                running[client.submit(task, job, key=key, pure=False, retries=0)] = (job, time.monotonic())
            patience = 0.5  # seconds; with a timeout, no longer than until the first job's deadline
            if timeout:
                patience = min(patience, max(0.001, min(t for _, t in running.values()) + timeout - time.monotonic()))
            try:
                done = wait(list(running), timeout=patience, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = set()
            # a task whose worker died after it finished, before its row was fetched, turns from
            # done to "lost" and is computed again: it is waited for once more
            done = {future for future in done if _settled(future)}
            if done:
                # the scheduler's count of deaths under each task, asked only once a worker has left
                retried = _retried(client, [f.key for f in done]) if workers.changed() else {}
                for future in done:
                    job, _ = running.pop(future)
                    on_done(_outcome(future, job, retried.get(future.key, 0)))
            if timeout:
                _expire(client, running, timeout, on_done)
    except BaseException:
        for future, (job, _) in running.items():
            future.cancel()
            on_abandon(job)
        raise


class Workers:
    """The cluster's worker threads, asked at most once a second (each ask is a round trip), and
    whether any worker has left (or been replaced) since the run began."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.first = dict(client.nthreads())
        self.last, self.when, self.left = self.first, time.monotonic(), False

    def threads(self) -> int:
        if time.monotonic() - self.when > 1.0:
            self.last, self.when = dict(self.client.nthreads()), time.monotonic()
            self.left = self.left or bool(set(self.first) - set(self.last))
        return sum(self.last.values())

    def changed(self) -> bool:
        self.threads()
        return self.left


def _settled(future: Any) -> bool:
    """Whether a future ``wait`` gave back as done has its end: a result, an error or a cancel
    (not "lost" with its worker, nor pending again)."""
    return future.status in ("finished", "error", "cancelled")


def _outcome(future: Any, job: dict[str, Any], suspicious: int) -> Outcome:
    from distributed import KilledWorker

    attempts = 1 + min(suspicious, 1)
    if future.status == "finished":
        return Outcome(job, row=future.result(), attempts=attempts)
    if future.status == "cancelled":
        return Outcome(job, error="cancelled by the cluster", status="failed", attempts=attempts)
    exc = future.exception()
    if isinstance(exc, KilledWorker):
        return Outcome(job, error="its worker died on both tries (killed, out of memory or a crash in a "
                                  "driver); retried once on another worker", status="failed", attempts=2)
    text = " ".join(str(exc).split())[:200]
    return Outcome(job, error=f"{type(exc).__name__}: {text}", status="failed", attempts=attempts)


def _retried(client: Any, keys: list[str]) -> dict[str, int]:
    """How often each finished task's worker died under it (the scheduler's ``suspicious``)."""
    def count(dask_scheduler: Any, keys: list[str]) -> dict[str, int]:
        tasks = dask_scheduler.tasks
        return {k: tasks[k].suspicious for k in keys if k in tasks}

    try:
        return client.run_on_scheduler(count, keys=keys)
    except Exception:  # an old or locked-down scheduler: attempts stay unknown (1)
        return {}


def _expire(client: Any, running: dict[Any, tuple[dict[str, Any], float]], timeout: float,
            on_done: Callable[[Outcome], None]) -> None:
    """Cancel the jobs past ``timeout``; restart the workers that run them (with a nanny)."""
    now = time.monotonic()
    late = [f for f, (_, started) in running.items() if now - started > timeout]
    if not late:
        return
    processing = client.processing()
    keys = {f.key for f in late}
    workers = [w for w, tasks in processing.items() if keys & set(tasks)]
    for future in late:
        job, _ = running.pop(future)
        future.cancel()
        on_done(Outcome(job, error=f"took longer than --timeout {timeout:g} s; stopped", status="timeout"))
    if workers:
        try:
            client.restart_workers(workers, timeout=30, raise_for_error=False)
        except Exception as exc:  # workers without a nanny cannot be restarted: they finish and go on
            log.debug("could not restart %s: %s", ", ".join(workers), exc)
