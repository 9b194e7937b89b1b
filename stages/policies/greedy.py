"""The no-communication baseline of the evaluation: each robot drives straight to the
nearest target it sees (line of sight in the configuration free space, any distance)
and, seeing none, to the nearest target as the crow flies; the modulator acts every
step, as for the other policies. Robots do not coordinate, so two of them may pick the
same target: what the GNN's messages are for."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from stages.geometry.points import clip_norm
from stages.geometry.spatial import CROWD
from stages.geometry.visibility import visibility_matrix, visibility_pairs_grid

NEAREST_FIRST = 8  # crowds: targets a robot tests first, nearest first; doubled while it sees none of them


class GreedyController:
    """Nearest visible target, straight line, no communication (decentralized by construction)."""

    name = "greedy"

    def __init__(self, config, plans, targets: np.ndarray, graphs):
        self.plans, self.targets = plans, targets
        self.speed = config.step_length
        self.trees = [cKDTree(t) for t in targets] if targets.shape[1] >= CROWD else None

    def controls(self, x: np.ndarray, active: np.ndarray):
        """Shapes: x (B, N, 2), active (B,) -> u (B, N, 2), chosen target (B, N)."""
        choice = np.empty(x.shape[:2], np.int64)
        for b, p in enumerate(self.plans):
            xb, tb = np.ascontiguousarray(x[b], np.float64), np.ascontiguousarray(self.targets[b], np.float64)
            choice[b] = _nearest_seen(p, xb, tb) if self.trees is None else _nearest_seen_crowd(p, xb, tb, self.trees[b])
        goal = np.take_along_axis(self.targets, choice[..., None], axis=1)
        u = clip_norm(goal - x, self.speed)
        u[~active] = 0.0
        return u, choice


def _nearest_seen(plan, x: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Each robot's nearest visible target, or its nearest one if it sees none (the lowest index of equals).
    Shapes: x (N, 2), targets (M, 2) -> (N,)."""
    d = np.linalg.norm(x[:, None] - targets[None], axis=-1)
    seen = visibility_matrix(x, targets, plan.edges)
    return np.where(seen.any(axis=1), np.where(seen, d, np.inf).argmin(axis=1), d.argmin(axis=1))


def _nearest_seen_crowd(plan, x: np.ndarray, targets: np.ndarray, tree: cKDTree) -> np.ndarray:
    """``_nearest_seen`` without the (N, M) arrays: each robot tests its NEAREST_FIRST nearest targets (k-d tree),
    twice as many while it sees none of them, all of them at the last. The same choice: a visible one among a
    robot's k nearest is no farther than the k-th, so the nearest visible target is among them (equals of the k-th
    distance aside). Why: the dense form tested a million segments a step at 1000 robots."""
    N, M = len(x), len(targets)
    choice = np.full(N, -1, np.int64)
    todo, k, g = np.arange(N), min(NEAREST_FIRST, M), plan.grid
    while len(todo):
        _, idx = tree.query(x[todo], k=k)
        idx = idx.reshape(len(todo), k)
        rows = np.repeat(todo, k)
        seen = visibility_pairs_grid(x, targets, rows, idx.ravel(), plan.edges, g.meta, g.start, g.items).reshape(len(todo), k)
        d = np.where(seen, np.linalg.norm(x[rows] - targets[idx.ravel()], axis=-1).reshape(len(todo), k), np.inf)
        d = np.where(d == d.min(axis=1, keepdims=True), d, np.inf)  # equals: the lowest index, as argmin of a row
        pick = np.where(np.isfinite(d), idx, M).min(axis=1)
        found = seen.any(axis=1)
        choice[todo[found]] = pick[found]
        todo = todo[~found]
        if k == M:  # sees no target at all: the nearest one
            choice[todo] = np.linalg.norm(x[todo][:, None] - targets[None], axis=-1).argmin(axis=1)
            break
        k = min(2 * k, M)
    return choice


class GreedyPolicy:
    """Registry name ``greedy``."""

    name = "greedy"

    def controller(self, config, plans, targets, graphs) -> GreedyController:
        return GreedyController(config, plans, targets, graphs)
