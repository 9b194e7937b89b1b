"""The local executor: tasks one after another in this process."""

from __future__ import annotations

from stages.exec.tasks import RolloutTask, run_task
from stages.sim.rollout import no_progress


class LocalExecutor:
    def run(self, tasks: list[RolloutTask], progress=no_progress) -> list:
        """All tasks' episodes, in task order."""
        return [e for t in tasks for e in run_task(t, progress)]
