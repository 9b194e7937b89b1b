"""Graph-CAPT (Algorithm 2): the centralized expert the GNN imitates.

Each step, for every robot i and target j, the graph distance e_ij is the
shortest path in the router graph augmented with robot-router and
target-router edges for every visible pair (visibility judged in the space the
robots can actually occupy); the Hungarian method solves Eq. (1) on e_ij; each
robot's control u_i heads for the next position on its assigned path, and ORCA
modulates it (M) before the step.

Choices where the paper is silent (all in ``ExpertConfig``):
* robot and target nodes are path endpoints, never relays: a path never passes
  through another robot's or target's node (robots move; relaying through them
  would make e_ij depend on where unrelated robots happen to be);
* ``direct_edges``: a robot that sees a target may drive straight to it;
* ``lookahead``: the robot heads for the farthest of the next nodes on its path
  that it sees (string pulling, also past a node it does not see); this also moves a robot standing exactly on a
  router on to the next one instead of "heading" to its own position;
* ``reassign_every``: the assignment is recomputed every k steps (paper: 1);
* ``square_weight`` w: the Hungarian method minimizes sum(e + w e^2). With
  plain sums (w = 0, Eq. 1) a robot whose path runs past a robot parked on a
  target ties with handing that target over (the parked robot moving on), and
  the parked robot blocks a narrow passage for good; a small square term (the
  kind C-CAPT's e_k uses) breaks such ties toward the hand-off;
* ``switch_margin``: a new optimum replaces the current assignment only when it
  is that fraction cheaper, so near-ties do not flip every step;
* ``via_hold``: a robot keeps heading for its current router while the path
  through it is at most that much longer than the best one;
* ``handoff_after`` (an extension, 0 disables it): a robot whose cost-to-go has
  not dropped for that many steps while a robot parked on its target sits
  within a few radii swaps targets with it. A parked robot in a one-robot-wide
  passage otherwise blocks the robot behind it for good (ORCA cannot pass it,
  and Eq. 1 is indifferent to the swap, which costs the same).

Router-router edges are the routers file's polylines; their interior vertices
join the graph as pass-through nodes, so each hop is a straight drivable segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from stages.artefacts import MapData, RouterGraph
from stages.geometry import free_space

BIG = 1e12  # finite stand-in for "no path" in the assignment


@nb.njit(cache=True, inline="always")
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@nb.njit(cache=True)
def segment_free(px, py, qx, qy, edges):
    """True if segment p-q touches no blocking edge. Shapes: edges (K, 4)."""
    lox, hix = min(px, qx), max(px, qx)
    loy, hiy = min(py, qy), max(py, qy)
    for k in range(edges.shape[0]):
        ax, ay, bx, by = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
        if max(ax, bx) < lox or min(ax, bx) > hix or max(ay, by) < loy or min(ay, by) > hiy:
            continue
        d1 = _orient(ax, ay, bx, by, px, py)
        d2 = _orient(ax, ay, bx, by, qx, qy)
        if (d1 > 0 and d2 > 0) or (d1 < 0 and d2 < 0):
            continue
        d3 = _orient(px, py, qx, qy, ax, ay)
        d4 = _orient(px, py, qx, qy, bx, by)
        if (d3 > 0 and d4 > 0) or (d3 < 0 and d4 < 0):
            continue
        return False
    return True


@nb.njit(cache=True)
def visibility_matrix(p, q, edges):
    """vis[i, j]: segment p[i]-q[j] is free. Shapes: p (n, 2), q (m, 2) -> (n, m)."""
    out = np.empty((p.shape[0], q.shape[0]), np.bool_)
    for i in range(p.shape[0]):
        for j in range(q.shape[0]):
            out[i, j] = segment_free(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges)
    return out


@nb.njit(cache=True)
def _costs(x, routers, targets, to_target, vis_rr, vis_rt, direct):
    """e[i, j] over the augmented graph and the first node of that path (-1: the target).

    Shapes: x (N, 2), routers (M, 2), to_target (M, N) router -> target graph
    distance, vis_rr (N, M), vis_rt (N, N) -> cost (N, N), via (N, N).
    """
    N, M = x.shape[0], routers.shape[0]
    cost = np.full((N, N), np.inf)
    via = np.full((N, N), -2, np.int64)
    for i in range(N):
        for a in range(M):
            if not vis_rr[i, a]:
                continue
            d = np.sqrt((x[i, 0] - routers[a, 0]) ** 2 + (x[i, 1] - routers[a, 1]) ** 2)
            for j in range(N):
                c = d + to_target[a, j]
                if c < cost[i, j] - 1e-9:
                    cost[i, j] = c
                    via[i, j] = a
        if direct:
            for j in range(N):
                if vis_rt[i, j]:
                    c = np.sqrt((x[i, 0] - targets[j, 0]) ** 2 + (x[i, 1] - targets[j, 1]) ** 2)
                    if c <= cost[i, j] + 1e-9:
                        cost[i, j] = c
                        via[i, j] = -1
    return cost, via


@dataclass
class MapPlan:
    """Per-map static data: blocking edges and the router graph with pass-through nodes.

    Shapes: nodes (G, 2), the first M of which are routers; adjacency as a sparse
    (G, G) matrix of segment lengths; edges (K, 4) of the visibility space.
    """

    nodes: np.ndarray
    n_routers: int
    graph: object
    edges: np.ndarray


def plan_map(m: MapData, g: RouterGraph, radius: float, buffer: float, eps: float = 0.05) -> MapPlan:
    """Visibility space: obstacles grown by the ORCA radius (r + buffer) minus ``eps``,
    so every robot centre ORCA allows lies strictly inside it (see NOTES: grazing)."""
    space = free_space(m.width, m.height, m.obstacles, radius + buffer - eps)
    rings = []
    for part in getattr(space, "geoms", [space]):
        rings += [np.asarray(part.exterior.coords)] + [np.asarray(h.coords) for h in part.interiors]
    edges = np.concatenate([np.concatenate([r[:-1], r[1:]], axis=1) for r in rings])
    nodes = [g.router_positions]
    M = len(g.router_positions)
    rows, cols, w = [], [], []
    nxt = M
    for (a, b), path in zip(g.router_edges, g.edge_paths):
        inner = path[1:-1]
        ids = [int(a)] + list(range(nxt, nxt + len(inner))) + [int(b)]
        nxt += len(inner)
        nodes.append(inner.reshape(-1, 2))
        for u, v, p0, p1 in zip(ids[:-1], ids[1:], path[:-1], path[1:]):
            length = float(np.linalg.norm(p1 - p0))
            rows += [u, v]
            cols += [v, u]
            w += [length, length]
    nodes = np.concatenate(nodes)
    G = len(nodes)
    graph = coo_matrix((w, (rows, cols)), shape=(G, G)).tocsr()
    return MapPlan(nodes, M, graph, np.ascontiguousarray(edges))


class GraphCAPT:
    """Expert controls for one environment with fixed targets."""

    def __init__(self, plan: MapPlan, targets: np.ndarray, speed: float, direct: bool = True, lookahead: int = 8,
                 reassign_every: int = 1, square_weight: float = 0.0, switch_margin: float = 0.0,
                 handoff_after: int = 0, radius: float = 10.0, reach: float = 10.0, via_hold: float = 0.0):
        self.plan, self.targets = plan, np.ascontiguousarray(targets, np.float64)
        self.speed, self.direct, self.lookahead, self.reassign_every = speed, direct, lookahead, reassign_every
        self.square_weight, self.switch_margin = square_weight, switch_margin
        self.handoff_after, self.radius, self.reach, self.via_hold = handoff_after, radius, reach, via_hold
        self.first = None
        self.frozen_until = 0  # a hand-off holds the assignment for a while
        N = len(targets)
        self.best_togo = np.full(N, np.inf)
        self.stalled = np.zeros(N, np.int64)
        G, N, M = len(plan.nodes), len(targets), plan.n_routers
        vis_tr = visibility_matrix(self.targets, plan.nodes[:M], plan.edges)  # (N, M)
        # Directed graph: base nodes both ways, target -> router one way, so a
        # search from target j never enters (relays through) another target.
        t_idx, r_idx = np.nonzero(vis_tr)
        lengths = np.linalg.norm(self.targets[t_idx] - plan.nodes[r_idx], axis=1)
        base = plan.graph.tocoo()
        rows = np.concatenate([base.row, G + t_idx])
        cols = np.concatenate([base.col, r_idx])
        data = np.concatenate([base.data, lengths])
        full = coo_matrix((data, (rows, cols)), shape=(G + N, G + N)).tocsr()
        dist, pred = dijkstra(full, directed=True, indices=np.arange(G, G + N), return_predecessors=True)
        # Distance from node v to target j = distance from target j to v (base edges are symmetric);
        # pred[j, v] is then the next node from v toward target j (G + j: the target itself).
        self.to_target = np.ascontiguousarray(dist[:, :G].T)  # (G, N)
        self.next_hop = pred[:, :G].T  # (G, N)
        self.assignment = None
        self.cost = None
        self.steps = 0
        self.waypoints = None

    def distances(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Graph distances e_ij (N, N) robot -> target, and each path's first node."""
        cost, via, _ = self._distances(x)
        return cost, via

    def _distances(self, x):
        p = self.plan
        vis_rr = visibility_matrix(x, p.nodes[: p.n_routers], p.edges)
        vis_rt = visibility_matrix(x, self.targets, p.edges) if self.direct else np.zeros((len(x), len(x)), np.bool_)
        cost, via = _costs(x, p.nodes[: p.n_routers], self.targets, self.to_target[: p.n_routers], vis_rr, vis_rt, self.direct)
        return cost, via, vis_rr

    def controls(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unmodulated controls u (N, 2) and the assignment (N,) target index of each robot."""
        cost, via, vis_rr = self._distances(x)
        before = None if self.assignment is None else self.assignment.copy()
        if self.assignment is None or (self.steps % self.reassign_every == 0 and self.steps >= self.frozen_until):
            c = np.full_like(cost, BIG)
            f = np.isfinite(cost)
            c[f] = cost[f] + self.square_weight * cost[f] ** 2
            _, cols = linear_sum_assignment(c)
            rows = np.arange(len(x))
            if self.assignment is None or c[rows, cols].sum() < (1 - self.switch_margin) * c[rows, self.assignment].sum():
                changed = self.assignment is None or cols != self.assignment
                self.best_togo = np.where(changed, np.inf, self.best_togo)
                self.assignment = cols
            if self.handoff_after > 0:
                self._handoff(x, cost)
        self.steps += 1
        N = len(x)
        if self.waypoints is None:
            self.waypoints = x.copy()
        if self.first is None:
            self.first = np.full(N, -2)
        for i in range(N):
            j = self.assignment[i]
            first = via[i, j]
            prev = self.first[i]
            if before is not None and before[i] == j and prev >= 0 and first >= 0 and prev != first and vis_rr[i, prev]:
                # Keep heading for the current router while it stays nearly as good:
                # graph distances jump where routers come into or out of sight, and
                # a robot on such a boundary would otherwise flip back and forth.
                if np.linalg.norm(x[i] - self.plan.nodes[prev]) + self.to_target[prev, j] <= cost[i, j] + self.via_hold:
                    first = prev
            if first == -2:
                continue  # sees nothing (not expected inside the free space): keep the last waypoint
            self.first[i] = first
            self.waypoints[i] = self._waypoint(x[i], j, first)
        u = self.waypoints - x
        n = np.linalg.norm(u, axis=1, keepdims=True)
        u = np.where(n > self.speed, u * (self.speed / np.maximum(n, 1e-12)), u)
        return u, self.assignment.copy()

    def _handoff(self, x: np.ndarray, cost: np.ndarray) -> None:
        a = self.assignment
        togo = cost[np.arange(len(x)), a]
        better = togo < self.best_togo - 0.5
        self.stalled = np.where(better, 0, self.stalled + 1)
        self.best_togo = np.minimum(self.best_togo, togo)
        parked = np.linalg.norm(x - self.targets[a], axis=1) < self.reach
        for i in np.flatnonzero((self.stalled > self.handoff_after) & ~parked):
            d = np.linalg.norm(x - x[i], axis=1)
            near = np.flatnonzero(parked & (d < 4 * self.radius))
            if len(near) == 0:
                continue
            k = near[np.argmin(d[near])]
            a[i], a[k] = a[k], a[i]
            self.frozen_until = self.steps + self.handoff_after
            self.stalled[[i, k]] = 0
            self.best_togo[[i, k]] = np.inf
            parked[[i, k]] = False

    def _waypoint(self, xi: np.ndarray, j: int, first: int) -> np.ndarray:
        if first == -1:
            return self.targets[j]
        p = self.plan
        G = len(p.nodes)
        chain = [p.nodes[first]]
        v = first
        for _ in range(self.lookahead):
            v = self.next_hop[v, j]
            if v < 0:
                break
            if v >= G:  # reached the target node
                chain.append(self.targets[j])
                break
            chain.append(p.nodes[v])
        # The farthest visible node of the next few, even past an invisible one:
        # it lies on the path, so heading there never lengthens it.
        for c in chain[:0:-1]:
            if segment_free(xi[0], xi[1], c[0], c[1], p.edges):
                return c
        return chain[0]
