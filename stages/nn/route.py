"""The route field: a distributed algorithm that routers and targets run beside the GNN (not a layer).

The route field (``learn.route_passes`` > 0; our extension for large scenes, the generalization
issue): every round, routers and targets also relay one number, their distance to the nearest free
target along the communication edges, by up to that many Bellman-Ford exchanges (``distance_field``;
a free target starts at 0, a node hears its neighbours' numbers and keeps min(d + edge length)).
A robot then scores each sender s it hears with two more inputs to N_p: how much longer the way to
a free target through s is than through its best sender, divided by ``position_scale`` and clipped
at ``ROUTE_CAP``, and whether s knows a way at all; a travelling robot's logit for s also gains
``learn.route_prior`` (a learned scalar, configured start) times that excess. The prior is there
because the inputs alone were barely used: the expert's waypoint is the field's best sender in only
58-77% of training rows, yet the field is what lost robots lack in closed loop (README, Route field). Why the field: the learned states carry "which way is a free target" over the 6-10 hops
of a 700 x 700 scene, and mazes and 2100 x 2100 scenes need 20-40 (robots there wander into dead
ends). The number is computed afresh each round from the targets'
current occupancy, so it holds no history, and it travels only over the edges above: a robot still
decides from what it received and its own sensing.

``learn.route_target: assigned`` (models/point-assign.pt) points a travelling robot's field at one free
target instead of the nearest: routers and targets relay one distance per free target, every
travelling robot's row of route lengths travels with them, and every node solves the same assignment
(least total route length, ``assigned_targets``). Why: with the nearest target, robots that share
one meet head-on in 2-cell maze corridors or queue for it while another target is free; the
expert's Graph-CAPT assignment avoids both, and so does its decentralized copy (README, Route field).

``learn.route_target: matched`` (the crowd form, issue 32) gives the assigned field's benefit at a cost
bounded by constants: ``learn.route_rounds`` proposal rounds (``matched_targets``). In each, every node
relays one (distance, target) pair, its nearest still-open target (``labelled_field``); every travelling
robot not yet matched proposes to the target its best sender leads to, the proposal travelling back along
that field (a node forwards, for its one target, the least proposal it heard); each target accepts its
nearest proposer and closes. A matched robot follows the field of the round it won in, through senders
that lead to its target; one still unmatched follows the field of the targets left open. Per node and
exchange that is O(degree) numbers, ``route_rounds`` x ``route_passes`` exchanges a round, whatever the
number of robots; ``assigned`` relays one distance per free target and every node solves the whole
assignment (O(N) messages, O(N^3) work), which cannot reach crowds.

``learn.route_target: auction`` (stages/nn/auction.py, the crowd form of ``assigned``) reads the same weights: every
node relays its ``learn.route_k`` nearest free targets, and ``learn.route_rounds`` rounds of a forward auction over
each travelling robot's candidates settle who takes which; O(route_k) numbers per node and exchange.

With ``gnn.follow_field`` a node also relays its next hop, the neighbour whose number it kept (``next_hops``): a
lost robot standing on its best sender follows the field on through it (stages/policies/lost.py).

Shapes: V nodes of one graph (possibly many environments or rounds: a component never reaches another),
E directed edges src -> dst.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch

from stages.nn.auction import auction_targets

ROUTE_CAP = 10.0  # route excess enters N_p in units of position_scale up to this: farther off the way is simply "off the way"


def distance_field(free: np.ndarray, src: np.ndarray, dst: np.ndarray, length: np.ndarray, passes: int) -> np.ndarray:
    """Each node's distance to the nearest free target along the edges src -> dst, after up to ``passes``
    Bellman-Ford exchanges (inf where none reached it). Stops early once nothing changes, which is the
    same result. Shapes: free (V,) bool, src/dst/length (E,) -> (V,) float64."""
    return relax(np.where(free, 0.0, np.inf)[:, None], src, dst, length, passes)[:, 0]


def relax(d: np.ndarray, src: np.ndarray, dst: np.ndarray, length: np.ndarray, passes: int) -> np.ndarray:
    """Up to ``passes`` Bellman-Ford exchanges of K distances at once, stopping once nothing changes: each
    column ends as every node's shortest way (of at most ``passes`` edges) to that column's zeros.

    What the nodes compute is the exchanges; here a column is worked out by Dijkstra from its zeros (scipy), which
    gives the same numbers, bit for bit (the same sums along the same ways), wherever every node's shortest way has
    at most ``passes`` edges. A column where one has more (the bound binds) is relaxed exchange by exchange. Why:
    the assigned field has one column per free target, and the exchanges over (edges x columns) arrays cost 83 s of a
    97 s round at 1000 robots (docs/scale.md).
    Shapes: d (V, K) float64 starts (0 or inf), src/dst/length (E,) -> (V, K)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    V, K = d.shape
    out = np.array(d, np.float64)
    if not passes or not len(src):
        return out
    # one edge per (src, dst), the shortest: a sparse matrix would sum repeated entries
    key = src.astype(np.int64) * V + dst
    order = np.lexsort((length, key))
    keep = order[np.r_[True, key[order][1:] != key[order][:-1]]]
    graph = csr_matrix((length[keep].astype(np.float64), (src[keep], dst[keep])), shape=(V, V))
    bound = []
    for k in range(K):
        zeros = np.flatnonzero(out[:, k] == 0)
        if not len(zeros):
            continue
        dist, pred, _ = dijkstra(graph, indices=zeros, min_only=True, return_predecessors=True)
        if _depth(pred) > passes:
            bound.append(k)
        out[:, k] = dist
    if bound:
        out[:, bound] = _exchanges(np.array(d[:, bound], np.float64), src, dst, length, passes)
    return out


def _depth(pred: np.ndarray) -> int:
    """The most edges from a shortest-path tree's root to any node (pointer doubling). Shapes: pred (V,) int,
    negative at roots and unreached nodes."""
    root = pred < 0
    anc = np.where(root, np.arange(len(pred)), pred)
    depth = (~root).astype(np.int64)
    while not root[anc].all():
        depth, anc = depth + depth[anc], anc[anc]
    return int(depth.max()) if len(depth) else 0


def _exchanges(d: np.ndarray, src: np.ndarray, dst: np.ndarray, length: np.ndarray, passes: int) -> np.ndarray:
    """``relax`` as the nodes run it: ``passes`` exchanges of all columns, stopping once nothing changes."""
    d = torch.from_numpy(d)
    s, w = torch.from_numpy(src), torch.from_numpy(length.astype(np.float64))[:, None]
    t = torch.from_numpy(dst)[:, None].expand(-1, d.shape[1])
    for _ in range(passes):
        new = d.scatter_reduce(0, t, d.index_select(0, s) + w, "amin", include_self=True)
        if torch.equal(new, d):
            break
        d = new
    return d.numpy()


def assigned_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes: int):
    """``learn.route_target: assigned``: each free target's own field, and which free target each travelling
    robot is assigned, the minimum total route length over its component (Graph-CAPT's objective, Eq. 1,
    restricted to robots not on a target and the free targets).

    How a robot knows it: the routers and targets relay one distance per free target of their component
    (``relax``, as the nearest-target field); each travelling robot's row, its route length to every free
    target through its best sender, is flooded over the same edges, and every node solves the same
    assignment from the same rows with the same deterministic solver (scipy's linear_sum_assignment), so
    all agree without a coordinator. Targets are told apart by node order, which every node shares.

    Shapes: free, robot, reached (V,) bool, src/dst/length (E,) all edges, mesh (E,) bool the router and
    target edges, into_robot (P,) edges into robots -> D (V, K) distances to the k-th free target of each
    node's component (K the most free targets of one component), claim (V,) a travelling robot's column
    of D (-1: none; every other node -1).
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(robot)
    _, comp = connected_components(coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n)), directed=False)
    targets = np.flatnonzero(free)  # node order: within a component, column k is its k-th free target
    tc = comp[targets]
    order = np.argsort(tc, kind="stable")
    col = np.empty(len(targets), np.int64)
    col[order] = np.arange(len(targets)) - np.searchsorted(tc[order], tc[order])
    d0 = np.full((n, int(col.max()) + 1 if len(targets) else 1), np.inf)
    d0[targets, col] = 0.0
    D = relax(d0, src[mesh], dst[mesh], length[mesh], passes)
    s, r = src[into_robot], dst[into_robot]
    rows = np.full(D.shape, np.inf)
    np.minimum.at(rows, r, np.where(robot[s][:, None], np.inf, length[into_robot, None] + D[s]))
    claim = np.full(n, -1)
    k_of = np.bincount(tc, minlength=comp.max() + 1)
    travelling = np.flatnonzero(robot & ~reached)
    for c in np.unique(comp[travelling]):
        who = travelling[comp[travelling] == c]
        cost = rows[who, :k_of[c]]
        ok = np.isfinite(cost)
        if not ok.any():
            continue
        # An unreachable pair costs more than any assignment of reachable ones, then is dropped.
        i, j = linear_sum_assignment(np.where(ok, cost, 2.0 * cost[ok].sum() + 1.0))
        keep = ok[i, j]
        claim[who[i[keep]]] = j[keep]
    return D, claim


def route_inputs(free, robot, src, dst, rel, into_robot, passes: int, scale: float, reached=None,
                 target: str = "nearest", rounds: int = 4, route_k: int = 8) -> np.ndarray:
    """``route_field``'s head inputs alone. Shapes: as ``route_field`` -> (2, P) float32."""
    return route_field(free, robot, src, dst, rel, into_robot, passes, scale, reached, target, rounds, route_k=route_k)[0]


def route_field(free, robot, src, dst, rel, into_robot, passes: int, scale: float, reached=None,
                target: str = "nearest", rounds: int = 4, hops: float = 0.0, route_k: int = 8, auction=None):
    """The route field's two head inputs per edge into a robot (module docstring): [excess / scale clipped at
    ROUTE_CAP, known]; ROUTE_CAP and 0 where the sender knows no way, 0 and 0 on the robot's own edge.
    ``target`` "assigned": a travelling robot's excess is toward its assigned free target (``assigned_targets``);
    other robots', and a travelling robot's without one, toward the nearest free target. ``target`` "matched":
    a matched robot's excess is toward its target through the senders whose way leads there (the others
    know no way to it); an unmatched travelling robot's toward the targets left open; a robot on a target's
    toward the nearest free target (``matched_targets``, ``rounds`` proposal rounds). ``target`` "auction": a
    travelling robot's excess is toward the target the auction gives it, through the senders that relay that
    target among their ``route_k`` nearest (the others know no way to it); every other robot's toward the nearest
    free target (``stages.nn.auction``, ``rounds`` bidding rounds, from the prices of ``auction``, an
    ``AuctionState`` it updates, if given).

    ``hops`` > 0: also the next hop on the way it relays (``next_hops``) of each sender within that distance of the
    robot (a lost robot uses the next hop of a sender it stands on only); NaN for the others. With "matched" a
    sender's next hop is on the field of the proposal round the robot's way is read from.

    Shapes: free (V,) free targets, robot (V,), reached (V,) robots on a target (with "assigned"), src/dst (E,)
    edges, rel (2, E) x(s) - x(d), into_robot (P,) indices of the edges into robots -> (2, P) float32, and
    (P, 2) x(next hop of s) - x(robot) with ``hops`` (else None).
    """
    length = np.hypot(rel[0], rel[1])
    mesh = ~robot[src] & ~robot[dst] & (src != dst)  # a node's own edge adds nothing to a minimum: left out of every exchange
    s, r = src[into_robot], dst[into_robot]
    field = col = None  # the distances each edge's sender relays (V, K) and the column per edge (P,), for hops
    if target == "assigned":
        D, claim = assigned_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes)
        field, col = D, np.where(claim[r] >= 0, claim[r], D[s].argmin(axis=1))
        ds = D[s, col]
    elif target == "matched":
        fields, claim, won = matched_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes, rounds)
        Ds, Ls = np.stack([f[0] for f in fields])[:, s], np.stack([f[1] for f in fields])[:, s]  # (rounds + 1, P)
        cols = np.arange(len(s))
        travelling = robot[r] & ~reached[r]
        k = np.where(won[r] >= 0, won[r], np.where(travelling, len(fields) - 1, 0))
        ds = np.where((won[r] < 0) | (Ls[k, cols] == claim[r]), Ds[k, cols], np.inf)
        if hops:  # the field of the round each robot's way is read from, one column per round
            field, col = np.stack([f[0] for f in fields], axis=1), k
    elif target == "auction":
        (Dk, Lk, Hk), claim, open_ = auction_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes,
                                                     route_k, rounds, scale, auction)
        slot, ds, lose = _auction_ways(s, r, robot, reached, claim, Lk, Dk)
        if lose.any():
            field, col = distance_field(open_, src[mesh], dst[mesh], length[mesh], passes)[:, None], np.zeros(len(s), np.int64)
            ds[lose] = field[s[lose], 0]
    else:
        field = distance_field(free, src[mesh], dst[mesh], length[mesh], passes)[:, None]
        col = np.zeros(len(s), np.int64)
        ds = field[s, 0]
    inputs = _excess(s, r, robot, length[into_robot], ds, scale)
    if not hops:
        return inputs, None
    out = np.full((len(s), 2), np.nan)
    if target == "auction":  # a node keeps the edge its pair came by: the next hop is that edge's sender
        near = (length[into_robot] <= hops) & np.isfinite(ds)
        kept = np.flatnonzero(near & ~lose)
        e = Hk[s[kept], slot[kept]]
        kept, e = kept[e >= 0], e[e >= 0]
        out[kept] = (rel[:, mesh][:, e] + rel[:, into_robot[kept]]).T
        near = np.flatnonzero(near & lose)
        if len(near):
            out[near] = next_hops(field, col[near], s[near], src[mesh], dst[mesh], length[mesh], rel[:, mesh],
                                  rel[:, into_robot[near]])
    elif field is not None:
        near = np.flatnonzero(length[into_robot] <= hops)
        out[near] = next_hops(field, col[near], s[near], src[mesh], dst[mesh], length[mesh], rel[:, mesh],
                              rel[:, into_robot[near]])
    return inputs, out


@nb.njit(cache=True)
def _auction_ways(s, r, robot, reached, claim, Lk, Dk):
    """Per edge s -> r into a robot, with the auction's field: the slot of s's K-list that relays r's target (-1: none
    does) for a travelling robot holding one, else 0 (the nearest free target); the distance s relays that way (inf:
    none); and whether r travels holding nothing (``lose``: it reads the field of the targets nobody holds). One
    pass instead of an (P, K) comparison and five (P,) temporaries. Shapes: s, r (P,), robot, reached, claim (V,),
    Lk, Dk (V, K) -> slot (P,) int64, ds (P,) float64, lose (P,) bool."""
    P, K = s.shape[0], Lk.shape[1]
    slot, ds, lose = np.zeros(P, np.int64), np.empty(P), np.zeros(P, np.bool_)
    for p in range(P):
        u, v = s[p], r[p]
        travelling = robot[v] and not reached[v]
        if travelling and claim[v] >= 0:
            slot[p], ds[p] = -1, np.inf
            for c in range(K):
                if Lk[u, c] == claim[v]:
                    slot[p], ds[p] = c, Dk[u, c]
                    break
        else:
            ds[p] = Dk[u, 0]
            lose[p] = travelling
    return slot, ds, lose


@nb.njit(cache=True)
def _excess(s, r, robot, length, ds, scale):
    """The head inputs [excess / scale clipped at ROUTE_CAP, known] of the edges s -> r into robots, from the way
    length + ds each sender knows (robots know none): excess over the robot's best, ROUTE_CAP and 0 where s knows no
    way, 0 and 0 on the robot's own edge. Shapes: s, r, length, ds (P,); robot (V,) -> (2, P) float32."""
    P = s.shape[0]
    via, best = np.empty(P), np.full(robot.shape[0], np.inf)
    for p in range(P):
        via[p] = np.inf if robot[s[p]] else length[p] + ds[p]
        best[r[p]] = min(best[r[p]], via[p])
    out = np.empty((2, P), np.float32)
    for p in range(P):
        known = via[p] < np.inf
        out[0, p] = min((via[p] - best[r[p]]) / scale, ROUTE_CAP) if known else (0.0 if robot[s[p]] else ROUTE_CAP)
        out[1, p] = known
    return out


def next_hops(D: np.ndarray, col: np.ndarray, s: np.ndarray, msrc: np.ndarray, mdst: np.ndarray, mlen: np.ndarray,
              mrel: np.ndarray, prel: np.ndarray) -> np.ndarray:
    """Each sender's next hop: the neighbour n through which its relayed distance came (least D[n, c] + |n s|, ties
    the first edge), for column c of the robot the edge leads into. A node knows it from the exchange it already
    runs (the neighbour whose number it kept), so relaying it adds one position to its message. Why: a robot that
    stands on the best sender of its field learns nothing from that sender but its next hop, which it may not hear
    itself (on whole MovingAI maps lost robots went out and back between such a router and a worse one for
    thousands of steps, docs/benchmark-maps.md). Work per edge into a robot: the sender's degree.

    Shapes: D (V, K) relayed distances, col (P,) the column per edge into a robot, s (P,) its sender, msrc/mdst/mlen
    (M,) the router and target edges n -> v, mrel (2, M) x(n) - x(v), prel (2, P) x(s) - x(robot) -> (P, 2)
    x(next hop) - x(robot), NaN where s is a free target (the way ends there) or knows no way."""
    out = np.full((len(s), 2), np.nan)
    order = np.argsort(mdst, kind="stable")
    indptr = np.searchsorted(mdst[order], np.arange(len(D) + 1))
    deg = np.diff(indptr)[s]
    if not deg.sum():
        return out
    rep = np.repeat(np.arange(len(s)), deg)
    e = order[np.repeat(indptr[s], deg) + np.arange(deg.sum()) - np.repeat(np.cumsum(deg) - deg, deg)]
    val = D[msrc[e], col[rep]] + mlen[e]
    first = np.lexsort((val, rep))
    first = first[np.r_[True, rep[first][1:] != rep[first][:-1]]]
    p, e = rep[first], e[first]
    ok = np.isfinite(val[first]) & (D[s[p], col[p]] > 0)
    out[p[ok]] = (mrel[:, e[ok]] + prel[:, p[ok]]).T
    return out


def labelled_field(open_: np.ndarray, src: np.ndarray, dst: np.ndarray, length: np.ndarray, passes: int):
    """``distance_field`` of the open targets that also carries which target each node's way leads to: up to
    ``passes`` exchanges of one (distance, target) pair per node, a node keeping the least distance (ties:
    the lower target index). Shapes: open_ (V,) bool, src/dst/length (E,) -> distance (V,) float64 (inf: no way
    known), target (V,) int64 node index (-1: none)."""
    n = len(open_)
    d = torch.from_numpy(np.where(open_, 0.0, np.inf))
    lab = torch.from_numpy(np.where(open_, np.arange(n), n))
    s, t = torch.from_numpy(src), torch.from_numpy(dst)
    w = torch.from_numpy(length.astype(np.float64))
    for _ in range(passes):
        cand = d.index_select(0, s) + w
        new = d.scatter_reduce(0, t, cand, "amin", include_self=True)
        # of the pairs that give a node its distance (its own, or a neighbour's), the least target index
        offer = torch.where(cand == new.index_select(0, t), lab.index_select(0, s), n)
        new_lab = torch.where(d == new, lab, n).scatter_reduce(0, t, offer, "amin", include_self=True)
        if torch.equal(new, d) and torch.equal(new_lab, lab):
            break
        d, lab = new, new_lab
    lab = lab.numpy()
    return d.numpy(), np.where(lab < n, lab, -1)


def matched_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes: int, rounds: int):
    """``learn.route_target: matched``: ``rounds`` proposal rounds (module docstring) and the fields they ran on.

    Shapes: free, robot, reached (V,) bool, src/dst/length (E,) all edges, mesh (E,) bool the router and target
    edges, into_robot (P,) edges into robots -> fields, a list of (distance (V,), target (V,)) per round and
    one more for the targets left open; claim (V,) a robot's matched target (node index, -1: none); won (V,)
    the round it was matched in (-1: none).
    """
    n = len(robot)
    open_, waiting = free.copy(), robot & ~reached
    claim, won = np.full(n, -1), np.full(n, -1)
    s, r = src[into_robot], dst[into_robot]
    sm, dm, lm = src[mesh], dst[mesh], length[mesh]
    fields = []
    for k in range(rounds + 1):
        D, L = labelled_field(open_, sm, dm, lm, passes)
        fields.append((D, L))
        if k == rounds or not (waiting.any() and open_.any()):
            break
        # each waiting robot's proposal: the target of its best sender (least route length, then lower target)
        via = np.where(robot[s] | ~waiting[r], np.inf, length[into_robot] + D[s])
        ok = np.isfinite(via)
        if not ok.any():
            break
        vs, rs, ts = via[ok], r[ok], L[s[ok]]
        first = np.lexsort((ts, vs, rs))
        rs, vs, ts = rs[first], vs[first], ts[first]
        one = np.r_[True, rs[1:] != rs[:-1]]
        rs, vs, ts = rs[one], vs[one], ts[one]
        # each target accepts its nearest proposer (ties: the lower robot index) and closes
        first = np.lexsort((rs, vs, ts))
        rs, ts = rs[first], ts[first]
        one = np.r_[True, ts[1:] != ts[:-1]]
        claim[rs[one]], won[rs[one]] = ts[one], k
        open_[ts[one]], waiting[rs[one]] = False, False
    return fields, claim, won
