"""The collision judge: overlaps are counted, never hidden, and judged on the robots' true
footprints (the modulator may plan with a buffer around them).

Shapes: B environments, N robots each; positions (B, N, 2).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _batch_collisions(x, active, segs, seg_off, ring_of, radius, tol, out):
    """out[b] = (overlapping robot pairs, robots overlapping an obstacle or the wall).

    A robot overlaps an obstacle when its centre is closer than r to an edge, or
    lies inside an obstacle ring (even crossing count of a ray along +x).
    Shapes: x (B, N, 2); segs (E, 4) obstacle and wall edges of all environments,
    ring_of (E,) ring id per edge (-1 for the wall).
    """
    B, N = x.shape[0], x.shape[1]
    r2 = (2 * radius - tol) ** 2
    for b in range(B):
        if not active[b]:
            continue
        pairs = 0
        for i in range(N):
            for j in range(i + 1, N):
                dx, dy = x[b, i, 0] - x[b, j, 0], x[b, i, 1] - x[b, j, 1]
                if dx * dx + dy * dy < r2:
                    pairs += 1
        hits = 0
        for i in range(N):
            px, py = x[b, i, 0], x[b, i, 1]
            near = False
            inside = False
            crossings = 0
            ring = -2
            for k in range(seg_off[b], seg_off[b + 1]):
                if ring_of[k] != ring:
                    if crossings % 2 == 1 and ring >= 0:
                        inside = True
                    ring = ring_of[k]
                    crossings = 0
                ax, ay, bx, by = segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]
                ex, ey = bx - ax, by - ay
                L = ex * ex + ey * ey
                t = ((px - ax) * ex + (py - ay) * ey) / L if L > 0 else 0.0
                t = min(max(t, 0.0), 1.0)
                qx, qy = ax + t * ex - px, ay + t * ey - py
                if qx * qx + qy * qy < (radius - tol) ** 2:
                    near = True
                if (ay > py) != (by > py) and px < ax + (py - ay) * ex / ey:
                    crossings += 1
            if crossings % 2 == 1 and ring >= 0:
                inside = True
            if near or inside:
                hits += 1
        out[b, 0] = pairs
        out[b, 1] = hits


class CollisionJudge:
    """Counts overlaps: robot-robot (centres < 2r apart) and robot-obstacle (centre < r
    from an obstacle or the workspace wall, or inside an obstacle), for B environments
    at once. Never hidden. ``maps`` holds each environment's map."""

    def __init__(self, maps, radius: float, tol: float = 1e-6):
        segs, ring_of, off = [], [], [0]
        for m in maps:
            wall = np.array([[0, 0], [m.width, 0], [m.width, m.height], [0, m.height]], float)
            for k, r in enumerate(list(m.obstacles) + [wall]):
                segs.append(np.concatenate([r, np.roll(r, -1, axis=0)], axis=1))
                ring_of.append(np.full(len(r), k if k < len(m.obstacles) else -1))
            off.append(off[-1] + sum(len(r) for r in m.obstacles) + 4)
        self.segs = np.ascontiguousarray(np.concatenate(segs))
        self.ring_of = np.concatenate(ring_of).astype(np.int64)
        self.off = np.asarray(off, np.int64)
        self.radius, self.tol = float(radius), float(tol)

    def step(self, x: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) counts for one snapshot x (B, N, 2)."""
        x = np.ascontiguousarray(x, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.zeros((len(x), 2), np.int64)
        _batch_collisions(x, active, self.segs, self.off, self.ring_of, self.radius, self.tol, out)
        return out


