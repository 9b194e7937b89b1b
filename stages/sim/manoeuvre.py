"""Local manoeuvres for a stuck car: a small search over short arcs in (x, y, theta).

ORCA plans a car as a disk. Where the car must turn more than it can track, next to an obstacle or
another car, the disk's velocity is one the car cannot drive, and the car modulator's turn and
backing rules can repeat the same arcs for good (README, *Car-like robots*). A stuck car therefore
searches sequences of up to ``depth`` primitives, each ``steps`` steps of forward or reverse
driving at full lock left, straight or full lock right, checked step by step on its exact rectangle
(grown by ``margin``) against the obstacle edges and the other cars' rectangles it senses, and
drives the first sequence that leaves it facing the way it wants to go, out of the padding ORCA
keeps around obstacles. Where none does within ``depth``, it drives the one that gets closest.

Only the car's own sensing enters: obstacle edges and the cars within its sensing range, taken as
standing still (the modulator re-checks every step against where they are).

Shapes: segs (S, 4) the edges of one environment, ring_of (S,); others (M, 3) = x, y, theta.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from stages.geometry.rects import rect_hits_segment, rects_overlap
from stages.sim.collisions import _inside_obstacle, _segment_dist_sq

PRIMITIVES = np.array([[d, s] for d in (1.0, -1.0) for s in (1.0, 0.0, -1.0)])  # (6, 2): direction, steer as a fraction of max_steer


@nb.njit(cache=True)
def _arc(x, y, th, v, delta, wheelbase):
    """One step (dt = 1) of the kinematic bicycle, centre reference (stages/sim/car.py)."""
    beta = np.arctan(np.tan(delta) / 2)
    w = 2 * v * np.sin(beta) / wheelbase
    th1 = th + w
    if abs(w) > 1e-12:
        x1 = x + v / w * (np.sin(th1 + beta) - np.sin(th + beta))
        y1 = y - v / w * (np.cos(th1 + beta) - np.cos(th + beta))
    else:
        x1, y1 = x + v * np.cos(th + beta), y + v * np.sin(th + beta)
    return x1, y1, th1


@nb.njit(cache=True)
def rect_free(x, y, th, hl, hw, margin, segs, ring_of, others, other_margin):
    """The rectangle grown by ``margin`` meets no edge, its centre is in no obstacle, and it is more
    than ``other_margin`` apart from each of ``others`` (same size)."""
    c, s = np.cos(th), np.sin(th)
    reach = np.hypot(hl + margin, hw + margin)
    for k in range(len(segs)):
        ax, ay, bx, by = segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]
        if min(ax, bx) - reach > x or max(ax, bx) + reach < x or min(ay, by) - reach > y or max(ay, by) + reach < y:
            continue
        if rect_hits_segment(x, y, c, s, hl + margin, hw + margin, ax, ay, bx, by):
            return False
    if _inside_obstacle(x, y, segs, 0, len(segs), ring_of):
        return False
    for j in range(len(others)):
        dx, dy = others[j, 0] - x, others[j, 1] - y
        if dx * dx + dy * dy < (2 * np.hypot(hl, hw) + other_margin) ** 2 and rects_overlap(
                x, y, th, others[j, 0], others[j, 1], others[j, 2], hl, hw, -other_margin):
            return False
    return True


@nb.njit(cache=True)
def clearance(x, y, segs):
    """Distance from (x, y) to the nearest edge."""
    best = np.inf
    for k in range(len(segs)):
        best = min(best, _segment_dist_sq(x, y, segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]))
    return np.sqrt(best)


@nb.njit(cache=True)
def _cost(err, clear, pad):
    """How far a pose is from done: its heading's angle ``err`` to where the car wants to go, plus the
    depth its clearance ``clear`` is inside the padding ``pad`` around obstacles (per 5 units, one radian)."""
    return err + max(0.0, pad - clear) / 5.0


@nb.njit(cache=True)
def _angle_to(th, want):
    return abs((th - want + np.pi) % (2 * np.pi) - np.pi)


@nb.njit(cache=True)
def plan(x, y, th, want, segs, ring_of, others, hl, hw, margin, other_margin, wheelbase, max_steer, speed, steps, depth,
         aligned, pad):
    """The manoeuvre from pose (x, y, th) toward heading ``want``: primitive indices (``depth``,), -1
    after its end, and whether it reaches a pose within ``aligned`` of ``want`` and ``pad`` clear of
    every edge. Among those, the one with fewest primitives (then lowest cost, ``_cost``); else the
    lowest-cost pose reached; an empty plan where nothing beats staying."""
    P = len(PRIMITIVES)
    best = np.full(depth, -1)
    best_cost = _cost(_angle_to(th, want), clearance(x, y, segs), pad)
    best_done, best_len = False, 0
    seq = np.zeros(depth, np.int64)
    poses = np.zeros((depth + 1, 3))
    poses[0, 0], poses[0, 1], poses[0, 2] = x, y, th
    level = 0
    seq[0] = -1
    while level >= 0:
        seq[level] += 1
        if seq[level] >= P:
            level -= 1
            continue
        px, py, pt = poses[level, 0], poses[level, 1], poses[level, 2]
        v = PRIMITIVES[seq[level], 0] * speed
        delta = PRIMITIVES[seq[level], 1] * max_steer
        ok = True
        for _ in range(steps):
            px, py, pt = _arc(px, py, pt, v, delta, wheelbase)
            if not rect_free(px, py, pt, hl, hw, margin, segs, ring_of, others, other_margin):
                ok = False
                break
        if not ok:
            continue
        n = level + 1
        err, clear = _angle_to(pt, want), clearance(px, py, segs)
        cost = _cost(err, clear, pad)
        done = err <= aligned and clear >= pad
        better = (done and (not best_done or n < best_len or (n == best_len and cost < best_cost))) or (
            not done and not best_done and cost < best_cost - 1e-9)
        if better:
            best[:] = -1
            best[:n] = seq[:n]
            best_cost, best_done, best_len = cost, done, n
        if n < depth and not (best_done and n >= best_len):
            poses[n, 0], poses[n, 1], poses[n, 2] = px, py, pt
            level = n
            seq[level] = -1
    return best, best_done


@nb.njit(cache=True)
def closing_in(x, heading, control, active, speed, hl, hw, margin, wheelbase):
    """(B, N) the car's control would bring its rectangle within ``margin`` + that car's ``speed`` (its
    step, the most it can close in at the same time) of another car's, as that car stands now: from
    outside that, or closer to that car's centre, or within half the margin. ORCA plans cars as disks whose velocity a
    car does not follow exactly, so two cars turning or backing next to each other can close in.
    Shapes: x (B, N, 2), heading (B, N), control (B, N, 2) = v, delta, active, speed (B, N)."""
    B, N = heading.shape
    out = np.zeros((B, N), np.bool_)
    for b in range(B):
        for i in range(N):
            if not active[b, i] or control[b, i, 0] == 0.0:
                continue
            px, py, pt = _arc(x[b, i, 0], x[b, i, 1], heading[b, i], control[b, i, 0], control[b, i, 1], wheelbase)
            for j in range(N):
                if j == i or not active[b, j]:
                    continue
                gap = margin + speed[b, j]
                reach = 2 * np.hypot(hl, hw) + gap
                dx0, dy0 = x[b, j, 0] - x[b, i, 0], x[b, j, 1] - x[b, i, 1]
                dx1, dy1 = x[b, j, 0] - px, x[b, j, 1] - py
                d1 = dx1 * dx1 + dy1 * dy1
                if d1 >= reach * reach or not rects_overlap(px, py, pt, x[b, j, 0], x[b, j, 1], heading[b, j], hl, hw, -gap):
                    continue
                # within the margin: allowed only to a car already there whose centre draws away and whose
                # rectangle keeps half the margin (a turning rectangle can swing a corner in while its centre
                # draws away, and the other car moves in the same step: measured, two cars reversing side by
                # side overlapped by 0.007 square units with no gap kept)
                if (d1 < dx0 * dx0 + dy0 * dy0 or rects_overlap(px, py, pt, x[b, j, 0], x[b, j, 1], heading[b, j], hl, hw, -margin / 2)
                        or not rects_overlap(x[b, i, 0], x[b, i, 1], heading[b, i], x[b, j, 0], x[b, j, 1], heading[b, j], hl, hw, -gap)):
                    out[b, i] = True
                    break
    return out
