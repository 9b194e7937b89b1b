"""The local executor: tasks one after another in this process."""

from __future__ import annotations

from collections.abc import Iterator

from stages.exec.tasks import RolloutTask, run_task, stream_task
from stages.sim.rollout import no_progress


class LocalExecutor:
    """Runs here; a rollout task stays whole so its progress bar counts batches."""

    name = "local"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items: list, progress=no_progress, desc: str = "tasks") -> list:
        """``fn`` of every item, in order."""
        return [fn(x) for x in progress(items, len(items), desc)]

    def rollouts(self, tasks: list[RolloutTask], progress=no_progress) -> list:
        """All tasks' episodes, in task order."""
        return [e for t in tasks for e in run_task(t, progress)]

    def stream(self, tasks: list[RolloutTask], progress=no_progress) -> Iterator:
        """All tasks' episodes, in task order, each as its batch ends."""
        for t in tasks:
            yield from stream_task(t, progress)
