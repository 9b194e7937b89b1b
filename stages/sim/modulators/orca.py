"""ORCA velocity modulation M (van den Berg et al., "Reciprocal n-body collision avoidance").

Laid out like RVO2: the three small linear programs are free functions; each
agent builds its obstacle half-planes first, then one half-plane per
neighbouring agent, and solves for the velocity closest to its preferred one.
All new velocities come from one snapshot of positions and velocities; the
caller integrates. Compiled with numba (the per-agent programs are short
sequential loops that numpy cannot batch), batched over environments.

Shapes (B environments, N agents each, V obstacle vertices over all of them):
    pos, vel, pref: (B, N, 2)
    obstacles: see ``ObstacleSet``; one CSR slice of vertices per environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from stages.sim.modulators.base import Modulator, Snapshot

EPS = 1e-5  # RVO2's RVO_EPSILON: the one tolerance of every test below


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


def compute_velocities(pos, vel, pref, obstacles: ObstacleSet, p: OrcaParams, active=None) -> np.ndarray:
    """New velocities of all agents of all environments (one snapshot).

    ``active`` (B, N) bool: inactive agents are ignored as neighbours and keep
    velocity zero (used for padded batches).
    """
    pos = np.ascontiguousarray(pos, np.float64)
    if active is None:
        active = np.ones(pos.shape[:2], np.bool_)
    out = np.zeros_like(pos)
    _batch(
        pos, np.ascontiguousarray(vel, np.float64), np.ascontiguousarray(pref, np.float64), active, out,
        obstacles.point, obstacles.unit_dir, obstacles.convex, obstacles.next, obstacles.prev, obstacles.env_offsets,
        p.radius, p.max_speed, p.time_step, p.time_horizon, p.time_horizon_obst, p.neighbor_dist, p.max_neighbors,
    )
    return out


@nb.njit(cache=True, inline="always")
def _det(ax, ay, bx, by):
    return ax * by - ay * bx


@nb.njit(cache=True)
def linear_program1(lines, line_no, radius, opt, direction_opt, result):
    """Optimize on line ``line_no`` subject to lines[:line_no] and the speed circle."""
    px, py, dx, dy = lines[line_no, 0], lines[line_no, 1], lines[line_no, 2], lines[line_no, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False  # the speed circle fully invalidates this line
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        qx, qy, ex, ey = lines[i, 0], lines[i, 1], lines[i, 2], lines[i, 3]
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
        if _det(lines[i, 2], lines[i, 3], lines[i, 0] - result[0], lines[i, 1] - result[1]) > 0.0:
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
        px, py, dx, dy = lines[i, 0], lines[i, 1], lines[i, 2], lines[i, 3]
        if _det(dx, dy, px - result[0], py - result[1]) > distance:
            proj[:n_obst] = lines[:n_obst]
            k = n_obst
            for j in range(n_obst, i):
                qx, qy, ex, ey = lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3]
                determinant = _det(dx, dy, ex, ey)
                if abs(determinant) <= EPS:
                    if dx * ex + dy * ey > 0.0:
                        continue  # same direction: line j adds nothing
                    proj[k, 0] = 0.5 * (px + qx)
                    proj[k, 1] = 0.5 * (py + qy)
                else:
                    s = _det(ex, ey, px - qx, py - qy) / determinant
                    proj[k, 0] = px + s * dx
                    proj[k, 1] = py + s * dy
                ux, uy = ex - dx, ey - dy
                n = np.sqrt(ux * ux + uy * uy)
                proj[k, 2], proj[k, 3] = ux / n, uy / n
                k += 1
            tmp[0], tmp[1] = result[0], result[1]
            opt[0], opt[1] = -dy, dx
            if linear_program2(proj, k, radius, opt, True, result) < k:
                # Only floating-point error can get here: result was feasible already.
                result[0], result[1] = tmp[0], tmp[1]
            distance = _det(dx, dy, px - result[0], py - result[1])


@nb.njit(cache=True)
def _obstacle_lines(px, py, vx, vy, radius, inv_tau_o, vo, ve, vp, vdir, vconv, vnext, vprev, range_sq, lines, ids, dists):
    """Append obstacle half-planes of one agent to ``lines``; returns their count."""
    # Neighbouring edges the agent faces (it is to their right), nearest first.
    m = 0
    for i in range(vo, ve):
        j = vnext[i]
        ax, ay, bx, by = vp[i, 0], vp[i, 1], vp[j, 0], vp[j, 1]
        left = _det(ax - px, ay - py, bx - px, by - py)  # > 0: agent left of edge a->b
        if left >= 0.0:
            continue
        ex, ey = bx - ax, by - ay
        s = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
        s = min(max(s, 0.0), 1.0)
        qx, qy = ax + s * ex - px, ay + s * ey - py
        d = qx * qx + qy * qy
        if d >= range_sq:
            continue
        k = m
        while k > 0 and dists[k - 1] > d:
            dists[k] = dists[k - 1]
            ids[k] = ids[k - 1]
            k -= 1
        dists[k] = d
        ids[k] = i
        m += 1
    n = 0
    r2 = radius * radius
    for q in range(m):
        o1 = ids[q]
        o2 = vnext[o1]
        r1x, r1y = vp[o1, 0] - px, vp[o1, 1] - py
        r2x, r2y = vp[o2, 0] - px, vp[o2, 1] - py
        covered = False
        for k in range(n):
            lpx, lpy, ldx, ldy = lines[k, 0], lines[k, 1], lines[k, 2], lines[k, 3]
            if (_det(inv_tau_o * r1x - lpx, inv_tau_o * r1y - lpy, ldx, ldy) - inv_tau_o * radius >= -EPS
                    and _det(inv_tau_o * r2x - lpx, inv_tau_o * r2y - lpy, ldx, ldy) - inv_tau_o * radius >= -EPS):
                covered = True
                break
        if covered:
            continue
        d1 = r1x * r1x + r1y * r1y
        d2 = r2x * r2x + r2y * r2y
        ox, oy = vp[o2, 0] - vp[o1, 0], vp[o2, 1] - vp[o1, 1]
        s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
        lx, ly = -r1x - s * ox, -r1y - s * oy
        dline = lx * lx + ly * ly
        if s < 0.0 and d1 <= r2:
            if vconv[o1]:  # collision with the left vertex
                nrm = np.sqrt(d1)
                lines[n, 0], lines[n, 1], lines[n, 2], lines[n, 3] = 0.0, 0.0, -r1y / nrm, r1x / nrm
                n += 1
            continue
        elif s > 1.0 and d2 <= r2:
            if vconv[o2] and _det(r2x, r2y, vdir[o2, 0], vdir[o2, 1]) >= 0.0:  # right vertex
                nrm = np.sqrt(d2)
                lines[n, 0], lines[n, 1], lines[n, 2], lines[n, 3] = 0.0, 0.0, -r2y / nrm, r2x / nrm
                n += 1
            continue
        elif s >= 0.0 and s < 1.0 and dline <= r2:  # collision with the edge
            lines[n, 0], lines[n, 1], lines[n, 2], lines[n, 3] = 0.0, 0.0, -vdir[o1, 0], -vdir[o1, 1]
            n += 1
            continue
        # No collision: legs of the velocity obstacle.
        same = False
        if s < 0.0 and dline <= r2:
            if not vconv[o1]:
                continue  # seen obliquely through a non-convex vertex: the neighbour edge handles it
            o2 = o1
            same = True
            leg = np.sqrt(d1 - r2)
            llx, lly = (r1x * leg - r1y * radius) / d1, (r1x * radius + r1y * leg) / d1
            rlx, rly = (r1x * leg + r1y * radius) / d1, (-r1x * radius + r1y * leg) / d1
        elif s > 1.0 and dline <= r2:
            if not vconv[o2]:
                continue
            o1 = o2
            same = True
            leg = np.sqrt(d2 - r2)
            llx, lly = (r2x * leg - r2y * radius) / d2, (r2x * radius + r2y * leg) / d2
            rlx, rly = (r2x * leg + r2y * radius) / d2, (-r2x * radius + r2y * leg) / d2
        else:
            if vconv[o1]:
                leg = np.sqrt(d1 - r2)
                llx, lly = (r1x * leg - r1y * radius) / d1, (r1x * radius + r1y * leg) / d1
            else:
                llx, lly = -vdir[o1, 0], -vdir[o1, 1]
            if vconv[o2]:
                leg = np.sqrt(d2 - r2)
                rlx, rly = (r2x * leg + r2y * radius) / d2, (-r2x * radius + r2y * leg) / d2
            else:
                rlx, rly = vdir[o1, 0], vdir[o1, 1]
        # A leg through a convex vertex never points into the neighbouring edge;
        # it is replaced by that edge's cut-off line, and then adds no constraint itself.
        left_foreign = False
        right_foreign = False
        lnb = vprev[o1]
        if vconv[o1] and _det(llx, lly, -vdir[lnb, 0], -vdir[lnb, 1]) >= 0.0:
            llx, lly = -vdir[lnb, 0], -vdir[lnb, 1]
            left_foreign = True
        if vconv[o2] and _det(rlx, rly, vdir[o2, 0], vdir[o2, 1]) <= 0.0:
            rlx, rly = vdir[o2, 0], vdir[o2, 1]
            right_foreign = True
        lcx, lcy = inv_tau_o * (vp[o1, 0] - px), inv_tau_o * (vp[o1, 1] - py)
        rcx, rcy = inv_tau_o * (vp[o2, 0] - px), inv_tau_o * (vp[o2, 1] - py)
        cvx, cvy = rcx - lcx, rcy - lcy
        if same:
            t = 0.5
        else:
            t = ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * llx + (vy - lcy) * lly
        t_right = (vx - rcx) * rlx + (vy - rcy) * rly
        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            wx, wy = vx - lcx, vy - lcy  # left cut-off circle
            wl = np.sqrt(wx * wx + wy * wy)
            ux, uy = wx / wl, wy / wl
            lines[n, 0], lines[n, 1] = lcx + radius * inv_tau_o * ux, lcy + radius * inv_tau_o * uy
            lines[n, 2], lines[n, 3] = uy, -ux
            n += 1
            continue
        elif t > 1.0 and t_right < 0.0:
            wx, wy = vx - rcx, vy - rcy  # right cut-off circle
            wl = np.sqrt(wx * wx + wy * wy)
            ux, uy = wx / wl, wy / wl
            lines[n, 0], lines[n, 1] = rcx + radius * inv_tau_o * ux, rcy + radius * inv_tau_o * uy
            lines[n, 2], lines[n, 3] = uy, -ux
            n += 1
            continue
        inf = np.inf
        if t < 0.0 or t > 1.0 or same:
            dcut = inf
        else:
            qx, qy = vx - (lcx + t * cvx), vy - (lcy + t * cvy)
            dcut = qx * qx + qy * qy
        if t_left < 0.0:
            dleft = inf
        else:
            qx, qy = vx - (lcx + t_left * llx), vy - (lcy + t_left * lly)
            dleft = qx * qx + qy * qy
        if t_right < 0.0:
            dright = inf
        else:
            qx, qy = vx - (rcx + t_right * rlx), vy - (rcy + t_right * rly)
            dright = qx * qx + qy * qy
        if dcut <= dleft and dcut <= dright:  # cut-off line
            ddx, ddy = -vdir[o1, 0], -vdir[o1, 1]
            lines[n, 0], lines[n, 1] = lcx + radius * inv_tau_o * -ddy, lcy + radius * inv_tau_o * ddx
        elif dleft <= dright:  # left leg
            if left_foreign:
                continue
            ddx, ddy = llx, lly
            lines[n, 0], lines[n, 1] = lcx + radius * inv_tau_o * -ddy, lcy + radius * inv_tau_o * ddx
        else:  # right leg
            if right_foreign:
                continue
            ddx, ddy = -rlx, -rly
            lines[n, 0], lines[n, 1] = rcx + radius * inv_tau_o * -ddy, rcy + radius * inv_tau_o * ddx
        lines[n, 2], lines[n, 3] = ddx, ddy
        n += 1
    return n


@nb.njit(cache=True)
def _agent_line(px, py, vx, vy, ox, oy, ovx, ovy, combined, inv_tau, inv_dt, line):
    """The ORCA half-plane induced by one neighbour (each agent takes half the avoidance)."""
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
            leg = np.sqrt(dist_sq - c2)
            if _det(rx, ry, wx, wy) > 0.0:
                dx, dy = (rx * leg - ry * combined) / dist_sq, (rx * combined + ry * leg) / dist_sq
            else:
                dx, dy = -(rx * leg + ry * combined) / dist_sq, -(-rx * combined + ry * leg) / dist_sq
            dot2 = wvx * dx + wvy * dy
            uvx, uvy = dot2 * dx - wvx, dot2 * dy - wvy
    else:  # already overlapping: resolve within one time step
        wx, wy = wvx - inv_dt * rx, wvy - inv_dt * ry
        wl = np.sqrt(wx * wx + wy * wy)
        ux, uy = wx / wl, wy / wl
        dx, dy = uy, -ux
        s = combined * inv_dt - wl
        uvx, uvy = s * ux, s * uy
    line[0], line[1], line[2], line[3] = vx + 0.5 * uvx, vy + 0.5 * uvy, dx, dy


@nb.njit(cache=True)
def _batch(pos, vel, pref, active, out, vp, vdir, vconv, vnext, vprev, voff,
           radius, max_speed, dt, tau, tau_o, neighbor_dist, max_neighbors):
    B, N = pos.shape[0], pos.shape[1]
    max_v = 0
    for b in range(B):
        max_v = max(max_v, voff[b + 1] - voff[b])
    L = max_v + max_neighbors + 1
    lines = np.empty((L, 4))
    proj = np.empty((L, 4))
    ids = np.empty(max_v + 1, np.int64)
    dists = np.empty(max_v + 1)
    nb_ids = np.empty(max_neighbors + 1, np.int64)
    nb_d = np.empty(max_neighbors + 1)
    result = np.empty(2)
    opt = np.empty(2)
    inv_tau_o = 1.0 / tau_o
    inv_tau = 1.0 / tau
    inv_dt = 1.0 / dt
    range_o = tau_o * max_speed + radius
    nd2 = neighbor_dist * neighbor_dist
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            px, py, vx, vy = pos[b, i, 0], pos[b, i, 1], vel[b, i, 0], vel[b, i, 1]
            n_obst = _obstacle_lines(px, py, vx, vy, radius, inv_tau_o, voff[b], voff[b + 1], vp, vdir, vconv,
                                     vnext, vprev, range_o * range_o, lines, ids, dists)
            # Nearest max_neighbors agents within neighbor_dist (local sensing only).
            m = 0
            for j in range(N):
                if j == i or not active[b, j]:
                    continue
                dx, dy = pos[b, j, 0] - px, pos[b, j, 1] - py
                d = dx * dx + dy * dy
                if d >= nd2:
                    continue
                if m == max_neighbors and d >= nb_d[m - 1]:
                    continue
                k = min(m, max_neighbors - 1) if m == max_neighbors else m
                if m < max_neighbors:
                    m += 1
                while k > 0 and nb_d[k - 1] > d:
                    nb_d[k] = nb_d[k - 1]
                    nb_ids[k] = nb_ids[k - 1]
                    k -= 1
                nb_d[k] = d
                nb_ids[k] = j
            n = n_obst
            for q in range(m):
                j = nb_ids[q]
                _agent_line(px, py, vx, vy, pos[b, j, 0], pos[b, j, 1], vel[b, j, 0], vel[b, j, 1],
                            2.0 * radius, inv_tau, inv_dt, lines[n])
                n += 1
            opt[0], opt[1] = pref[b, i, 0], pref[b, i, 1]
            fail = linear_program2(lines, n, max_speed, opt, False, result)
            if fail < n:
                linear_program3(lines, n, n_obst, fail, max_speed, result, proj)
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
        return compute_velocities(snapshot.position, snapshot.velocity, preferred, self.obstacles, self.params, active=snapshot.active)
