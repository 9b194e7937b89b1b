"""The collision judges: overlaps are counted, never hidden, and judged on the robots' true
footprints (disks, or a car's oriented rectangle; the modulator may plan with a buffer around them).

Shapes: B environments, N robots each; positions (B, N, 2).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from stages.geometry.rects import rect_hits_segment, rects_overlap
from stages.geometry.spatial import CROWD, cell_of, cell_range, point_grid, segment_grid

# From this many robots per environment on, the judge asks uniform grids (stages/geometry/spatial.py)
# for the robots and edges near each robot instead of scanning all pairs and all edges: the same counts.
GRID_FROM = CROWD
SEG_CELL = 32.0  # edge grid cell (units)


@nb.njit(cache=True, inline="always")
def _touches_edge(px, py, c, s, rect, hl, hw, reach, seg) -> bool:
    """The footprint at (px, py) (a disk of radius ``reach``, or the rectangle of half sides hl, hw turned
    by (c, s) within it) touches the edge ``seg`` = (ax, ay, bx, by)."""
    ax, ay, bx, by = seg[0], seg[1], seg[2], seg[3]
    # An edge whose box is farther than reach cannot be within reach: skip its distance.
    if min(ax, bx) - reach > px or max(ax, bx) + reach < px or min(ay, by) - reach > py or max(ay, by) + reach < py:
        return False
    return _segment_dist_sq(px, py, ax, ay, bx, by) < reach * reach and (
        not rect or rect_hits_segment(px, py, c, s, hl, hw, ax, ay, bx, by))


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
def _batch_collisions(x, heading, active, segs, seg_off, ring_of, radius, hl, hw, tol, out, use_grid, sgrids, n_rings):
    """out[b] = (overlapping robot pairs, robots overlapping an obstacle or the wall).

    Disks (``hl`` = 0) of ``radius``: a pair overlaps when the centres are closer than 2 r - tol; a
    robot hits an obstacle when its centre is closer than r - tol to an edge. Oriented rectangles
    (half extents hl x hw, ``heading``): a pair overlaps when the separating axis theorem finds no
    gap of ``tol``; a robot hits when an edge meets its rectangle shrunk by ``tol``. Either also hits
    when its centre lies inside an obstacle ring (the ring then holds it whole: no edge crosses it).
    Shapes: x (B, N, 2); heading (B, N); segs (E, 4) obstacle and wall edges of all environments,
    ring_of (E,) ring id per edge (-1 for the wall). With ``use_grid`` the same counts come from grids:
    of the robots (pairs) and of each environment's edges (``sgrids``, see ``_segment_grids``).
    """
    if use_grid:
        _batch_collisions_grid(x, heading, active, segs, seg_off, ring_of, radius, hl, hw, tol, out, sgrids, n_rings)
        return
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
                if _touches_edge(px, py, c, s, rect, hl - tol, hw - tol, reach, segs[k]):
                    near = True
                    break
            if near or _inside_obstacle(px, py, segs, seg_off[b], seg_off[b + 1], ring_of):
                hits += 1
        out[b, 0] = pairs
        out[b, 1] = hits


@nb.njit(cache=True)
def _batch_collisions_grid(x, heading, active, segs, seg_off, ring_of, radius, hl, hw, tol, out, sgrids, n_rings):
    """``_batch_collisions`` by grid: pairs from a grid of the robots (cells of the pair reach), edges
    from the environment's edge grid; the inside test counts, per ring, the edges a ray along +x
    crosses, all of which lie in the cells of the robot's row from its cell on."""
    B, N = x.shape[0], x.shape[1]
    rect = hl > 0
    reach = np.sqrt(hl * hl + hw * hw) if rect else radius - tol
    pair_reach = 2 * np.sqrt(hl * hl + hw * hw) if rect else 2 * radius - tol
    on = np.ones(N, np.bool_)
    seen = np.full(segs.shape[0], -1, np.int64)
    parity = np.zeros(max(n_rings, 1), np.int64)
    touched = np.empty(segs.shape[0] + 1, np.int64)
    stamp = 0
    for b in range(B):
        if not active[b]:
            continue
        meta, start, items = point_grid(x[b], on, max(pair_reach, 1e-6))
        nx = int(meta[3])
        pairs = 0
        for i in range(N):
            x0, x1, y0, y1 = cell_range(meta, x[b, i, 0], x[b, i, 1], pair_reach)
            for cy in range(y0, y1 + 1):
                for cx in range(x0, x1 + 1):
                    c = cy * nx + cx
                    for q in range(start[c], start[c + 1]):
                        j = items[q]
                        if j <= i:
                            continue
                        dx, dy = x[b, i, 0] - x[b, j, 0], x[b, i, 1] - x[b, j, 1]
                        if dx * dx + dy * dy < pair_reach * pair_reach and (
                                not rect or rects_overlap(x[b, i, 0], x[b, i, 1], heading[b, i], x[b, j, 0], x[b, j, 1], heading[b, j], hl, hw, tol)):
                            pairs += 1
        smeta = sgrids[0][b]
        sstart = sgrids[1][sgrids[2][b]:sgrids[2][b + 1]]
        sitems = sgrids[3][sgrids[4][b]:sgrids[4][b + 1]]
        snx = int(smeta[3])
        hits = 0
        for i in range(N):
            px, py = x[b, i, 0], x[b, i, 1]
            c, s = (np.cos(heading[b, i]), np.sin(heading[b, i])) if rect else (1.0, 0.0)
            near = False
            stamp += 1
            x0, x1, y0, y1 = cell_range(smeta, px, py, max(reach, 0.0))
            for cy in range(y0, y1 + 1):
                for cx in range(x0, x1 + 1):
                    cc = cy * snx + cx
                    for q in range(sstart[cc], sstart[cc + 1]):
                        k = sitems[q] + seg_off[b]
                        if near or seen[k] == stamp:
                            continue
                        seen[k] = stamp
                        if _touches_edge(px, py, c, s, rect, hl - tol, hw - tol, reach, segs[k]):
                            near = True
            if not near:
                stamp += 1
                gx, gy = cell_of(smeta, px, py)
                nt = 0
                for cx in range(gx, snx):
                    cc = gy * snx + cx
                    for q in range(sstart[cc], sstart[cc + 1]):
                        k = sitems[q] + seg_off[b]
                        if seen[k] == stamp:
                            continue
                        seen[k] = stamp
                        ax, ay, bx, by = segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3]
                        r = ring_of[k]
                        if r >= 0 and (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
                            if parity[r] == 0:
                                touched[nt] = r
                                nt += 1
                            parity[r] ^= 1
                for t in range(nt):
                    if parity[touched[t]] == 1:
                        near = True
                    parity[touched[t]] = 0
            if near:
                hits += 1
        out[b, 0] = pairs
        out[b, 1] = hits


def _segment_grids(segs, off):
    """Per environment, a grid of its edges (indices local to the environment), concatenated:
    (meta (B, 5), start, start offsets (B+1,), items, item offsets (B+1,))."""
    metas, starts, items, so, io = [], [], [], [0], [0]
    for b in range(len(off) - 1):
        meta, start, it = segment_grid(np.ascontiguousarray(segs[off[b]:off[b + 1]]), SEG_CELL)
        metas.append(meta)
        starts.append(start)
        items.append(it)
        so.append(so[-1] + len(start))
        io.append(io[-1] + len(it))
    return np.stack(metas), np.concatenate(starts), np.asarray(so, np.int64), np.concatenate(items), np.asarray(io, np.int64)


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
        self.grids = _segment_grids(self.segs, self.off)

    def step(self, x: np.ndarray, active: np.ndarray | None = None, heading: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) counts for one snapshot x (B, N, 2); a disk has no use for ``heading``."""
        x = np.ascontiguousarray(x, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.zeros((len(x), 2), np.int64)
        _batch_collisions(x, np.zeros(x.shape[:2]), active, self.segs, self.off, self.ring_of, self.radius, 0.0, 0.0, self.tol, out,
                          x.shape[1] >= GRID_FROM, self.grids, int(self.ring_of.max()) + 1)
        return out


class RectCollisionJudge:
    """``CollisionJudge`` for oriented rectangles (cars), judged exactly on the rectangles."""

    def __init__(self, maps, length: float, width: float, tol: float = 1e-6):
        self.segs, self.ring_of, self.off = _segments(maps)
        self.hl, self.hw, self.tol = length / 2, width / 2, float(tol)
        self.grids = _segment_grids(self.segs, self.off)

    def step(self, x: np.ndarray, active: np.ndarray | None = None, heading: np.ndarray | None = None) -> np.ndarray:
        """(B, 2) counts for one snapshot: centres x (B, N, 2), headings (B, N)."""
        x = np.ascontiguousarray(x, np.float64)
        heading = np.ascontiguousarray(np.zeros(x.shape[:2]) if heading is None else heading, np.float64)
        active = np.ones(len(x), np.bool_) if active is None else np.asarray(active, np.bool_)
        out = np.zeros((len(x), 2), np.int64)
        _batch_collisions(x, heading, active, self.segs, self.off, self.ring_of, 0.0, self.hl, self.hw, self.tol, out,
                          x.shape[1] >= GRID_FROM, self.grids, int(self.ring_of.max()) + 1)
        return out


