"""The collision judges: overlaps are counted, never hidden, and judged on the robots' true
footprints (disks, or a car's oriented rectangle; the modulator may plan with a buffer around them).

Shapes: B environments, N robots each; positions (B, N, 2).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from stages.geometry.rects import rect_hits_segment, rects_overlap


@nb.njit(cache=True, inline="always")
def _segment_dist_sq(px, py, ax, ay, bx, by):
    """Squared distance from (px, py) to the segment a-b."""
    ex, ey = bx - ax, by - ay
    L = ex * ex + ey * ey
    t = ((px - ax) * ex + (py - ay) * ey) / L if L > 0 else 0.0
    t = min(max(t, 0.0), 1.0)
    qx, qy = ax + t * ex - px, ay + t * ey - py
    return qx * qx + qy * qy


@nb.njit(cache=True)
def _inside_obstacle(px, py, segs, lo, hi, ring_of):
    """(px, py) lies inside one of the obstacle rings among segs[lo:hi] (odd crossing count of a ray
    along +x; the wall's ring, id -1, does not count)."""
    crossings = 0
    ring = -2
    for k in range(lo, hi):
        if ring_of[k] != ring:
            if crossings % 2 == 1 and ring >= 0:
                return True
            ring = ring_of[k]
            crossings = 0
        ax, ay, bx, by = segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            crossings += 1
    return crossings % 2 == 1 and ring >= 0


@nb.njit(cache=True)
def _batch_collisions(x, heading, active, segs, seg_off, ring_of, radius, hl, hw, tol, out):
    """out[b] = (overlapping robot pairs, robots overlapping an obstacle or the wall).

    Disks (``hl`` = 0) of ``radius``: a pair overlaps when the centres are closer than 2 r - tol; a
    robot hits an obstacle when its centre is closer than r - tol to an edge. Oriented rectangles
    (half extents hl x hw, ``heading``): a pair overlaps when the separating axis theorem finds no
    gap of ``tol``; a robot hits when an edge meets its rectangle shrunk by ``tol``. Either also hits
    when its centre lies inside an obstacle ring (the ring then holds it whole: no edge crosses it).
    Shapes: x (B, N, 2); heading (B, N); segs (E, 4) obstacle and wall edges of all environments,
    ring_of (E,) ring id per edge (-1 for the wall).
    """
    B, N = x.shape[0], x.shape[1]
    rect = hl > 0
    reach = np.sqrt(hl * hl + hw * hw) if rect else radius - tol
    pair_reach = 2 * np.sqrt(hl * hl + hw * hw) if rect else 2 * radius - tol
    for b in range(B):
        if not active[b]:
            continue
        pairs = 0
        for i in range(N):
            for j in range(i + 1, N):
                dx, dy = x[b, i, 0] - x[b, j, 0], x[b, i, 1] - x[b, j, 1]
                if dx * dx + dy * dy < pair_reach * pair_reach and (
                        not rect or rects_overlap(x[b, i, 0], x[b, i, 1], heading[b, i], x[b, j, 0], x[b, j, 1], heading[b, j], hl, hw, tol)):
                    pairs += 1
        hits = 0
        for i in range(N):
            px, py = x[b, i, 0], x[b, i, 1]
            c, s = (np.cos(heading[b, i]), np.sin(heading[b, i])) if rect else (1.0, 0.0)
            near = False
            for k in range(seg_off[b], seg_off[b + 1]):
                ax, ay, bx, by = segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]
                # An edge whose box is farther than reach cannot be within reach: skip its distance.
                if (min(ax, bx) - reach > px or max(ax, bx) + reach < px or
                        min(ay, by) - reach > py or max(ay, by) + reach < py):
                    continue
                if _segment_dist_sq(px, py, ax, ay, bx, by) < reach * reach and (
                        not rect or rect_hits_segment(px, py, c, s, hl - tol, hw - tol, ax, ay, bx, by)):
                    near = True
                    break
            if near or _inside_obstacle(px, py, segs, seg_off[b], seg_off[b + 1], ring_of):
                hits += 1
        out[b, 0] = pairs
        out[b, 1] = hits


def _segments(maps):
    """Obstacle and wall edges of every environment: (E, 4) segments, ring id per edge (-1 the
    wall), CSR offsets per environment."""
    segs, ring_of, off = [], [], [0]
    for m in maps:
        wall = np.array([[0, 0], [m.width, 0], [m.width, m.height], [0, m.height]], float)
        for k, r in enumerate(list(m.obstacles) + [wall]):
            segs.append(np.concatenate([r, np.roll(r, -1, axis=0)], axis=1))
            ring_of.append(np.full(len(r), k if k < len(m.obstacles) else -1))
        off.append(off[-1] + sum(len(r) for r in m.obstacles) + 4)
    return np.ascontiguousarray(np.concatenate(segs)), np.concatenate(ring_of).astype(np.int64), np.asarray(off, np.int64)


class CollisionJudge:
    """Counts overlaps: robot-robot (centres < 2r apart) and robot-obstacle (centre < r
    from an obstacle or the workspace wall, or inside an obstacle), for B environments
    at once. Never hidden. ``maps`` holds each environment's map."""

    def __init__(self, maps, radius: float, tol: float = 1e-6):
        self.segs, self.ring_of, self.off = _segments(maps)
        self.radius, self.tol = float(radius), float(tol)

    def step(self, x: np.ndarray, active: np.ndarray | None = None, heading: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) counts for one snapshot x (B, N, 2); a disk has no use for ``heading``."""
        x = np.ascontiguousarray(x, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.zeros((len(x), 2), np.int64)
        _batch_collisions(x, np.zeros(x.shape[:2]), active, self.segs, self.off, self.ring_of, self.radius, 0.0, 0.0, self.tol, out)
        return out


class RectCollisionJudge:
    """``CollisionJudge`` for oriented rectangles (cars), judged exactly on the rectangles."""

    def __init__(self, maps, length: float, width: float, tol: float = 1e-6):
        self.segs, self.ring_of, self.off = _segments(maps)
        self.hl, self.hw, self.tol = length / 2, width / 2, float(tol)

    def step(self, x: np.ndarray, active: np.ndarray | None = None, heading: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) counts for one snapshot: centres x (B, N, 2), headings (B, N)."""
        x = np.ascontiguousarray(x, np.float64)
        heading = np.ascontiguousarray(np.zeros(x.shape[:2]) if heading is None else heading, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.zeros((len(x), 2), np.int64)
        _batch_collisions(x, heading, active, self.segs, self.off, self.ring_of, 0.0, self.hl, self.hw, self.tol, out)
        return out


