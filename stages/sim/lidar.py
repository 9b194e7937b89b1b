"""LiDAR (section VI-B, the end-to-end mode's sensor L): K beams over 360 degrees, range d_s,
for every robot of a batch of environments at once.

A beam stops at the first thing it meets: an obstacle edge, the workspace wall, or another
robot's footprint (a disk of its radius, or a car's oriented rectangle). Beam k of robot i
points at heading_i + 2 pi k / K: in the robot's frame, so a car sees the same scan whichever
way the world is turned (disks, whose heading is their direction of motion or 0, too).
A beam that meets nothing within range reads the range. A robot never sees itself; a robot
that overlaps another reads 0 on the beams that start inside it.

Shapes: positions (B, N, 2), headings (B, N), active (B,) -> scans (B, N, K) float64.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from stages.sim.collisions import _segments


@nb.njit(cache=True, inline="always")
def _ray_segment(px, py, dx, dy, ax, ay, bx, by):
    """Distance along the unit ray (p, d) to segment a-b, or inf."""
    ex, ey = bx - ax, by - ay
    den = dx * ey - dy * ex
    if abs(den) < 1e-12:
        return np.inf
    fx, fy = ax - px, ay - py
    t = (fx * ey - fy * ex) / den
    s = (fx * dy - fy * dx) / den
    if t >= 0.0 and -1e-12 <= s <= 1.0 + 1e-12:
        return t
    return np.inf


@nb.njit(cache=True, inline="always")
def _ray_disk(px, py, dx, dy, cx, cy, r):
    """Distance along the unit ray (p, d) to the disk (c, r): 0 from inside, inf when it misses."""
    fx, fy = cx - px, cy - py
    f2 = fx * fx + fy * fy
    if f2 <= r * r:
        return 0.0
    tca = fx * dx + fy * dy
    if tca < 0.0:
        return np.inf
    d2 = f2 - tca * tca
    if d2 > r * r:
        return np.inf
    return tca - np.sqrt(r * r - d2)


@nb.njit(cache=True)
def _scan(x, heading, active, segs, seg_off, radius, hl, hw, beams, reach, out):
    """``out`` (B, N, K) filled with the beams' free lengths; footprints are disks (radius > 0) or rectangles (hl, hw)."""
    B, N = x.shape[0], x.shape[1]
    two_pi = 2.0 * np.pi
    dxs = np.empty(beams)
    dys = np.empty(beams)
    bound = radius if radius > 0.0 else np.sqrt(hl * hl + hw * hw)
    for b in range(B):
        if not active[b]:
            continue
        for i in range(N):
            px, py = x[b, i, 0], x[b, i, 1]
            for k in range(beams):
                a = heading[b, i] + two_pi * k / beams
                dxs[k], dys[k] = np.cos(a), np.sin(a)
                out[b, i, k] = reach
            for e in range(seg_off[b], seg_off[b + 1]):
                ax, ay, bx, by = segs[e, 0], segs[e, 1], segs[e, 2], segs[e, 3]
                # Cull by the segment's box: nothing beyond the range can shorten a beam.
                if (min(ax, bx) > px + reach or max(ax, bx) < px - reach or
                        min(ay, by) > py + reach or max(ay, by) < py - reach):
                    continue
                for k in range(beams):
                    t = _ray_segment(px, py, dxs[k], dys[k], ax, ay, bx, by)
                    if t < out[b, i, k]:
                        out[b, i, k] = t
            for j in range(N):
                if j == i:
                    continue
                cx, cy = x[b, j, 0], x[b, j, 1]
                if (cx - px) ** 2 + (cy - py) ** 2 > (reach + bound) ** 2:
                    continue
                if radius > 0.0:
                    for k in range(beams):
                        t = _ray_disk(px, py, dxs[k], dys[k], cx, cy, radius)
                        if t < out[b, i, k]:
                            out[b, i, k] = t
                else:
                    c, s = np.cos(heading[b, j]), np.sin(heading[b, j])
                    for q in range(4):
                        # corners counter-clockwise: front-right, front-left, rear-left, rear-right
                        u0 = hl if q < 2 else -hl
                        v0 = -hw if q % 3 == 0 else hw
                        q1 = (q + 1) % 4
                        u1 = hl if q1 < 2 else -hl
                        v1 = -hw if q1 % 3 == 0 else hw
                        ax, ay = cx + c * u0 - s * v0, cy + s * u0 + c * v0
                        bx, by = cx + c * u1 - s * v1, cy + s * u1 + c * v1
                        for k in range(beams):
                            t = _ray_segment(px, py, dxs[k], dys[k], ax, ay, bx, by)
                            if t < out[b, i, k]:
                                out[b, i, k] = t


class Lidar:
    """K-beam scans of B environments' robots: ``Lidar(maps, beams, reach, radius=r)`` for disks,
    ``Lidar(maps, beams, reach, length=L, width=W)`` for cars; ``scan(x, heading, active)``."""

    def __init__(self, maps, beams: int, reach: float, radius: float = 0.0, length: float = 0.0, width: float = 0.0):
        if beams < 1 or reach <= 0:
            raise ValueError(f"lidar: need beams >= 1 and a positive range, got {beams} beams, range {reach}")
        if (radius > 0) == (length > 0 and width > 0):
            raise ValueError("lidar: a footprint is a disk (radius) or a rectangle (length, width)")
        self.segs, _, self.off = _segments(maps)
        self.beams, self.reach = int(beams), float(reach)
        self.radius, self.hl, self.hw = float(radius), length / 2, width / 2

    def angles(self, heading: np.ndarray) -> np.ndarray:
        """World-frame beam directions. Shapes: heading (B, N) -> (B, N, K)."""
        return heading[..., None] + 2 * np.pi * np.arange(self.beams) / self.beams

    def scan(self, x: np.ndarray, heading: np.ndarray | None = None, active: np.ndarray | None = None) -> np.ndarray:
        """Free length of every beam. Shapes: x (B, N, 2), heading (B, N) (default 0), active (B,) -> (B, N, K);
        inactive environments read the range."""
        x = np.ascontiguousarray(x, np.float64)
        heading = np.ascontiguousarray(np.zeros(x.shape[:2]) if heading is None else heading, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.full(x.shape[:2] + (self.beams,), self.reach)
        _scan(x, heading, active, self.segs, self.off, self.radius, self.hl, self.hw, self.beams, self.reach, out)
        return out
