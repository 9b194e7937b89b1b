"""The learned policy: the robot/router GNN (``stages.nn``) driving every robot of a batch.

Registry name ``gnn``; built from a checkpoint path, so a rollout task naming it can
be rebuilt in another process.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np
import torch
from scipy.spatial import cKDTree

from stages.geometry.points import clip_norm
from stages.geometry.spatial import CROWD, nearest_in_each
from stages.nn.auction import AuctionState
from stages.nn.graphs import gnn_routers, node_types, pair_edges, reach_flags, robot_edge_pairs, sense_reach, target_edges
from stages.nn.model import NavGNN, label_to_displacement
from stages.policies.giveway import GiveWay
from stages.policies.lost import FieldFallback
from stages.scenes.plan import MapPlan


TRACE_ROBOTS = 64  # robots per environment from which a rollout records no trace (GNNController.trace)

class GNNController:
    """Decentralized policy: every H0 steps (``gnn.round_interval`` where set) one GNN round on the communication
    graph built from current positions; each robot then drives toward the waypoint its own
    N_u output names, for H0 steps (ORCA modulates every step, in the simulator).

    A robot's output depends only on its own hidden state, i.e. on what reached it
    over its communication edges (visible routers within d_l) and on itself.
    """

    name = "gnn"

    def __init__(self, model: NavGNN, config, plans: list[MapPlan], targets: np.ndarray, graphs):
        self.model, self.config, self.plans = model, config, plans
        self.sense_range = model.sense_range
        self.targets = targets
        # one k-d tree of the targets per environment, for the controller's nearest target per robot: in crowds only
        # (``nearest_in_each`` uses dense distances below CROWD)
        self.target_trees = [cKDTree(t) for t in targets] if targets.shape[1] >= CROWD else None
        self.H0 = config.gnn.round_interval or config.scenario.comm_interval
        self.L = model.reach  # the label reach it was trained with, whatever this config's H0
        self.speed = config.step_length
        self.tol = config.reach_tolerance
        self.park = config.capt.park_radius
        B, N = targets.shape[:2]
        self.routers = [gnn_routers(p, g, model.relays) for p, g in zip(plans, graphs)]
        self.target_router = [target_edges(p, t, config.scenario.comm_range, r, self.model.locality)
                              for p, t, (r, _) in zip(plans, targets, self.routers)]
        self.target_pairs = [np.nonzero(tr) for tr in self.target_router]
        # the targets' sight fans, for the robots' sense_k nearest targets in sight (built once an episode)
        reach = sense_reach(config.scenario.comm_range, self.sense_range)
        self.target_fans = [p.fans(t, reach, keep=False) if model.locality.targets and reach > 0 else None
                            for p, t in zip(plans, targets)]
        self.offsets = np.cumsum([0] + [2 * N + len(r) for r, _ in self.routers])
        self.robot_rows = torch.from_numpy(np.concatenate([o + np.arange(N) for o in self.offsets[:-1]]))
        self.is_robot = torch.from_numpy(np.concatenate([np.r_[np.ones(N, bool), np.zeros(len(r) + N, bool)] for r, _ in self.routers]))
        self.h = model.initial_state(int(self.offsets[-1]))
        self.hold = None
        self.steps = 0
        self.rounds = [[] for _ in range(B)]  # per environment, per round: (robot_router, robot_target) pairs, waypoints
        self.costs = []  # per round of the batch: seconds, the robots' largest and mean in-degree (senders heard), their
        # largest and mean received bytes (NavGNN.received_bytes; None where it grows with N)
        g = config.gnn
        self.give_way = GiveWay(B, N, g.give_way_after, g.give_way_steps, config.robot.radius, self.speed) if g.give_way else None
        self.fallback = FieldFallback(B, N, g.lost_rounds, g.follow_rounds) if g.follow_field and model.route_passes else None
        self.auction = AuctionState()  # the targets' prices and holders between rounds (route_target: auction)

    @torch.no_grad()
    def communicate(self, x: np.ndarray) -> None:
        start = time.perf_counter()
        pos, types, edges, heard, travelling = [], [], [], [], []
        N = x.shape[1]
        for b, (p, (routers, router_edges)) in enumerate(zip(self.plans, self.routers)):
            M = len(routers)
            rr, rt = robot_edge_pairs(p, x[b], self.config.scenario.comm_range, self.sense_range, self.targets[b], routers,
                                      self.model.locality, self.target_fans[b])
            heard.append((rr, rt))
            rf, tf = reach_flags(x[b], self.targets[b], self.tol)
            travelling.append(~rf)
            pos.append(np.concatenate([x[b], routers, self.targets[b]]).astype(np.float32))
            types.append(node_types(N, M, rf, tf))
            edges.append(pair_edges(N, M, router_edges, rr, self.target_pairs[b], rt) + self.offsets[b])
        self.model.eval()
        self.h, out, g = self.model.round(self.h, torch.from_numpy(np.concatenate(pos)), torch.from_numpy(np.concatenate(types)),
                                      self.is_robot, torch.from_numpy(np.concatenate(edges, axis=1)), self.model.position_scale,
                                      self.model.warmup_passes if self.steps == 0 else None,
                                      self.config.robot.radius if self.fallback is not None else 0.0,  # best_senders' reach
                                      self.auction)
        w = out[self.robot_rows].numpy().astype(np.float64).reshape(x.shape)
        self.hold = x + label_to_displacement(w, self.L)
        if self.fallback is not None:
            self.hold = self.fallback.update(x, self.hold, best_senders(g, x, self.config.robot.radius), np.stack(travelling))
        if N < TRACE_ROBOTS:
            for log, (rr, rt), hold in zip(self.rounds, heard, self.hold):
                log.append((rr, rt, hold))
        degree = np.stack([np.bincount(rr[0], minlength=N) + np.bincount(rt[0], minlength=N) + 1 for rr, rt in heard])
        got = self.model.received_bytes(degree.ravel(), np.bincount(g.head_dst.numpy(), minlength=degree.size))
        self.costs.append((time.perf_counter() - start, int(degree.max()), float(degree.mean()),
                           None if got is None else (int(got.max()), float(got.mean()))))

    def trace(self, b: int, steps: int) -> dict[str, np.ndarray]:
        """What environment ``b`` heard and output in the rounds of its first ``steps`` steps (the viewer's
        layers; the rollouts artefact's optional ``trace`` group). Shapes: R = ceil(steps / H0) rounds;
        nodes (M, 2) the GNN's routers (relays included), node_edges (E, 2), target_router (N, M),
        robot_router (R, N, M), robot_target (R, N, N), waypoints (R, N, 2) each robot's output point;
        comm_interval H0. Empty from TRACE_ROBOTS robots: the dense arrays would be R x N x M (350 MB for an
        episode of 1000 robots and 3 500 routers)."""
        R = max(1, -(-steps // self.H0))
        log = self.rounds[b][:R]
        nodes, node_edges = self.routers[b]
        N, M = self.targets.shape[1], len(nodes)
        if N >= TRACE_ROBOTS:
            return {}
        rr, rt = np.zeros((len(log), N, M), bool), np.zeros((len(log), N, N), bool)
        for k, ((ri, ra), (si, sj), _) in enumerate(log):
            rr[k, ri, ra], rt[k, si, sj] = True, True
        return {"nodes": np.asarray(nodes, np.float32), "node_edges": np.asarray(node_edges, np.int32),
                "target_router": self.target_router[b], "robot_router": rr, "robot_target": rt,
                "waypoints": np.stack([r[2] for r in log]).astype(np.float32), "comm_interval": self.H0}

    def controls(self, x: np.ndarray, active: np.ndarray):
        if self.steps % self.H0 == 0:
            self.communicate(x)
        self.steps += 1
        u = clip_norm(self.hold - x, self.speed)
        u[~active] = 0.0
        # each robot's nearest target, in crowds from a k-d tree per environment (an all-pairs array costs N^2 every step)
        dist, nearest = nearest_in_each(x, self.targets, self.target_trees)
        if self.park > 0:
            # capt.park_radius, as the expert: a robot this close to a target its waypoint is on stops there
            # (a car cannot drive onto a point off its axis); its own position and output, and a target it senses
            t = np.take_along_axis(self.targets, nearest[..., None], axis=1)
            u[(dist < self.park) & (np.linalg.norm(self.hold - t, axis=-1) < self.tol)] = 0.0
        if self.config.gnn.hold_parked:
            # The network learned to vacate targets from the expert's reassignments, which shift parked robots along;
            # in crowds robots left targets that no one then took (50 robots on MovingAI windows: 0.714 -> 1.000)
            u[self._parked(x)] = 0.0
        if self.give_way is not None:
            self.give_way.apply(u, x, self.hold, dist < self.tol, active)
        return u, nearest

    def _parked(self, x: np.ndarray) -> np.ndarray:
        """(B, N) bool: each target's nearest robot where it is within reach of it (``gnn.hold_parked``). A robot knows
        it from its own sensing: a robot nearer to a target within reach is within 2 reach of it, well inside d_s.
        Shapes: x (B, N, 2)."""
        out = np.zeros(x.shape[:2], bool)
        d, i = nearest_in_each(self.targets, x)
        b, t = np.nonzero(d < self.tol)
        out[b, i[b, t]] = True
        return out


def best_senders(g, x: np.ndarray, min_distance: float) -> np.ndarray:
    """Each robot's best route field sender as a position: of the senders that know a way, the least route excess,
    then the farthest (on one shortest way, the farthest is the furthest along it). A sender closer than
    ``min_distance`` stands for its next hop (``g.head_next``, where built): a router the robot stands on leads
    nowhere itself, and its next hop may be one the robot does not hear; without a next hop it is left out.
    NaN where none. Shapes: g a one-round RoundGraphs of the batch, x (B, N, 2) -> (B, N, 2)."""
    excess, known = g.head_x[:, -2].numpy(), g.head_x[:, -1].numpy()
    dst, rel = g.head_dst.numpy(), g.head_rel.numpy().astype(np.float64)
    n = x.shape[0] * x.shape[1]
    if g.head_next is not None:
        on = (np.hypot(rel[:, 0], rel[:, 1]) <= min_distance) & np.isfinite(g.head_next[:, 0])
        rel = np.where(on[:, None], g.head_next, rel)
    far = np.hypot(rel[:, 0], rel[:, 1])
    score = np.where((known > 0) & (far > min_distance), excess, np.inf)
    pick = _best_per_robot(dst, score.astype(np.float64), far, n)
    robots = np.flatnonzero(pick >= 0)
    best = np.full((n, 2), np.nan)
    best[robots] = x.reshape(n, 2)[robots] + rel[pick[robots]]
    return best.reshape(x.shape)


@nb.njit(cache=True)
def _best_per_robot(dst, score, far, n):
    """Per robot (dst in [0, n)) its edge of least finite score, then the farthest, then the first; -1 where none.
    One pass: a lexsort of every edge into a robot cost 7 ms a round at 1000 robots."""
    best = np.full(n, -1, np.int64)
    for t in range(dst.shape[0]):
        if not np.isfinite(score[t]):
            continue
        c = best[dst[t]]
        if c < 0 or score[t] < score[c] or (score[t] == score[c] and far[t] > far[c]):
            best[dst[t]] = t
    return best


class GNNPolicy:
    """The GNN's weights, bound to each batch as a ``GNNController``."""

    name = "gnn"

    def __init__(self, model: NavGNN):
        self.model = model
        model.eval()

    @staticmethod
    def from_checkpoint(path) -> "GNNPolicy":
        from stages.artefacts.checkpoint import load_checkpoint
        from stages.nn.model import model_from_checkpoint

        return GNNPolicy(model_from_checkpoint(load_checkpoint(path), str(path)))

    def controller(self, config, plans, targets, graphs) -> GNNController:
        return GNNController(self.model, config, plans, targets, graphs)
