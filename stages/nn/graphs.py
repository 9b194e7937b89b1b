"""The GNN's communication graph of one environment, rebuilt from positions every round
(what a robot would learn by radio and its own sensing; see ``stages.nn.model``).

Node order of an environment: N robots, M routers, N targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

from stages.config import LOCALITY_KEYS
from stages.geometry.visibility import (into_space, nearest_visible_per_column, nearest_visible_per_row, visibility_pairs_grid,
                                        visibility_where)
from stages.geometry.spatial import CROWD, counting_groups  # CROWD: from it unbounded visibility takes the k-d tree path
from stages.scenes.plan import MapPlan


def gnn_routers(plan: MapPlan, graph, relays: bool) -> tuple[np.ndarray, np.ndarray]:
    """The router nodes the GNN runs on and their edges E_r: Algorithm 1's routers and the routers
    file's edges, or with ``relays`` (``learn.relays``) every interior vertex of a router edge's
    polyline as one more (relay) router, each polyline a chain of edges.

    Why relays: the expert's paths run through those vertices (``scenes.plan``), so 11% of its
    waypoints are points the GNN had no node for. A deployment puts a relay where a router edge
    bends around an obstacle; the relays are listed after the routers.

    Shapes: -> positions (M, 2), edges (E, 2) node indices.
    """
    if not relays:
        return graph.router_positions, graph.router_edges
    chain = plan.graph.tocoo()
    keep = chain.row < chain.col
    return plan.nodes, np.stack([chain.row[keep], chain.col[keep]], axis=1).astype(np.int64)


def comm_edges(plan: MapPlan, points: np.ndarray, comm_range: float, others: np.ndarray | None = None) -> np.ndarray:
    """(K, M) bool: point k and router m (or ``others[m]``) see each other in the free space and are within range.

    A point that stands outside the visibility space (a robot pressed into a convex corner, see
    ``into_space``) is judged from just inside it, so it keeps the edges it physically has.
    """
    others = plan.nodes[: plan.n_routers] if others is None else others
    return _visible(plan, points, _seen_from(plan, points), others, comm_range)


@dataclass(frozen=True)
class Locality:
    """Bounds on what a robot hears in a round, constants that do not grow with the number of robots
    (``learn.sense_k``, ``learn.router_k``, ``learn.router_robots``; 0: no bound, as the paper has it):

    * ``targets``: a robot hears at most this many targets, the nearest it sees within the sensing range of its
      ``4 k`` nearest there;
    * ``routers``: a robot talks to at most this many routers, the nearest it sees within d_l (of its ``4 k``
      nearest there);
    * ``robots_per_router``: a router talks to at most this many robots, the nearest that kept it;
    * ``target_routers``: a target talks to at most this many routers, the nearest it sees within d_l (of its
      ``4 k`` nearest there; ``learn.target_k``);
    * ``targets_per_router``: a router talks to at most this many targets, the nearest that kept it
      (``learn.router_targets``);
    * ``route_routers`` (with the route field): a robot exchanges messages with at most this many routers besides
      its ``routers`` nearest: those of least route excess (``learn.route_routers``). Every router it sees within
      d_l still relays its route field to it (the few numbers of ``stages.nn.route``), from which it picks them
      and its auction candidates; its states and the network's work then come from ``routers`` + ``route_routers``
      routers. Why: the nearest routers alone (``routers``) cost an untrained model its SR (a robot far from the
      last free targets lost the way: the router its path leads through is often not among the nearest relays).

    With the first five set, a robot's in-degree is at most ``routers + targets`` + itself (with ``route_routers``
    its messages' senders ``routers + route_routers + targets`` + itself), a target's at most
    ``target_routers`` + itself, and a router's robot and target edges at most ``robots_per_router`` and
    ``targets_per_router`` besides its router edges: per-node work per round is O(k · degree), whatever N.
    Candidates come from a grid or a k-d tree (with the first three, the ``4 k`` nearest within range), never an
    all-pairs array.
    """

    targets: int = 0
    routers: int = 0
    robots_per_router: int = 0
    target_routers: int = 0
    targets_per_router: int = 0
    route_routers: int = 0

    @property
    def heard_routers(self) -> int:
        """The bound on a robot's routers when the graph is built: none with ``route_routers``, whose routers of least
        route excess may lie beyond the nearest (every router in sight relays its field; ``RoundGraphs.build`` then
        keeps the ``routers`` nearest and the ``route_routers`` best for the messages)."""
        return 0 if self.route_routers else self.routers

    @staticmethod
    def of(learn) -> "Locality":
        """The bounds of a ``learn`` section (a LearnConfig or a checkpoint's dict; keys it predates: 0)."""
        get = learn.get if isinstance(learn, dict) else lambda k, d: getattr(learn, k, d)
        return Locality(*(int(get(k, 0)) for k in LOCALITY_KEYS))


UNBOUNDED = Locality()


def robot_edges(plan: MapPlan, x: np.ndarray, comm_range: float, sense_range: float, targets: np.ndarray,
                routers: np.ndarray | None = None, locality: Locality = UNBOUNDED):
    """One round's robot-router (N, M) and robot-target (N, N) edges (``comm_edges`` of both, sharing
    where each robot is judged from); ``routers`` (M, 2) the GNN's router nodes (``gnn_routers``), by
    default Algorithm 1's. A robot hears a target within ``sense_range`` but never beyond d_l: a
    target's processor talks by radio like a router (so the d_l sweep of Fig. 6 cuts both).
    ``locality`` bounds both (``Locality``)."""
    routers = plan.nodes[: plan.n_routers] if routers is None else routers
    (ri, ra), (si, sj) = robot_edge_pairs(plan, x, comm_range, sense_range, targets, routers, locality)
    rr, rt = np.zeros((len(x), len(routers)), bool), np.zeros((len(x), len(targets)), bool)
    rr[ri, ra], rt[si, sj] = True, True
    return rr, rt


def robot_edge_pairs(plan: MapPlan, x: np.ndarray, comm_range: float, sense_range: float, targets: np.ndarray,
                     routers: np.ndarray, locality: Locality = UNBOUNDED, target_fans=None):
    """``robot_edges`` as index pairs, row-major (as ``np.nonzero`` of the matrices gives them): with bounds,
    no (N, M) or (N, N) array is built. ``target_fans``: the targets' sight fans for ``sense_reach``
    (``MapPlan.fans(targets, sense_reach(...), keep=False)``), which speed up the ``targets`` bound's tests.
    -> (robot, router), (robot, target), each a pair of (K,) int arrays."""
    seen_from = _seen_from(plan, x)
    rr = _capped(plan, x, seen_from, routers, comm_range, locality.heard_routers, locality.robots_per_router)
    return rr, _visible_pairs(plan, x, seen_from, targets, sense_reach(comm_range, sense_range), locality.targets,
                              target_fans)


def sense_reach(comm_range: float, sense_range: float) -> float:
    """How far a robot hears a target: within its sensing range, never beyond d_l (``robot_edges``)."""
    return min(sense_range, comm_range)


def target_edges(plan: MapPlan, targets: np.ndarray, comm_range: float, routers: np.ndarray | None = None,
                 locality: Locality = UNBOUNDED) -> np.ndarray:
    """An episode's target-router edges (N, M), ``comm_edges`` of the targets bounded by ``locality``'s
    ``target_routers`` and ``targets_per_router``."""
    routers = plan.nodes[: plan.n_routers] if routers is None else routers
    ti, ta = _capped(plan, targets, _seen_from(plan, targets), routers, comm_range, locality.target_routers,
                     locality.targets_per_router)
    tr = np.zeros((len(targets), len(routers)), bool)
    tr[ti, ta] = True
    return tr


def _seen_from(plan: MapPlan, points: np.ndarray) -> np.ndarray:
    return into_space(np.ascontiguousarray(points, np.float64), plan.edges, depth=plan.radius)


def _visible(plan: MapPlan, points, seen_from, others, comm_range: float) -> np.ndarray:
    """(K, M) bool: point k sees ``others[m]`` within ``comm_range``."""
    others = np.ascontiguousarray(others, np.float64)
    if comm_range <= 0 or len(others) == 0:
        return np.zeros((len(points), len(others)), bool)
    near = np.linalg.norm(points[:, None] - others[None], axis=-1) <= comm_range
    return visibility_where(seen_from, others, near, plan.edges)


def _visible_pairs(plan: MapPlan, points, seen_from, others, comm_range: float, k: int = 0, fans=None):
    """``_visible`` as row-major index pairs; with ``k`` > 0 only the first k a point sees of its ``4 k`` nearest
    within range, nearest first, with no all-pairs array. With ``fans``, the sight fans of ``others``
    (``MapPlan.fans``), from a grid of ``others`` and the fans (``nearest_visible_per_row``: 2x faster for the robots'
    targets each round at 1000 robots); without, from a k-d tree, the candidates tested in two halves, the second only
    for points that saw fewer than k in the first. The two give the same pairs but for the order of exact ties in
    distance, which the k-d tree breaks its own way: robots move continuously, so two targets at exactly one distance
    from a robot do not come up, but routers on a lattice often are at one distance from a target, so an episode's
    target-router edges keep the k-d tree's order, which the shipped readings were measured with."""
    if k <= 0 and len(points) < CROWD:
        return np.nonzero(_visible(plan, points, seen_from, others, comm_range))
    others = np.ascontiguousarray(others, np.float64)
    if k <= 0:
        return _visible_within(plan, points, seen_from, others, comm_range)
    if comm_range <= 0 or len(others) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if fans is not None:
        g = plan.grid
        return nearest_visible_per_row(np.ascontiguousarray(points, np.float64), seen_from, others, comm_range, k,
                                       min(4 * k, len(others)), *fans, plan.edges, g.meta, g.start, g.items)
    g, n = plan.grid, len(others)
    half, want = min(2 * k, n), min(4 * k, n)
    _, idx = cKDTree(others).query(points, k=want, distance_upper_bound=comm_range)
    idx = idx.reshape(len(points), want)  # each row nearest first; n where fewer lie within range
    seen = np.zeros(idx.shape, bool)
    which = np.arange(len(points))
    for lo, hi in ((0, half), (half, want)):
        if lo:  # only points that saw fewer than k of their first candidates
            which = np.flatnonzero(seen[:, :lo].sum(axis=1) < k)
        r, c = np.nonzero(idx[which, lo:hi] < n)
        seen[which[r], lo + c] = visibility_pairs_grid(seen_from, others, which[r], idx[which[r], lo + c], plan.edges,
                                                       g.meta, g.start, g.items)
    keep = seen & (np.cumsum(seen, axis=1) <= k)
    rows, cols = np.nonzero(keep)
    cols = idx[rows, cols]
    order = np.lexsort((cols, rows))
    return rows[order], cols[order]


def _capped(plan: MapPlan, points, seen_from, others, comm_range: float, per_point: int, per_other: int):
    """``_visible_pairs`` with at most ``per_point`` pairs a point, then at most ``per_other`` an ``others[m]`` (the
    nearest; 0: no bound), row-major. With a bound on the others only, from CROWD points, each other's ``per_other``
    nearest visible points come from a grid of the points and the other's sight fan (``nearest_visible_per_column``,
    ``MapPlan.fans``): the same pairs. Why: at 1000 robots a router has ~240 robots within d_l, of which it keeps 32,
    and finding, sorting and testing all 835 000 pairs cost a third of the round."""
    if per_other and not per_point and len(points) >= CROWD and comm_range > 0 and len(others):
        others = np.ascontiguousarray(others, np.float64)
        g = plan.grid
        return nearest_visible_per_column(np.ascontiguousarray(points, np.float64), seen_from, others, comm_range,
                                          per_other, *plan.fans(others, comm_range), plan.edges, g.meta, g.start, g.items)
    pairs = _visible_pairs(plan, points, seen_from, others, comm_range, per_point)
    return _nearest_per_column(points, others, *pairs, per_other) if per_other else pairs


def _visible_within(plan: MapPlan, points, seen_from, others, comm_range: float):
    """``_visible`` as row-major pairs for crowds: candidates within range from a k-d tree (a hair wider, then the
    same norm test as ``_visible``), visibility through the edge grid, no (K, M) array. Why: at 1000 robots on a
    2400 x 2400 scene the dense form spent 1.2 s a round on distances and segment scans of pairs out of range."""
    if comm_range <= 0 or len(others) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    near = cKDTree(points).sparse_distance_matrix(cKDTree(others), comm_range * (1 + 1e-9) + 1e-9, output_type="ndarray")
    rows, cols = near["i"].astype(np.int64), near["j"].astype(np.int64)
    keep = np.linalg.norm(points[rows] - others[cols], axis=-1) <= comm_range
    rows, cols = rows[keep], cols[keep]
    g = plan.grid
    seen = visibility_pairs_grid(seen_from, others, rows, cols, plan.edges, g.meta, g.start, g.items)
    rows, cols = rows[seen], cols[seen]
    order = np.lexsort((cols, rows))
    return rows[order], cols[order]


def _nearest_per_column(points: np.ndarray, others: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int):
    """Of the row-major pairs (rows, cols) joining ``points`` to ``others``, the k nearest to each ``others[m]`` (ties:
    the lower row), in row-major order."""
    keep = _first_of_each(cols, (np.linalg.norm(points[rows] - others[cols], axis=1), cols), k)
    return rows[keep], cols[keep]


def route_picked(src: np.ndarray, dst: np.ndarray, rel: np.ndarray, field: np.ndarray, robot: np.ndarray,
                 router: np.ndarray, nearest: int, best: int) -> np.ndarray:
    """The edges a round's messages keep with ``Locality.route_routers``: of each robot's router senders, the ``best``
    of least route excess (that know a way; ties: the nearer, then the first edge) and the ``nearest`` (ties: the
    first edge); a dropped pair loses both its edges. Every other edge stays. Shapes: src/dst (E,) node rows, rel
    (2, E) x(s) - x(d), field (2, P) the route field's [excess, known] per edge into a robot (``route.route_field``, in
    edge order), robot/router (V,) bool -> keep (E,) bool."""
    into = np.flatnonzero(robot[dst])
    heard = router[src[into]]
    e, excess, known = into[heard], field[0, heard], field[1, heard]
    far = np.hypot(rel[0, e], rel[1, e])
    score = np.where(known > 0, excess, np.inf)
    return _route_keep(src, dst, e, far.astype(np.float64), score.astype(np.float64), robot, router, nearest, best)


@nb.njit(cache=True)
def _route_keep(src, dst, e, far, score, robot, router, nearest, best):
    """``route_picked``'s choice, robot by robot: its router edges ``e`` (in edge order) offered to a list of the
    ``best`` by (score, far) and one of the ``nearest`` by far, then the dropped pairs' edges both ways cleared.
    Why compiled: two lexsorts over every robot-router edge cost 17 ms a round at 1000 robots."""
    V, E = robot.shape[0], src.shape[0]
    by_robot = counting_groups(dst[e], V)
    back = np.flatnonzero(robot[src] & router[dst])
    back_by_robot = counting_groups(src[back], V)
    keep = np.ones(E, np.bool_)
    chosen = np.zeros(e.shape[0], np.bool_)
    size = max(best, nearest, 1)
    ids, k1, k2 = np.empty(size, np.int64), np.empty(size), np.empty(size)
    mark = np.full(V, -1, np.int64)
    for r in range(V):
        lo, hi = by_robot[r], by_robot[r + 1]
        if lo == hi:
            continue
        order = by_robot[V + 1 + lo: V + 1 + hi]
        m = 0
        for t in order:
            if np.isfinite(score[t]):
                m = _offer(ids, k1, k2, m, best, t, score[t], far[t])
        for u in range(m):
            chosen[ids[u]] = True
        m = 0
        for t in order:
            m = _offer(ids, k1, k2, m, nearest, t, far[t], 0.0)
        for u in range(m):
            chosen[ids[u]] = True
        for t in order:
            if not chosen[t]:
                keep[e[t]] = False
                mark[src[e[t]]] = r
        for t in back_by_robot[V + 1 + back_by_robot[r]: V + 1 + back_by_robot[r + 1]]:
            if mark[dst[back[t]]] == r:
                keep[back[t]] = False
    return keep


@nb.njit(cache=True, inline="always")
def _after(a0, b0, t0, a, b, t):
    """(a, b, t) comes after (a0, b0, t0) in lexicographic order."""
    return a > a0 or (a == a0 and (b > b0 or (b == b0 and t > t0)))


@nb.njit(cache=True, inline="always")
def _offer(ids, k1, k2, m, cap, t, a, b):
    """Offer item t with keys (a, b) to a list of at most ``cap`` kept in increasing (a, b, t) order; the new count."""
    if cap == 0 or (m == cap and _after(k1[m - 1], k2[m - 1], ids[m - 1], a, b, t)):
        return m
    u = min(m, cap - 1)
    while u > 0 and _after(a, b, t, k1[u - 1], k2[u - 1], ids[u - 1]):
        ids[u], k1[u], k2[u] = ids[u - 1], k1[u - 1], k2[u - 1]
        u -= 1
    ids[u], k1[u], k2[u] = t, a, b
    return min(m + 1, cap)


def _first_of_each(group: np.ndarray, keys: tuple, n: int) -> np.ndarray:
    """(K,) bool: the first ``n`` of each group in the order of ``keys`` (np.lexsort's, the group last)."""
    o = np.lexsort(keys)
    rank = np.arange(len(o)) - np.searchsorted(group[o], group[o])
    out = np.zeros(len(group), bool)
    out[o[rank < n]] = True
    return out


def node_types(n_robots: int, n_routers: int, robot_reached: np.ndarray, target_reached: np.ndarray) -> np.ndarray:
    """One-hot-with-sign types T (section VI). Shapes: (..., N), (..., N) -> (..., 2N + M, 3), order robots, routers, targets
    (leading axes: rounds of an episode, say)."""
    t = np.zeros(robot_reached.shape[:-1] + (2 * n_robots + n_routers, 3), np.float32)
    t[..., :n_robots, 0] = np.where(robot_reached, 1.0, -1.0)
    t[..., n_robots:n_robots + n_routers, 1] = 1.0
    t[..., n_robots + n_routers:, 2] = np.where(target_reached, 1.0, -1.0)
    return t


def reach_flags(x: np.ndarray, targets: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """I_reach of robots and of targets (occupied). Shapes: (N, 2), (N, 2) -> (N,), (N,)."""
    # nearest neighbours from k-d trees: an all-pairs array costs N^2 every round
    return cKDTree(targets).query(x)[0] < tol, cKDTree(x).query(targets)[0] < tol


def edges_of(n_robots: int, n_routers: int, router_edges: np.ndarray, robot_router: np.ndarray, target_router: np.ndarray,
             robot_target: np.ndarray | None = None) -> np.ndarray:
    """Directed edge list (2, E) of one environment (local node indices, order robots, routers, targets).

    ``robot_target`` (N, N) adds target -> robot edges: targets the robot senses itself.
    """
    return pair_edges(n_robots, n_routers, router_edges, np.nonzero(robot_router), np.nonzero(target_router),
                      None if robot_target is None else np.nonzero(robot_target))


def pair_edges(n_robots: int, n_routers: int, router_edges: np.ndarray, robot_router, target_router, robot_target=None) -> np.ndarray:
    """``edges_of`` from index pairs in row-major order (``robot_edge_pairs``): the same list, without the matrices.
    Shapes: router_edges (E_r, 2); robot_router, target_router, robot_target: pairs of (K,) int arrays."""
    N, M = n_robots, n_routers
    rr = router_edges.T + N
    (ri, ra), (ti, ta) = robot_router, target_router
    a, t, selves = ra + N, ti + N + M, np.arange(2 * N + M)
    src, dst = [rr[0], rr[1], ri, a, t, ta + N, selves], [rr[1], rr[0], a, ri, ta + N, t, selves]
    if robot_target is not None:
        src.append(robot_target[1] + N + M)
        dst.append(robot_target[0])
    return np.stack([np.concatenate(src), np.concatenate(dst)]).astype(np.int64, copy=False)


def round_edges(n_robots: int, n_routers: int, router_edges: np.ndarray, robot_router: np.ndarray, target_router: np.ndarray,
                robot_target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``edges_of`` for R rounds of one environment at once (a training unroll builds them for every step).

    Shapes: robot_router (R, N, M), target_router (N, M), robot_target (R, N, N) or None ->
    edges (2, E) local node indices and rounds (E,), the edges of a round in the order of
    ``edges_of`` but those of different rounds interleaved (a stable sort by round would give R ``edges_of``).
    """
    N, M, R = n_robots, n_routers, len(robot_router)
    rr = router_edges.T + N
    kr, ri, ra = np.nonzero(robot_router)
    ti, ta = np.nonzero(target_router)
    a = ra + N
    t = ti + N + M
    selves = np.arange(2 * N + M)
    fixed = len(selves) + 2 * (rr.shape[1] + len(t))  # edges every round has: router <-> router, target <-> router, selves
    # Blocks in the order of one round's edge list, each block round by round.
    src = [np.tile(np.concatenate([rr[0], rr[1]]), R), ri, a, np.tile(np.concatenate([t, ta + N, selves]), R)]
    dst = [np.tile(np.concatenate([rr[1], rr[0]]), R), a, ri, np.tile(np.concatenate([ta + N, t, selves]), R)]
    rounds = [np.repeat(np.arange(R), 2 * rr.shape[1]), kr, kr, np.repeat(np.arange(R), fixed - 2 * rr.shape[1])]
    if robot_target is not None:
        ks, si, sj = np.nonzero(robot_target)
        src.append(sj + N + M)
        dst.append(si)
        rounds.append(ks)
    return np.stack([np.concatenate(src), np.concatenate(dst)]).astype(np.int64, copy=False), np.concatenate(rounds)
