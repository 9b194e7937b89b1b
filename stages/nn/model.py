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
             a = softmax over s of N_p(h(x), h(s), x(s) - x, T(s)). Only about
             half of the expert's waypoints are such senders: measured on 300
             expert episodes (default test maps, 5 robots; ``gnnnav metrics
             --maps --routers``), 24% are routers with an edge and 25% sensed
             targets, but 41% are targets seen beyond the sensing range
             (``capt.direct_edges``) and 11% interior points of router-edge
             polylines (pass-through nodes of ``scenes.plan``), which the head
             can only approximate with its free point. The mlp head has to
             regress every waypoint from a sum of messages and missed targets
             by ~13 px against a reach tolerance of 10.
Both only read the robot's own state and its incoming edges (decentralized).

``learn.aggregate``: "sum" is Eq. 2; "sum+max" feeds the update a linear map of
[sum; element-wise max] of the messages, so one sender's strong message (a free
target two hops away, say) can stand out among a router's 10-30 senders instead
of drowning in their sum. It was tried because lost robots, not crashes, fail
episodes; the figures are in the README (The learner).

Shapes: batched graphs concatenate the nodes of many environments; edge_index
(2, E) holds (source, destination) node indices into the concatenation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def mlp(sizes: list[int], out_act: nn.Module | None) -> nn.Sequential:
    mods: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        mods += [nn.Linear(a, b), nn.ReLU()]
    mods.append(nn.Linear(sizes[-2], sizes[-1]))
    if out_act is not None:
        mods.append(out_act)
    return nn.Sequential(*mods)


class EntityConv(nn.Module):
    """One round of Eq. (2), laid out like PyG's MessagePassing: message / aggregate / update."""

    def __init__(self, hidden: int, layers: int, aggregate: str = "sum"):
        super().__init__()
        self.hidden, self.layers, self.aggr = hidden, layers, aggregate
        sizes = [hidden + 5] + [hidden] * layers
        self.robot_block = mlp(sizes, None)  # N_a
        self.router_block = mlp(sizes, None)  # N_r (routers and targets)
        self.combine = nn.Linear(2 * hidden, hidden) if aggregate == "sum+max" else None
        self.norm = nn.LayerNorm(hidden)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.LayerNorm)):
                m.reset_parameters()

    def message(self, h_src, rel, type_src, src_is_robot):
        z = torch.cat([h_src, rel, type_src], dim=1)
        out = torch.empty(len(z), self.hidden, dtype=z.dtype)
        out[src_is_robot] = self.robot_block(z[src_is_robot])
        out[~src_is_robot] = self.router_block(z[~src_is_robot])
        return out

    def aggregate(self, msg, dst, n_nodes):
        total = torch.zeros(n_nodes, self.hidden, dtype=msg.dtype).index_add_(0, dst, msg)
        if self.combine is None:
            return total
        # Every node has its self edge, so no row of the max is left at the zero start.
        top = torch.zeros_like(total).scatter_reduce(0, dst[:, None].expand(-1, self.hidden), msg, "amax", include_self=False)
        return self.combine(torch.cat([total, top], dim=1))

    def update(self, agg):
        return torch.relu(self.norm(agg))

    def forward(self, h, pos, types, is_robot, edge_index, scale: float):
        src, dst = edge_index
        rel = (pos[src] - pos[dst]) / scale
        return self.update(self.aggregate(self.message(h[src], rel, types[src], is_robot[src]), dst, len(h)))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(hidden={self.hidden}, layers={self.layers}, blocks=N_a, N_r, aggregate={self.aggr})"


class PointerHead(nn.Module):
    """N_u as a soft pointer over a robot's senders plus one free point (see the module docstring)."""

    def __init__(self, hidden: int, head_layers: int, reach: float):
        super().__init__()
        self.hidden, self.reach = hidden, reach
        self.score = mlp([2 * hidden + 5] + [hidden] * (head_layers - 1) + [1], None)  # N_p
        self.free = mlp([hidden] + [hidden] * (head_layers - 1) + [3], None)  # N_u: free logit, free point

    def forward(self, h, pos, types, is_robot, edge_index, scale: float):
        """Shapes: h (V, H), pos (V, 2) -> (V, 2) label-space outputs (zero on non-robot rows)."""
        src, dst = edge_index
        keep = is_robot[dst]
        src, dst = src[keep], dst[keep]
        rel = pos[src] - pos[dst]
        logit = self.score(torch.cat([h[dst], h[src], rel / scale, types[src]], dim=1))[:, 0]
        free = self.free(h)
        free_logit, free_point = free[:, 0], free[:, 1:] * self.reach
        m = free_logit.detach().clone().scatter_reduce(0, dst, logit.detach(), "amax", include_self=True)
        w = torch.exp(logit - m[dst])
        w0 = torch.exp(free_logit - m)
        den = w0.index_add(0, dst, w)
        disp = (w0[:, None] * free_point).index_add(0, dst, w[:, None] * rel) / den[:, None]
        return torch.where(is_robot[:, None], displacement_to_label(disp, self.reach), torch.zeros_like(disp))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(hidden={self.hidden}, reach={self.reach:g})"


class NavGNN(nn.Module):
    """Shared-weight robot/router network: EntityConv per round, N_u head on robots."""

    def __init__(self, hidden: int = 64, layers: int = 2, head_layers: int = 2, passes: int = 1, position_scale: float = 100.0,
                 sense_range: float = 0.0, warmup_passes: int = 1, head: str = "mlp", reach: float = 60.0,
                 aggregate: str = "sum"):
        super().__init__()
        self.hidden, self.passes, self.position_scale, self.sense_range = hidden, passes, position_scale, sense_range
        self.warmup_passes = warmup_passes  # exchanges before the first move (round 0)
        self.head_kind = head
        self.conv = EntityConv(hidden, layers, aggregate)
        if head == "pointer":
            self.head = PointerHead(hidden, head_layers, reach)
        else:
            self.head = mlp([hidden] + [hidden] * (head_layers - 1) + [2], None)  # N_u

    def initial_state(self, n_nodes: int) -> torch.Tensor:
        return torch.zeros(n_nodes, self.hidden)

    def step(self, h, pos, types, is_robot, edge_index, scale: float, passes: int | None = None):
        """One communication round: new hidden states and every node's N_u output (use robots' rows)."""
        for _ in range(self.passes if passes is None else passes):
            h = self.conv(h, pos, types, is_robot, edge_index, scale)
        if self.head_kind == "pointer":
            return h, self.head(h, pos, types, is_robot, edge_index, scale)
        return h, self.head(h)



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


def model_from_checkpoint(ck: dict) -> NavGNN:
    """The policy network of a checkpoint (``stages.artefacts.checkpoint.load_checkpoint``): averaged weights where trained so."""
    from stages.artefacts.checkpoint import checkpoint_config

    c = checkpoint_config(ck)
    lc = c["learn"]
    reach = c["sim"]["speed"] * c["sim"]["dt"] * c["scenario"]["comm_interval"]  # label_reach of that config
    model = NavGNN(lc["hidden"], lc["layers"], lc["head_layers"], lc["passes"], lc["position_scale"], lc["sense_range"],
                   lc["warmup_passes"], lc["head"], reach, lc["aggregate"])
    model.load_state_dict(ck.get("ema_state_dict", ck["state_dict"]))  # the policy: averaged weights where trained so
    return model
