"""Following the route field when lost: the rule ``gnn.follow_field`` adds to the GNN's controller, beside the network.

In crowds the last robots off a target were mostly not blocked by others: one rocked between two ways
round after round (its waypoint reversing each round, 2-7 units of net progress in 400 steps) or stood
facing a wall, the free target 250-450 units away, while its route field knew the way (measured on the
100-robot s1400 episodes, docs/scale.md). A robot whose position at the start of each of the last
``gnn.lost_rounds`` rounds stayed within ``LOST_RADIUS`` of where it was, and that is on no target, takes for
``gnn.follow_rounds`` rounds the route field's best sender (the one whose way to its target is shortest) as its
waypoint instead of the network's choice. That sender is a router or target it sees, so the straight way to it
is free of walls, and each such hop shortens the robot's route: it is greedy descent on the field. A sender the
robot stands on stands for its next hop (``route.next_hops``), and a sender it drives to stays its waypoint while
it gets closer. A robot in a cycle (out and back every round, or to one of two places and back) is lost too. What
the robot uses is its own positions at the round starts, its goal, and the field's numbers it received: the
network's own inputs and one position more per sender.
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
        self.goal = np.full((B, N, 2), np.nan)  # the sender (or next hop) a following robot drives to
        self.round = 0

    def update(self, x: np.ndarray, hold: np.ndarray, best: np.ndarray, travelling: np.ndarray) -> np.ndarray:
        self.round += 1
        L = self.lost_rounds
        self.starts = (self.starts + [x.copy()])[-(2 * L + 1):]
        if len(self.starts) > L:
            s = np.stack(self.starts)
            spread = np.max(np.linalg.norm(s[-(L + 1):] - x, axis=-1), axis=0)
            lost = spread < LOST_RADIUS
            if len(s) >= L + 4:
                # or in a cycle: each of the last L round starts away from the one before but back within LOST_RADIUS
                # of the one 2 or 4 rounds before (on whole MovingAI maps lost robots went 60 units out and back
                # every round, or out to one of two places and back, for thousands of steps); a robot turning back
                # once retraces its way, which is no cycle
                back = np.minimum(np.linalg.norm(s[-L:] - s[-L - 2:-2], axis=-1), np.linalg.norm(s[-L:] - s[-L - 4:-4], axis=-1))
                away = np.linalg.norm(s[-L:] - s[-L - 1:-1], axis=-1)
                lost |= (back.max(axis=0) < LOST_RADIUS) & (away.min(axis=0) >= LOST_RADIUS)
            lost &= travelling & (self.until < self.round)
            self.until[lost] = self.round + self.follow_rounds - 1
        follow = (self.until >= self.round) & travelling
        # A goal the robot has not reached but got closer to over the last round stays its waypoint, and its leg
        # does not expire: a next hop taken from the router it stood on may be out of its hearing on the way (a
        # router edge longer than d_l), and turning back to that router, again the best it hears, made a cycle.
        before = np.linalg.norm(self.goal - (self.starts[-2] if len(self.starts) > 1 else x), axis=-1)
        to_goal = np.linalg.norm(self.goal - x, axis=-1)
        with np.errstate(invalid="ignore"):
            keep = follow & (to_goal >= LOST_RADIUS) & (to_goal < before - 1.0)
        self.until[keep] = np.maximum(self.until[keep], self.round + 1)
        self.goal = np.where((follow & ~keep)[..., None], best, np.where(follow[..., None], self.goal, np.nan))
        return np.where(np.isfinite(self.goal[..., :1]), self.goal, hold)
