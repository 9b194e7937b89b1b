"""Giving way in one-lane passages: the rule the expert (``capt.unjam``) and the GNN (``gnn.give_way``) share.

A robot gives way by backing straight away from the robot it makes room for, at full speed, for a few
steps; so does, in turn, each robot it would back into, unless that one is parked on a target
(``chain``). Three robots in a one-lane corridor: the middle one backing into the third otherwise stood
still.

``GiveWay`` is the GNN's form (``gnn.give_way``), run by each robot from what it senses within 4 radii
and what those neighbours tell it: a robot that has not moved ``STILL`` units in ``gnn.give_way_after``
steps, with a robot ahead toward its waypoint within 4 radii, asks it to make room. A parked robot
asked moves on, away from the one asking (the expert hands its target over, ``capt.handoff_after``; the
GNN has no targets to swap, and a robot parked in a one-cell corridor blocked it for good). Two
travelling robots stalled head-on, each ahead of the other, settle it by their indices: the lower backs
away, and the route field, solved afresh next round from positions no longer tied, sends them apart.
A robot that gave way and could not move (still within STILL of where it started backing: a wall behind
it) is not the one to back away the next time: of two stalled head-on, the other backs away then (two robots
at the mouth of a slot too narrow for either, the lower one backing into the wall, stood there for 1 700
steps of a 300-robot episode).
What a robot uses is its own position history, its neighbours' positions (sensing, d_s = 80 > 4 radii)
and each neighbour's stall flag, waypoint direction and could-not-back flag (four numbers over one link): bounded by the
robots within 4 radii, whatever N; so is the work, which finds those neighbours with a k-d tree (``near``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

STILL = 2.0  # units a robot must have moved over the last give_way_after steps not to count as stalled


def could_not_back(until: int, now: int, at: np.ndarray, started: np.ndarray) -> bool:
    """A robot that backed away until step ``until`` (done by ``now``) and stands ``at`` within STILL of where it
    ``started``: something (a wall, a robot) stood behind it. NaN ``started`` (it never backed away): False."""
    return bool(until < now and np.linalg.norm(at - started) < STILL)


def near(x: np.ndarray, i: int, reach: float, tree: cKDTree) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robots closer than ``reach`` to robot i (itself included), in index order, their offsets from it and
    their distances: a k-d tree query, so the work is bounded by the robots within reach, not N. Shapes: x (N, 2)
    -> (K,) indices, (K, 2) x[j] - x[i], (K,) distances."""
    j = np.sort(np.asarray(tree.query_ball_point(x[i], reach), np.int64))
    rel = x[j] - x[i]
    d = np.linalg.norm(rel, axis=1)
    keep = d < reach
    return j[keep], rel[keep], d[keep]


def chain(x: np.ndarray, giver: int, away_from: int, parked: np.ndarray, reach: float,
          tree: cKDTree | None = None) -> list[tuple[int, int]]:
    """The robots that back away: ``giver`` from ``away_from``, then the nearest robot within ``reach`` ahead
    in its way back (not parked, not already in the chain) from it, and so on. ``tree``: a k-d tree of x
    (built here when not given).
    Shapes: x (N, 2), parked (N,) -> [(robot, the robot it backs away from)]."""
    tree = cKDTree(x) if tree is None else tree
    out, seen = [], {away_from}
    while True:
        out.append((giver, away_from))
        seen.add(giver)
        j, rel, d = near(x, giver, reach, tree)
        behind = (rel @ (x[giver] - x[away_from]) > 0) & ~parked[j] & ~np.isin(j, list(seen))
        if not behind.any():
            return out
        giver, away_from = int(j[np.argmin(np.where(behind, d, np.inf))]), giver


def back_away(u: np.ndarray, x: np.ndarray, until: np.ndarray, away_from: np.ndarray, step: int, speed: float,
              active: np.ndarray) -> None:
    """Replace (in place) the controls of the robots still giving way at ``step`` (``until`` >= step) by full
    speed straight away from the robot each makes room for. Shapes: u, x (B, N, 2), until / away_from (B, N),
    active (B,)."""
    giving = (until >= step) & active[:, None]
    if giving.any():
        b, i = np.nonzero(giving)
        away = x[b, i] - x[b, away_from[b, i]]
        u[b, i] = speed * away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9)


class GiveWay:
    """``gnn.give_way`` for B environments of N robots (module docstring). ``apply`` each step after the
    policy's controls. Shapes: x, waypoints, u (B, N, 2); parked (B, N) robots on a target; active (B,)."""

    def __init__(self, B: int, N: int, after: int, steps: int, radius: float, speed: float):
        self.after, self.steps, self.reach, self.speed = after, steps, 4 * radius, speed
        self.history: list[np.ndarray] = []
        self.until = np.full((B, N), -1, np.int64)
        self.away_from = np.zeros((B, N), np.int64)
        self.backed_from = np.full((B, N, 2), np.nan)  # where each robot stood when it last started giving way
        self.t = 0

    def apply(self, u: np.ndarray, x: np.ndarray, waypoints: np.ndarray, parked: np.ndarray, active: np.ndarray) -> np.ndarray:
        self.t += 1
        self.history = (self.history + [x.copy()])[-(self.after + 1):]
        if len(self.history) > self.after:
            stalled = (np.linalg.norm(x - self.history[0], axis=-1) < STILL) & ~parked & active[:, None] & (self.until < self.t)
            for b in np.flatnonzero(stalled.any(axis=1)):
                self._settle(b, x[b], waypoints[b], parked[b], stalled[b])
        back_away(u, x, self.until, self.away_from, self.t, self.speed, active)
        return u

    def _settle(self, b: int, x: np.ndarray, waypoints: np.ndarray, parked: np.ndarray, stalled: np.ndarray) -> None:
        way = waypoints - x
        tree = cKDTree(x)
        for i in np.flatnonzero(stalled):
            if self.until[b, i] >= self.t:
                continue  # already giving way (asked by another this step)
            j, rel, d = near(x, i, self.reach, tree)
            ahead = (rel @ way[i] > 0) & (j != i)
            if not ahead.any():
                continue
            k = int(j[np.argmin(np.where(ahead, d, np.inf))])
            if parked[k]:
                giver, other = k, i
            elif stalled[k] and (x[i] - x[k]) @ way[k] > 0:  # head-on: each ahead of the other
                giver, other = min(i, k), max(i, k)
                if self._could_not(b, giver, x) and not self._could_not(b, other, x):
                    giver, other = other, giver
            else:
                continue
            for j, frm in chain(x, giver, other, parked, self.reach, tree):
                self.until[b, j], self.away_from[b, j] = self.t + self.steps, frm
                self.backed_from[b, j] = x[j]

    def _could_not(self, b: int, i: int, x: np.ndarray) -> bool:
        """Robot i of environment b gave way before (and is done) and is still within STILL of where it started:
        something (a wall, a robot) stood behind it."""
        return could_not_back(self.until[b, i], self.t, x[i], self.backed_from[b, i])
