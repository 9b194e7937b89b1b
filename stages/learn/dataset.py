"""Imitation datasets: every H0 steps of a rollout become one round of the recurrent GNN.

An episode's loss sums the squared error of every robot's output over its
R = floor(H / H0) rounds (Eq. 3). ``Batch`` turns dataset episodes into the per-round
tensors of a training unroll.
"""

from __future__ import annotations

import numpy as np
import torch

from stages.errors import GnnnavError
from stages.nn.graphs import comm_edges, edges_of, node_types, reach_flags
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
    rr = np.stack([comm_edges(plan, xk, config.scenario.comm_range) for xk in x])
    rt = np.stack([comm_edges(plan, xk, config.learn.sense_range, ep.targets) for xk in x])
    flags = [reach_flags(xk, ep.targets, tol) for xk in x]
    return {
        "id": f"r{dagger_round:03d}-{ep.episode_id}", "map_id": ep.map_id, "dagger_round": dagger_round, "source": ep.episode_id,
        "live_rounds": int(min(R, -(-T // H0) + 1)),
        "routers": graph.router_positions, "router_edges": graph.router_edges, "targets": ep.targets,
        "positions": x.astype(np.float32), "labels": waypoint_label(w, x, config.label_reach),
        "robot_router": rr, "target_router": comm_edges(plan, ep.targets, config.scenario.comm_range), "robot_target": rt,
        "robot_reached": np.stack([f[0] for f in flags]), "target_reached": np.stack([f[1] for f in flags]),
    }


class Batch:
    """Per-round tensors of several environments, nodes concatenated (robots, routers, targets each).

    Shapes per round k: pos[k] (V, 2), types[k] (V, 3), edges[k] (2, E_k),
    labels[k] (sum N, 2), live[k] (sum N,) bool (the robot's episode still runs);
    robot_rows (sum N,) rows of robot nodes; is_robot (V,). Rounds after every
    episode's ``live_rounds`` are left out.
    """

    def __init__(self, episodes: list[dict]):
        R = max(ep["live_rounds"] for ep in episodes)
        offsets, rows, robot = [0], [], []
        for ep in episodes:
            N, M = len(ep["targets"]), len(ep["routers"])
            rows.append(offsets[-1] + np.arange(N))
            robot.append(np.r_[np.ones(N, bool), np.zeros(M + N, bool)])
            offsets.append(offsets[-1] + 2 * N + M)
        self.n_nodes = offsets[-1]
        self.robot_rows = torch.from_numpy(np.concatenate(rows))
        self.is_robot = torch.from_numpy(np.concatenate(robot))
        self.pos, self.types, self.edges, self.labels, self.live = [], [], [], [], []
        for k in range(R):
            self.live.append(torch.from_numpy(np.concatenate(
                [np.full(len(ep["targets"]), k < ep["live_rounds"]) for ep in episodes])))
            pos, types, edges, labels = [], [], [], []
            for ep, o in zip(episodes, offsets):
                N, M = len(ep["targets"]), len(ep["routers"])
                pos.append(np.concatenate([ep["positions"][k], ep["routers"], ep["targets"]]).astype(np.float32))
                types.append(node_types(N, M, ep["robot_reached"][k], ep["target_reached"][k]))
                edges.append(edges_of(N, M, ep["router_edges"], ep["robot_router"][k], ep["target_router"], ep["robot_target"][k]) + o)
                labels.append(ep["labels"][k])
            self.pos.append(torch.from_numpy(np.concatenate(pos)))
            self.types.append(torch.from_numpy(np.concatenate(types)))
            self.edges.append(torch.from_numpy(np.concatenate(edges, axis=1)))
            self.labels.append(torch.from_numpy(np.concatenate(labels)))


def dataset_attrs(config) -> dict:
    return {"comm_interval": config.scenario.comm_interval, "rounds": rounds_of(config), "label_reach": config.label_reach}


