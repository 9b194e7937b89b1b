"""Executors: rollout work as plain-data tasks (``tasks``), run here (``local``); a process
pool or a cluster scheduler is another executor with the same ``run``."""

from stages.exec.local import LocalExecutor
from stages.exec.tasks import RolloutTask, rollout_tasks, run_task

__all__ = ["LocalExecutor", "RolloutTask", "rollout_tasks", "run_task"]
