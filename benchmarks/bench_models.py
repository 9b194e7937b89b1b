"""Benchmark (not a test): the model zoo's size and speed (models/README.md).

For every checkpoint the zoo keeps: file size, parameters, and ms per communication round (a round after the
first, which runs ``learn.warmup_passes`` exchanges) of
``GNNController`` (communication graph from positions with visibility tests, one GNN round, the route
field when the model has one) for one environment of 5 and of 15 robots on the same 700 x 700 grid
scene, each model timed in turn in one process (the ratios are what to compare; run on an idle core).
`--crowd MODEL.pt`: the same round at 100, 300 and 1000 robots on a 2400 x 2400 grid scene, unbounded (every
target and router in sight within range, as the model was trained) against bounded locality
(``--bounds`` sense_k,router_k,router_robots,target_k,router_targets[,route_routers], by default the checkpoint's
own: stages/nn/graphs.py, Locality), the same weights and scene, in turn in one process: ms per round, the
robots' largest in-degree, the edges per round and the bytes a robot receives. ``make bench`` runs it on
models/point-crowd.pt (issue 32's goal: a round at 1000 robots within 50 ms on one core).
Usage: python benchmarks/bench_models.py [MODEL.pt ...] | --crowd MODEL.pt [--bounds 8,32,16,8,16[,16]]
"""

import os
import sys
import time

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import torch

from bench_learn import inference_scene
from stages.config import load_config
from stages.nn.graphs import UNBOUNDED, Locality, robot_edges
from stages.policies.gnn import GNNPolicy

ZOO = ["models/point-assign.pt", "models/car-dagger.pt", "models/car-assign.pt", "models/point-paper.pt"]


def main(paths):
    torch.set_num_threads(int(os.environ.get("THREADS", "1")))
    cfg = load_config("configs/default.yaml")
    scenes = {}
    for n in (5, 15):
        c = load_config("configs/default.yaml")
        c.maps.max_robots = n
        scenes[n] = (c, *inference_scene(c, "grid", n))
    print(f"torch threads {torch.get_num_threads()}; one environment, 700 x 700 grid scene (seed 11), {cfg.scenario.comm_interval} steps per round")
    for path in paths:
        policy = GNNPolicy.from_checkpoint(path)
        params = sum(p.numel() for p in policy.model.parameters())
        row = [f"{path}: {os.path.getsize(path) / 1e3:.0f} kB, {params} parameters"]
        for n, (c, m, g, plan, x, tg) in scenes.items():
            ctl = policy.controller(c, [plan], tg, [g])
            ctl.communicate(x)  # warm up (round 0 runs the warm-up passes)
            ctl.steps = 1
            reps = 20
            t = time.perf_counter()
            for _ in range(reps):
                ctl.communicate(x)
            row.append(f"N={n}: {(time.perf_counter() - t) / reps * 1e3:.1f} ms per round")
        print("  " + "; ".join(row))


def crowd(path, bounded: Locality | None = None):
    torch.set_num_threads(int(os.environ.get("THREADS", "1")))
    policy = GNNPolicy.from_checkpoint(path)
    bounded = policy.model.locality if bounded is None else bounded
    print(f"{path}, torch threads {torch.get_num_threads()}, one environment on a 2400 x 2400 grid scene; bounded = {bounded}")
    for n in (100, 300, 1000):
        c = load_config("configs/default.yaml")
        c.maps.width = c.maps.height = 2400.0
        c.maps.max_robots = n
        m, g, plan, x, tg = inference_scene(c, "grid", n)
        row = []
        for name, loc in (("unbounded", UNBOUNDED), ("bounded", bounded)):
            policy.model.locality = loc
            ctl = policy.controller(c, [plan], tg, [g])
            reps = 3 if n >= 1000 and loc is UNBOUNDED else 5
            ctl.communicate(x)
            ctl.steps = 1  # the rounds after the first: learn.passes exchanges, not the warm-up's
            t = time.perf_counter()
            for _ in range(reps):
                ctl.communicate(x)
            ms = (time.perf_counter() - t) / reps * 1e3
            rr, rt = robot_edges(plan, x[0], c.scenario.comm_range, policy.model.sense_range, tg[0], ctl.routers[0][0], loc)
            tr = ctl.target_router[0]
            row.append(f"{name} {ms:8.1f} ms, robot in-degree <= {int((rr.sum(1) + rt.sum(1)).max())}, "
                       f"router robot-edges <= {int(rr.sum(0).max())}, target-edges <= {int(tr.sum(0).max())}, "
                       f"{int(rr.sum() + rt.sum())} robot edges, {int(tr.sum())} target edges, received <= "
                       f"{ctl.costs[-1][3][0] if ctl.costs[-1][3] else '-'} bytes")
        print(f"  N={n:<5} " + " | ".join(row))


if __name__ == "__main__":
    if "--crowd" in sys.argv:
        bounds = sys.argv[sys.argv.index("--bounds") + 1] if "--bounds" in sys.argv else None
        crowd(sys.argv[sys.argv.index("--crowd") + 1], bounds and Locality(*map(int, bounds.split(","))))
    else:
        main(sys.argv[1:] or ZOO)
