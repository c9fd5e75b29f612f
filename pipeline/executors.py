"""Where tasks run: in-process (``sync``), a fresh ``LocalCluster``, or an existing Dask scheduler.

All three take the same task functions; futures passed as arguments are resolved
to their results before the function runs.
"""
from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator

from .quiet import VERBOSE_ENV, native_output_silenced, quiet_logs, verbose

MEMORY_ENV = "EGOZERO_WORKER_MEMORY"  # a LocalCluster worker's memory limit ("2GB"); its nanny kills a worker past it
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


class Quietly:
    """``fn`` with what native code prints silenced (pipeline.quiet; ``egozero -v`` lets it through).
    Picklable, so it runs the same on Dask workers."""

    def __init__(self, fn: Callable[..., Any]):
        self.fn = fn

    def __call__(self, *args: Any) -> Any:
        with native_output_silenced():
            return self.fn(*args)


class _Done:
    def __init__(self, value: Any):
        self.value = value

    def result(self) -> Any:
        return self.value


class SyncExecutor:
    name = "sync"

    def submit(self, fn: Callable[..., Any], *args: Any, key: str | None = None) -> _Done:
        args = tuple(a.result() if isinstance(a, _Done) else a for a in args)
        return _Done(fn(*args))

    def as_completed(self, futures: Iterable[_Done]) -> Iterator[_Done]:
        yield from futures

    def close(self) -> None:
        pass


class DaskExecutor:
    """A ``distributed.Client`` on a LocalCluster (``address=None``) or on ``address``."""

    def __init__(self, address: str | None, workers: int | None):
        import dask
        from distributed import Client, LocalCluster

        self.cluster = None
        if address is None:
            n = workers or os.cpu_count() or 1
            for k, v in WORKER_ENV.items():
                os.environ.setdefault(k, v)
            memory = os.environ.get(MEMORY_ENV) or "auto"  # "auto": the machine's memory / workers
            # Dask's nannies set MALLOC_TRIM_THRESHOLD_=65536 in their workers; any such setting also turns off
            # glibc's adaptive mmap threshold, so every frame-sized array is mmap'ed, faulted in and unmapped
            # again: a recording then costs 25-40 % more CPU (docs/benchmarks.md). Unset here, for our cluster.
            with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                self.cluster = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", memory_limit=memory,
                    env={**WORKER_ENV, VERBOSE_ENV: "1" if verbose() else "0"}, silence_logs=20 if verbose() else 40,
                )
            self.client = Client(self.cluster)
            self.name = f"local({n} workers)"
        else:
            self.client = Client(address, timeout="20s")
            self.name = f"dask({address})"

    def submit(self, fn: Callable[..., Any], *args: Any, key: str | None = None):
        return self.client.submit(fn, *args, key=key, pure=False, retries=2)

    def as_completed(self, futures):
        from distributed import as_completed

        yield from as_completed(list(futures))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


class LazyExecutor:
    """Starts the real executor only when the first task is submitted (a no-op rerun starts nothing)."""

    def __init__(self, scheduler: str, workers: int | None):
        self.scheduler = scheduler
        self.workers = workers
        self._ex: SyncExecutor | DaskExecutor | None = None
        self.start_s = 0.0  # wall seconds spent starting the executor (cluster start-up)

    @property
    def ex(self):
        if self._ex is None:
            import time

            t0 = time.perf_counter()
            quiet_logs()
            if self.scheduler == "sync":
                self._ex = SyncExecutor()
            elif self.scheduler in ("local", "", None):
                self._ex = DaskExecutor(None, self.workers)
            else:
                self._ex = DaskExecutor(self.scheduler, self.workers)
            self.start_s = time.perf_counter() - t0
        return self._ex

    @property
    def name(self) -> str:
        return self._ex.name if self._ex is not None else f"{self.scheduler} (not started)"

    def submit(self, fn, *args, key=None):
        return self.ex.submit(Quietly(fn), *args, key=key)

    def as_completed(self, futures):
        futures = list(futures)
        if not futures:  # nothing was submitted: start nothing
            return iter(())
        return self.ex.as_completed(futures)

    def close(self) -> None:
        if self._ex is not None:
            self._ex.close()
