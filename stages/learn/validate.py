"""Validation after every DAgger round: the GNN alone on fixed unseen instances of the training maps."""

from __future__ import annotations

import numpy as np

from stages.evaluate.metrics import standard_error
from stages.policies.gnn import GNNPolicy
from stages.sim import rollout as ro


VAL_SEED = 7919  # instance seed of validation episodes: none of them is a training instance (those use seed + 1000 r)


def by_count(episodes: list[int], counts: list[int]) -> list[tuple[int, list[int]]]:
    """``learn.robot_mix`` (and ``dagger_robots``, ``val_robots``): episode e has counts[e % len(counts)] robots."""
    return [(n, [e for e in episodes if e % len(counts) == i]) for i, n in enumerate(counts)]


def validation_counts(lc) -> list[int]:
    """``learn.val_robots`` as a list of robot counts (0: ``learn.robots``)."""
    return [n or lc.robots for n in (lc.val_robots if isinstance(lc.val_robots, list) else [lc.val_robots])]


def validate(config, maps, graphs, model, progress, roll=None) -> dict:
    """The GNN alone (no expert mixing) on ``learn.val_episodes`` fixed instances of the training maps, episode e
    with ``validation_counts``[e % len] robots (``by_count``), H = horizon_eval. SR and RR pool every episode; with
    more than one count, ``val_by_robots`` has each count's. ``roll``: how episodes run
    (``stages.learn.dagger.in_process`` or ``on_executor``; default here, with ``model``)."""
    lc = config.learn
    if lc.val_episodes <= 0:
        return {}
    counts, seed, H = validation_counts(lc), lc.seed + VAL_SEED, config.scenario.horizon_eval
    if roll is None:  # here, one policy for every count
        policy = GNNPolicy(model)

        def roll(name, beta, n, ids, seed, H):
            return ro.run(config, maps, graphs, n, ids, seed, H, policy, progress)
    runs = [(n, roll("gnn", 0.0, n, ids, seed, H)) for n, ids in by_count(list(range(lc.val_episodes)), counts) if ids]
    out = _rates([e for _, eps in runs for e in eps])
    if len(runs) > 1:  # why: a crowd model's pooled SR hides which count it lost (docs/scale.md)
        out["val_by_robots"] = {str(n): _rates(eps, "") for n, eps in runs}
    return out


def _rates(eps, prefix: str = "val_") -> dict:
    sr, rr = [e.success for e in eps], [e.reached.mean() for e in eps]
    return {f"{prefix}success_rate": float(np.mean(sr)), f"{prefix}success_rate_se": standard_error(sr),
            f"{prefix}reach_rate": float(np.mean(rr)), f"{prefix}reach_rate_se": standard_error(rr)}


def better(val: dict, earlier: list[dict]) -> bool:
    """Best by validation SR, then RR, over the rounds logged so far."""
    key = lambda d: (d["val_success_rate"], d["val_reach_rate"])
    scores = [key(d) for d in earlier if "val_success_rate" in d]
    return not scores or key(val) > max(scores)


