"""The no-communication baseline of the evaluation: each robot drives straight to the
nearest target it sees (line of sight in the configuration free space, any distance)
and, seeing none, to the nearest target as the crow flies; the modulator acts every
step, as for the other policies. Robots do not coordinate, so two of them may pick the
same target: what the GNN's messages are for."""

from __future__ import annotations

import numpy as np

from stages.geometry.points import clip_norm
from stages.geometry.visibility import visibility_matrix


class GreedyController:
    """Nearest visible target, straight line, no communication (decentralized by construction)."""

    name = "greedy"

    def __init__(self, config, plans, targets: np.ndarray, graphs):
        self.plans, self.targets = plans, targets
        self.speed = config.step_length

    def controls(self, x: np.ndarray, active: np.ndarray):
        """Shapes: x (B, N, 2), active (B,) -> u (B, N, 2), chosen target (B, N)."""
        d = np.linalg.norm(x[:, :, None] - self.targets[:, None], axis=-1)
        choice = np.empty(d.shape[:2], np.int64)
        for b, p in enumerate(self.plans):
            seen = visibility_matrix(np.ascontiguousarray(x[b], np.float64), np.ascontiguousarray(self.targets[b], np.float64), p.edges)
            dv = np.where(seen, d[b], np.inf)
            choice[b] = np.where(seen.any(axis=1), dv.argmin(axis=1), d[b].argmin(axis=1))
        goal = np.take_along_axis(self.targets, choice[..., None], axis=1)
        u = clip_norm(goal - x, self.speed)
        u[~active] = 0.0
        return u, choice


class GreedyPolicy:
    """Registry name ``greedy``."""

    name = "greedy"

    def controller(self, config, plans, targets, graphs) -> GreedyController:
        return GreedyController(config, plans, targets, graphs)
