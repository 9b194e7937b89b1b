"""Imitation learning of the GNN: datasets from rollouts, training (Eq. 3), DAgger (Algorithm 3),
and the learned policy as a rollout controller.

Every H0 steps of a rollout become one round of the recurrent GNN; an
episode's loss sums the squared error of every robot's output over its
R = floor(H / H0) rounds (Eq. 3; we average instead of summing so the learning
rate does not depend on batch size). DAgger round 0 rolls out the pure expert
(beta = 1) on D environments; round r > 0 rolls out M((1 - beta) u_gnn + beta u_expert)
on D' new environments with beta = gamma^r, the expert labelling every visited
state. A checkpoint (weights, optimizer, round, config) is written after every
round; a stopped run resumes from it.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from stages import rollout as ro
from stages.artefacts import GNNNAV_VERSION, atomic_write_bytes, dataset_rounds, read_dataset, sha256_json, write_dataset
from stages.config import Config
from stages.errors import GnnnavError
from stages.expert import CaptParams, ExpertBatch, MapPlan, visibility_where
from stages.gnn import NavGNN, edges_of, label_to_displacement, node_types, reach_flags, waypoint_label


def label_reach(config: Config) -> float:
    """L: how far a robot gets in one communication interval."""
    return config.expert.speed * config.expert.dt * config.scenario.comm_interval


def rounds_of(config: Config) -> int:
    return config.scenario.horizon_train // config.scenario.comm_interval


def comm_edges(plan: MapPlan, points: np.ndarray, comm_range: float, others: np.ndarray | None = None) -> np.ndarray:
    """(K, M) bool: point k and router m (or ``others[m]``) see each other in the free space and are within range."""
    others = plan.nodes[: plan.n_routers] if others is None else np.ascontiguousarray(others, np.float64)
    if comm_range <= 0:
        return np.zeros((len(points), len(others)), bool)
    near = np.linalg.norm(points[:, None] - others[None], axis=-1) <= comm_range
    return visibility_where(np.ascontiguousarray(points, np.float64), others, near, plan.edges)


# --- datasets -------------------------------------------------------------

def dataset_episode(ep, plan: MapPlan, graph, config: Config, dagger_round: int) -> dict:
    """Down-sample one rollout every H0 steps into what the GNN needs.

    After an episode ends early (all targets reached) its last state repeats,
    with the expert's last waypoint as label, so every episode has R rounds;
    ``live_rounds`` counts the rounds up to and including the first at the final
    state: the loss skips the rest (an expert episode ends after ~165 of 500
    steps, so most of its padded rounds would teach "stay" 15 more times).
    """
    if ep.expert_waypoints is None:
        raise GnnnavError(f"episode {ep.episode_id} has no expert_waypoints; roll out with the expert or DAgger")
    H0, R, tol = config.scenario.comm_interval, rounds_of(config), config.scenario.sensing_range / 8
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
        "positions": x.astype(np.float32), "labels": waypoint_label(w, x, label_reach(config)),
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


def batch_loss(model: NavGNN, batch: Batch, scale: float) -> torch.Tensor:
    """Eq. (3), averaged over the live (robot, round) pairs of a recurrent unroll."""
    h = model.initial_state(batch.n_nodes)
    total, count = 0.0, 0
    for k in range(len(batch.pos)):
        h, out = model.step(h, batch.pos[k], batch.types[k], batch.is_robot, batch.edges[k], scale,
                            model.warmup_passes if k == 0 else None)
        err = ((out[batch.robot_rows] - batch.labels[k]) ** 2).sum(dim=1)
        total = total + err[batch.live[k]].sum()
        count += int(batch.live[k].sum())
    return total / max(count, 1)


def train_epochs(model, optimizer, data: list[dict], config: Config, epochs: int, rng: np.random.Generator, progress=None,
                 ema: NavGNN | None = None) -> list[float]:
    """E epochs of Adam over ``data``; returns the mean loss of each epoch.

    ``ema`` (a copy of ``model``) follows the weights as an exponential moving average
    with ``learn.ema_decay`` after every step. Why: the closed-loop success of
    consecutive rounds' raw weights swings by +-0.1; on 300 expert episodes after 60
    epochs the average reached SR 0.31 / RR 0.79 on 100 held-out episodes, the raw
    weights 0.23 / 0.72.
    """
    lc = config.learn
    losses = []
    model.train()
    for _ in range(epochs):
        order = rng.permutation(len(data))
        chunks = [order[i:i + lc.batch] for i in range(0, len(order), lc.batch)]
        it = progress(chunks, len(chunks), "train") if progress else chunks
        total, count = 0.0, 0
        for idx in it:
            batch = Batch([data[i] for i in idx])
            optimizer.zero_grad()
            loss = batch_loss(model, batch, model.position_scale)
            loss.backward()
            optimizer.step()
            if ema is not None:
                # Warm-up (as TensorFlow's num_updates): a short run's average must not stay at the random start.
                t = float(optimizer.state[next(iter(model.parameters()))]["step"])
                d = min(lc.ema_decay, (1 + t) / (10 + t))
                with torch.no_grad():
                    for pe, pm in zip(ema.parameters(), model.parameters()):
                        pe.mul_(d).add_(pm, alpha=1 - d)
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        losses.append(total / max(count, 1))
    return losses


# --- the learned policy in the simulator -----------------------------------

class GNNController:
    """Decentralized policy: every H0 steps one GNN round on the communication graph
    built from current positions; each robot then drives toward the waypoint its own
    N_u output names, for H0 steps (ORCA modulates every step, in the simulator).

    A robot's output depends only on its own hidden state, i.e. on what reached it
    over its communication edges (visible routers within d_l) and on itself.
    """

    name = "gnn"

    def __init__(self, model: NavGNN, config: Config, plans: list[MapPlan], targets: np.ndarray, graphs):
        self.model, self.config, self.plans, self.graphs = model, config, plans, graphs
        self.sense_range = model.sense_range
        self.targets = targets
        self.H0 = config.scenario.comm_interval
        self.L = label_reach(config)
        self.speed = config.expert.speed * config.expert.dt
        self.tol = config.scenario.sensing_range / 8
        B, N = targets.shape[:2]
        self.target_router = [comm_edges(p, t, config.scenario.comm_range) for p, t in zip(plans, targets)]
        self.offsets = np.cumsum([0] + [2 * N + p.n_routers for p in plans])
        self.robot_rows = torch.from_numpy(np.concatenate([o + np.arange(N) for o in self.offsets[:-1]]))
        self.is_robot = torch.from_numpy(np.concatenate([np.r_[np.ones(N, bool), np.zeros(p.n_routers + N, bool)] for p in plans]))
        self.h = model.initial_state(int(self.offsets[-1]))
        self.hold = None
        self.steps = 0

    @torch.no_grad()
    def communicate(self, x: np.ndarray) -> None:
        pos, types, edges = [], [], []
        N = x.shape[1]
        for b, (p, g) in enumerate(zip(self.plans, self.graphs)):
            M = p.n_routers
            rr = comm_edges(p, x[b], self.config.scenario.comm_range)
            rt = comm_edges(p, x[b], self.sense_range, self.targets[b])
            rf, tf = reach_flags(x[b], self.targets[b], self.tol)
            pos.append(np.concatenate([x[b], p.nodes[:M], self.targets[b]]).astype(np.float32))
            types.append(node_types(N, M, rf, tf))
            edges.append(edges_of(N, M, g.router_edges, rr, self.target_router[b], rt) + self.offsets[b])
        self.model.eval()
        self.h, out = self.model.step(self.h, torch.from_numpy(np.concatenate(pos)), torch.from_numpy(np.concatenate(types)),
                                      self.is_robot, torch.from_numpy(np.concatenate(edges, axis=1)), self.model.position_scale,
                                      self.model.warmup_passes if self.steps == 0 else None)
        w = out[self.robot_rows].numpy().astype(np.float64).reshape(x.shape)
        self.hold = x + label_to_displacement(w, self.L)

    def controls(self, x: np.ndarray, active: np.ndarray):
        if self.steps % self.H0 == 0:
            self.communicate(x)
        self.steps += 1
        u = self.hold - x
        n = np.linalg.norm(u, axis=-1, keepdims=True)
        u = np.where(n > self.speed, u * (self.speed / np.maximum(n, 1e-12)), u)
        u[~active] = 0.0
        nearest = np.linalg.norm(x[:, :, None] - self.targets[:, None], axis=-1).argmin(axis=2)
        return u, nearest


class MixedController:
    """DAgger's M((1 - beta) u_gnn + beta u_expert); the expert labels every state."""

    name = "dagger"

    def __init__(self, expert: ExpertBatch, gnn: GNNController, beta: float):
        self.expert, self.gnn, self.beta = expert, gnn, beta

    @property
    def expert_waypoints(self):
        return self.expert.waypoints

    def controls(self, x, active):
        ue, a = self.expert.controls(x, active)
        ug, _ = self.gnn.controls(x, active)
        return (1 - self.beta) * ug + self.beta * ue, a


def gnn_controller(model: NavGNN):
    return lambda config, plans, targets, graphs: GNNController(model, config, plans, targets, graphs)


def mixed_controller(model: NavGNN, beta: float):
    def make(config, plans, targets, graphs):
        return MixedController(ExpertBatch(plans, targets, CaptParams.from_config(config)), GNNController(model, config, plans, targets, graphs), beta)

    return make


# --- checkpoints and the DAgger loop -------------------------------------

PREDATED = {"head": "mlp", "aggregate": "sum"}  # learn keys that change the network, as checkpoints without them were built


def new_model(config: Config) -> NavGNN:
    torch.manual_seed(config.learn.seed)
    lc = config.learn
    return NavGNN(lc.hidden, lc.layers, lc.head_layers, lc.passes, lc.position_scale, lc.sense_range, lc.warmup_passes, lc.head,
                  label_reach(config), lc.aggregate)


def save_checkpoint(path: Path, model, optimizer, config: Config, dagger_round: int, beta: float, extra: dict | None = None) -> None:
    import io

    buf = io.BytesIO()
    torch.save({
        "state_dict": model.state_dict(), "optimizer": optimizer.state_dict(), "round": dagger_round, "beta": beta,
        "config": asdict(config), "gnnnav_version": GNNNAV_VERSION, **(extra or {}),
    }, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise GnnnavError(f"{path}: no such checkpoint (train one with gnnnav dagger)")
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:
        raise GnnnavError(f"{path}: not a readable checkpoint: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    for key in ("state_dict", "config", "round"):
        if key not in ck:
            raise GnnnavError(f"{path}: checkpoint lacks '{key}'; retrain with gnnnav dagger")
    return ck


def model_from_checkpoint(ck: dict) -> NavGNN:
    c = ck["config"]
    lc = PREDATED | c["learn"]
    reach = c["expert"]["speed"] * c["expert"]["dt"] * c["scenario"]["comm_interval"]  # label_reach of that config
    model = NavGNN(lc["hidden"], lc["layers"], lc["head_layers"], lc["passes"], lc["position_scale"], lc["sense_range"],
                   lc["warmup_passes"], lc["head"], reach, lc["aggregate"])
    model.load_state_dict(ck.get("ema_state_dict", ck["state_dict"]))  # the policy: averaged weights where trained so
    return model


def betas(gamma: float, rounds: int) -> list[float]:
    """beta_r = gamma^r: 1 for round 0 (pure expert), attenuated by gamma each round."""
    return [gamma**r for r in range(rounds + 1)]


def round_episodes(config: Config, r: int) -> list[int]:
    """Episode indices of DAgger round r: D for round 0, then D' new ones per round."""
    lc = config.learn
    if r == 0:
        return list(range(lc.pretrain_envs))
    start = lc.pretrain_envs + (r - 1) * lc.dagger_envs
    return list(range(start, start + lc.dagger_envs))


def dataset_attrs(config: Config) -> dict:
    return {"comm_interval": config.scenario.comm_interval, "rounds": rounds_of(config), "label_reach": label_reach(config)}


def collect_round(config: Config, maps, graphs, plans: dict, model, r: int, beta: float, progress):
    """Round r's rollouts (the expert for r = 0, else the mixed policy at ``beta``) as dataset episodes."""
    lc = config.learn
    controller = ro.expert_controller if r == 0 else mixed_controller(model, beta)
    model.eval()
    eps = ro.run(config, maps, graphs, lc.robots, round_episodes(config, r), lc.seed + 1000 * r,
                 config.scenario.horizon_train, progress, controller=controller)
    return [dataset_episode(e, plans[e.map_id], graphs[e.map_id], config, r) for e in eps], eps


def dagger(config: Config, maps, graphs, plans: dict, out_dir: Path, rounds: int, progress, say, maps_sha: str = "") -> None:
    """Algorithm 3, resumable: ``out_dir`` holds checkpoint.pt, dataset.h5, train_log.jsonl, loss.png."""
    lc = config.learn
    torch.set_num_threads(lc.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt, data_path, log_path = out_dir / "checkpoint.pt", out_dir / "dataset.h5", out_dir / "train_log.jsonl"
    model = new_model(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=lc.lr)
    # The policy that rolls out, validates and ships: the weights' moving average, or the weights.
    policy = copy.deepcopy(model) if lc.ema_decay > 0 else model
    start = 0
    data: list[dict] = []

    def store(episodes: list[dict], append: bool) -> None:
        write_dataset(data_path, episodes, sha256_json(config.section("learn")), {}, dataset_attrs(config), append=append,
                      input_sha256={"maps": maps_sha})

    if ckpt.exists():
        ck = load_checkpoint(ckpt)
        # Threads change speed and validation only reports: neither changes the weights.
        # A key the checkpoint predates means what the code meant before it (PREDATED), or,
        # for a training-only key such as ema_decay, takes the current value from here on.
        old_lc = PREDATED | ck["config"]["learn"]
        same = lambda d: {k: v for k, v in d.items() if k not in ("threads", "val_episodes") and k in old_lc}
        if same(old_lc) != same(asdict(lc)):
            raise GnnnavError(f"{ckpt}: trained with other learn settings; use another --out or delete {out_dir}")
        if maps_sha and ck.get("maps_sha256") not in (None, maps_sha):
            raise GnnnavError(f"{ckpt}: trained on other maps than these; use another --out or delete {out_dir}")
        model.load_state_dict(ck["state_dict"])
        optimizer.load_state_dict(ck["optimizer"])
        policy.load_state_dict(ck.get("ema_state_dict", ck["state_dict"]))
        start = ck["round"] + 1
        if data_path.exists():
            data, _ = read_dataset(data_path, max_round=ck["round"])
            if max(dataset_rounds(data_path), default=0) > ck["round"]:
                # Stopped between the dataset append and the checkpoint: that round starts over.
                say(f"{data_path}: dropping the episodes of unfinished round {ck['round'] + 1}")
                store(data, append=False)
        else:
            # A checkpoint travels (it is small and committed); its dataset does not. Rebuild it:
            # round 0 exactly (pure expert), later rounds re-rolled on their own episodes and beta
            # with the checkpoint's weights: a valid DAgger aggregate, not byte for byte the lost one.
            say(f"{data_path} is missing: rebuilding rounds 0..{ck['round']} (round 0 exactly, later rounds with these weights)")
            for r in range(start):
                new, _ = collect_round(config, maps, graphs, plans, policy, r, betas(lc.gamma, r)[r], progress)
                store(new, append=r > 0)
                data += new
        say(f"resuming after round {ck['round']} ({len(data)} dataset episodes)")
    schedule = betas(lc.gamma, rounds)
    if start > rounds:
        say(f"already trained through round {start - 1}")
        ckpt.touch()  # up to date with its inputs: make need not run it again
    for r in range(start, rounds + 1):
        beta = schedule[r]
        t0 = time.perf_counter()
        new, eps = collect_round(config, maps, graphs, plans, policy, r, beta, progress)
        store(new, append=r > 0 or data_path.exists())
        data += new
        t1 = time.perf_counter()
        rng = np.random.default_rng([lc.seed, r])
        losses = train_epochs(model, optimizer, data, config, lc.pretrain_epochs if r == 0 else lc.epochs, rng, progress,
                              policy if policy is not model else None)
        t2 = time.perf_counter()
        sr = float(np.mean([e.success for e in eps]))
        val = validate(config, maps, graphs, policy, progress)
        t3 = time.perf_counter()
        extra = {"maps_sha256": maps_sha} | ({"ema_state_dict": policy.state_dict()} if policy is not model else {})
        save_checkpoint(ckpt, model, optimizer, config, r, beta, extra)
        line = {"round": r, "beta": beta, "new_episodes": len(new), "dataset_episodes": len(data), "rollout_success_rate": sr,
                "epoch_losses": losses, "loss": losses[-1], "seconds_rollout": t1 - t0, "seconds_train": t2 - t1,
                **val, "seconds_validation": t3 - t2}
        if val and _better(val, read_log(log_path) if log_path.exists() else []):
            save_checkpoint(out_dir / "best.pt", model, optimizer, config, r, beta, extra | val)
        with open(log_path, "a") as f:
            f.write(json.dumps(line) + "\n")
        shown = f", GNN alone SR {val['val_success_rate']:.2f} RR {val['val_reach_rate']:.2f}" if val else ""
        say(f"round {r}: beta {beta:.3f}, {len(data)} episodes, loss {losses[-1]:.4f}, rollout SR {sr:.2f}{shown}, "
            f"{t1 - t0:.0f}s rollout + {t2 - t1:.0f}s training")
        plot_log(log_path, out_dir / "loss.png")


VAL_SEED = 7919  # instance seed of validation episodes: none of them is a training instance (those use seed + 1000 r)


def validate(config: Config, maps, graphs, model, progress) -> dict:
    """The GNN alone (no expert mixing) on ``learn.val_episodes`` fixed instances of the training maps, H = horizon_eval."""
    lc = config.learn
    if lc.val_episodes <= 0:
        return {}
    model.eval()
    eps = ro.run(config, maps, graphs, lc.robots, list(range(lc.val_episodes)), lc.seed + VAL_SEED,
                 config.scenario.horizon_eval, progress, controller=gnn_controller(model))
    return {"val_success_rate": float(np.mean([e.success for e in eps])), "val_reach_rate": float(np.mean([e.reached.mean() for e in eps]))}


def _better(val: dict, earlier: list[dict]) -> bool:
    """Best by validation SR, then RR, over the rounds logged so far."""
    key = lambda d: (d["val_success_rate"], d["val_reach_rate"])
    scores = [key(d) for d in earlier if "val_success_rate" in d]
    return not scores or key(val) > max(scores)


def read_log(log_path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(log_path).read_text().splitlines() if line.strip()]


def plot_log(log_path: Path, png: Path) -> None:
    """Loss per epoch across DAgger rounds (a PNG beside the log)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log_path)
    ys = [l for r in rows for l in r["epoch_losses"]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(1, len(ys) + 1), ys, lw=1.2)
    ends = np.cumsum([len(r["epoch_losses"]) for r in rows])
    for end in ends[:-1]:
        ax.axvline(end + 0.5, color="0.85", lw=0.6)
    ax.set_xlabel("epoch (grey lines: DAgger rounds)")
    ax.set_ylabel("loss (Eq. 3, mean)")
    ax.set_yscale("log")
    val = [(e, r) for e, r in zip(ends, rows) if "val_success_rate" in r]
    if val:
        right = ax.twinx()
        right.plot([e for e, _ in val], [r["val_success_rate"] for _, r in val], "o-", color="tab:green", ms=3, lw=1, label="validation SR")
        right.plot([e for e, _ in val], [r["val_reach_rate"] for _, r in val], "s-", color="tab:orange", ms=3, lw=1, label="validation RR")
        right.set_ylim(0, 1)
        right.set_ylabel("GNN alone, unseen instances")
        right.legend(fontsize=7, loc="upper right")
    ax.set_title(f"training loss, {len(rows)} rounds", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(png, buf.getvalue())
