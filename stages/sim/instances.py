"""Seeded instances: episode e with N robots uses map ``e % len(maps)`` and the generator
``SeedSequence([seed, N, e])`` for its starts and targets, so a given (maps, seed, N, e)
is the same instance for every policy, every shard and every executor."""

from __future__ import annotations

import numpy as np

from stages.errors import GnnnavError
from stages.geometry.points import pack_points


def sample_instance(space, n: int, radius: float, margin: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts and targets in the configuration free space, each set pairwise >= 2r + margin apart.

    Both come from the same space the planner uses, so every target is reachable
    and all robots can rest on targets at once. Shapes: returns (n, 2), (n, 2).
    """
    sep = 2 * radius + margin
    starts = pack_points(space, n, sep, rng)
    targets = pack_points(space, n, sep, rng)
    if len(starts) < n or len(targets) < n:
        raise GnnnavError(f"cannot place {n} robots and targets {sep:g} apart in this map; use fewer robots")
    return starts, targets


def shard_episodes(count: int, shard: tuple[int, int] | None) -> list[int]:
    ids = list(range(count))
    return ids if shard is None else [e for e in ids if e % shard[1] == shard[0]]


def instance_rng(seed: int, robots: int, episode: int) -> np.random.Generator:
    """Starts and targets of episode ``episode`` with ``robots`` robots: the same for every policy."""
    return np.random.default_rng(np.random.SeedSequence([seed, robots, episode]))


def episode_name(robots: int, episode: int) -> str:
    return f"n{robots:03d}-{episode:06d}"


