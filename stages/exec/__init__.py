"""Executors: the stages' independent work as plain-data tasks (``tasks``), run here (``local``)
or on a Dask cluster (``dask``). An executor has ``map(fn, items, progress, desc)`` and
``rollouts(tasks, progress)`` (all episodes, in task order) and ``stream(tasks, progress)`` (the same, each
handed on as it comes back, for a writer that keeps none) and is a context manager; ``executor_for`` picks one from the
``exec:`` config section."""

from stages.exec.local import LocalExecutor
from stages.exec.tasks import (MapsTask, RolloutTask, maps_tasks, rollout_tasks, run_maps_task, run_routers_task, run_task,
                               split_task)


def executor_for(ec, say=lambda msg: None):
    """The executor ``exec.executor`` names (``ec``: an ``ExecConfig``)."""
    if ec.executor == "local":
        return LocalExecutor()
    from stages.exec.dask import DaskExecutor

    return DaskExecutor(ec.scheduler, ec.workers, ec.retries, ec.chunk, ec.timeout, say)


__all__ = ["LocalExecutor", "MapsTask", "RolloutTask", "executor_for", "maps_tasks", "rollout_tasks", "run_maps_task",
           "run_routers_task", "run_task", "split_task"]
