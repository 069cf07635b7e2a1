"""Where a study's tasks run: local processes, or a Dask distributed cluster.

Both take ``(task_id, payload)`` items and yield ``(task_id, result, error)`` as
each task finishes, in completion order; ``error`` is ``"Type: message"`` when
the task raised (``result`` is then None). The task function is named by module,
so a Dask worker needs only the package installed.

* :class:`LocalExecutor` — a ``ProcessPoolExecutor`` (``--jobs``; 1 runs in-process).
* :class:`DaskExecutor` — ``distributed.Client`` on an existing scheduler
  (``--scheduler tcp://HOST:PORT``) or on a ``distributed.LocalCluster`` of N
  single-threaded worker processes that it starts and stops (``--local-cluster N``).
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed

Item = tuple[str, dict]
Outcome = tuple[str, dict | None, str | None]


class ExecutorError(RuntimeError):
    """The executor could not be started (no scheduler there, dask not installed)."""


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _init_local_worker() -> None:
    from dynmarker.bench.landing import _init_worker

    _init_worker()


class LocalExecutor:
    kind = "local"

    def __init__(self, jobs: int):
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        self.workers = jobs
        self._pool: ProcessPoolExecutor | None = None

    def start(self) -> None:
        if self.workers > 1:
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                # spawn, not fork: the study's caller may already run threads (a
                # progress ticker, a test runner's, a Dask client's), and a forked
                # child inherits their held locks: a fork pool hung in CI that way.
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_local_worker,
            )

    def run(self, fn: Callable[[dict], dict], items: list[Item]) -> Iterator[Outcome]:
        if self._pool is None:
            return self._inline(fn, items)
        # Submitted now, before the caller starts its progress thread.
        futures = {self._pool.submit(fn, payload): tid for tid, payload in items}
        return self._collect(futures)

    @staticmethod
    def _inline(fn: Callable[[dict], dict], items: list[Item]) -> Iterator[Outcome]:
        for tid, payload in items:
            try:
                result = fn(payload)
            except Exception as exc:  # a failed task is a row, not the study's end
                yield tid, None, _error_text(exc)
            else:
                yield tid, result, None

    @staticmethod
    def _collect(futures: dict) -> Iterator[Outcome]:
        try:
            for fut in as_completed(futures):
                exc = fut.exception()
                yield (
                    futures[fut],
                    (None if exc else fut.result()),
                    (_error_text(exc) if exc else None),
                )
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


#: Dask settings for a LocalCluster this executor starts. Its scheduler, client,
#: nannies and workers share the cores the landings need; by default a worker samples
#: its task's stack every 10 ms for the dashboard's profile, polls its memory every
#: 100 ms and each event loop checks its health every 20 ms. A study has no
#: dashboard, and a landing's memory is steady: those wake-ups only take CPU from
#: the landings. The workers are spawned with this configuration (the nanny hands
#: its own dask config to the worker process).
QUIET_LOCAL_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "2s",
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.scheduler.work-stealing": False,
}


def _quiet_settings() -> dict:
    """What a worker reports of :data:`QUIET_LOCAL_CLUSTER` (run on the worker)."""
    import dask

    return {k: dask.config.get(k) for k in QUIET_LOCAL_CLUSTER}


class DaskExecutor:
    def __init__(
        self,
        scheduler: str | None = None,
        local_cluster: int | None = None,
        connect_timeout_s: float = 20.0,
    ):
        if (scheduler is None) == (local_cluster is None):
            raise ValueError("give exactly one of scheduler and local_cluster")
        if local_cluster is not None and local_cluster < 1:
            raise ValueError(f"--local-cluster must be >= 1 worker, got {local_cluster}")
        if scheduler is not None and "://" not in scheduler:
            raise ValueError(f"--scheduler must look like tcp://HOST:PORT, got {scheduler!r}")
        self.kind = "dask-scheduler" if scheduler else "dask-local-cluster"
        self.scheduler = scheduler
        self.local_cluster = local_cluster
        self.connect_timeout_s = connect_timeout_s
        self.cluster = None
        self.client = None
        self.workers = local_cluster or 0

    def start(self) -> None:
        try:
            import distributed
        except ImportError:
            raise ExecutorError(
                "--scheduler and --local-cluster need Dask distributed: "
                "pip install 'dynmarker[study]' (or 'dask[distributed]')"
            ) from None
        try:
            if self.local_cluster is not None:
                import dask

                with dask.config.set(QUIET_LOCAL_CLUSTER):
                    self.cluster = distributed.LocalCluster(
                        n_workers=self.local_cluster,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        silence_logs=logging.ERROR,
                    )
                    self.client = distributed.Client(self.cluster)
            else:
                self.client = distributed.Client(
                    self.scheduler, timeout=self.connect_timeout_s, set_as_default=False
                )
                self.client.wait_for_workers(1, timeout=self.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            self.close()
            where = self.scheduler or "a LocalCluster"
            raise ExecutorError(f"cannot start on {where}: {_error_text(exc)}") from None
        self.workers = len(self.client.scheduler_info(n_workers=-1)["workers"])
        from dynmarker.bench.study_task import warm_up

        # Every worker imports the simulator now (part of startup_s), not in its first
        # task (which would count as per-task overhead). A worker joining later still can.
        self.client.run(warm_up)

    def run(self, fn: Callable[[dict], dict], items: list[Item]) -> Iterator[Outcome]:
        futures = [self.client.submit(fn, payload, key=tid, pure=False) for tid, payload in items]
        return self._collect(futures)

    def _collect(self, futures: list) -> Iterator[Outcome]:
        import distributed

        try:
            for fut in distributed.as_completed(futures, loop=self.client.loop):
                tid = fut.key
                try:
                    result = fut.result()
                except Exception as exc:  # raised by the task, or its worker died
                    yield tid, None, _error_text(exc)
                else:
                    yield tid, result, None
                fut.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None
