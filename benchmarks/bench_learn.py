"""Benchmark (not a test): GNN training samples/s and policy inference time per step.

* training: Adam steps on `learn.batch` environments of 5 robots, each a
  recurrent unroll over R = H / H0 rounds (Eq. 3); reports environments/s and
  (robot, round) samples/s;
* inference: one communication round of `GNNController` (communication graph
  from positions with visibility tests, one GNN round) for 5, 15, 100, 1000
  robots, and the same amortized over the H0 steps it serves.
Usage: python benchmarks/bench_learn.py
"""

import os
import time

import numpy as np
import torch

from stages.learn.dataset import dataset_episode, rounds_of
from stages.learn.train import new_model, train_epochs
from stages.policies.gnn import GNNController
from stages.policies.expert import ExpertPolicy
from stages.sim import rollout as RO
from stages.config import load_config
from stages.scenes.plan import plan_map
from stages.geometry.polygons import configuration_space
from stages.geometry.points import pack_points
from stages.scenes.maps import generate
from stages.scenes.routers import build


def main():
    cfg = load_config("configs/default.yaml")
    torch.set_num_threads(int(os.environ.get("THREADS", cfg.learn.threads)))
    maps = generate(cfg, "grid", 4, 5)
    graphs = {m.map_id: build(m, cfg) for m in maps}
    plans = {m.map_id: plan_map(m, graphs[m.map_id], cfg.robot.radius, cfg.orca.buffer) for m in maps}
    eps = RO.run(cfg, maps, graphs, 5, list(range(16)), 0, cfg.scenario.horizon_train, ExpertPolicy())
    data = [dataset_episode(e, plans[e.map_id], graphs[e.map_id], cfg, 0) for e in eps]
    model = new_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learn.lr)
    train_epochs(model, opt, data[:4], cfg, 1, np.random.default_rng(0))  # warm up
    t = time.perf_counter()
    train_epochs(model, opt, data, cfg, 2, np.random.default_rng(1))
    dt = time.perf_counter() - t
    envs = 2 * len(data)
    R = rounds_of(cfg)
    print(f"torch threads {torch.get_num_threads()}, hidden {cfg.learn.hidden}, batch {cfg.learn.batch} environments")
    print(f"  training: {envs / dt:.1f} environments/s = {envs * R * 5 / dt / 1e3:.1f} k (robot, round) samples/s "
          f"({R} recurrent rounds per environment)")
    model.eval()
    print("  inference (one environment):")
    for n in (5, 15, 100, 1000):
        big = n > 100
        c = load_config("configs/default.yaml")
        if big:
            c.maps.width = c.maps.height = 2400.0
        c.maps.max_robots = n
        m = generate(c, "grid", 1, 11)[0]
        g = build(m, c)
        plan = plan_map(m, g, c.robot.radius, c.orca.buffer)
        space, _ = configuration_space(m.width, m.height, m.obstacles, c)
        rng = np.random.default_rng(0)
        x = pack_points(space, n, 22, rng)[None]
        tg = pack_points(space, n, 22, rng)[None]
        ctl = GNNController(model, c, [plan], tg, [g])
        ctl.communicate(x)
        reps = 20 if n <= 100 else 3
        t = time.perf_counter()
        for _ in range(reps):
            ctl.communicate(x)
        per_round = (time.perf_counter() - t) / reps
        print(f"    N={n:<5} map {m.width:g}x{m.height:g}, {len(g.router_positions)} routers: {per_round * 1e3:8.2f} ms per communication round, "
              f"{per_round / c.scenario.comm_interval * 1e3:7.3f} ms per step (amortized over H0 = {c.scenario.comm_interval})")


if __name__ == "__main__":
    main()
