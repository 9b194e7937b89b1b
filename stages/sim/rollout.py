"""Seeded rollouts of a policy: instances from ``instances``, batches through ``loop.simulate``.

Environments are simulated in lockstep batches of ``batch_size`` (``sim.batch``, fewer in crowds:
``sim.batch_robots``): the modulator runs once per step for the whole batch. ``stream`` hands each episode
on as its batch ends; ``run`` keeps them all.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import numpy as np

from stages.artefacts import Episode, MapData, RouterGraph
from stages.errors import GnnnavError
from stages.geometry.polygons import configuration_space
from stages.scenes.plan import MapPlan, plan_map
from stages.sim.instances import seeded_instance, start_headings
from stages.sim.loop import Controller, Instance, Limits, simulate
from stages.sim.modulators import modulator_for
from stages.sim.models import robot_model


class Policy(Protocol):
    """What ``run`` rolls out: ``controller`` binds the policy to one batch (its maps' plans,
    the targets (B, N, 2), the router graphs). ``stages.policies`` builds them from specs."""

    name: str

    def controller(self, config, plans: list[MapPlan], targets, graphs: list[RouterGraph]) -> Controller: ...


def batch_size(config, robots: int) -> int:
    """Episodes of ``robots`` robots simulated in lockstep: ``sim.batch``, but no more robots than ``sim.batch_robots``
    (at least one episode). Why: a batch's memory grows with its robots (the GNN's round runs on all of a batch's edges
    at once): 32 episodes of 1000 robots would have needed about 12 GB."""
    sc = config.sim
    return max(1, min(sc.batch, sc.batch_robots // max(robots, 1)))


def no_progress(it, total, desc):
    return it


def run(config, maps: list[MapData], graphs: dict[str, RouterGraph], robots: int, episodes: list[int], seed: int, horizon: int,
        policy: Policy, progress=no_progress, modulator=modulator_for, given=None) -> list[Episode]:
    """Rollouts of the given episode indices with ``robots`` robots each, all kept (``stream`` hands them on as
    their batch ends)."""
    return list(stream(config, maps, graphs, robots, episodes, seed, horizon, policy, progress, modulator, given))


def stream(config, maps: list[MapData], graphs: dict[str, RouterGraph], robots: int, episodes: list[int], seed: int,
           horizon: int, policy: Policy, progress=no_progress, modulator=modulator_for, given=None) -> Iterator[Episode]:
    """Rollouts of the given episode indices with ``robots`` robots each, in order, each handed on when its batch
    ends: a caller that writes and drops them holds one batch at a time, whatever the number of episodes (a
    1000-robot episode of 2 500 steps is about 0.2 GB). ``modulator(config, maps)`` builds each batch's modulator
    (default: the one ``sim.modulator`` names). ``given`` (an ``InstanceSet``'s ``by_episode()``): episode e is
    given[e]'s map, starts, targets and headings instead of the seeded draw; given instances without headings get
    the seeded ones (``start_headings``)."""
    sc = config.sim
    missing = [m.map_id for m in maps if m.map_id not in graphs]
    if missing:
        raise GnnnavError(f"routers file has no graph for map {missing[0]}; rebuild it with gnnnav routers build")
    robot = robot_model(config)
    limits = Limits(horizon, sc.dt, config.reach_tolerance, sc.deadlock_window)
    size = batch_size(config, robots)
    batches = [episodes[i:i + size] for i in range(0, len(episodes), size)]
    plans, spaces = {}, {}
    by_id = {m.map_id: m for m in maps}
    for batch in progress(batches, len(batches), f"rollout N={robots}"):
        envs = []
        for e in batch:
            m = maps[e % len(maps)] if given is None else by_id[given[e][0]]
            if m.map_id not in plans:
                plans[m.map_id] = plan_map(m, graphs[m.map_id], config.robot.radius, config.orca.buffer)
                spaces[m.map_id] = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)[0]
            if given is None:
                starts, targets, headings = seeded_instance(config, robot, spaces[m.map_id], seed, robots, e)
            else:
                starts, targets, headings = given[e][1].copy(), given[e][2].copy(), given[e][3]
                if headings is None:
                    headings = start_headings(config, robot, seed, robots, e)
            envs.append(Instance(e, m, starts, targets, headings))
        controller = policy.controller(config, [plans[i.map.map_id] for i in envs], np.stack([i.targets for i in envs]),
                                       [graphs[i.map.map_id] for i in envs])
        done = simulate(envs, robot, modulator(config, [i.map for i in envs]), controller, limits)
        del controller, envs  # the batch's state is not kept while the caller takes its episodes
        while done:
            yield done.pop(0)
