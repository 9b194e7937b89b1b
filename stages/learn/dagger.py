"""DAgger (Algorithm 3), resumable.

Round 0 rolls out the pure expert (beta = 1) on D environments; round r > 0 rolls out
M((1 - beta) u_gnn + beta u_expert) on D' new environments with beta = gamma^r, the
expert labelling every visited state (``learn.dagger_policy: blend``), or lets the GNN
alone drive a share 1 - beta of them, a memoryless expert labelling (``learner``,
``stages.policies.learner``); after each round the GNN trains on the aggregate.
The run folder is the unit of resumption: a checkpoint (weights, optimizer, round,
config and the log's rows) is written after every round, with the dataset, the log and
the loss curve beside it; a stopped run resumes from it. Every file is replaced
atomically, in the order dataset, best.pt, checkpoint, log: a run killed at any point
resumes from the last checkpoint, drops the dataset's unfinished round, and rewrites the
log from the checkpoint's rows, so it ends as an uninterrupted run would.
"""

from __future__ import annotations

import copy
import os
import signal
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from stages.artefacts import dataset_rounds, read_dataset, sha256_file, sha256_json, write_dataset
from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint
from stages.errors import GnnnavError
from stages.learn.dataset import dataset_attrs, dataset_episode
from stages.learn.log import plot_log, read_log, write_log
from stages.learn.train import new_model, train_epochs
from stages.learn.validate import better, by_count, validate, validation_counts
from stages.nn.model import widen_route_inputs
from stages.policies.expert import ExpertPolicy
from stages.policies.gnn import GNNPolicy
from stages.policies.learner import LearnerPolicy
from stages.policies.mixed import MixedPolicy
from stages.sim import rollout as ro


# A test hook: GNNNAV_KILL_AT=stage:round (stage: collected, stored, trained, best, checkpoint) makes the
# process kill itself there with SIGKILL, as a user's kill -9 would (tests/test_learn.py).
KILL_AT = "GNNNAV_KILL_AT"


def _failpoint(stage: str, r: int) -> None:
    if os.environ.get(KILL_AT) == f"{stage}:{r}":
        os.kill(os.getpid(), signal.SIGKILL)


FUTURE_ONLY = ("threads", "val_episodes", "val_robots", "rounds", "epochs", "dagger_envs", "gamma", "dagger_policy", "dagger_lr", "dagger_robots", "dagger_keep_parked")  # may change on resume


def betas(gamma: float, rounds: int) -> list[float]:
    """beta_r = gamma^r: 1 for round 0 (pure expert), attenuated by gamma each round."""
    return [gamma**r for r in range(rounds + 1)]


def round_episodes(config, r: int) -> list[int]:
    """Episode indices of DAgger round r: D for round 0, then D' new ones per round."""
    lc = config.learn
    if r == 0:
        return list(range(lc.pretrain_envs))
    start = lc.pretrain_envs + (r - 1) * lc.dagger_envs
    return list(range(start, start + lc.dagger_envs))


def in_process(config, maps, graphs, model, progress):
    """A ``roll`` that runs here with the live network ``model``: ``roll(name, beta, robots, ids, seed, horizon)``
    -> episodes, ``name`` one of expert, gnn, dagger (the mix at ``beta``), learner."""
    def roll(name: str, beta: float, robots: int, ids: list[int], seed: int, horizon: int):
        policy = {"expert": ExpertPolicy, "gnn": lambda: GNNPolicy(model), "dagger": lambda: MixedPolicy(GNNPolicy(model), beta),
                  "learner": lambda: LearnerPolicy(GNNPolicy(model))}[name]()
        return ro.run(config, maps, graphs, robots, ids, seed, horizon, policy, progress)

    return roll


def on_executor(executor, config, maps_path: str, routers_path: str, model, optimizer, weights: Path, progress):
    """A ``roll`` that runs as tasks of ``executor`` (``stages.exec``): the network's current weights go to
    ``weights`` first, which the workers' GNN policies load (the same floats as ``in_process``)."""
    from stages.exec import rollout_tasks
    from stages.policies import PolicySpec

    def roll(name: str, beta: float, robots: int, ids: list[int], seed: int, horizon: int):
        if name != "expert":
            save_checkpoint(weights, model, optimizer, config, 0, beta)
        spec = PolicySpec(name, None if name == "expert" else str(weights), {"beta": beta} if name == "dagger" else {})
        return executor.rollouts(rollout_tasks(config, maps_path, routers_path, [robots], ids, seed, horizon, spec), progress)

    return roll


def collect_round(config, maps, graphs, plans: dict, model, r: int, beta: float, progress, roll=None):
    """Round r's rollouts as dataset episodes: the expert for r = 0; after that, with ``learn.dagger_policy``
    ``blend`` the mixed policy at ``beta``, with ``learner`` each episode driven by the expert with
    probability ``beta`` (a seeded draw) and otherwise by the GNN alone, labelled by a memoryless expert.
    ``roll`` runs the episodes (default ``in_process`` with ``model``)."""
    lc = config.learn
    roll = roll or in_process(config, maps, graphs, model, progress)
    episodes, seed, H = round_episodes(config, r), lc.seed + 1000 * r, config.scenario.horizon_train
    if r == 0:
        parts = [("expert", episodes)]
    elif lc.dagger_policy == "blend":
        parts = [("dagger", episodes)]
    else:
        by_expert = np.random.default_rng([lc.seed, r, 1]).random(len(episodes)) < beta
        parts = [("expert", [e for e, x in zip(episodes, by_expert) if x]),
                 ("learner", [e for e, x in zip(episodes, by_expert) if not x])]
    # The learner's failures live in crowds it was not trained in: its rounds may roll out at other counts.
    counts = (lc.dagger_robots if r > 0 else []) or lc.robot_mix or [lc.robots]
    eps = [e for name, part in parts for n, ids in by_count(part, counts) if ids
           for e in roll(name, beta, n, ids, seed, H)]
    return [dataset_episode(e, plans[e.map_id], graphs[e.map_id], config, r) for e in eps], eps


def dagger(config, maps, graphs, plans: dict, out_dir: Path, rounds: int, progress, say, maps_sha: str = "",
           executor=None, paths: tuple[str, str] | None = None, start_from: Path | None = None) -> int:
    """Algorithm 3 through round ``rounds``: ``out_dir`` holds checkpoint.pt, dataset.h5, train_log.jsonl,
    loss.png (and best.pt, the best validated round). With an ``executor`` and ``paths`` (the maps and
    routers files) the rollouts and validations run as its tasks. ``start_from`` (a new run folder only):
    round 0 trains from that checkpoint's policy weights instead of fresh ones, e.g. a finished model
    fine-tuned on other maps. Returns how many rounds this call ran."""
    run = _Run(config, maps, graphs, plans, out_dir, progress, say, maps_sha)
    if start_from is not None:
        if run.ckpt.exists():
            raise GnnnavError(f"--from: {out_dir} already holds a run; resume it without --from, or use another --out")
        run.start_from(Path(start_from))
    if executor is not None:
        run.roll = on_executor(executor, config, *paths, run.policy, run.optimizer, out_dir / "rollout-policy.pt", progress)
    start = run.resume(rounds) if run.ckpt.exists() else 0
    if start > rounds:
        say(f"already trained through round {start - 1}")
    schedule = betas(config.learn.gamma, rounds)
    for r in range(start, rounds + 1):
        run.round(r, schedule[r])
    (out_dir / "rollout-policy.pt").unlink(missing_ok=True)  # the workers' copy of the weights, rewritten before each use
    return max(0, rounds + 1 - start)


class _Run:
    """One run folder of ``dagger``: the network, its optimizer, the policy's weights and the aggregate dataset."""

    def __init__(self, config, maps, graphs, plans: dict, out_dir: Path, progress, say, maps_sha: str):
        self.config, self.maps, self.graphs, self.plans = config, maps, graphs, plans
        self.progress, self.say, self.maps_sha, self.out_dir = progress, say, maps_sha, out_dir
        out_dir.mkdir(parents=True, exist_ok=True)
        self.ckpt, self.data_path, self.log_path = out_dir / "checkpoint.pt", out_dir / "dataset.h5", out_dir / "train_log.jsonl"
        self.model = new_model(config)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.learn.lr)
        # The policy that rolls out, validates and ships: the weights' moving average, or the weights.
        self.policy = copy.deepcopy(self.model) if config.learn.ema_decay > 0 else self.model
        self.data: list[dict] = []
        self.log: list[dict] = []
        self.roll = in_process(config, maps, graphs, self.policy, progress)
        self.started_from: dict = {}

    def start_from(self, path: Path) -> None:
        """Both the weights and their average start as ``path``'s policy weights (its average where it kept
        one); the optimizer starts afresh."""
        ck = load_checkpoint(path)
        weights = widen_route_inputs(ck.get("ema_state_dict", ck["state_dict"]), self.model)
        try:
            self.model.load_state_dict(weights)
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0]
            raise GnnnavError(f"{path}: its network does not fit the learn: section of this config ({first[:120]}); "
                              "use the config it was trained with") from None
        self.policy.load_state_dict(weights)
        self.started_from = {"start_from": str(path), "start_from_sha256": sha256_file(path)}
        self.say(f"round 0 starts from the weights of {path}")

    def store(self, episodes: list[dict], append: bool) -> None:
        c = self.config
        write_dataset(self.data_path, episodes, sha256_json(c.simulation() | c.sections("learn")), {}, dataset_attrs(c), append=append,
                      input_sha256={"maps": self.maps_sha})

    def resume(self, rounds: int) -> int:
        """Load the checkpoint and, if rounds up to ``rounds`` remain, the dataset up to its round (rebuilt if
        missing); the next round."""
        lc, ckpt, data_path, say = self.config.learn, self.ckpt, self.data_path, self.say
        ck = load_checkpoint(ckpt)
        # Threads change speed and validation only reports; the DAgger schedule shapes the rounds still to come,
        # so a run may go on with more rounds or another schedule (the log keeps each round's beta and data).
        # A key the checkpoint predates means what the code meant before it (load_checkpoint fills it), or,
        # for a training-only key such as ema_decay, takes the current value from here on.
        old_lc = ck["config"]["learn"]
        same = lambda d: {k: v for k, v in d.items() if k not in FUTURE_ONLY and k in old_lc}
        changed = sorted(k for k, v in same(old_lc).items() if v != asdict(lc).get(k))
        if changed:
            raise GnnnavError(f"{ckpt}: trained with other learn settings (learn.{changed[0]}: {old_lc[changed[0]]!r} there, "
                              f"{getattr(lc, changed[0])!r} here); use another --out or delete {self.out_dir}")
        mods = (ck["config"].get("sim", {}).get("modulator", "orca"), ck["config"].get("nm", {}).get("checkpoint", ""))
        if mods != (self.config.sim.modulator, self.config.nm.checkpoint if self.config.sim.modulator == "learned" else mods[1]):
            raise GnnnavError(f"{ckpt}: rolled out with modulator {mods[0]} {mods[1]} there, {self.config.sim.modulator} here; "
                              f"use another --out or delete {self.out_dir}")
        if self.maps_sha and ck.get("maps_sha256") not in (None, self.maps_sha):
            raise GnnnavError(f"{ckpt}: trained on other maps than these; use another --out or delete {self.out_dir}")
        self.model.load_state_dict(ck["state_dict"])
        self.optimizer.load_state_dict(ck["optimizer"])
        self.policy.load_state_dict(ck.get("ema_state_dict", ck["state_dict"]))
        self.started_from = {k: ck[k] for k in ("start_from", "start_from_sha256") if k in ck}
        # The checkpoint's own rows; a checkpoint written before it carried them: the log file's rows up to its round.
        self.log = ck.get("log") or [row for row in (read_log(self.log_path) if self.log_path.exists() else [])
                                     if row["round"] <= ck["round"]]
        write_log(self.log_path, self.log)
        if ck["round"] >= rounds:
            return ck["round"] + 1  # nothing left to train: a missing dataset need not be rebuilt
        if data_path.exists():
            self.data, _ = read_dataset(data_path, max_round=ck["round"])
            if max(dataset_rounds(data_path), default=0) > ck["round"]:
                # Stopped between the dataset append and the checkpoint: that round starts over.
                say(f"{data_path}: dropping the episodes of unfinished round {ck['round'] + 1}")
                self.store(self.data, append=False)
        else:
            # A checkpoint travels (it is small and committed); its dataset does not. Rebuild it:
            # round 0 exactly (pure expert), later rounds re-rolled on their own episodes and beta
            # with the checkpoint's weights: a valid DAgger aggregate, not byte for byte the lost one.
            say(f"{data_path} is missing: rebuilding rounds 0..{ck['round']} (round 0 exactly, later rounds with these weights)")
            for r in range(ck["round"] + 1):
                new, _ = collect_round(self.config, self.maps, self.graphs, self.plans, self.policy, r, betas(lc.gamma, r)[r],
                                       self.progress, self.roll)
                self.store(new, append=r > 0)
                self.data += new
        say(f"resuming after round {ck['round']} ({len(self.data)} dataset episodes)")
        return ck["round"] + 1

    def round(self, r: int, beta: float) -> None:
        """Roll out, aggregate, train, validate, checkpoint, log."""
        config, lc, model, policy = self.config, self.config.learn, self.model, self.policy
        t0 = time.perf_counter()
        new, eps = collect_round(config, self.maps, self.graphs, self.plans, policy, r, beta, self.progress, self.roll)
        _failpoint("collected", r)
        # Round 0 starts the dataset afresh: one left from a run stopped before its first checkpoint is that round, unfinished.
        self.store(new, append=r > 0)
        _failpoint("stored", r)
        self.data += new
        t1 = time.perf_counter()
        rng = np.random.default_rng([lc.seed, r])
        for group in self.optimizer.param_groups:  # a resumed optimizer brings the lr it was saved with
            group["lr"] = lc.dagger_lr if r > 0 and lc.dagger_lr > 0 else lc.lr
        losses = train_epochs(model, self.optimizer, self.data, config, lc.pretrain_epochs if r == 0 else lc.epochs, rng,
                              self.progress, policy if policy is not model else None)
        t2 = time.perf_counter()
        _failpoint("trained", r)
        sr = float(np.mean([e.success for e in eps]))
        val = validate(config, self.maps, self.graphs, policy, self.progress, self.roll)
        t3 = time.perf_counter()
        extra = ({"maps_sha256": self.maps_sha} | self.started_from
                 | ({"ema_state_dict": policy.state_dict()} if policy is not model else {}))
        line = {"round": r, "beta": beta, "new_episodes": len(new), "dataset_episodes": len(self.data), "rollout_success_rate": sr,
                "epoch_losses": losses, "loss": losses[-1] if losses else None, "seconds_rollout": t1 - t0, "seconds_train": t2 - t1,
                **val, "seconds_validation": t3 - t2}
        # best.pt before the checkpoint: a run stopped between the two redoes this round and decides the same.
        if val and better(val, self.log):
            save_checkpoint(self.out_dir / "best.pt", model, self.optimizer, config, r, beta, extra | val)
        _failpoint("best", r)
        save_checkpoint(self.ckpt, model, self.optimizer, config, r, beta, extra | {"log": self.log + [line]})
        _failpoint("checkpoint", r)
        self.log.append(line)
        write_log(self.log_path, self.log)
        each = "".join(f"; {n} robots SR {v['success_rate']:.2f}" for n, v in val.get("val_by_robots", {}).items())
        shown = (f", GNN alone SR {val['val_success_rate']:.2f} ± {val['val_success_rate_se']:.2f} RR {val['val_reach_rate']:.2f}"
                 f" ({lc.val_episodes} episodes, {'/'.join(map(str, validation_counts(lc)))} robots{each})") if val else ""
        trained = f"loss {losses[-1]:.4f}" if losses else "not trained (0 epochs)"
        self.say(f"round {r}: beta {beta:.3f}, {len(self.data)} episodes, {trained}, rollout SR {sr:.2f}{shown}, "
                 f"{t1 - t0:.0f}s rollout + {t2 - t1:.0f}s training")
        plot_log(self.log_path, self.out_dir / "loss.png")
