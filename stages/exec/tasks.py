"""Rollout tasks: everything a worker needs to reproduce a piece of a run, as plain data.

A task names its inputs by path and its policy by ``PolicySpec``, so it pickles and can
be run in another process or on another machine; the instances it rolls out depend only
on (maps, seed, robot count, episode ids), never on which worker runs them.
"""

from __future__ import annotations

from dataclasses import dataclass

from stages.artefacts import Episode, read_maps, read_routers
from stages.policies.registry import PolicySpec, build_policy
from stages.sim import rollout as ro


@dataclass(frozen=True)
class RolloutTask:
    config: object  # stages.config.Config
    maps: str
    routers: str
    robots: int
    episodes: tuple[int, ...]
    seed: int
    horizon: int
    policy: PolicySpec


def rollout_tasks(config, maps: str, routers: str, counts: list[int], episodes: list[int], seed: int, horizon: int,
                  policy: PolicySpec) -> list[RolloutTask]:
    """One task per robot count."""
    return [RolloutTask(config, str(maps), str(routers), n, tuple(episodes), seed, horizon, policy) for n in counts]


def run_task(task: RolloutTask, progress=ro.no_progress) -> list[Episode]:
    """Read the task's inputs, build its policy, roll it out."""
    maps, graphs = read_maps(task.maps), read_routers(task.routers)
    return ro.run(task.config, maps, graphs, task.robots, list(task.episodes), task.seed, task.horizon,
                  build_policy(task.policy), progress)
