"""Imitation datasets: every H0 steps of a rollout become one round of the recurrent GNN.

An episode's loss sums the squared error of every robot's output over its
R = floor(H / H0) rounds (Eq. 3). ``Batch`` turns dataset episodes into the per-round
tensors of a training unroll.
"""

from __future__ import annotations

import numpy as np
import torch

from stages.errors import GnnnavError
from stages.nn.graphs import Locality, gnn_routers, node_types, reach_flags, robot_edges, round_edges, target_edges
from stages.nn.model import waypoint_label
from stages.scenes.plan import MapPlan


def rounds_of(config) -> int:
    return config.scenario.horizon_train // config.scenario.comm_interval


def dataset_episode(ep, plan: MapPlan, graph, config, dagger_round: int) -> dict:
    """Down-sample one rollout every H0 steps into what the GNN needs.

    After an episode ends early (all targets reached) its last state repeats,
    with the expert's last waypoint as label, so every episode has R rounds;
    ``live_rounds`` counts the rounds up to and including the first at the final
    state: the loss skips the rest (an expert episode ends after ~165 of 500
    steps, so most of its padded rounds would teach "stay" 15 more times).
    """
    if ep.expert_waypoints is None:
        raise GnnnavError(f"episode {ep.episode_id} has no expert_waypoints; roll out with the expert or DAgger")
    H0, R, tol = config.scenario.comm_interval, rounds_of(config), config.reach_tolerance
    T = len(ep.controls)
    steps = np.minimum(np.arange(R) * H0, T)
    x = ep.positions[steps]
    w = ep.expert_waypoints[np.minimum(steps, T - 1)]
    routers, router_edges = gnn_routers(plan, graph, config.learn.relays)
    rr, rt = (np.stack(e) for e in zip(*(robot_edges(plan, xk, config.scenario.comm_range, config.learn.sense_range, ep.targets,
                                                     routers, Locality.of(config.learn)) for xk in x)))
    flags = [reach_flags(xk, ep.targets, tol) for xk in x]
    return {
        "id": f"r{dagger_round:03d}-{ep.episode_id}", "map_id": ep.map_id, "dagger_round": dagger_round, "source": ep.episode_id,
        "live_rounds": int(min(R, -(-T // H0) + 1)),
        "routers": routers, "router_edges": router_edges, "targets": ep.targets,
        "positions": x.astype(np.float32), "labels": waypoint_label(w, x, config.label_reach),
        "robot_router": rr, "target_router": target_edges(plan, ep.targets, config.scenario.comm_range, routers,
                                                                Locality.of(config.learn)), "robot_target": rt,
        "robot_reached": np.stack([f[0] for f in flags]), "target_reached": np.stack([f[1] for f in flags]),
    }


class Batch:
    """The tensors of a training unroll over several environments, nodes concatenated (robots, routers, targets each).

    Shapes: pos (R, V, 2), types (R, V, 3), labels (R, sum N, 2), live (R, sum N) bool (the robot's
    episode still runs); edges (2, E) all rounds' edges, rows r V + v (node v of round r);
    robot_rows (sum N,) rows of robot nodes; is_robot (V,). Rounds after every episode's
    ``live_rounds`` are left out, and so are an episode's edges after its own: the loss reads no
    state of its later rounds and environments share no edge, so they would only cost time
    (30% of the (episode, round) pairs of a batch of 8 expert episodes).
    """

    def __init__(self, episodes: list[dict]):
        R = max(ep["live_rounds"] for ep in episodes)
        sizes = [(len(ep["targets"]), len(ep["routers"])) for ep in episodes]
        offsets = np.cumsum([0] + [2 * N + M for N, M in sizes])
        V = self.n_nodes = int(offsets[-1])
        self.robot_rows = torch.from_numpy(np.concatenate([o + np.arange(N) for o, (N, _) in zip(offsets, sizes)]))
        self.is_robot = torch.from_numpy(np.concatenate([np.r_[np.ones(N, bool), np.zeros(M + N, bool)] for N, M in sizes]))
        pos, types, edges = [], [], []
        for ep, o, (N, M) in zip(episodes, offsets, sizes):
            x = ep["positions"][:R]
            fixed = [np.broadcast_to(ep["routers"], (R, M, 2)), np.broadcast_to(ep["targets"], (R, N, 2))]
            pos.append(np.concatenate([x, *fixed], axis=1))
            types.append(node_types(N, M, ep["robot_reached"][:R], ep["target_reached"][:R]))
            live = ep["live_rounds"]
            e, k = round_edges(N, M, ep["router_edges"], ep["robot_router"][:live], ep["target_router"],
                               ep["robot_target"][:live])
            edges.append(e + o + k * V)
        self.pos = torch.from_numpy(np.concatenate(pos, axis=1).astype(np.float32))
        self.types = torch.from_numpy(np.concatenate(types, axis=1))
        self.edges = torch.from_numpy(np.concatenate(edges, axis=1))
        self.labels = torch.from_numpy(np.concatenate([ep["labels"][:R] for ep in episodes], axis=1))
        ends = np.concatenate([np.full(N, ep["live_rounds"]) for ep, (N, _) in zip(episodes, sizes)])
        self.live = torch.from_numpy(np.arange(R)[:, None] < ends)


def dataset_attrs(config) -> dict:
    return {"comm_interval": config.scenario.comm_interval, "rounds": rounds_of(config), "label_reach": config.label_reach}


