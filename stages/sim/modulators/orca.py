"""ORCA velocity modulation M (van den Berg et al., "Reciprocal n-body collision avoidance").

Laid out like RVO2 (Agent.cc): the three small linear programs are free
functions; each agent queries its neighbours (obstacle edges in range and the
nearest agents, both nearest first), builds its obstacle half-planes first,
then one half-plane per neighbouring agent, and solves for the velocity
closest to its preferred one. All new velocities come from one snapshot of
positions and velocities; the caller integrates. Compiled with numba (the
per-agent programs are short sequential loops that numpy cannot batch),
batched over environments.

A half-plane ("line") is a row of 4 floats: a point on it (PX, PY) and its unit
direction (DX, DY); the permitted velocities lie on its left. The obstacle cases of
computeNewVelocity are small helpers that take and return scalars (a line as a tuple):
each array handed to a numba function costs reference counting that numba cannot
always prune, so per edge only the helpers that read or write the lines take an array.

Shapes (B environments, N agents each, V obstacle vertices over all of them):
    pos, vel, pref: (B, N, 2); radius: (B, N), each agent's planning radius
    obstacles: see ``ObstacleSet``; one CSR slice of vertices per environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from stages.geometry.spatial import CROWD, cell_range, insert_nearest, keep_nearest, offer_cell, point_grid, segment_grid
from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.contact import separate

EPS = 1e-5  # RVO2's RVO_EPSILON: the one tolerance of every test below
# From this many agents per environment on, neighbours (agents and obstacle edges) come from uniform
# grids (stages/geometry/spatial.py) instead of a scan of all of them: the same neighbours in the same
# order (nearest first, ties by index), so the same velocities; below it the scan is cheaper.
GRID_FROM = CROWD
OBST_CELL = 32.0  # obstacle grid cell (units): about the obstacle range tau_o * speed + r of the paper's settings
PX, PY, DX, DY = 0, 1, 2, 3  # fields of a line (numba freezes module-level ints as constants)


@dataclass
class ObstacleSet:
    """Polygon obstacles of B environments in RVO2's vertex layout.

    Shapes: point (V, 2), unit_dir (V, 2) toward the next vertex, convex (V,),
    next/prev (V,) global vertex indices, env_offsets (B+1,).
    Solid obstacles run counter-clockwise; the enclosing wall runs clockwise.
    """

    point: np.ndarray
    unit_dir: np.ndarray
    convex: np.ndarray
    next: np.ndarray
    prev: np.ndarray
    env_offsets: np.ndarray

    def grids(self) -> tuple:
        """Per environment, a grid of its edges (vertex i to next[i]), concatenated: (meta (B, 5),
        start, start offsets (B+1,), items (global vertex indices), item offsets (B+1,)); built once."""
        if getattr(self, "_grids", None) is None:
            metas, starts, items, so, io = [], [], [], [0], [0]
            for b in range(len(self.env_offsets) - 1):
                lo, hi = self.env_offsets[b], self.env_offsets[b + 1]
                segs = np.concatenate([self.point[lo:hi], self.point[self.next[lo:hi]]], axis=1)
                meta, start, it = segment_grid(np.ascontiguousarray(segs, np.float64), OBST_CELL)
                metas.append(meta)
                starts.append(start)
                items.append(it + lo)
                so.append(so[-1] + len(start))
                io.append(io[-1] + len(it))
            self._grids = (np.stack(metas) if metas else np.zeros((0, 5)), np.concatenate(starts) if starts else np.zeros(0, np.int64),
                           np.asarray(so, np.int64), np.concatenate(items) if items else np.zeros(0, np.int64), np.asarray(io, np.int64))
        return self._grids

    @staticmethod
    def build(envs: list[list[np.ndarray]]) -> "ObstacleSet":
        """``envs[b]`` is a list of rings (n, 2); each ring becomes one obstacle."""
        pts, nxt, prv, offsets = [], [], [], [0]
        start = 0
        for rings in envs:
            for r in rings:
                n = len(r)
                idx = np.arange(n) + start
                pts.append(np.asarray(r, np.float64))
                nxt.append(np.roll(idx, -1))
                prv.append(np.roll(idx, 1))
                start += n
            offsets.append(start)
        point = np.concatenate(pts) if pts else np.zeros((0, 2))
        nxt = np.concatenate(nxt).astype(np.int64) if nxt else np.zeros(0, np.int64)
        prv = np.concatenate(prv).astype(np.int64) if prv else np.zeros(0, np.int64)
        d = point[nxt] - point
        unit = d / np.linalg.norm(d, axis=1, keepdims=True)
        a, b, c = point[prv], point, point[nxt]
        convex = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) >= 0
        return ObstacleSet(point, unit, convex, nxt, prv, np.asarray(offsets, np.int64))


@dataclass
class OrcaParams:
    radius: float
    max_speed: float
    time_step: float = 1.0
    time_horizon: float = 10.0
    time_horizon_obst: float = 5.0
    neighbor_dist: float = 80.0
    max_neighbors: int = 10


def compute_velocities(pos, vel, pref, obstacles: ObstacleSet, p: OrcaParams, active=None, radius=None, speed_limit=None) -> np.ndarray:
    """New velocities of all agents of all environments (one snapshot).

    ``active`` (B, N) bool: inactive agents are ignored as neighbours and keep
    velocity zero (used for padded batches). ``radius`` (B, N): each agent's
    planning radius (default ``p.radius`` for all); a pair of agents keeps
    the sum of their radii apart, an agent and an obstacle the agent's own.
    ``speed_limit`` (B, N): each agent's own speed bound in its linear program
    (default ``p.max_speed``; at most it: neighbour ranges assume ``p.max_speed``).
    """
    pos = np.ascontiguousarray(pos, np.float64)
    if active is None:
        active = np.ones(pos.shape[:2], np.bool_)
    radius = np.full(pos.shape[:2], p.radius) if radius is None else np.ascontiguousarray(radius, np.float64)
    limit = np.full(pos.shape[:2], p.max_speed) if speed_limit is None else np.ascontiguousarray(speed_limit, np.float64)
    out = np.zeros_like(pos)
    use_grid = pos.shape[1] >= GRID_FROM
    _batch(
        pos, np.ascontiguousarray(vel, np.float64), np.ascontiguousarray(pref, np.float64), np.ascontiguousarray(active, np.bool_),
        radius, limit, out,
        obstacles.point, obstacles.unit_dir, obstacles.convex, obstacles.next, obstacles.prev, obstacles.env_offsets,
        p.max_speed, p.time_step, p.time_horizon, p.time_horizon_obst, p.neighbor_dist, p.max_neighbors,
        use_grid, obstacles.grids() if use_grid else _NO_GRIDS,
    )
    return out


_NO_GRIDS = (np.zeros((0, 5)), np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(1, np.int64))


@nb.njit(cache=True, inline="always")
def _det(ax, ay, bx, by):
    """RVO2's det(a, b) (Vector2.h): > 0 when b points to the left of a."""
    return ax * by - ay * bx


@nb.njit(cache=True, inline="always")
def _set_line(lines, k, px, py, dx, dy):
    """orcaLines_.push_back(line): row ``k`` of ``lines`` becomes point p, direction d."""
    lines[k, PX], lines[k, PY], lines[k, DX], lines[k, DY] = px, py, dx, dy


@nb.njit(cache=True)
def linear_program1(lines, line_no, radius, opt, direction_opt, result):
    """Optimize on line ``line_no`` subject to lines[:line_no] and the speed circle."""
    px, py, dx, dy = lines[line_no, PX], lines[line_no, PY], lines[line_no, DX], lines[line_no, DY]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False  # the speed circle fully invalidates this line
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        qx, qy, ex, ey = lines[i, PX], lines[i, PY], lines[i, DX], lines[i, DY]
        denom = _det(dx, dy, ex, ey)
        numer = _det(ex, ey, px - qx, py - qy)
        if abs(denom) <= EPS:
            if numer < 0.0:
                return False  # parallel and on the wrong side
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        t = t_right if opt[0] * dx + opt[1] * dy > 0.0 else t_left
    else:
        t = dx * (opt[0] - px) + dy * (opt[1] - py)
        t = min(max(t, t_left), t_right)
    result[0] = px + t * dx
    result[1] = py + t * dy
    return True


@nb.njit(cache=True)
def linear_program2(lines, n_lines, radius, opt, direction_opt, result):
    """Incremental 2-D LP; returns the index of the first infeasible line (n_lines if none)."""
    if direction_opt:
        result[0], result[1] = opt[0] * radius, opt[1] * radius
    elif opt[0] * opt[0] + opt[1] * opt[1] > radius * radius:
        n = np.sqrt(opt[0] * opt[0] + opt[1] * opt[1])
        result[0], result[1] = opt[0] / n * radius, opt[1] / n * radius
    else:
        result[0], result[1] = opt[0], opt[1]
    tmp = np.empty(2)
    for i in range(n_lines):
        if _det(lines[i, DX], lines[i, DY], lines[i, PX] - result[0], lines[i, PY] - result[1]) > 0.0:
            tmp[0], tmp[1] = result[0], result[1]
            if not linear_program1(lines, i, radius, opt, direction_opt, result):
                result[0], result[1] = tmp[0], tmp[1]
                return i
    return n_lines


@nb.njit(cache=True)
def linear_program3(lines, n_lines, n_obst, begin, radius, result, proj):
    """Infeasible case: minimize the largest violation of agent lines, never relaxing obstacle lines."""
    distance = 0.0
    opt = np.empty(2)
    tmp = np.empty(2)
    for i in range(begin, n_lines):
        px, py, dx, dy = lines[i, PX], lines[i, PY], lines[i, DX], lines[i, DY]
        if _det(dx, dy, px - result[0], py - result[1]) > distance:
            proj[:n_obst] = lines[:n_obst]
            k = n_obst
            for j in range(n_obst, i):
                qx, qy, ex, ey = lines[j, PX], lines[j, PY], lines[j, DX], lines[j, DY]
                determinant = _det(dx, dy, ex, ey)
                if abs(determinant) <= EPS:
                    if dx * ex + dy * ey > 0.0:
                        continue  # same direction: line j adds nothing
                    proj[k, PX] = 0.5 * (px + qx)
                    proj[k, PY] = 0.5 * (py + qy)
                else:
                    s = _det(ex, ey, px - qx, py - qy) / determinant
                    proj[k, PX] = px + s * dx
                    proj[k, PY] = py + s * dy
                ux, uy = ex - dx, ey - dy
                n = np.sqrt(ux * ux + uy * uy)
                proj[k, DX], proj[k, DY] = ux / n, uy / n
                k += 1
            tmp[0], tmp[1] = result[0], result[1]
            opt[0], opt[1] = -dy, dx
            if linear_program2(proj, k, radius, opt, True, result) < k:
                # Only floating-point error can get here: result was feasible already.
                result[0], result[1] = tmp[0], tmp[1]
            distance = _det(dx, dy, px - result[0], py - result[1])


@nb.njit(cache=True, inline="always")
def _facing_edge_dist_sq(px, py, ax, ay, bx, by) -> float:
    """The squared distance from the agent at p to the edge a -> b when the edge faces it; inf when the
    agent is on the edge's left (it sees the edge's back, or the agent is inside)."""
    if _det(ax - px, ay - py, bx - px, by - py) >= 0.0:
        return np.inf
    ex, ey = bx - ax, by - ay
    s = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
    s = min(max(s, 0.0), 1.0)
    qx, qy = ax + s * ex - px, ay + s * ey - py
    return qx * qx + qy * qy


@nb.njit(cache=True)
def _obstacle_neighbors(px, py, first_vertex, end_vertex, vp, vnext, range_sq, ids, dists):
    """Agent::computeNeighbors, obstacle part (KdTree::computeObstacleNeighbors without the tree):
    the edges closer than sqrt(range_sq) that face the agent, nearest first, into ``ids``;
    returns their count."""
    m = 0
    for i in range(first_vertex, end_vertex):
        j = vnext[i]
        d = _facing_edge_dist_sq(px, py, vp[i, 0], vp[i, 1], vp[j, 0], vp[j, 1])
        if d < range_sq:
            # Agent::insertObstacleNeighbor; one loop with one exit, so numba prunes the reference
            # counting of ids and dists (an early return kept four atomic NRT calls per insertion)
            insert_nearest(ids, dists, m, i, d)
            m += 1
    return m


@nb.njit(cache=True)
def _obstacle_neighbors_grid(px, py, meta, start, items, vp, vnext, range_sq, seen, stamp, ids, dists):
    """``_obstacle_neighbors`` from the environment's edge grid: the same edges in the same order
    (nearest first, ties by vertex index as the scan leaves them); ``seen`` (V,) marks edges already
    looked at for this query with ``stamp`` (an edge spans several cells)."""
    x0, x1, y0, y1 = cell_range(meta, px, py, np.sqrt(range_sq))
    nx = int(meta[3])
    m = 0
    for cy in range(y0, y1 + 1):
        for cx in range(x0, x1 + 1):
            c = cy * nx + cx
            for q in range(start[c], start[c + 1]):
                i = items[q]
                if seen[i] == stamp:
                    continue
                seen[i] = stamp
                j = vnext[i]
                d = _facing_edge_dist_sq(px, py, vp[i, 0], vp[i, 1], vp[j, 0], vp[j, 1])
                if d < range_sq:
                    insert_nearest(ids, dists, m, i, d)
                    m += 1
    return m


@nb.njit(cache=True)
def _agent_neighbors_grid(pos, i, meta, start, items, neighbor_dist, max_neighbors, ids, dists):
    """``_agent_neighbors`` from a grid of the active agents (cells of at least ``neighbor_dist``):
    the same neighbours in the same order (nearest first, ties by index)."""
    if max_neighbors == 0:
        return 0
    px, py = pos[i, 0], pos[i, 1]
    range_sq = neighbor_dist * neighbor_dist
    x0, x1, y0, y1 = cell_range(meta, px, py, neighbor_dist)
    nx = int(meta[3])
    m = 0
    for cy in range(y0, y1 + 1):
        for cx in range(x0, x1 + 1):
            m = offer_cell(pos, start, items, cy * nx + cx, px, py, i, range_sq, ids, dists, m, max_neighbors)
    return m


@nb.njit(cache=True)
def _agent_neighbors(pos, active, i, range_sq, max_neighbors, ids, dists):
    """Agent::computeNeighbors, agent part (KdTree::computeAgentNeighbors without the tree):
    the other active agents of one environment closer than sqrt(range_sq), nearest first,
    at most ``max_neighbors`` (local sensing only), into ``ids``; returns their count."""
    if max_neighbors == 0:
        return 0
    px, py = pos[i, 0], pos[i, 1]
    m = 0
    for j in range(pos.shape[0]):
        if j == i or not active[j]:
            continue
        dx, dy = pos[j, 0] - px, pos[j, 1] - py
        d = dx * dx + dy * dy
        if d < range_sq:
            m = keep_nearest(ids, dists, m, max_neighbors, j, d)
    return m


@nb.njit(cache=True, inline="always")
def _edge_from_agent(ax, ay, bx, by, px, py):
    """computeNewVelocity, the edge a -> b seen from the agent at p: the vertices' relative
    positions r1, r2 and squared distances, where the agent projects on the edge (s: 0 at
    a, 1 at b) and its squared distance to the edge's line."""
    r1x, r1y = ax - px, ay - py
    r2x, r2y = bx - px, by - py
    ox, oy = bx - ax, by - ay
    s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
    lx, ly = -r1x - s * ox, -r1y - s * oy
    return r1x, r1y, r2x, r2y, r1x * r1x + r1y * r1y, r2x * r2x + r2y * r2y, s, lx * lx + ly * ly


@nb.njit(cache=True, inline="always")
def _already_covered(lines, n, r1x, r1y, r2x, r2y, radius, inv_tau_o):
    """computeNewVelocity, "already taken care of by previously constructed obstacle ORCA
    lines": both cut-off centres of the edge lie at least the agent's radius beyond one of
    the first ``n`` lines."""
    for k in range(n):
        lpx, lpy, ldx, ldy = lines[k, PX], lines[k, PY], lines[k, DX], lines[k, DY]
        if (_det(inv_tau_o * r1x - lpx, inv_tau_o * r1y - lpy, ldx, ldy) - inv_tau_o * radius >= -EPS
                and _det(inv_tau_o * r2x - lpx, inv_tau_o * r2y - lpy, ldx, ldy) - inv_tau_o * radius >= -EPS):
            return True
    return False


@nb.njit(cache=True, inline="always")
def _collision(r1x, r1y, r2x, r2y, dist_sq1, dist_sq2, s, dist_sq_line, radius_sq, convex1, convex2,
               dir1x, dir1y, dir2x, dir2y):
    """computeNewVelocity, "Check for collisions": the agent already overlaps the edge
    (vertex 1 -> vertex 2, dir1/dir2 the directions of the edges leaving them). Returns
    (1, d) for a line through the origin of direction d, (0, _) when the edge adds no line,
    or (-1, _) when there is no collision (go on to the legs).

    The segment case takes s == 1 (the agent square on to the end vertex) too, as current
    RVO2 (the copy pyrvo builds) does: older RVO2 releases test s < 1 and leave it to the
    legs, whose sqrt(dist_sq2 - radius_sq) is NaN there, and a NaN line, never violated,
    is never enforced: the agent could move into the edge.
    """
    if s < 0.0 and dist_sq1 <= radius_sq:
        if convex1:  # a non-convex vertex is covered by its neighbouring edge
            nrm = np.sqrt(dist_sq1)
            return 1, -r1y / nrm, r1x / nrm
        return 0, 0.0, 0.0
    if s > 1.0 and dist_sq2 <= radius_sq:
        # Non-convex, or facing the next edge, which then covers it: nothing here.
        if convex2 and _det(r2x, r2y, dir2x, dir2y) >= 0.0:
            nrm = np.sqrt(dist_sq2)
            return 1, -r2y / nrm, r2x / nrm
        return 0, 0.0, 0.0
    if s >= 0.0 and s <= 1.0 and dist_sq_line <= radius_sq:
        return 1, -dir1x, -dir1y
    return -1, 0.0, 0.0


@nb.njit(cache=True, inline="always")
def _left_leg(rx, ry, dist_sq, radius):
    """Agent.cc's leftLegDirection: unit direction of the left tangent from the agent to the
    disc of ``radius`` around relative position r."""
    leg = np.sqrt(dist_sq - radius * radius)
    return (rx * leg - ry * radius) / dist_sq, (rx * radius + ry * leg) / dist_sq


@nb.njit(cache=True, inline="always")
def _right_leg(rx, ry, dist_sq, radius):
    """Agent.cc's rightLegDirection: as ``_left_leg``, the right tangent."""
    leg = np.sqrt(dist_sq - radius * radius)
    return (rx * leg + ry * radius) / dist_sq, (-rx * radius + ry * leg) / dist_sq


@nb.njit(cache=True, inline="always")
def _legs(o1, o2, r1x, r1y, r2x, r2y, dist_sq1, dist_sq2, s, dist_sq_line, radius, convex1, convex2, dir1x, dir1y):
    """computeNewVelocity, "No collision. Compute legs": the left and right legs of the
    velocity obstacle of edge o1 -> o2. Seen obliquely, both legs come from one vertex
    (then the returned o1 == o2); a non-convex vertex's leg extends the cut-off line.
    Returns (keep, o1, o2, left leg, right leg); keep is False when the edge is seen
    obliquely through a non-convex vertex (the neighbouring edge handles it)."""
    radius_sq = radius * radius
    if s < 0.0 and dist_sq_line <= radius_sq:
        llx, lly = _left_leg(r1x, r1y, dist_sq1, radius)
        rlx, rly = _right_leg(r1x, r1y, dist_sq1, radius)
        return convex1, o1, o1, llx, lly, rlx, rly
    if s > 1.0 and dist_sq_line <= radius_sq:
        llx, lly = _left_leg(r2x, r2y, dist_sq2, radius)
        rlx, rly = _right_leg(r2x, r2y, dist_sq2, radius)
        return convex2, o2, o2, llx, lly, rlx, rly
    if convex1:
        llx, lly = _left_leg(r1x, r1y, dist_sq1, radius)
    else:
        llx, lly = -dir1x, -dir1y
    if convex2:
        rlx, rly = _right_leg(r2x, r2y, dist_sq2, radius)
    else:
        rlx, rly = dir1x, dir1y
    return True, o1, o2, llx, lly, rlx, rly


@nb.njit(cache=True, inline="always")
def _foreign_legs(llx, lly, rlx, rly, convex1, convex2, back_x, back_y, dir2x, dir2y):
    """computeNewVelocity, "Legs can never point into neighboring edge when convex vertex":
    such a leg is replaced by the neighbouring edge (back: the edge arriving at the left
    vertex, reversed; dir2: the edge leaving the right vertex) and marked foreign (a
    velocity projected on it adds no constraint: that edge's own line does).
    Returns (left leg, left foreign, right leg, right foreign)."""
    left_foreign = convex1 and _det(llx, lly, back_x, back_y) >= 0.0
    if left_foreign:
        llx, lly = back_x, back_y
    right_foreign = convex2 and _det(rlx, rly, dir2x, dir2y) <= 0.0
    if right_foreign:
        rlx, rly = dir2x, dir2y
    return llx, lly, left_foreign, rlx, rly, right_foreign


@nb.njit(cache=True, inline="always")
def _cutoff_circle_line(vx, vy, cx, cy, scaled_radius):
    """computeNewVelocity, "Project on left / right cut-off circle" (centre c, radius
    ``scaled_radius`` = radius / time_horizon_obst): the tangent where v - c leaves it."""
    wx, wy = vx - cx, vy - cy
    wl = np.sqrt(wx * wx + wy * wy)
    ux, uy = wx / wl, wy / wl
    return cx + scaled_radius * ux, cy + scaled_radius * uy, uy, -ux


@nb.njit(cache=True, inline="always")
def _offset_line(cx, cy, dx, dy, scaled_radius):
    """computeNewVelocity, "Project on cut-off line / left leg / right leg": the line of
    direction d through centre c, moved ``scaled_radius`` to its left."""
    return cx + scaled_radius * -dy, cy + scaled_radius * dx, dx, dy


@nb.njit(cache=True, inline="always")
def _dist_sq_to(vx, vy, cx, cy, t, dx, dy):
    """Squared distance from v to the point c + t d."""
    qx, qy = vx - (cx + t * dx), vy - (cy + t * dy)
    return qx * qx + qy * qy


@nb.njit(cache=True, inline="always")
def _project_on_obstacle(vx, vy, lcx, lcy, rcx, rcy, llx, lly, left_foreign, rlx, rly, right_foreign,
                         one_vertex, edge_dx, edge_dy, scaled_radius):
    """computeNewVelocity, "Project current velocity on velocity obstacle": the line of the
    part of the velocity obstacle (left / right cut-off circle around lc / rc, cut-off line,
    left / right leg) nearest to the current velocity v. ``one_vertex``: both legs come
    from one vertex (lc == rc); edge d: the edge's direction.
    Returns (added, line); added is False on a foreign leg."""
    cvx, cvy = rcx - lcx, rcy - lcy
    if one_vertex:
        t = 0.5
    else:
        t = ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
    t_left = (vx - lcx) * llx + (vy - lcy) * lly
    t_right = (vx - rcx) * rlx + (vy - rcy) * rly
    if (t < 0.0 and t_left < 0.0) or (one_vertex and t_left < 0.0 and t_right < 0.0):
        return (True,) + _cutoff_circle_line(vx, vy, lcx, lcy, scaled_radius)
    if t > 1.0 and t_right < 0.0:
        return (True,) + _cutoff_circle_line(vx, vy, rcx, rcy, scaled_radius)
    d_cutoff = np.inf if t < 0.0 or t > 1.0 or one_vertex else _dist_sq_to(vx, vy, lcx, lcy, t, cvx, cvy)
    d_left = np.inf if t_left < 0.0 else _dist_sq_to(vx, vy, lcx, lcy, t_left, llx, lly)
    d_right = np.inf if t_right < 0.0 else _dist_sq_to(vx, vy, rcx, rcy, t_right, rlx, rly)
    if d_cutoff <= d_left and d_cutoff <= d_right:
        return (True,) + _offset_line(lcx, lcy, -edge_dx, -edge_dy, scaled_radius)
    if d_left <= d_right:
        return (not left_foreign,) + _offset_line(lcx, lcy, llx, lly, scaled_radius)
    return (not right_foreign,) + _offset_line(rcx, rcy, -rlx, -rly, scaled_radius)


@nb.njit(cache=True)
def _obstacle_lines(lines, ids, m, px, py, vx, vy, radius, inv_tau_o, vp, vdir, vconv, vnext, vprev):
    """computeNewVelocity, "Create obstacle ORCA lines": for the agent at p with velocity v,
    one line per neighbouring edge ``ids[:m]`` (nearest first) that earlier lines do not
    cover, into ``lines``; returns their count."""
    n = 0
    for q in range(m):
        o1 = ids[q]
        o2 = vnext[o1]
        r1x, r1y, r2x, r2y, d1, d2, s, d_line = _edge_from_agent(vp[o1, 0], vp[o1, 1], vp[o2, 0], vp[o2, 1], px, py)
        if _already_covered(lines, n, r1x, r1y, r2x, r2y, radius, inv_tau_o):
            continue
        hit, dx, dy = _collision(r1x, r1y, r2x, r2y, d1, d2, s, d_line, radius * radius, vconv[o1], vconv[o2],
                                 vdir[o1, 0], vdir[o1, 1], vdir[o2, 0], vdir[o2, 1])
        if hit >= 0:
            if hit:
                _set_line(lines, n, 0.0, 0.0, dx, dy)
                n += 1
            continue
        keep, o1, o2, llx, lly, rlx, rly = _legs(o1, o2, r1x, r1y, r2x, r2y, d1, d2, s, d_line, radius,
                                                  vconv[o1], vconv[o2], vdir[o1, 0], vdir[o1, 1])
        if not keep:
            continue
        back = vprev[o1]
        llx, lly, left_foreign, rlx, rly, right_foreign = _foreign_legs(
            llx, lly, rlx, rly, vconv[o1], vconv[o2], -vdir[back, 0], -vdir[back, 1], vdir[o2, 0], vdir[o2, 1])
        lcx, lcy = inv_tau_o * (vp[o1, 0] - px), inv_tau_o * (vp[o1, 1] - py)
        rcx, rcy = inv_tau_o * (vp[o2, 0] - px), inv_tau_o * (vp[o2, 1] - py)
        added, lpx, lpy, ldx, ldy = _project_on_obstacle(vx, vy, lcx, lcy, rcx, rcy, llx, lly, left_foreign, rlx, rly,
                                                         right_foreign, o1 == o2, vdir[o1, 0], vdir[o1, 1], radius * inv_tau_o)
        if added:
            _set_line(lines, n, lpx, lpy, ldx, ldy)
            n += 1
    return n


@nb.njit(cache=True, inline="always")
def _agent_line(px, py, vx, vy, ox, oy, ovx, ovy, combined, inv_tau, inv_dt):
    """computeNewVelocity, "Create agent ORCA lines": the line (point, direction) for one
    neighbour at o with velocity ov, ``combined`` = the sum of both radii; each agent of
    the pair takes half the avoidance."""
    rx, ry = ox - px, oy - py
    wvx, wvy = vx - ovx, vy - ovy
    dist_sq = rx * rx + ry * ry
    c2 = combined * combined
    if dist_sq > c2:
        wx, wy = wvx - inv_tau * rx, wvy - inv_tau * ry
        wl2 = wx * wx + wy * wy
        dot1 = wx * rx + wy * ry
        if dot1 < 0.0 and dot1 * dot1 > c2 * wl2:  # cut-off circle
            wl = np.sqrt(wl2)
            ux, uy = wx / wl, wy / wl
            dx, dy = uy, -ux
            s = combined * inv_tau - wl
            uvx, uvy = s * ux, s * uy
        else:  # legs
            if _det(rx, ry, wx, wy) > 0.0:
                dx, dy = _left_leg(rx, ry, dist_sq, combined)
            else:
                dx, dy = _right_leg(rx, ry, dist_sq, combined)
                dx, dy = -dx, -dy
            dot2 = wvx * dx + wvy * dy
            uvx, uvy = dot2 * dx - wvx, dot2 * dy - wvy
    else:  # already overlapping: resolve within one time step
        wx, wy = wvx - inv_dt * rx, wvy - inv_dt * ry
        wl = np.sqrt(wx * wx + wy * wy)
        ux, uy = wx / wl, wy / wl
        dx, dy = uy, -ux
        s = combined * inv_dt - wl
        uvx, uvy = s * ux, s * uy
    return vx + 0.5 * uvx, vy + 0.5 * uvy, dx, dy


@nb.njit(cache=True)
def _batch(pos, vel, pref, active, radius, limit, out, vp, vdir, vconv, vnext, vprev, voff,
           max_speed, dt, tau, tau_o, neighbor_dist, max_neighbors, use_grid, ogrids):
    """Agent::computeNeighbors + Agent::computeNewVelocity for every active agent of every
    environment, into ``out``; with ``use_grid`` the neighbours come from grids (``ogrids``:
    ``ObstacleSet.grids``), the same ones."""
    B, N = pos.shape[0], pos.shape[1]
    max_v = 0
    for b in range(B):
        max_v = max(max_v, voff[b + 1] - voff[b])
    L = max_v + max_neighbors + 1
    lines = np.empty((L, 4))
    proj = np.empty((L, 4))
    ids = np.empty(max_v + 1, np.int64)
    dists = np.empty(max_v + 1)
    seen = np.full(vp.shape[0], -1, np.int64)
    stamp = 0
    nb_ids = np.empty(max_neighbors + 1, np.int64)
    nb_d = np.empty(max_neighbors + 1)
    result = np.empty(2)
    opt = np.empty(2)
    inv_tau_o, inv_tau, inv_dt = 1.0 / tau_o, 1.0 / tau, 1.0 / dt
    gmeta, ometa = np.zeros(5), np.zeros(5)
    gstart, gitems, ostart, oitems = np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64)
    for b in range(B):
        if use_grid:
            gmeta, gstart, gitems = point_grid(pos[b], active[b], neighbor_dist)
            ometa = ogrids[0][b]
            ostart = ogrids[1][ogrids[2][b]:ogrids[2][b + 1]]
            oitems = ogrids[3][ogrids[4][b]:ogrids[4][b + 1]]
        for i in range(N):
            if not active[b, i]:
                continue
            px, py, vx, vy, ri = pos[b, i, 0], pos[b, i, 1], vel[b, i, 0], vel[b, i, 1], radius[b, i]
            range_o = tau_o * max_speed + ri
            if use_grid:
                stamp += 1
                m = _obstacle_neighbors_grid(px, py, ometa, ostart, oitems, vp, vnext, range_o * range_o, seen, stamp, ids, dists)
            else:
                m = _obstacle_neighbors(px, py, voff[b], voff[b + 1], vp, vnext, range_o * range_o, ids, dists)
            n_obst = _obstacle_lines(lines, ids, m, px, py, vx, vy, ri, inv_tau_o, vp, vdir, vconv, vnext, vprev)
            n = n_obst
            if use_grid:
                m = _agent_neighbors_grid(pos[b], i, gmeta, gstart, gitems, neighbor_dist, max_neighbors, nb_ids, nb_d)
            else:
                m = _agent_neighbors(pos[b], active[b], i, neighbor_dist * neighbor_dist, max_neighbors, nb_ids, nb_d)
            for q in range(m):
                j = nb_ids[q]
                lpx, lpy, ldx, ldy = _agent_line(px, py, vx, vy, pos[b, j, 0], pos[b, j, 1], vel[b, j, 0], vel[b, j, 1],
                                                 ri + radius[b, j], inv_tau, inv_dt)
                _set_line(lines, n, lpx, lpy, ldx, ldy)
                n += 1
            opt[0], opt[1] = pref[b, i, 0], pref[b, i, 1]
            fail = linear_program2(lines, n, limit[b, i], opt, False, result)
            if fail < n:
                linear_program3(lines, n, n_obst, fail, limit[b, i], result, proj)
            out[b, i, 0], out[b, i, 1] = result[0], result[1]


class OrcaModulator(Modulator):
    """ORCA as the modulator M: obstacles are each map's polygons plus its workspace wall;
    robots plan with their footprint radius plus ``orca.buffer`` (collisions are judged
    on the footprint itself)."""

    name = "orca"

    def __init__(self, obstacles: ObstacleSet, params: OrcaParams, buffer: float):
        self.obstacles, self.params, self.buffer = obstacles, params, buffer

    @staticmethod
    def for_maps(config, maps) -> "OrcaModulator":
        walls = lambda m: np.array([[0, 0], [0, m.height], [m.width, m.height], [m.width, 0]], float)  # clockwise
        oc, sc = config.orca, config.sim
        params = OrcaParams(radius=config.robot.radius + oc.buffer, max_speed=sc.speed, time_step=sc.dt, time_horizon=oc.time_horizon,
                            time_horizon_obst=oc.time_horizon_obst, neighbor_dist=config.scenario.sensing_range,
                            max_neighbors=oc.max_neighbors)
        return OrcaModulator(ObstacleSet.build([[walls(m)] + list(m.obstacles) for m in maps]), params, oc.buffer)

    def modulate(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        v = compute_velocities(snapshot.position, snapshot.velocity, preferred, self.obstacles, self.params,
                               active=snapshot.active, radius=snapshot.radius + self.buffer)
        # what infeasible linear programs conceded in a crowd, taken back: no step makes an overlap (contact.py)
        return separate(snapshot.position, v, snapshot.radius, snapshot.active, self.params.time_step)
