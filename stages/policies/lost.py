"""Following the route field when lost: the rule ``gnn.follow_field`` adds to the GNN's controller, beside the network.

In crowds the last robots off a target were mostly not blocked by others: one rocked between two ways
round after round (its waypoint reversing each round, 2-7 units of net progress in 400 steps) or stood
facing a wall, the free target 250-450 units away, while its route field knew the way (measured on the
100-robot s1400 episodes, docs/scale.md). A robot whose position at the start of each of the last
``gnn.lost_rounds`` rounds stayed within ``LOST_RADIUS`` of where it was, and that is on no target, takes for
``gnn.follow_rounds`` rounds the route field's best sender (the one whose way to its target is shortest) as its
waypoint instead of the network's choice. That sender is a router or target it sees, so the straight way to it
is free of walls, and each such hop shortens the robot's route: it is greedy descent on the field. What the
robot uses is its own positions at the round starts and the field's numbers it received: nothing more than
the network's own inputs.
"""

from __future__ import annotations

import numpy as np

LOST_RADIUS = 20.0  # units (two radii): a robot that has not left a disk this wide in lost_rounds rounds is lost


class FieldFallback:
    """``gnn.follow_field`` for B environments of N robots. ``update`` once per round with the round-start positions
    and the network's waypoints; it returns the waypoints with lost robots' replaced.
    Shapes: x, hold (B, N, 2); best (B, N, 2) each robot's best field sender's position (NaN: none known);
    travelling (B, N) robots on no target."""

    def __init__(self, B: int, N: int, lost_rounds: int, follow_rounds: int):
        self.lost_rounds, self.follow_rounds = lost_rounds, follow_rounds
        self.starts: list[np.ndarray] = []
        self.until = np.full((B, N), -1, np.int64)
        self.round = 0

    def update(self, x: np.ndarray, hold: np.ndarray, best: np.ndarray, travelling: np.ndarray) -> np.ndarray:
        self.round += 1
        self.starts = (self.starts + [x.copy()])[-(self.lost_rounds + 1):]
        if len(self.starts) > self.lost_rounds:
            spread = np.max([np.linalg.norm(s - x, axis=-1) for s in self.starts], axis=0)
            lost = (spread < LOST_RADIUS) & travelling & (self.until < self.round)
            self.until[lost] = self.round + self.follow_rounds - 1
        follow = (self.until >= self.round) & travelling & np.isfinite(best[..., 0])
        return np.where(follow[..., None], best, hold)
