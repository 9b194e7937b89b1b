"""The Dask executor: tasks on the workers of a ``dask.distributed`` cluster, a ``LocalCluster``
started here or a running scheduler given by address.

Dask schedules, retries and reports; gnnnav only hands it module-level functions and
plain-data tasks (``stages.exec.tasks``) and gathers the results in task order, so the
artefacts are the ones a local run writes. A task that raises is rerun ``retries`` times
(``Client.map(retries=)``); a task whose worker dies is rescheduled by the scheduler itself
(up to its ``distributed.scheduler.allowed-failures``, 3 by default).
"""

from __future__ import annotations

import logging
import os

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
            # One thread per worker: the simulation holds the GIL, so parallelism comes from processes.
            self.cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                        dashboard_address=":0", silence_logs=logging.ERROR)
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
        from distributed import as_completed

        if self.client is None:
            raise RuntimeError("DaskExecutor.map outside its with block")
        futures = self.client.map(fn, items, retries=self.retries, pure=False)
        try:
            for f in progress(as_completed(futures), len(futures), desc):
                if f.status == "error":
                    f.result()  # raises the task's own exception (a GnnnavError stays one)
            return self.client.gather(futures)
        finally:
            self.client.cancel(futures)

    def rollouts(self, tasks: list[RolloutTask], progress=no_progress) -> list:
        """All tasks' episodes, in task order, run in pieces of ``chunk`` batches."""
        pieces = [p for t in tasks for p in split_task(t, self.chunk)]
        return [e for part in self.map(run_task, pieces, progress, "rollout tasks") for e in part]


def _has_dashboard() -> bool:
    """The dashboard needs bokeh, which dask[distributed] does not install."""
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None
