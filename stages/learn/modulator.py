"""Data and training of the learned modulator N_M (section VI-B: supervised, L2, on robot states
labelled with the analytic modulator's output).

Samples come from expert rollouts (Graph-CAPT + ORCA) on the training maps, recorded by a
modulator that wraps ORCA: at each step it scans every robot, redraws a share ``nm.perturb`` of
the preferred velocities at random (any direction, speed up to the maximum: head-on,
crossing and wall-bound requests the expert alone seldom makes), applies ORCA to them from
the same snapshot, and keeps a share ``nm.record`` of the active robots' (input, ORCA output)
pairs. The robots then move with ORCA's answer, so the recorded states are collision-free
states near walls, corners and other robots, as an episode visits them.

With a driver (an N_M checkpoint, ``gnnnav modulator dataset --drive``) the robots move with that
N_M's answer instead (no shield) and ORCA still labels every recorded state: DAgger for N_M, whose
own small errors near contact lead it to states ORCA's rollouts never visit (robots closer than
ORCA lets them come, or touching), and it learns ORCA's way out of them.

Training is L2 on ORCA's answers plus ``nm.safety`` times the squared excess of N_M's closing speed
along each beam over the shield's ``allowed_closing`` (with ``nm.safety_clearance`` kept free instead
of the shield's 0.5): the network itself learns the rule the shield enforces, so that an error near
contact errs on the slow side.
"""

from __future__ import annotations

import numpy as np
import torch

from stages.errors import GnnnavError
from stages.policies.expert import ExpertPolicy
from stages.sim import rollout as ro
from stages.sim.lidar import Lidar
from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.learned import CLEARANCE, LearnedModulator, NMNet, allowed_closing, features
from stages.sim.modulators.orca import OrcaModulator


class Recorder(Modulator):
    """ORCA, recording (state, ORCA's output) samples into ``store`` (a dict of lists); the robots move
    with ORCA's output, or with ``driver``'s (an N_M) when one is given."""

    name = "orca"

    def __init__(self, orca: OrcaModulator, lidar: Lidar, rng: np.random.Generator, perturb: float, record: float,
                 speed: float, store: dict, driver: LearnedModulator | None = None):
        self.orca, self.lidar, self.rng, self.perturb, self.record, self.speed, self.store, self.driver = (
            orca, lidar, rng, perturb, record, speed, store, driver)
        self.previous = None

    def modulate(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        scan = self.lidar.scan(snapshot.position, snapshot.heading, snapshot.active.any(axis=1))
        previous = scan if self.previous is None else self.previous
        self.previous = scan
        pref = np.array(preferred, np.float64)
        redraw = self.rng.random(pref.shape[:2]) < self.perturb
        angle = self.rng.uniform(-np.pi, np.pi, pref.shape[:2])
        size = self.speed * self.rng.random(pref.shape[:2])
        pref[redraw] = np.stack([np.cos(angle), np.sin(angle)], axis=-1)[redraw] * size[redraw, None]
        v = self.orca.modulate(snapshot, pref)
        keep = snapshot.active & (self.rng.random(pref.shape[:2]) < self.record)
        for name, a in (("preferred", pref), ("velocity", snapshot.velocity), ("heading", snapshot.heading), ("scan", scan),
                        ("previous", previous), ("label", v)):
            self.store[name].append(np.asarray(a[keep], np.float32))
        return v if self.driver is None else self.driver.respond(snapshot, pref, scan, previous)


def collect(config, maps, graphs, robots: list[int], samples: int, seed: int, shard: tuple[int, int] | None,
            tick=lambda got: None, driver: tuple[NMNet, dict] | None = None) -> tuple[dict[str, np.ndarray], int]:
    """At least ``samples`` samples from expert episodes (robot counts cycled over the batches run); (arrays cut to
    ``samples``, episodes run). A shard (i, n) runs the batches b with b % n == i; ``tick(samples so
    far)`` after each batch; ``driver`` (an N_M and its meta, ``load_nm``): the robots move with its answers,
    unshielded. Deterministic in (config, maps, seed, shard, driver)."""
    reach = config.lidar.range or config.scenario.sensing_range
    store = {k: [] for k in ("preferred", "velocity", "heading", "scan", "previous", "label")}
    got, batch_no, ran, mine = 0, 0, 0, 0
    B = config.sim.batch
    while got < samples:
        if shard is None or batch_no % shard[1] == shard[0]:
            n = robots[mine % len(robots)]  # cycled over this shard's own batches, so every shard mixes the counts
            mine += 1
            rng = np.random.default_rng([config.nm.seed, seed, batch_no])

            def recorder(cfg, batch_maps):
                lidar = Lidar(batch_maps, config.lidar.beams, reach, radius=cfg.robot.radius)
                drive = None if driver is None else LearnedModulator(driver[0], lidar, cfg.sim.speed, cfg.robot.radius, False)
                return Recorder(OrcaModulator.for_maps(cfg, batch_maps), lidar, rng, config.nm.perturb, config.nm.record,
                                cfg.sim.speed, store, drive)

            ids = list(range(batch_no * B, (batch_no + 1) * B))
            ro.run(config, maps, graphs, n, ids, seed, config.scenario.horizon_train, ExpertPolicy(), modulator=recorder)
            ran += len(ids)
            got = sum(len(a) for a in store["label"])
            tick(got)
        batch_no += 1
    return {k: np.concatenate(v)[:samples] for k, v in store.items()}, ran


def inputs_of(data: dict, speed: float, reach: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(features (S, 4 + 2K), targets (S, 2)) in each robot's frame, velocities / speed."""
    from stages.sim.modulators.learned import rotate

    f = features(data["preferred"], data["velocity"], data["heading"], data["scan"], data["previous"], speed, reach)
    y = (rotate(data["label"].astype(np.float64), -data["heading"].astype(np.float64)) / speed).astype(np.float32)
    return torch.from_numpy(f), torch.from_numpy(y)


MIN_SAMPLES = 10  # a 90 / 10 split with one held-out sample


def split(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded 90 / 10 split of n samples into training and held-out indices."""
    if n < MIN_SAMPLES:
        raise GnnnavError(f"N_M training needs at least {MIN_SAMPLES} samples (some to train on, some held out), "
                          f"the datasets hold {n}; collect more with gnnnav modulator dataset --samples")
    order = np.random.default_rng([seed, 1]).permutation(n)
    cut = max(1, n // 10)
    return order[cut:], order[:cut]


def errors(net: NMNet, x: torch.Tensor, y: torch.Tensor, speed: float) -> np.ndarray:
    """|N_M - ORCA| per sample, in units of distance per step."""
    with torch.no_grad():
        return (net(x) - y).norm(dim=1).numpy() * speed


class Excess:
    """Squared excess of velocities in N_M's output units (robot frame, / speed) over the shield's
    ``allowed_closing`` along each beam, summed over the beams; the beams come from the same features.
    Shapes: out (S, 2), x (S, 4 + 2K) -> (S,)."""

    def __init__(self, beams: int, reach: float, radius: float, speed: float, clearance: float = CLEARANCE):
        a = 2 * np.pi * np.arange(beams) / beams  # beam directions in the robot's frame (Lidar.angles at heading 0)
        self.d = torch.tensor(np.stack([np.cos(a), np.sin(a)], axis=0), dtype=torch.float32)  # (2, K)
        self.beams, self.reach, self.radius, self.speed, self.clearance = beams, reach, radius, speed, clearance

    def __call__(self, out: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        # The rule depends on the inputs only (no gradient flows through it), so the shield's numpy form serves.
        allowed = torch.from_numpy(allowed_closing(x[:, 4:4 + self.beams].numpy() * self.reach, self.radius, self.clearance)
                                   / self.speed)
        return (out @ self.d - allowed).clamp(min=0.0).pow(2).sum(dim=1)


def unsafe_share(net: NMNet, x: torch.Tensor, y: torch.Tensor, excess: Excess) -> tuple[float, float]:
    """(share of samples where N_M closes along some beam by more than the shield allows, the same for
    ORCA's labels): how often the shield would have to act."""
    with torch.no_grad():
        return float((excess(net(x), x) > 0).float().mean()), float((excess(y, x) > 0).float().mean())


def train_nm(config, x: torch.Tensor, y: torch.Tensor, net: NMNet, optimizer, excess: Excess, start_epoch: int, epochs: int,
             progress, on_epoch=lambda epoch, loss: None) -> list[float]:
    """Epochs start_epoch..epochs-1 of training (Adam, shuffled minibatches of ``nm.batch``): L2 to ORCA's
    answers plus ``nm.safety`` times ``excess``; the epochs' mean losses. ``on_epoch(epoch, loss)`` runs
    after each (a checkpoint)."""
    nc = config.nm
    losses = []
    for epoch in progress(range(start_epoch, epochs), epochs - start_epoch, "N_M epochs"):
        g = torch.Generator().manual_seed(nc.seed * 100003 + epoch)
        order = torch.randperm(len(x), generator=g)
        total = 0.0
        for i in range(0, len(x), nc.batch):
            idx = order[i:i + nc.batch]
            out = net(x[idx])
            loss = ((out - y[idx]) ** 2).sum(dim=1)
            if nc.safety > 0:
                loss = loss + nc.safety * excess(out, x[idx])
            loss = loss.mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
        losses.append(total / len(x))
        if not np.isfinite(losses[-1]):  # refused before on_epoch writes a checkpoint of NaN weights
            raise GnnnavError(f"N_M epoch {epoch + 1}: the loss is {losses[-1]} (diverged, or NaN in the dataset); "
                              "lower nm.lr or rebuild the dataset")
        on_epoch(epoch, losses[-1])
    return losses
