"""Why an episode failed, in words a user can act on (the report's failure list, the viewer).

An episode's ``failure`` attribute says how it ended (collision, deadlock, timeout); a timeout is
split here by where the unreached robots stood at the end:

* ``two on one target``: an unreached robot is within the sensing range d_s of a target another
  robot already holds, and no free target is that close (it went for a taken target);
* ``lost, far from a free target``: an unreached robot is farther than d_s from every free target
  (it could not sense one and the routers did not lead it to one);
* ``timeout near a free target``: every unreached robot is within d_s of a free target (too slow,
  or circling it).

d_s is 8 x the episode's reach tolerance (the tolerance is d_s / 8, section VI), so the rollouts
file alone decides the kind.
"""

from __future__ import annotations

import numpy as np

KINDS = ("collision", "deadlock", "two on one target", "lost, far from a free target", "timeout near a free target")


def robot_status(positions: np.ndarray, targets: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At one step: which robots have reached a target, which targets are held, and each robot's
    distance to the nearest free target (inf when none is free).

    Shapes: positions (N, 2), targets (N, 2) -> reached (N,) bool, held (N,) bool, free_distance (N,)."""
    d = np.linalg.norm(positions[:, None] - targets[None], axis=-1)
    reached = d.min(axis=1) < tol
    held = (d < tol).any(axis=0)
    free = np.where(held[None], np.inf, d)
    return reached, held, free.min(axis=1) if len(targets) else np.full(len(positions), np.inf)


def failure_kind(ep) -> str:
    """One of ``KINDS`` for a failed episode, "" for a success."""
    if ep.success:
        return ""
    if ep.failure in ("collision", "deadlock"):
        return ep.failure
    tol = ep.reach_tolerance
    sense = 8 * tol
    reached, held, free_d = robot_status(ep.positions[-1], ep.targets, tol)
    d = np.linalg.norm(ep.positions[-1][:, None] - ep.targets[None], axis=-1)
    held_d = np.where(held[None], d, np.inf).min(axis=1)
    todo = ~reached
    if np.any(todo & (held_d < sense) & (free_d >= sense)):
        return "two on one target"
    if np.any(todo & (free_d >= sense)):
        return "lost, far from a free target"
    return "timeout near a free target"


def count_kinds(episodes) -> dict[str, int]:
    """Failed episodes per kind, every kind listed (0 where none)."""
    counts = dict.fromkeys(KINDS, 0)
    for ep in episodes:
        k = failure_kind(ep)
        if k:
            counts[k] += 1
    return counts
