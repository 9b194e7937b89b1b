"""Simulator: disk robots in a map's free space, seeded instances, collision accounting.

Robots move by ``state_{k+1} = f(state_k, control_k)`` with all controls taken
from one snapshot. The robot model is pluggable: a model says how its state maps
to a position and how a control advances it, so a car-like model (state with a
heading, control = speed + steering) can replace ``DiskRobot`` later.

Shapes: B environments, N robots each; positions (B, N, 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import shapely

from stages.errors import GnnnavError
from stages.maps import pack_points


@dataclass
class DiskRobot:
    """Holonomic disk: state = position, control = velocity (clipped to max_speed)."""

    radius: float
    max_speed: float
    name: str = "disk"

    def initial_state(self, positions: np.ndarray) -> np.ndarray:
        return positions.copy()

    def position(self, state: np.ndarray) -> np.ndarray:
        return state

    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        return state + clip_speed(control, self.max_speed) * dt


def clip_speed(v: np.ndarray, vmax: float) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > vmax, v * (vmax / np.maximum(n, 1e-12)), v)


def sample_instance(space, n: int, radius: float, margin: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts and targets in the configuration free space, each set pairwise >= 2r + margin apart.

    Both come from the same space the planner uses, so every target is reachable
    and all robots can rest on targets at once. Shapes: returns (n, 2), (n, 2).
    """
    sep = 2 * radius + margin
    starts = pack_points(space, n, sep, rng)
    targets = pack_points(space, n, sep, rng)
    if len(starts) < n or len(targets) < n:
        raise GnnnavError(f"cannot place {n} robots and targets {sep:g} apart in this map; use fewer robots")
    return starts, targets


@nb.njit(cache=True)
def _min_obstacle_distance(pos, seg):
    """dist[k]: distance from pos[k] to the nearest obstacle edge. Shapes: pos (K, 2), seg (E, 4)."""
    out = np.full(pos.shape[0], np.inf)
    for k in range(pos.shape[0]):
        px, py = pos[k, 0], pos[k, 1]
        best = np.inf
        for e in range(seg.shape[0]):
            ax, ay, bx, by = seg[e, 0], seg[e, 1], seg[e, 2], seg[e, 3]
            ex, ey = bx - ax, by - ay
            L = ex * ex + ey * ey
            t = ((px - ax) * ex + (py - ay) * ey) / L if L > 0 else 0.0
            t = min(max(t, 0.0), 1.0)
            dx, dy = ax + t * ex - px, ay + t * ey - py
            best = min(best, dx * dx + dy * dy)
        out[k] = np.sqrt(best)
    return out


class CollisionJudge:
    """Counts overlaps: robot-robot (centres < 2r apart) and robot-obstacle (centre < r
    from an obstacle or the workspace wall, or inside an obstacle). Never hidden."""

    def __init__(self, width: float, height: float, rings: list[np.ndarray], radius: float, tol: float = 1e-6):
        walls = [np.array([[0, 0], [width, 0], [width, height], [0, height]], float)]
        segs = [np.concatenate([r, np.roll(r, -1, axis=0)], axis=1) for r in list(rings) + walls]
        self.segments = np.concatenate(segs)
        self.obstacles = shapely.union_all([shapely.Polygon(r) for r in rings]) if rings else shapely.Polygon()
        shapely.prepare(self.obstacles)
        self.width, self.height, self.radius, self.tol = width, height, radius, tol

    def step(self, pos: np.ndarray) -> tuple[int, int]:
        """(robot-robot overlapping pairs, robots overlapping obstacles) for one snapshot (N, 2)."""
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        iu = np.triu_indices(len(pos), 1)
        rr = int((d[iu] < 2 * self.radius - self.tol).sum())
        near = _min_obstacle_distance(pos, self.segments) < self.radius - self.tol
        inside = shapely.contains_xy(self.obstacles, pos[:, 0], pos[:, 1]) | (pos[:, 0] < 0) | (pos[:, 1] < 0) | (pos[:, 0] > self.width) | (pos[:, 1] > self.height)
        return rr, int((near | inside).sum())
