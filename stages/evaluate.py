"""Evaluation (section VII): the GNN, the centralized expert and a no-communication greedy
baseline on the same seeded instances, compared per robot count (Tables III-V).

Definitions, per robot count N (``stages.metrics`` holds the per-policy ones):
* SR: episodes in which every robot ended within d_s / 8 of some target, within
  the horizon, without any collision ÷ episodes;
* RR: fraction of robots within d_s / 8 of some target at the end, averaged over
  the collision-free episodes;
* TO: mean path length of the policy ÷ mean path length of the expert, both over
  the episodes *both* solved (a path length is the distance a robot travelled,
  averaged over the episode's robots); 1 for the expert itself;
* collision rate: episodes with any robot-robot or robot-obstacle overlap ÷ episodes.

The greedy baseline has no communication: each robot drives straight to the
nearest target it sees (line of sight in the configuration free space, any
distance) and, seeing none, to the nearest target as the crow flies; ORCA
modulates every step, as for the other policies. Robots do not coordinate, so
two of them may pick the same target: what the GNN's messages are for.
"""

from __future__ import annotations

import numpy as np

from stages.expert import visibility_matrix
from stages.metrics import path_lengths, summarize

POLICIES = ("gnn", "expert", "greedy")


class GreedyController:
    """Nearest visible target, straight line, no communication (decentralized by construction)."""

    name = "greedy"

    def __init__(self, config, plans, targets: np.ndarray, graphs):
        self.plans, self.targets = plans, targets
        self.speed = config.expert.speed * config.expert.dt

    def controls(self, x: np.ndarray, active: np.ndarray):
        """Shapes: x (B, N, 2), active (B,) -> u (B, N, 2), chosen target (B, N)."""
        d = np.linalg.norm(x[:, :, None] - self.targets[:, None], axis=-1)
        choice = np.empty(d.shape[:2], np.int64)
        for b, p in enumerate(self.plans):
            seen = visibility_matrix(np.ascontiguousarray(x[b], np.float64), np.ascontiguousarray(self.targets[b], np.float64), p.edges)
            dv = np.where(seen, d[b], np.inf)
            choice[b] = np.where(seen.any(axis=1), dv.argmin(axis=1), d[b].argmin(axis=1))
        goal = np.take_along_axis(self.targets, choice[..., None], axis=1)
        u = goal - x
        n = np.linalg.norm(u, axis=-1, keepdims=True)
        u = np.where(n > self.speed, u * (self.speed / np.maximum(n, 1e-12)), u)
        u[~active] = 0.0
        return u, choice


def greedy_controller(config, plans, targets, graphs):
    return GreedyController(config, plans, targets, graphs)


def trajectory_optimality(policy_eps, expert_eps) -> dict[int, dict]:
    """TO per robot count over the episodes both solved (paired by episode id and map)."""
    ref = {(e.episode_id, e.map_id): e for e in expert_eps}
    out: dict[int, dict] = {}
    pairs: dict[int, list] = {}
    for e in policy_eps:
        r = ref.get((e.episode_id, e.map_id))
        if r is None:
            raise ValueError(f"episode {e.episode_id} on map {e.map_id} has no expert episode to compare with")
        pairs.setdefault(len(e.targets), [])
        if e.success and r.success:
            pairs[len(e.targets)].append((path_lengths(e).mean(), path_lengths(r).mean()))
    for n, p in sorted(pairs.items()):
        a = np.array(p).reshape(-1, 2)
        out[n] = {"trajectory_optimality": float(a[:, 0].mean() / a[:, 1].mean()) if len(a) else float("nan"), "both_solved": len(a)}
    return out


def compare(runs: dict[str, list]) -> dict[str, dict[int, dict]]:
    """Metrics of every policy per robot count, with TO against ``runs['expert']``."""
    expert = runs["expert"]
    out = {}
    for name, eps in runs.items():
        s = summarize(eps)
        to = trajectory_optimality(eps, expert)
        for n, row in s.items():
            row["collision_rate"] = row["collision_episodes"] / row["episodes"]
            row.update(to[n])
        out[name] = s
    return out


def table(result: dict[str, dict[int, dict]]) -> str:
    """Plain-text comparison: one row per (robot count, policy)."""
    head = f"{'N':>4} {'policy':<8} {'episodes':>8} {'SR':>6} {'RR':>6} {'TO':>6} {'coll.':>6} {'timeout':>7} {'deadlock':>8}"
    rows = [head, "-" * len(head)]
    counts = sorted({n for s in result.values() for n in s})
    for n in counts:
        for name, s in result.items():
            if n not in s:
                continue
            r, f = s[n], s[n]["failures"]
            rows.append(f"{n:>4} {name:<8} {r['episodes']:>8} {r['success_rate']:>6.3f} {r['reach_rate']:>6.3f} "
                        f"{r['trajectory_optimality']:>6.3f} {r['collision_rate']:>6.3f} {f['timeout']:>7} {f['deadlock']:>8}")
    return "\n".join(rows)


def run(config, maps, graphs, model, robots: list[int], episodes: list[int], seed: int, horizon: int,
        progress=lambda it, total, desc: it) -> dict[str, list]:
    """Rollouts of every policy on the same instances (same seed, episode ids, maps): policy -> episodes."""
    from stages import learn
    from stages import rollout as ro

    controllers = {"gnn": learn.gnn_controller(model), "expert": ro.expert_controller, "greedy": greedy_controller}
    return {name: [e for n in robots for e in ro.run(config, maps, graphs, n, episodes, seed, horizon, progress, controller=c)]
            for name, c in controllers.items()}
