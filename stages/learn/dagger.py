"""DAgger (Algorithm 3), resumable.

Round 0 rolls out the pure expert (beta = 1) on D environments; round r > 0 rolls out
M((1 - beta) u_gnn + beta u_expert) on D' new environments with beta = gamma^r, the
expert labelling every visited state; after each round the GNN trains on the aggregate.
The run folder is the unit of resumption: a checkpoint (weights, optimizer, round,
config) is written after every round, with the dataset, the log and the loss curve
beside it; a stopped run resumes from it.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from stages.artefacts import dataset_rounds, read_dataset, sha256_json, write_dataset
from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint
from stages.config import LEARNING
from stages.errors import GnnnavError
from stages.learn.dataset import dataset_attrs, dataset_episode
from stages.learn.log import plot_log, read_log
from stages.learn.train import new_model, train_epochs
from stages.learn.validate import better, validate
from stages.policies.expert import ExpertPolicy
from stages.policies.gnn import GNNPolicy
from stages.policies.mixed import MixedPolicy
from stages.sim import rollout as ro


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


def collect_round(config, maps, graphs, plans: dict, model, r: int, beta: float, progress):
    """Round r's rollouts (the expert for r = 0, else the mixed policy at ``beta``) as dataset episodes."""
    lc = config.learn
    policy = ExpertPolicy() if r == 0 else MixedPolicy(GNNPolicy(model), beta)
    eps = ro.run(config, maps, graphs, lc.robots, round_episodes(config, r), lc.seed + 1000 * r,
                 config.scenario.horizon_train, policy, progress)
    return [dataset_episode(e, plans[e.map_id], graphs[e.map_id], config, r) for e in eps], eps


def dagger(config, maps, graphs, plans: dict, out_dir: Path, rounds: int, progress, say, maps_sha: str = "") -> int:
    """Algorithm 3 through round ``rounds``: ``out_dir`` holds checkpoint.pt, dataset.h5, train_log.jsonl,
    loss.png (and best.pt, the best validated round). Returns how many rounds this call ran."""
    lc = config.learn
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt, data_path, log_path = out_dir / "checkpoint.pt", out_dir / "dataset.h5", out_dir / "train_log.jsonl"
    model = new_model(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=lc.lr)
    # The policy that rolls out, validates and ships: the weights' moving average, or the weights.
    policy = copy.deepcopy(model) if lc.ema_decay > 0 else model
    start = 0
    data: list[dict] = []

    def store(episodes: list[dict], append: bool) -> None:
        write_dataset(data_path, episodes, sha256_json(config.sections(*LEARNING)), {}, dataset_attrs(config), append=append,
                      input_sha256={"maps": maps_sha})

    if ckpt.exists():
        ck = load_checkpoint(ckpt)
        # Threads change speed and validation only reports: neither changes the weights.
        # A key the checkpoint predates means what the code meant before it (load_checkpoint fills it), or,
        # for a training-only key such as ema_decay, takes the current value from here on.
        old_lc = ck["config"]["learn"]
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
        if val and better(val, read_log(log_path) if log_path.exists() else []):
            save_checkpoint(out_dir / "best.pt", model, optimizer, config, r, beta, extra | val)
        with open(log_path, "a") as f:
            f.write(json.dumps(line) + "\n")
        shown = f", GNN alone SR {val['val_success_rate']:.2f} RR {val['val_reach_rate']:.2f}" if val else ""
        say(f"round {r}: beta {beta:.3f}, {len(data)} episodes, loss {losses[-1]:.4f}, rollout SR {sr:.2f}{shown}, "
            f"{t1 - t0:.0f}s rollout + {t2 - t1:.0f}s training")
        plot_log(log_path, out_dir / "loss.png")
    return max(0, rounds + 1 - start)
