"""``learn.route_target: auction``: the assigned route field at a cost bounded by constants (issue 32).

``assigned`` (stages/nn/route.py) has every router and target relay one distance per free target and every
node solve the whole assignment: O(N) numbers per message and O(N^3) work per node, 5.2 s of a 6.4 s round
at 1000 robots. This is the same idea, decentralized in cost as well as in information:

1. **The K-nearest field** (``knearest_field``): every node relays its ``learn.route_k`` nearest free targets
   as (distance, target) pairs, by up to ``learn.route_passes`` exchanges (a node keeps the K least
   distances to distinct targets among its own and its neighbours' pairs plus the edge length; ties: the
   lower target index). Converged, a node's pairs are its K nearest free targets along the edges: on the
   shortest way from v to one of them, every node has it among its own K nearest (any target nearer to that
   node is nearer to v too).
2. **An auction** (``auction_targets``; Bertsekas' forward auction, Jacobi form): each travelling robot's
   candidates are the K nearest free targets its senders relay (route length through the best sender).
   In each of ``learn.route_rounds`` bidding rounds every robot without a target bids for the candidate
   of best value (-(route length) - price) by the gap to its second best (or to holding none,
   ``NO_TARGET``) plus ``BID_STEP`` x position_scale; a target takes the highest bid (ties: the lower robot
   index), raises its price to it and drops the robot it held. A bid travels to its target along the way its distance came (every
   node on it has the target among its K pairs) and the new price and holder travel back the same way:
   per node and exchange O(K) numbers, 2 x ``route_passes`` exchanges a bidding round. In closed loop a target
   keeps its price and holder from one communication round to the next (``AuctionState``), as long as its
   holder still travels and still has it among its candidates; otherwise it starts again at 0. Why: from
   prices at 0 the bidding needs thousands of rounds to settle (15 robots in a maze: 2 of 15 still without a
   target after 64 rounds, none after 4096), and robots left without one head for the same open target;
   kept, the bidding goes on where it stopped (models/point-crowd.pt runs 1024 rounds a communication round:
   docs/scale.md). Training reads its recorded states one by one and starts from 0.
3. A robot's field then leads to the target it holds; a sender that does not relay that target knows no way
   to it (known 0), as with ``matched``. A robot still without one when the bidding stops follows the
   nearest-target field of the targets nobody holds (one more distance per node, ``route.distance_field``):
   the auction is not always feasible within K candidates (in a crowd ten robots can share the same eight
   nearest targets), and the exact assignment sends a tenth of the robots of a fresh 1000-robot scene past
   their 22nd nearest target.

Per node and round: O(K x degree x passes x (1 + 2 rounds)) numbers and work, whatever the number of robots.

Shapes: V nodes of one graph (possibly many environments or rounds), E directed edges src -> dst.
"""

from __future__ import annotations

import numba as nb
import numpy as np

BID_STEP = 0.05  # the auction's epsilon, in units of position_scale: the assignment is within N x this of optimal
NO_TARGET = 1e9  # holding no target is worth -NO_TARGET: a robot bids while a candidate is worth more, so as many robots as
# can be get one (a robot whose only candidate is taken by a nearer one stops bidding), as in assigned_targets


@nb.njit(cache=True, inline="always")
def _before(d1, t1, d2, t2):
    """(d1, t1) ahead of (d2, t2): the lesser distance, then the lower target; an empty slot (t2 < 0) is last."""
    return t2 < 0 or d1 < d2 or (d1 == d2 and t1 < t2)


@nb.njit(cache=True, inline="always")
def _insert(bd, bl, bh, d, t, h):
    """Offer (d, t) (come by edge h) to the sorted K-list (bd, bl, bh) of distinct targets. Returns whether it changed."""
    K = len(bd)
    j = 0
    while j < K and bl[j] >= 0 and bl[j] != t:
        j += 1
    if j < K and bl[j] == t:
        if not d < bd[j]:
            return False
        end = j  # the target moves up from slot j
    else:
        if not _before(d, t, bd[K - 1], bl[K - 1]):
            return False
        end = K - 1  # the last pair drops out
    i = end
    while i > 0 and _before(d, t, bd[i - 1], bl[i - 1]):
        bd[i], bl[i], bh[i] = bd[i - 1], bl[i - 1], bh[i - 1]
        i -= 1
    bd[i], bl[i], bh[i] = d, t, h
    return True


@nb.njit(cache=True)
def _exchanges(D, L, H, indptr, order, src, length, passes):
    """Up to ``passes`` synchronous exchanges of every node's K-list, stopping once nothing changes. Only pairs
    from neighbours whose list changed in the last exchange are offered again: the K best of a set already holding
    the best of the rest do not change by offering the rest once more, so this is the full exchange's result."""
    V, K = D.shape
    changed = np.zeros(V, np.bool_)
    for v in range(V):
        changed[v] = L[v, 0] >= 0
    for _ in range(passes):
        ND, NL, NH = D.copy(), L.copy(), H.copy()
        now = np.zeros(V, np.bool_)
        for v in range(V):
            for q in range(indptr[v], indptr[v + 1]):
                e = order[q]
                u, w = src[e], length[e]
                if not changed[u]:
                    continue
                for k in range(K):
                    if L[u, k] < 0 or (NL[v, K - 1] >= 0 and D[u, k] + w > ND[v, K - 1]):
                        break  # u's list is ascending: v's full list takes none of the rest either
                    if _insert(ND[v], NL[v], NH[v], D[u, k] + w, L[u, k], e):
                        now[v] = True
        D, L, H, changed = ND, NL, NH, now
        if not changed.any():
            break
    return D, L, H


def knearest_field(free: np.ndarray, src: np.ndarray, dst: np.ndarray, length: np.ndarray, passes: int, k: int):
    """Every node's K nearest free targets along the edges src -> dst, after up to ``passes`` exchanges.

    Shapes: free (V,) bool, src/dst/length (E,) -> distance (V, K) float64 ascending (inf: empty), target (V, K)
    int64 node index (-1: empty), edge (V, K) int64 the edge the pair came by (-1: the node's own, or empty).
    """
    V = len(free)
    D, L, H = np.full((V, k), np.inf), np.full((V, k), -1, np.int64), np.full((V, k), -1, np.int64)
    own = np.flatnonzero(free)
    D[own, 0], L[own, 0] = 0.0, own
    if not passes or not len(src):
        return D, L, H
    order = np.argsort(dst, kind="stable")
    indptr = np.searchsorted(dst[order], np.arange(V + 1))
    return _exchanges(D, L, H, indptr, order, src.astype(np.int64), length.astype(np.float64), passes)


@nb.njit(cache=True)
def _candidates(D, L, n, s, r, length, k):
    """Each robot's K best (route length, target) through the senders it hears (edges s -> r, non-robot senders)."""
    C, T = np.full((n, k), np.inf), np.full((n, k), -1, np.int64)
    H = np.full((n, k), -1, np.int64)
    for p in range(len(s)):
        for j in range(D.shape[1]):
            if L[s[p], j] < 0 or (T[r[p], k - 1] >= 0 and length[p] + D[s[p], j] > C[r[p], k - 1]):
                break  # the sender's list is ascending: the robot's full list takes none of the rest either
            _insert(C[r[p]], T[r[p]], H[r[p]], length[p] + D[s[p], j], L[s[p], j], p)
    return C, T


@nb.njit(cache=True)
def _auction(C, T, bidders, n, rounds, step, none, price, holder):
    """Forward auction of bidders' rows (C, T) over target nodes, from the prices and holders (per node index) of the
    last communication round: a holder that still bids (travelling) and still has the target among its candidates
    keeps it at its price; every other target starts again at price 0."""
    K = C.shape[1]
    held = np.full(n, -1, np.int64)  # per robot: the target it holds
    bids = np.zeros(n, np.bool_)
    for b in range(len(bidders)):
        bids[bidders[b]] = True
    for t in range(n):
        r = holder[t]
        keep = False
        if r >= 0 and bids[r] and held[r] < 0:
            for j in range(K):
                if T[r, j] == t:
                    keep = True
        if keep:
            held[r] = t
        else:
            holder[t], price[t] = -1, 0.0
    # the round's best bid per target, reset after each round on the targets bid on (``bid_on``) alone: a round
    # costs its bidders, not every node of the graph
    top, top_by = np.full(n, -np.inf), np.full(n, -1, np.int64)
    bid_on = np.empty(n, np.int64)
    for _ in range(rounds):
        m = 0
        for b in range(len(bidders)):
            r = bidders[b]
            if held[r] >= 0:
                continue
            v1, v2, t1 = -none, -none, -1  # a candidate worth less than holding none gets no bid
            for j in range(K):
                t = T[r, j]
                if t < 0:
                    break
                v = -C[r, j] - price[t]
                if v > v1:
                    v1, v2, t1 = v, v1, t
                elif v > v2:
                    v2 = v
            if t1 < 0:
                continue
            bid = price[t1] + (v1 - v2) + step
            if top_by[t1] < 0:
                bid_on[m] = t1
                m += 1
            if bid > top[t1] or (bid == top[t1] and r < top_by[t1]):
                top[t1], top_by[t1] = bid, r
        if m == 0:
            break
        # Each bidder bids on one target and a target's last holder did not bid, so the targets' updates touch
        # disjoint robots: their order does not matter.
        for q in range(m):
            t = bid_on[q]
            if holder[t] >= 0:
                held[holder[t]] = -1
            holder[t], price[t] = top_by[t], top[t]
            held[top_by[t]] = t
            top[t], top_by[t] = -np.inf, -1
    return held


class AuctionState:
    """What the targets keep between communication rounds (``auction_targets``): each target's price and holder, by
    node index of the round's graph (the controller's graphs keep one layout all episode). A target's own memory:
    it holds no one else's data, and a robot learns it as it learns the prices, over the field."""

    def __init__(self):
        self.price = self.holder = None


def auction_targets(free, robot, reached, src, dst, length, mesh, into_robot, passes: int, k: int, rounds: int,
                    scale: float, state: AuctionState | None = None):
    """The K-nearest field and the auction's target for every travelling robot (module docstring).

    Shapes: free, robot, reached (V,) bool, src/dst/length (E,) all edges, mesh (E,) bool the router and target
    edges, into_robot (P,) edges into robots -> (distance, target, edge) of ``knearest_field`` (V, K) each, claim
    (V,) the target node a travelling robot holds when the bidding stops (-1: none, and every other node), open
    (V,) the free targets nobody holds. ``state``: the last round's prices and holders, read and updated (None: start
    every target at price 0, as training does)."""
    D, L, H = knearest_field(free, src[mesh], dst[mesh], length[mesh], passes, k)
    s, r = src[into_robot], dst[into_robot]
    heard = ~robot[s]
    n = len(robot)
    C, T = _candidates(D, L, n, s[heard].astype(np.int64), r[heard].astype(np.int64),
                       length[into_robot][heard].astype(np.float64), k)
    bidders = np.flatnonzero(robot & ~reached)
    warm = state is not None and state.price is not None and len(state.price) == n
    price, holder = (state.price, state.holder) if warm else (np.zeros(n), np.full(n, -1, np.int64))
    claim = _auction(C, T, bidders, n, rounds, BID_STEP * scale, NO_TARGET, price, holder)  # updates price, holder
    if state is not None:
        state.price, state.holder = price, holder
    claim[~(robot & ~reached)] = -1
    return (D, L, H), claim, free & (holder < 0)
