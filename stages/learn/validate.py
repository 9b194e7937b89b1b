"""Validation after every DAgger round: the GNN alone on fixed unseen instances of the training maps."""

from __future__ import annotations

import numpy as np

from stages.evaluate.metrics import standard_error
from stages.policies.gnn import GNNPolicy
from stages.sim import rollout as ro


VAL_SEED = 7919  # instance seed of validation episodes: none of them is a training instance (those use seed + 1000 r)


def validate(config, maps, graphs, model, progress, roll=None) -> dict:
    """The GNN alone (no expert mixing) on ``learn.val_episodes`` fixed instances of the training maps with
    ``learn.val_robots`` robots (default ``learn.robots``), H = horizon_eval. ``roll``: how episodes run
    (``stages.learn.dagger.in_process`` or ``on_executor``; default here, with ``model``)."""
    lc = config.learn
    if lc.val_episodes <= 0:
        return {}
    n, ids, seed, H = lc.val_robots or lc.robots, list(range(lc.val_episodes)), lc.seed + VAL_SEED, config.scenario.horizon_eval
    eps = (roll("gnn", 0.0, n, ids, seed, H) if roll is not None
           else ro.run(config, maps, graphs, n, ids, seed, H, GNNPolicy(model), progress))
    sr, rr = [e.success for e in eps], [e.reached.mean() for e in eps]
    return {"val_success_rate": float(np.mean(sr)), "val_success_rate_se": standard_error(sr),
            "val_reach_rate": float(np.mean(rr)), "val_reach_rate_se": standard_error(rr)}


def better(val: dict, earlier: list[dict]) -> bool:
    """Best by validation SR, then RR, over the rounds logged so far."""
    key = lambda d: (d["val_success_rate"], d["val_reach_rate"])
    scores = [key(d) for d in earlier if "val_success_rate" in d]
    return not scores or key(val) > max(scores)


