"""The robot/router GNN (Eq. 2-3 of the paper) and its communication graph.

Nodes of one environment: N robots, M routers, N targets (targets carry a
router-like processor, section VI). Directed edges, rebuilt every round from
positions only, as a robot would learn them by radio:
    router <-> router   along the router edges E_r (no range limit),
    robot  <-> router   the pair sees each other in the configuration free space and is within d_l,
    target <-> router   likewise,
    node   ->  itself   (our addition: Eq. 2 has no self term, so a robot out of
                         everyone's range would forget everything it knew).
There are no robot-robot edges. Eq. 2 has no target -> robot edges either; with
``learn.sense_range`` > 0 (our extension, on by default; 0 gives Eq. 2 exactly)
a robot also receives from the targets it senses itself, visible and within
that range (local sensing, d_s = 80): what the last metres to a target need.

Eq. (2): h_{k+1}(x) = sum over senders s of N_{kind(s)}(h_k(s), x(s) - x, T(s)),
with N_a for robot senders and N_r for routers and targets; T is +-e1 (robot,
reached or not), e2 (router), +-e3 (target, occupied or not). Relative positions
are divided by ``learn.position_scale``. N_u maps a robot's hidden state to its
control. The update applies ReLU(LayerNorm(sum)): the sum of Eq. 2 runs over 2
to 20 neighbours and 25 recurrent rounds, and without a normalization the
plain blocks trained several times slower here (loss after 16 epochs on 120
expert episodes: 0.153 with tanh blocks and relative positions / d_l, 0.121
with this update and positions / 100).

What N_u predicts (the paper leaves it open): the robot's next waypoint, i.e.
the expert's "next position on path" relative to the robot, clipped to the
distance the robot can cover in one communication interval (L = speed x H0),
mapped into the unit disk with a square-rooted radius. The robot holds that point for H0 steps and drives toward it;
ORCA modulates every step. The same clipping and scale are used for labels,
loss and rollout (``waypoint_label`` / ``GNNController``).

Two heads produce that waypoint (``learn.head``):
    mlp      N_u(h) directly, the plain reading of the paper;
    pointer  (default) a soft choice among the senders a robot heard this round
             (the routers it sees, the targets it senses, itself) plus one free
             point N_u(h): displacement = sum_s a_s (x(s) - x) + a_0 L N_u(h),
             a = softmax over s of N_p(h(x), h(s), x(s) - x, T(s)). Which of the
             expert's waypoints are such senders depends on the edges: measured
             on 300 expert episodes (default test maps, 5 robots; ``gnnnav metrics
             --maps --routers``), 24% are routers with an edge and 25% targets
             sensed within d_s = 80, 41% targets seen beyond it (``capt.direct_edges``;
             with ``learn.sense_range`` = d_l they are senders too) and 11%
             interior points of router-edge polylines (pass-through nodes of
             ``scenes.plan``), which the head can only approximate with its free
             point. The mlp head has to regress every waypoint from a sum of
             messages and missed targets by ~13 px against a reach tolerance of 10.
Both only read the robot's own state and its incoming edges (decentralized).

The route field (``learn.route_passes`` > 0) is a distributed algorithm the routers and targets run beside
the network, in ``stages.nn.route``; it adds two inputs per edge into a robot to N_p.

How the pointer is trained and read (``learn.loss``): ``mse`` is Eq. 3 on the soft
choice's waypoint; ``ce`` is a cross-entropy over which sender (or the free point) is
the expert's waypoint, with the free point regressed where no sender is
(``stages.learn.train.sender_loss``), and the robot drives to the argmax
(``PointerHead.pick``), never to a mean of two routers. A travelling robot's hard
choice leaves out senders within the reach tolerance and occupied targets
(``PointerHead.blocked``).

``learn.aggregate``: "sum" is Eq. 2; "sum+max" feeds the update a linear map of
[sum; element-wise max] of the messages, so one sender's strong message (a free
target two hops away, say) can stand out among a router's 10-30 senders instead
of drowning in their sum. It was tried because lost robots, not crashes, fail
episodes; the figures are in the README (The learner).

Shapes: batched graphs concatenate the nodes of many environments; edge_index
(2, E) holds (source, destination) node indices into the concatenation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from stages.errors import GnnnavError
from stages.nn.graphs import UNBOUNDED, Locality, route_picked
from stages.nn.route import route_field


def mlp(sizes: list[int], out_act: nn.Module | None) -> nn.Sequential:
    mods: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        mods += [nn.Linear(a, b), nn.ReLU()]
    mods.append(nn.Linear(sizes[-2], sizes[-1]))
    if out_act is not None:
        mods.append(out_act)
    return nn.Sequential(*mods)


@dataclass
class RoundGraphs:
    """The weight-independent tensors of R communication rounds over the same V nodes (a training
    batch's unroll; R = 1 at inference), built once so that the recurrent loop runs only what
    depends on the hidden states.

    A node's kind is robot (0) or router / target (1); row 2 v + kind of a (2V, H) tensor holds
    node v's part for that kind, so one gather or scatter serves N_a and N_r. Each round's edges
    are sorted by sender kind, robots first, so that a block after the first Linear runs on one slice.

    Shapes: per round k (lists of R): gather[k] (E_k,) rows 2 s + kind(s), scatter[k] (E_k,) rows
    2 d + kind(s), dst[k] (E_k,) for edges s -> d; n_robot_src[k] robot senders; edge_x[k] (E_k, 12)
    the edge inputs [(x(s) - x(d)) / scale, T(s), 1] in the 6 columns of the sender's kind, zero in
    the other 6 (one product applies either block's weights and bias). counts (R, V, 2) incoming edges per sender kind.
    The head, all rounds at once on the states stacked to (R V, H): robot_rows (R Vr,) the robots'
    rows; the edges into robots: head_src (P,) rows of R V, head_dst (P,) rows of R Vr (robots),
    head_rel (P, 2) x(s) - x(d), head_x (P, 5) as edge_x (P, 7 with route passes: the route field's
    [excess / scale, known] appended); robot_reached (R Vr,) the robots' I_reach; head_len (P,) |x(s) - x(d)|
    (the floats of ``head_rel.norm(dim=1)``, which on head_rel's strided rows cost 5 ms a round at 1000 robots);
    head_next (P, 2) x(next hop of
    the sender) - x(d) on its route field for senders within ``hops`` of d (``route.next_hops``; NaN for the others;
    built with ``hops`` only, for ``gnn.follow_field``).
    """

    n_nodes: int
    n_rounds: int
    gather: list[torch.Tensor]
    scatter: list[torch.Tensor]
    dst: list[torch.Tensor]
    n_robot_src: list[int]
    edge_x: list[torch.Tensor]
    counts: torch.Tensor
    robot_rows: torch.Tensor
    head_src: torch.Tensor
    head_dst: torch.Tensor
    head_rel: torch.Tensor
    head_x: torch.Tensor
    robot_reached: torch.Tensor
    head_len: torch.Tensor
    head_next: np.ndarray | None = None

    @classmethod
    def build(cls, pos, types, is_robot, edges, scale: float, route_passes: int = 0,
              route_target: str = "nearest", route_rounds: int = 4, hops: float = 0.0, route_k: int = 8,
              auction=None, locality: Locality = UNBOUNDED) -> RoundGraphs:
        """Shapes: pos (R, V, 2), types (R, V, 3), is_robot (V,), edges (2, E) rows r V + v (node v of round r);
        numpy arrays or CPU tensors. The index arithmetic on a batch's ~20k edges runs in numpy, on
        feature-major (F, E) arrays: numpy (and torch's index_select) are ~10x slower on rows of 2 to 12 numbers.
        With the route field and ``locality.route_routers``, the field runs on all of ``edges`` and the round's
        messages on the robot-router pairs ``route_picked`` keeps."""
        pos, types, is_robot, edges = (np.asarray(a) for a in (pos, types, is_robot, edges))
        R, V = pos.shape[:2]
        robot = np.tile(is_robot, R)
        src, dst = np.ascontiguousarray(edges)
        pos_t = np.ascontiguousarray(pos.reshape(R * V, 2).T)
        rel = pos_t.take(src, axis=1) - pos_t.take(dst, axis=1)
        field = head_next = None
        if route_passes:
            tv = types.reshape(R * V, 3)
            field, head_next = route_field(tv[:, 2] < 0, robot, src, dst, rel, np.flatnonzero(robot[dst]), route_passes,
                                           scale, tv[:, 0] > 0, route_target, route_rounds, hops, route_k, auction)
            if locality.route_routers:
                keep = route_picked(src, dst, rel, field, robot, tv[:, 1] > 0, locality.routers, locality.route_routers)
                into = keep[robot[dst]]
                field, head_next = field[:, into], None if head_next is None else head_next[into]
                src, dst, rel = src[keep], dst[keep], rel[:, keep]
        x = np.concatenate([rel / scale, types.reshape(R * V, 3).T.take(src, axis=1), np.ones((1, len(src)), np.float32)])
        kind = (~robot[src]).astype(np.int64)
        key = dst // V * 2 + kind  # (round, sender kind)
        order = np.argsort(key.astype(np.int16), kind="stable")  # a radix sort on 16 bits
        s, d, kd = src[order] % V, dst[order] % V, kind[order]
        per_kind = np.bincount(key, minlength=2 * R).reshape(R, 2)
        sizes = per_kind.sum(axis=1).tolist()
        by_kind = np.stack([kd == 0, kd == 1]).astype(np.float32)[:, None] * x.take(order, axis=1)[None]  # (2, 6, E)
        into_robot = np.flatnonzero(robot[dst])
        head_x, head_rel = x[:5].take(into_robot, axis=1), rel.take(into_robot, axis=1)
        if field is not None:
            head_x = np.concatenate([head_x, field])
        t = torch.from_numpy
        return cls(
            V, R, t(2 * s + kd).split(sizes), t(2 * d + kd).split(sizes), t(d).split(sizes), per_kind[:, 0].tolist(),
            t(by_kind.reshape(12, -1)).T.split(sizes),
            t(np.bincount(2 * dst + kind, minlength=2 * R * V).reshape(R, V, 2).astype(np.float32)),
            t(np.flatnonzero(robot)), t(src[into_robot]), t((np.cumsum(robot) - 1)[dst[into_robot]]),
            t(head_rel.T), t(np.ascontiguousarray(head_x.T)), t(types.reshape(R * V, 3)[robot, 0] > 0),
            t(np.sqrt(head_rel[0] * head_rel[0] + head_rel[1] * head_rel[1])), head_next)


def widen_route_inputs(weights: dict, model: NavGNN) -> dict:
    """A checkpoint's weights without the route field for ``model``, which has it: N_p's first Linear gets zero
    columns for the two route inputs and the route prior its initial value (``learn.route_prior``), so with a
    prior of 0 the policy starts exactly as the checkpoint's (``gnnnav dagger --from``). Other weights are
    returned unchanged."""
    key = "head.score.0.weight"
    if key not in weights or not model.route_passes or model.head_kind != "pointer":
        return weights
    w, want = weights[key], model.head.score[0].weight.shape[1]
    if w.shape[1] != want - 2:
        return weights
    return dict(weights, **{key: torch.cat([w, torch.zeros(w.shape[0], 2, dtype=w.dtype)], dim=1),
                            "head.route_prior": model.head.route_prior.detach().clone()})


@dataclass
class ConvInputs:
    """What EntityConv's rounds share within one unroll: the graphs and the weights' state-independent parts.

    Shapes: node_w (2H, H) the first Linear's h(s) columns of N_a then N_r; edge_w (12, H) its
    (x(s) - x(d), T(s)) columns and bias, of N_a then N_r (rows of RoundGraphs.edge_x); per_edge the
    (weight, bias) pairs of N_a and N_r of the Linears after the first that run on every edge; with
    the "sum" aggregate after a hidden layer, last_w (H, 2H) the last Linears of N_a, N_r side by side
    and bias[k] (V, H) their biases times the incoming edges per kind.
    """

    g: RoundGraphs
    node_w: torch.Tensor
    edge_w: torch.Tensor
    per_edge: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]
    last_w: torch.Tensor | None = None
    bias: list[torch.Tensor] | None = None


class SumMax(torch.autograd.Function):
    """[sum; element-wise max] of the messages into each node, the "sum+max" aggregate.

    The max is ``zeros.scatter_reduce(0, dst, msg, "amax", include_self=False)`` with torch's gradient
    (split evenly between ties, and a max of exactly 0.0 counts the zero start as one more tie),
    computed with row gathers instead of element-wise scatter / gather over an (E, H) index; with the
    sum's gradient in the same backward. torch's backward of the max took a third of a sum+max
    training step's backward.

    Shapes: msg (E, H), dst (E,) -> (n_nodes, 2H).
    """

    @staticmethod
    def forward(ctx, msg, dst, n_nodes: int):
        total = torch.zeros(n_nodes, msg.shape[1], dtype=msg.dtype).index_add_(0, dst, msg)
        # A node with edges has its self edge, so its row holds the max; one without (an episode past its
        # end in a training batch) keeps the zero start, which nothing reads.
        top = torch.zeros_like(total).scatter_reduce_(0, dst[:, None].expand_as(msg), msg, "amax", include_self=False)
        ctx.save_for_backward(msg, dst, top)
        return torch.cat([total, top], dim=1)

    @staticmethod
    def backward(ctx, grad):
        msg, dst, top = ctx.saved_tensors
        g_sum, g_max = grad.split(msg.shape[1], dim=1)
        # 0 / 1 masks written as floats: comparisons into bool tensors take ~5x longer here.
        is_max = torch.eq(msg, top.index_select(0, dst), out=torch.empty_like(msg))
        ties = torch.eq(top, 0, out=torch.empty_like(top)).index_add_(0, dst, is_max)
        return (g_max / ties).index_select(0, dst).mul_(is_max).add_(g_sum.index_select(0, dst)), None, None


# Edges whose messages an inference round computes at once (``EntityConv._aggregate_chunks``): a round of four
# 1000-robot environments has 1.6 M edges, whose (E, 64) messages and temporaries took 0.6 GB at the same time.
EDGE_CHUNK = 1 << 16


def edge_chunks(n: int, E: int) -> list[tuple[int, int]]:
    """(lo, hi) pieces of a round's edges 0:E, robot senders 0:n first, for ``EntityConv._aggregate_chunks``: none
    straddles n and none but a sender kind's only one has fewer than EDGE_CHUNK // 2 edges. Why: BLAS computes the
    rows of a product of a few rows by another kernel (here 1 to 11 rows, with two threads, came out one ulp
    apart), so short pieces would not give the whole round's floats."""
    out = []
    for a, b in ((0, n), (n, E)):
        cuts = list(range(a, b, EDGE_CHUNK)) + [b]
        if len(cuts) > 2 and cuts[-1] - cuts[-2] < EDGE_CHUNK // 2:
            del cuts[-2]  # a short last piece joins the one before it
        out += [(lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]
    return out


class EntityConv(nn.Module):
    """One round of Eq. (2), laid out like PyG's MessagePassing: message / aggregate / update.

    The first Linear of N_a / N_r is split into its h(s) part, one matrix product per node, and its
    (x(s) - x(d), T(s)) part and bias, a 12-column product per edge; with the "sum" aggregate the last
    Linear runs after the sum. Both are Eq. 2 reordered: a round costs node-sized products where it
    cost two edge-sized MLPs (7 edges per node here).
    """

    def __init__(self, hidden: int, layers: int, aggregate: str = "sum"):
        super().__init__()
        self.hidden, self.layers, self.aggr = hidden, layers, aggregate
        sizes = [hidden + 5] + [hidden] * layers
        self.robot_block = mlp(sizes, None)  # N_a
        self.router_block = mlp(sizes, None)  # N_r (routers and targets)
        self.combine = nn.Linear(2 * hidden, hidden) if aggregate == "sum+max" else None
        self.norm = nn.LayerNorm(hidden)
        # A sum of messages is the last Linear of the sum of its inputs (plus bias times the count).
        self.sum_first = aggregate == "sum" and layers > 1
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.LayerNorm)):
                m.reset_parameters()

    def prepare(self, g: RoundGraphs) -> ConvInputs:
        """The weights laid out for ``propagate`` (plain tensors: a Module call costs as much as a small op)."""
        H = self.hidden
        fa, *rest_a = [m for m in self.robot_block if isinstance(m, nn.Linear)]
        fr, *rest_r = [m for m in self.router_block if isinstance(m, nn.Linear)]
        edge_w = torch.cat([fa.weight[:, H:].T, fa.bias[None], fr.weight[:, H:].T, fr.bias[None]])
        per_edge = [(a.weight, a.bias, r.weight, r.bias) for a, r in zip(rest_a, rest_r)]
        p = ConvInputs(g, torch.cat([fa.weight[:, :H], fr.weight[:, :H]]), edge_w, per_edge)
        if self.sum_first:
            wa, ba, wr, br = per_edge.pop()
            p.last_w = torch.cat([wa, wr], dim=1)
            p.bias = (g.counts @ torch.stack([ba, br])).unbind(0)
        return p

    def message(self, h, p: ConvInputs, k: int):
        """Round k's messages (E_k, H); with ``sum_first`` the activations before the last Linear."""
        return self._messages(self._node_part(h, p), p, k, 0, len(p.g.gather[k]))

    def _node_part(self, h, p: ConvInputs):
        """The first Linear's h(s) part of every node, for either kind. Shapes: h (V, H) -> (2V, H)."""
        return F.linear(h, p.node_w).view(2 * len(h), self.hidden)

    def _messages(self, nodes, p: ConvInputs, k: int, lo: int, hi: int):
        """The messages of round k's edges lo:hi (``message``'s rows). Shapes: nodes (2V, H) -> (hi - lo, H)."""
        n = min(max(p.g.n_robot_src[k] - lo, 0), hi - lo)  # robot senders come first
        # In place on the gathered rows: every new (E_k, H) tensor of a 25-round unroll is written outside the cache.
        z = nodes.index_select(0, p.g.gather[k][lo:hi]).addmm_(p.g.edge_x[k][lo:hi], p.edge_w)
        for wa, ba, wr, br in p.per_edge:
            za, zr = z.relu_().split([n, len(z) - n])  # one split: its backward is one cat, two slices' are two zero-fills
            if torch.is_grad_enabled():
                z = torch.cat([F.linear(za, wa, ba), F.linear(zr, wr, br)])
            else:  # both products written into one tensor (the same floats): the cat's copy cost 10 ms a round at 1000 robots
                z = z.new_empty(len(z), len(wa))
                torch.addmm(ba, za, wa.T, out=z[:n])
                torch.addmm(br, zr, wr.T, out=z[n:])
        return z.relu_() if self.sum_first else z

    def aggregate(self, msg, p: ConvInputs, k: int, n_nodes: int):
        if self.sum_first:
            per_kind = torch.zeros(2 * n_nodes, self.hidden, dtype=msg.dtype).index_add_(0, p.g.scatter[k], msg)
            return torch.addmm(p.bias[k], per_kind.view(n_nodes, 2 * self.hidden), p.last_w.T)
        if self.combine is None:
            return torch.zeros(n_nodes, self.hidden, dtype=msg.dtype).index_add_(0, p.g.dst[k], msg)
        return F.linear(SumMax.apply(msg, p.g.dst[k], n_nodes), self.combine.weight, self.combine.bias)

    def update(self, agg):
        return F.layer_norm(agg, (self.hidden,), self.norm.weight, self.norm.bias, self.norm.eps).relu_()

    def propagate(self, h, p: ConvInputs, k: int):
        """Round k of an unroll. Shapes: h (V, H) -> (V, H)."""
        if torch.is_grad_enabled() or len(p.g.gather[k]) <= EDGE_CHUNK:
            return self.update(self.aggregate(self.message(h, p, k), p, k, len(h)))
        return self.update(self._aggregate_chunks(h, p, k))

    def _aggregate_chunks(self, h, p: ConvInputs, k: int):
        """``aggregate(message(...))`` without autograd, about EDGE_CHUNK edges at a time (``edge_chunks``): the same
        floats (each node's sum adds its messages in the same order, a max is exact, a product's rows do not depend on
        how many rows it has past a few), without the (E_k, H) messages and their temporaries at once.
        Shapes: h (V, H) -> (V, H)."""
        V, H, E = len(h), self.hidden, len(p.g.gather[k])
        nodes = self._node_part(h, p)
        total = torch.zeros(2 * V if self.sum_first else V, H, dtype=h.dtype)
        top = None if self.sum_first or self.combine is None else torch.full((V, H), -torch.inf, dtype=h.dtype)
        into = p.g.scatter[k] if self.sum_first else p.g.dst[k]
        for lo, hi in edge_chunks(p.g.n_robot_src[k], E):
            msg = self._messages(nodes, p, k, lo, hi)
            total.index_add_(0, into[lo:hi], msg)
            if top is not None:
                top.scatter_reduce_(0, into[lo:hi, None].expand_as(msg), msg, "amax", include_self=True)
        if self.sum_first:
            return torch.addmm(p.bias[k], total.view(V, 2 * H), p.last_w.T)
        if top is None:
            return total
        top.masked_fill_(top == -torch.inf, 0.0)  # a node without edges: SumMax's zero start
        return F.linear(torch.cat([total, top], dim=1), self.combine.weight, self.combine.bias)

    def forward(self, h, pos, types, is_robot, edge_index, scale: float):
        """One round on one graph. Shapes: h (V, H), pos (V, 2), types (V, 3), is_robot (V,), edge_index (2, E)."""
        return self.propagate(h, self.prepare(RoundGraphs.build(pos[None], types[None], is_robot, edge_index, scale)), 0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(hidden={self.hidden}, layers={self.layers}, blocks=N_a, N_r, aggregate={self.aggr})"


class PointerHead(nn.Module):
    """N_u as a soft pointer over a robot's senders plus one free point (see the module docstring)."""

    def __init__(self, hidden: int, head_layers: int, reach: float, choice: str = "soft", stay_radius: float = 0.0,
                 route_passes: int = 0, route_prior: float = 0.0, route_target: str = "nearest", route_rounds: int = 4,
                 route_k: int = 8):
        super().__init__()
        self.hidden, self.reach, self.choice, self.stay_radius = hidden, reach, choice, stay_radius
        self.route_passes, self.route_target, self.route_rounds, self.route_k = route_passes, route_target, route_rounds, route_k
        if route_passes:
            # A travelling robot's logit for sender s gains route_prior x (s's route excess): a learned weight.
            self.route_prior = nn.Parameter(torch.tensor(float(route_prior)))
        self.score = mlp([2 * hidden + 5 + 2 * (route_passes > 0)] + [hidden] * (head_layers - 1) + [1], None)  # N_p
        self.free = mlp([hidden] + [hidden] * (head_layers - 1) + [3], None)  # N_u: free logit, free point

    def scores(self, h, g: RoundGraphs):
        """The choice's inputs: a logit per edge into a robot and each robot's [free logit, free point].

        Shapes: h (R V, H) the states of g's rounds stacked -> logit (P,) for g.head_dst's edges, free (R Vr, 3).
        """
        dst, H = g.head_dst, self.hidden
        robots = h.index_select(0, g.robot_rows)
        # N_p's first Linear on [h(x), h(s), x(s) - x, T(s)] split like EntityConv's: its h parts once per node.
        w, b = self.score[0].weight, self.score[0].bias
        z = torch.addmm(b, g.head_x, w[:, 2 * H:].T).add_(F.linear(robots, w[:, :H]).index_select(0, dst))
        logit = self.score[1:](z.add_(F.linear(h, w[:, H:2 * H]).index_select(0, g.head_src)))[:, 0]
        if self.route_passes:
            travelling = ~g.robot_reached.index_select(0, dst)
            logit = logit + torch.where(travelling, g.head_x[:, 5], 0.0) * self.route_prior
        if self.choice == "hard":
            logit = logit.masked_fill(self.blocked(g), -torch.inf)
        return logit, self.free(robots)

    def blocked(self, g: RoundGraphs) -> torch.Tensor:
        """(P,) bool: senders a hard choice may not name for a robot not on a target (a travelling
        robot): those within ``stay_radius`` of it, and occupied targets.

        Why: half of the training rows are robots parked on a target, whose label is a sender at zero
        distance (itself, its target). A travelling robot that names such a sender stands still and,
        its state unchanged, names it again every round: about half the robots lost at 15 robots sat on
        a router this way. Once that was masked, most lost robots waited beside a target another robot
        held. The expert itself almost never sends a travelling robot to either (on 300 expert episodes,
        0.07% of its labels are closer than 3 px and 0.3% name an occupied target), so the mask removes
        next to nothing it teaches. A robot knows both from its own position and the target's type T(s).
        """
        occupied = g.head_x[:, 4] > 0  # T(s) = +e3
        return ((g.head_len < self.stay_radius) | occupied) & ~g.robot_reached.index_select(0, g.head_dst)

    def point(self, h, g: RoundGraphs):
        """Shapes: h (R V, H) the states of g's rounds stacked -> (R Vr, 2) the robots' label-space outputs."""
        logit, free = self.scores(h, g)
        return (self.pick if self.choice == "hard" else self.pool)(logit, free, g.head_dst, g.head_rel)

    def pool(self, logit, free, dst, rel):
        """The soft choice: softmax over each robot's senders and free point, of their displacements.

        Shapes: logit (P,) and rel (P, 2) x(s) - x of the edges into robots, dst (P,) their rows of
        free (Vr, 3) [free logit, free point] -> (Vr, 2) label-space outputs.
        """
        free_logit, free_point = free[:, 0], free[:, 1:] * self.reach
        m = free_logit.detach().clone().scatter_reduce(0, dst, logit.detach(), "amax", include_self=True)
        w = torch.exp(logit - m[dst])
        w0 = torch.exp(free_logit - m)
        den = w0.index_add(0, dst, w)
        disp = (w0[:, None] * free_point).index_add(0, dst, w[:, None] * rel) / den[:, None]
        return displacement_to_label(disp, self.reach)

    def pick(self, logit, free, dst, rel):
        """The hard choice of ``learn.loss: ce``: the displacement of each robot's highest-scoring sender,
        or its free point where that scores highest. Shapes as ``pool``."""
        free_logit, free_point = free[:, 0], free[:, 1:] * self.reach
        best = free_logit.scatter_reduce(0, dst, logit, "amax", include_self=True)
        top = logit >= best[dst]
        # Of several senders at the best logit, the first edge: a deterministic tie-break.
        first = torch.full((len(free),), len(dst), dtype=dst.dtype).scatter_reduce(0, dst[top], torch.nonzero(top)[:, 0], "amin")
        named = first < len(dst)
        disp = free_point.clone()
        disp[named] = rel[first[named]]
        return displacement_to_label(disp, self.reach)

    def forward(self, h, pos, types, is_robot, edge_index, scale: float):
        """Shapes: h (V, H), pos (V, 2) -> (V, 2) label-space outputs (zero on non-robot rows)."""
        g = RoundGraphs.build(pos[None], types[None], is_robot, edge_index, scale, self.route_passes, self.route_target,
                              self.route_rounds, route_k=self.route_k)
        return torch.zeros(len(h), 2, dtype=h.dtype).index_copy(0, g.robot_rows, self.point(h, g))

    def __repr__(self) -> str:
        route = (f", route_passes={self.route_passes}, route_prior={float(self.route_prior.detach()):.3g}, "
                 f"route_target={self.route_target}") if self.route_passes else ""
        return f"{type(self).__name__}(hidden={self.hidden}, reach={self.reach:g}, choice={self.choice}{route})"


class NavGNN(nn.Module):
    """Shared-weight robot/router network: EntityConv per round, N_u head on robots."""

    def __init__(self, hidden: int = 64, layers: int = 2, head_layers: int = 2, passes: int = 1, position_scale: float = 100.0,
                 sense_range: float = 0.0, warmup_passes: int = 1, head: str = "mlp", reach: float = 60.0,
                 aggregate: str = "sum", choice: str = "soft", stay_radius: float = 0.0, relays: bool = False,
                 route_passes: int = 0, route_prior: float = 0.0, route_target: str = "nearest", locality: Locality = UNBOUNDED,
                 route_rounds: int = 4, route_k: int = 8):
        super().__init__()
        self.locality = locality  # how many routers and targets a robot hears per round (stages.nn.graphs.Locality)
        self.relays = relays  # which router nodes the policy's graph has (stages.nn.graphs.gnn_routers)
        self.route_passes, self.route_target, self.route_rounds, self.route_k = route_passes, route_target, route_rounds, route_k  # stages.nn.route
        self.hidden, self.passes, self.position_scale, self.sense_range = hidden, passes, position_scale, sense_range
        self.warmup_passes = warmup_passes  # exchanges before the first move (round 0)
        self.reach = reach  # L of the labels it was trained on (waypoint_label): its outputs are decoded at it
        self.head_kind = head
        self.conv = EntityConv(hidden, layers, aggregate)
        if head == "pointer":
            self.head = PointerHead(hidden, head_layers, reach, choice, stay_radius, route_passes, route_prior, route_target,
                                    route_rounds, route_k)
        else:
            self.head = mlp([hidden] + [hidden] * (head_layers - 1) + [2], None)  # N_u

    def sender_bytes(self) -> int | None:
        """Bytes a robot receives from one sender in a round after the first: its state (``state_bytes``) and the
        route field's numbers (``field_bytes``). None for ``assigned`` (it grows with N)."""
        field = self.field_bytes()
        return None if field is None else self.state_bytes() + field

    def state_bytes(self) -> int:
        """A sender's states of a round: ``hidden`` float32 per exchange."""
        return 4 * self.hidden * self.passes

    def field_bytes(self) -> int | None:
        """A sender's route field numbers of a round (``stages.nn.route``): one float64 distance (nearest), a (distance,
        target) pair per proposal round and one more (matched), ``route_k`` such pairs (auction); 0 without the field.
        None for ``assigned``, whose senders relay one distance per free target (it grows with N). With
        ``learn.route_routers`` every router in sight sends these, and only the picked ones their states."""
        route = {0: 0, "nearest": 8, "matched": 12 * (self.route_rounds + 1), "auction": 12 * self.route_k}
        key = 0 if not self.route_passes else self.route_target
        return route.get(key)

    def received_bytes(self, heard: np.ndarray, messages: np.ndarray) -> np.ndarray | None:
        """Bytes each robot receives in a round after the first: the route field from the ``heard`` senders, the states
        of the ``messages`` senders it exchanges them with (the same, but with ``learn.route_routers``), ``robot_bytes``.
        None for ``assigned``. Shapes: (N,) -> (N,)."""
        field = self.field_bytes()
        return None if field is None else heard * field + messages * self.state_bytes() + self.robot_bytes()

    def robot_bytes(self) -> int:
        """Bytes a robot receives in a round besides its senders' (``sender_bytes``): with the auction, per bidding
        round the price (float64) and holder (int32) of each of its ``route_k`` candidates, each from the sender its
        pair came from (``stages.nn.auction``)."""
        auction = self.route_passes and self.route_target == "auction"
        return 12 * self.route_k * self.route_rounds if auction else 0

    def initial_state(self, n_nodes: int) -> torch.Tensor:
        return torch.zeros(n_nodes, self.hidden)

    def states(self, h, g: RoundGraphs, first_passes: int | None = None):
        """g's rounds from states h (``first_passes`` exchanges in the first, if given): the last states and every round's.

        Shapes: h (V, H) -> (V, H), (R V, H).
        """
        p = self.conv.prepare(g)
        states = []
        for k in range(g.n_rounds):
            for _ in range(self.passes if k > 0 or first_passes is None else first_passes):
                h = self.conv.propagate(h, p, k)
            states.append(h)
        return h, torch.cat(states)

    def unroll(self, h, g: RoundGraphs, first_passes: int | None = None):
        """``states`` and the robots' outputs. Shapes: h (V, H) -> (V, H), (R, Vr, 2)."""
        # No round's state depends on the head: one head pass over all rounds, not one per round.
        h, h_all = self.states(h, g, first_passes)
        out = self.head.point(h_all, g) if self.head_kind == "pointer" else self.head(h_all.index_select(0, g.robot_rows))
        return h, out.view(g.n_rounds, -1, 2)

    def step(self, h, pos, types, is_robot, edge_index, scale: float, passes: int | None = None):
        """One communication round: new hidden states and every node's N_u output (zero on non-robot rows)."""
        h, out, _ = self.round(h, pos, types, is_robot, edge_index, scale, passes)
        return h, out

    def round(self, h, pos, types, is_robot, edge_index, scale: float, passes: int | None = None, hops: float = 0.0,
              auction=None):
        """``step``, and the round's graph (its route field inputs: ``RoundGraphs.head_x``; with ``hops`` > 0 the next
        hops of the senders that close to their robot, ``RoundGraphs.head_next``). ``auction``: the targets' prices
        and holders of the last round (``stages.nn.auction.AuctionState``, updated), for ``route_target: auction``."""
        g = RoundGraphs.build(pos[None], types[None], is_robot, edge_index, scale, self.route_passes, self.route_target,
                              self.route_rounds, hops, self.route_k, auction, self.locality)
        h, out = self.unroll(h, g, passes)
        return h, torch.zeros(len(h), 2, dtype=h.dtype).index_copy(0, g.robot_rows, out[0]), g


def waypoint_label(waypoints: np.ndarray, x: np.ndarray, reach: float) -> np.ndarray:
    """Expert waypoint relative to the robot, clipped to ``reach`` = speed x H0, in the unit disk.

    The radius is square-rooted (a displacement of r maps to sqrt(r / reach)):
    squared errors then weigh the last metres to a target, where success is
    decided (reach tolerance 10 against reach 60), as much as far-away headings.
    ``label_to_displacement`` inverts it.
    """
    d = waypoints - x
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    r = np.minimum(n, reach) / reach
    return (d / np.maximum(n, 1e-12) * np.sqrt(r)).astype(np.float32)


def displacement_to_label(d: torch.Tensor, reach: float) -> torch.Tensor:
    """``waypoint_label`` in torch, differentiable: (..., 2) displacement -> unit-disk label."""
    # The floor keeps the gradient of sqrt bounded for a robot pointing at itself.
    n = d.norm(dim=-1, keepdim=True).clamp_min(1e-4)
    return d / n * torch.sqrt(n.clamp_max(reach) / reach)


def label_to_displacement(v: np.ndarray, reach: float) -> np.ndarray:
    """Inverse of ``waypoint_label``: unit-disk output (..., 2) -> displacement of length <= reach."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    v = np.where(n > 1.0, v / np.maximum(n, 1e-12), v)
    return v * np.minimum(n, 1.0) * reach


CHOICE = {"mse": "soft", "ce": "hard"}  # learn.loss -> how the pointer head turns its scores into a waypoint


def model_from_checkpoint(ck: dict, where: str = "checkpoint") -> NavGNN:
    """The policy network of a checkpoint (``stages.artefacts.checkpoint.load_checkpoint``): averaged weights
    where trained so. Weights that do not fit the network the config describes (another architecture, a
    damaged config) are a GnnnavError naming ``where`` (the file)."""
    from stages.artefacts.checkpoint import checkpoint_config

    try:
        c = checkpoint_config(ck)
        lc = c["learn"]
        reach = c["sim"]["speed"] * c["sim"]["dt"] * c["scenario"]["comm_interval"]  # label_reach of that config
        model = NavGNN(lc["hidden"], lc["layers"], lc["head_layers"], lc["passes"], lc["position_scale"], lc["sense_range"],
                       lc["warmup_passes"], lc["head"], reach, lc["aggregate"], CHOICE[lc["loss"]],
                       c["scenario"]["sensing_range"] / 8, lc["relays"], lc["route_passes"],
                       lc["route_prior"], lc["route_target"], Locality.of(lc), lc.get("route_rounds", 4),
                       lc.get("route_k", 8))  # reach_tolerance of that config
        model.load_state_dict(ck.get("ema_state_dict", ck["state_dict"]))  # the policy: averaged weights where trained so
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        what = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise GnnnavError(f"{where}: its weights and config do not describe one network ({type(e).__name__}: {what[:120]}); "
                          "the file is damaged or from another gnnnav; retrain with gnnnav dagger") from None
    return model
