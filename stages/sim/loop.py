"""The step loop: a robot model, a modulator and a controller over a batch of instances.

Each step every controller output (a preferred displacement per step) is turned into a
preferred velocity, the modulator computes all applied controls from one snapshot, and
only then does every robot move. Environments of a batch run in lockstep; one that has
every target reached stops (its arrays end there).

Shapes: B environments, N robots each; positions (B, N, 2).
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from stages.artefacts import Episode, MapData
from stages.geometry.points import reached
from stages.geometry.spatial import CROWD  # from it the stop test uses k-d trees (all pairs cost N^2 every step)
from stages.sim.instances import episode_name
from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.robots import RobotModel


class Controller(Protocol):
    """A policy bound to one batch. ``controls`` returns the preferred displacement of one
    step u (B, N, 2) (zero for inactive environments) and each robot's target index
    (B, N). A controller with an ``expert_waypoints`` attribute (B, N, 2) has it logged
    every step (the imitation labels); one with a ``trace(b, steps)`` method has the arrays
    it returns stored with environment b's episode (``Episode.trace``: what it heard and output)."""

    name: str

    def controls(self, x: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class Instance:
    """One episode's start. Shapes: starts, targets (N, 2), headings (N,) or None (facing +x)."""

    episode: int
    map: MapData
    starts: np.ndarray
    targets: np.ndarray
    headings: np.ndarray | None = None


@dataclass
class Limits:
    """How an episode is judged: horizon H, reach tolerance (d_s / 8), stall window."""

    horizon: int
    dt: float
    reach_tolerance: float
    deadlock_window: int


def physics_step(robot: RobotModel, modulator: Modulator, judge, state: np.ndarray, vel: np.ndarray, running: np.ndarray,
                 preferred: np.ndarray, dt: float):
    """One step of a batch: the modulator computes every applied control from one snapshot (positions,
    last velocities, headings), then every running robot moves, then the collision judge looks.
    Shapes: state (B, N, S), vel and preferred (B, N, 2), running (B,) ->
    (state, vel, applied v (B, N, 2), positions (B, N, 2), headings (B, N), overlaps (B, 2))."""
    B, N = preferred.shape[:2]
    snap = Snapshot(robot.position(state), vel, robot.heading(state), np.full((B, N), robot.footprint_radius),
                    np.repeat(running[:, None], N, axis=1))
    v = modulator.modulate(snap, preferred)
    state = np.where(running[:, None, None], robot.step(state, v, dt), state)
    x, heading = robot.position(state), robot.heading(state)
    return state, robot.velocity(state, v), v, x, heading, judge.step(x, running, heading)


def simulate(envs: list[Instance], robot: RobotModel, modulator: Modulator, controller: Controller, limits: Limits) -> list[Episode]:
    """Run one batch to the end; one ``Episode`` per instance."""
    H, dt, tol = limits.horizon, limits.dt, limits.reach_tolerance
    B, N = len(envs), len(envs[0].starts)
    targets = np.stack([e.targets for e in envs])
    judge = robot.collision_judge([e.map for e in envs])
    headings = None if all(e.headings is None for e in envs) else \
        np.stack([np.zeros(N) if e.headings is None else e.headings for e in envs])
    state = robot.initial_state(np.stack([e.starts for e in envs]), headings)
    vel = np.zeros((B, N, 2))
    running = np.ones(B, bool)
    end = np.full(B, H)
    pos_log = np.zeros((H + 1, B, N, 2))
    u_log = np.zeros((H, B, N, 2))
    v_log = np.zeros((H, B, N, 2))
    a_log = np.zeros((H, B, N), np.int64)
    c_log = np.zeros((H, B, 2), np.int64)
    w_log = np.zeros((H, B, N, 2)) if hasattr(controller, "expert_waypoints") else None
    h_log = np.zeros((H + 1, B, N))
    pos_log[0], h_log[0] = robot.position(state), robot.heading(state)
    trees = [cKDTree(t) for t in targets] if N >= CROWD else None
    with frozen_heap():
        for k in range(H):
            x = robot.position(state)
            u, a_log[k] = controller.controls(x, running)
            if w_log is not None:
                w_log[k] = controller.expert_waypoints
            state, vel, v, x, h_log[k + 1], c_log[k] = physics_step(robot, modulator, judge, state, vel, running, u / dt, dt)
            u_log[k], v_log[k], pos_log[k + 1] = u / dt, v, x
            done = running & _all_reached(x, targets, tol, trees)
            end[done] = k + 1
            running &= ~done
            if not running.any():
                break
    episodes = []
    for b, env in enumerate(envs):
        T, t = int(end[b]), env.targets
        pos = pos_log[: T + 1, b]
        col = c_log[:T, b]
        if col.sum() > 0:
            failure = "collision"
        elif reached(pos[-1], t, tol).all():
            failure = ""
        else:
            failure = "deadlock" if _stalled(pos, t, tol, robot.footprint_radius, limits.deadlock_window) else "timeout"
        episodes.append(Episode(
            episode_name(N, env.episode), env.map.map_id, robot.name, robot.footprint_radius, dt, H, tol, controller.name, t, pos,
            u_log[:T, b], v_log[:T, b], a_log[:T, b], col, failure=failure, attrs=robot.attrs(),
            expert_waypoints=None if w_log is None else w_log[:T, b], headings=h_log[: T + 1, b],
            trace=controller.trace(b, T) if hasattr(controller, "trace") else {},
        ))
    return episodes




_FROZEN = [0]  # frozen_heap's depth: only the outermost one freezes and hands back


@contextmanager
def frozen_heap():
    """The objects alive on entry (torch's, the maps', the router graphs') out of the cyclic collector's sight until
    exit (``gc.freeze``; ``gc.unfreeze`` hands them back, so nothing is kept that would have been freed). Why: the
    step loop makes many short-lived tuples, and each full collection they trigger walked every one of those
    objects: a third of the expert's step at 1000 robots (6.8 -> 4.4 ms, ``bench_expert.py --crowd``). Nested uses
    are counted: the outermost one freezes and hands back (a caller's own earlier ``gc.freeze`` included)."""
    if _FROZEN[0] == 0:
        gc.freeze()
    _FROZEN[0] += 1
    try:
        yield
    finally:
        _FROZEN[0] -= 1
        if _FROZEN[0] == 0:
            gc.unfreeze()


def _all_reached(x: np.ndarray, targets: np.ndarray, tol: float, trees) -> np.ndarray:
    """(B,) every robot of the environment is within ``tol`` of some target. Shapes: x, targets (B, N, 2)."""
    if trees is None:
        return (np.linalg.norm(x[:, :, None] - targets[:, None], axis=-1).min(axis=2) < tol).all(axis=1)
    return np.array([tree.query(xb, distance_upper_bound=tol)[0].max() < tol for tree, xb in zip(trees, x)])


def _stalled(pos: np.ndarray, targets: np.ndarray, tol: float, radius: float, window: int) -> bool:
    """No unreached robot moved more than one radius over the last ``window`` steps."""
    if len(pos) <= window:
        return False
    todo = ~reached(pos[-1], targets, tol)
    moved = np.linalg.norm(pos[-1] - pos[-1 - window], axis=-1)
    return bool(np.all(moved[todo] < radius))
