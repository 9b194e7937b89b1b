"""The Dask executor: tasks on the workers of a ``dask.distributed`` cluster, a ``LocalCluster``
started here or a running scheduler given by address.

Dask schedules, retries and reports; gnnnav only hands it module-level functions and
plain-data tasks (``stages.exec.tasks``) and gathers the results in task order, so the
artefacts are the ones a local run writes. A task that raises is rerun ``retries`` times
(``Client.map(retries=)``); a task whose worker dies is rescheduled by the scheduler itself
(up to its ``distributed.scheduler.allowed-failures``, 3 by default).

Where a worker's time goes (issue 32, ``benchmarks/bench_exec.py``): a Dask worker ran the same
rollout 1.6x slower than this process (the GNN 1.7x, the expert and greedy 1.1x, all of it CPU
time inside the task; serialization, reading the inputs and building the policy are under 1 %).
The cause is Dask's ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``):
setting any glibc malloc threshold switches off malloc's dynamic mmap threshold, so every block
over 128 KiB -- torch's and numpy's per-step arrays -- is a fresh ``mmap`` and ``munmap`` with its
page faults. This process with that variable set runs as slowly as the worker. So the
LocalCluster started here does not set it, and any worker (of a cluster started elsewhere too)
that starts with Dask's value gets, before its first task, the thresholds the dynamic ones settle
at (``_restore_malloc``). ``rollouts`` submits pieces largest first, so two workers do not wait on one
long piece at the end; ``stream`` (``gnnnav rollout``) submits them in task order, so that each can be
handed on as soon as those ahead of it have been and the client holds the pieces in flight, not the run
(with several robot counts the largest may then come last).
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from collections.abc import Iterator

from stages.errors import GnnnavError
from stages.exec.tasks import RolloutTask, run_task, split_task
from stages.sim.rollout import no_progress


def _silent(msg: str) -> None:
    pass


class DaskExecutor:
    """``with DaskExecutor(...) as ex: ex.map(fn, items)``: the cluster lives as long as the block."""

    name = "dask"

    def __init__(self, scheduler: str = "", workers: int = 0, retries: int = 2, chunk: int = 1, timeout: float = 10.0,
                 say=_silent):
        self.scheduler, self.workers, self.retries, self.chunk, self.timeout, self.say = (
            scheduler, workers, retries, chunk, timeout, say)
        self.client = self.cluster = None

    def __enter__(self):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise GnnnavError("--executor dask needs dask.distributed: pip install 'gnnnav[dask]' (make install does)") from None
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=self.timeout)
            except ValueError as e:
                raise GnnnavError(f"--scheduler {self.scheduler}: not a Dask scheduler address such as tcp://host:8786 "
                                  f"({(str(e).splitlines() or [''])[0]})") from None
            except (OSError, TimeoutError) as e:
                first = (str(e).splitlines() or [""])[0]
                raise GnnnavError(f"--scheduler {self.scheduler}: no Dask scheduler answered within {self.timeout:g} s "
                                  f"({type(e).__name__}{': ' + first if first else ''})") from None
        else:
            import dask

            # One thread per worker: the simulation holds the GIL, so parallelism comes from processes, and
            # a process uses one core: one thread for every numeric library (the environment can say
            # otherwise), and malloc as glibc sets it (see the module docstring).
            # Dask's housekeeping at a laptop's pace (LOCAL_CONFIG).
            env = {f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in WORKER_ENV.items()}
            with dask.config.set(env | LOCAL_CONFIG):
                self.cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1,
                                            processes=True, dashboard_address=":0", silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
        workers = len(self.client.scheduler_info(n_workers=-1)["workers"])
        board = f", dashboard {self.client.dashboard_link}" if _has_dashboard() else ""
        self.say(f"dask: {workers} workers at {self.client.scheduler.address}{board}")
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None
        return False

    def map(self, fn, items: list, progress=no_progress, desc: str = "tasks") -> list:
        """``fn`` of every item on the workers, results in item order; the first error is raised here."""
        results = [None] * len(items)
        for i, r in self._completed(fn, items, progress, desc):
            results[i] = r
        return results

    def _completed(self, fn, items: list, progress, desc: str) -> Iterator[tuple[int, object]]:
        """(index, ``fn`` of item index) as the workers finish them; the first error is raised here."""
        from distributed import as_completed

        if self.client is None:
            raise RuntimeError("DaskExecutor.map outside its with block")
        # Submitted one by one so that the workers take them in item order (client.map leaves the order to
        # dask.order); a higher priority runs first.
        run = functools.partial(_on_worker, fn)
        futures = [self.client.submit(run, x, retries=self.retries, pure=False, priority=len(items) - i,
                                      key=f"{getattr(fn, '__name__', 'task')}-{os.urandom(8).hex()}-{i}")
                   for i, x in enumerate(items)]
        at = {f.key: i for i, f in enumerate(futures)}
        pending = {f.key: f for f in futures}
        del futures  # a result handed on is let go of, on the worker too (a stream's episodes are not held there)
        try:  # results come here as tasks finish (while the workers run the next ones), not all at the end
            for f, r in progress(as_completed(list(pending.values()), with_results=True), len(at), desc):
                del pending[f.key]
                yield at[f.key], r  # a task that raised raises its own exception here (a GnnnavError stays one)
        finally:
            self.client.cancel(list(pending.values()))

    def rollouts(self, tasks: list[RolloutTask], progress=no_progress) -> list:
        """All tasks' episodes, in task order, run in pieces of ``chunk`` batches."""
        pieces = [p for t in tasks for p in split_task(t, self.chunk)]
        # Largest first (robot steps: robots x episodes x horizon), results back in task order.
        order = sorted(range(len(pieces)), key=lambda i: -pieces[i].robots * len(pieces[i].episodes) * pieces[i].horizon)
        done = self.map(run_task, [pieces[i] for i in order], progress, "rollout tasks")
        parts = [None] * len(pieces)
        for i, part in zip(order, done):
            parts[i] = part
        return [e for part in parts for e in part]

    def stream(self, tasks: list[RolloutTask], progress=no_progress) -> Iterator:
        """All tasks' episodes, in task order, piece by piece as they come back: pieces run in task order, and one
        that finishes before those ahead of it is held until they have been handed on."""
        pieces = [p for t in tasks for p in split_task(t, self.chunk)]
        held, ahead = {}, 0
        for i, part in self._completed(run_task, pieces, progress, "rollout tasks"):
            held[i] = part
            while ahead in held:
                part = held.pop(ahead)
                ahead += 1
                while part:
                    yield part.pop(0)


# The environment of a LocalCluster's worker processes, over Dask's pre-spawn-environ (None: unset).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
              "MALLOC_TRIM_THRESHOLD_": None}
# The LocalCluster's housekeeping: Dask's defaults cost an idle 2-worker cluster 12 % of a core (event-loop
# ticks every 20 ms in five loops, memory and system monitors 10 and 2 times a second), and the
# statistical profiler another 6 % of each busy worker (it walks the task's stack every 10 ms, for the
# dashboard's profile page); these leave 2 %. A cluster given by --scheduler keeps its own settings.
LOCAL_CONFIG = {"distributed.admin.tick.interval": "200ms", "distributed.admin.system-monitor.interval": "2s",
                "distributed.worker.memory.monitor-interval": "1s", "distributed.worker.profile.enabled": False}
DASK_TRIM = "65536"  # Dask's default MALLOC_TRIM_THRESHOLD_
MMAP_THRESHOLD = 32 << 20  # glibc's ceiling for the dynamic mmap threshold on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX)
_tuned = False


def _on_worker(fn, item):
    """``fn(item)`` on a worker, its process tuned before its first task."""
    global _tuned
    if not _tuned:
        _restore_malloc()
        _tuned = True
    return fn(item)


def _restore_malloc() -> bool:
    """A process started with Dask's ``MALLOC_TRIM_THRESHOLD_`` (and no mmap threshold of its own) gets
    the thresholds glibc's dynamic ones grow to: blocks up to 32 MiB from the heap, trimmed past 64 MiB.
    Anything else (another allocator, a threshold someone chose) is left alone. True if it set them."""
    if (sys.platform != "linux" or os.environ.get("MALLOC_TRIM_THRESHOLD_") != DASK_TRIM
            or "MALLOC_MMAP_THRESHOLD_" in os.environ):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # malloc.h
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD))


def _has_dashboard() -> bool:
    """The dashboard needs bokeh, which dask[distributed] does not install."""
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None
