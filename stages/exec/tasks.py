"""Tasks: everything a worker needs to reproduce a piece of a run, as plain data.

A task names its inputs by path (rollouts) or carries them (a scene's polygons), and its policy
by ``PolicySpec``, so it pickles and can be run in another process or on another machine. What
a task produces depends only on the task, never on which worker runs it: scene i of a set only
on (seed, i), a router graph only on its map, an episode only on (maps, seed, N, episode id).
Rollout pieces are whole batches (``rollout.batch_size``) of the episode list, so the environments
simulated together in lockstep are the ones a local run batches together, and the GNN's
floats come out the same to the last digit.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, replace

from stages.artefacts import Episode, MapData, RouterGraph, read_maps, read_routers, sha256_file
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
    instances: str | None = None  # an instances file (stages.artefacts.instances): its episodes, not seeded draws


def rollout_tasks(config, maps: str, routers: str, counts: list[int], episodes: list[int], seed: int, horizon: int,
                  policy: PolicySpec, instances=None) -> list[RolloutTask]:
    """One task per robot count (with ``instances``, the file's one count)."""
    where = None if instances is None else str(instances)
    return [RolloutTask(config, str(maps), str(routers), n, tuple(episodes), seed, horizon, policy, where) for n in counts]


def split_task(task: RolloutTask, batches: int) -> list[RolloutTask]:
    """``task`` in pieces of ``batches`` whole batches (``rollout.batch_size``) of its episodes, in order."""
    size = batches * ro.batch_size(task.config, task.robots)
    return [replace(task, episodes=task.episodes[i:i + size]) for i in range(0, len(task.episodes), size)]


@functools.lru_cache(maxsize=4)
def _read(maps: str, routers: str, stamp: tuple):
    return read_maps(maps), read_routers(routers)


def read_inputs(maps: str, routers: str):
    """(maps, router graphs) of a task, read once per process while the files stay as they are
    (an evaluation's tasks share them; a command that checks them first primes the local run)."""
    stamp = tuple((s.st_mtime_ns, s.st_size) for s in (os.stat(maps), os.stat(routers))) if all(
        os.path.exists(p) for p in (maps, routers)) else ()
    return _read(maps, routers, stamp)


@functools.lru_cache(maxsize=8)
def _build(name: str, checkpoint: str | None, params: str, stamp: str):
    return build_policy(PolicySpec(name, checkpoint, json.loads(params)))


def _policy(spec: PolicySpec):
    """The spec's policy, built once per process for each content of its checkpoint (DAgger rewrites
    one file with each round's weights, within a file system's mtime resolution; policies keep no
    state between batches: a controller holds a batch's)."""
    stamp = sha256_file(spec.checkpoint) if spec.checkpoint is not None and os.path.exists(spec.checkpoint) else ""
    return _build(spec.name, spec.checkpoint, json.dumps(spec.params, sort_keys=True), stamp)


@functools.lru_cache(maxsize=4)
def _given(path: str, stamp: tuple):
    from stages.artefacts.instances import read_instances

    return read_instances(path)[0].by_episode()


def run_task(task: RolloutTask, progress=ro.no_progress) -> list[Episode]:
    """Read the task's inputs, build its policy, roll it out; all its episodes."""
    return list(stream_task(task, progress))


def stream_task(task: RolloutTask, progress=ro.no_progress) -> Iterator[Episode]:
    """``run_task``'s episodes, each handed on as its batch ends (``rollout.stream``)."""
    maps, graphs = read_inputs(task.maps, task.routers)
    given = None if task.instances is None else _given(task.instances, (os.stat(task.instances).st_mtime_ns,))
    if task.policy.checkpoint is not None:  # a worker process starts with torch's default threads
        import torch

        torch.set_num_threads(task.config.learn.threads)
    yield from ro.stream(task.config, maps, graphs, task.robots, list(task.episodes), task.seed, task.horizon,
                         _policy(task.policy), progress, given=given)


@dataclass(frozen=True)
class MapsTask:
    """Scenes ``indices`` of a generated set."""

    config: object
    kind: str
    count: int
    seed: int
    indices: tuple[int, ...]


def maps_tasks(config, kind: str, count: int, seed: int) -> list[MapsTask]:
    """One task per scene: scenes differ a lot in how many draws they need."""
    return [MapsTask(config, kind, count, seed, (i,)) for i in range(count)]


def run_maps_task(task: MapsTask) -> list[MapData]:
    from stages.scenes.maps import generate

    return generate(task.config, task.kind, task.count, task.seed, indices=list(task.indices))


def run_routers_task(task: tuple) -> RouterGraph:
    """(config, map): the map's router graph (Algorithm 1)."""
    from stages.scenes.routers import build

    config, m = task
    return build(m, config)
