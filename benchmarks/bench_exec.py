"""Benchmark (not a test): episodes per second of an evaluation (GNN, expert and greedy on the same
instances, paper scale: configs/paper.yaml, models/point-paper.pt) run locally, on a Dask
LocalCluster of 1 worker and of 2 workers, in one run. Cluster start-up is not counted; every
worker runs one thread. Usage: python benchmarks/bench_exec.py [episodes per count]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import json
import sys
import tempfile
import time
from pathlib import Path

CONFIG = "configs/paper.yaml"
CHECKPOINT = "models/point-paper.pt"


def main():
    from stages.artefacts import sha256_json, write_maps, write_routers
    from stages.config import load_config
    from stages.evaluate import evaluate as ev
    from stages.exec import LocalExecutor, rollout_tasks
    from stages.exec.dask import DaskExecutor
    from stages.policies import PolicySpec
    from stages.scenes import maps as M
    from stages.scenes.routers import build

    import torch

    torch.set_num_threads(1)  # as in every worker (learn.threads): the local run gets one core too
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 96
    cfg = load_config(CONFIG)
    d = Path(tempfile.mkdtemp(prefix="bench-exec-"))
    maps = M.generate(cfg, "grid", 20, 2)
    write_maps(d / "m.h5", maps, "bench")
    write_routers(d / "r.h5", [build(m, cfg) for m in maps], sha256_json(cfg.sections("robot", "routers")), {"maps": str(d / "m.h5")})
    policies = {name: PolicySpec(name, CHECKPOINT if name == "gnn" else None) for name in ev.POLICIES}
    counts, ids = [5, 15], list(range(episodes))
    total = len(policies) * len(counts) * episodes
    # Warm up numba and torch in this process (the workers compile on their first task, which counts).
    ev.run(LocalExecutor(), cfg, str(d / "m.h5"), str(d / "r.h5"), policies, [5], [0], 7, 20)
    rate, results = {}, {}
    for name, make in (("local", LocalExecutor), ("dask, 1 worker", lambda: DaskExecutor(workers=1)),
                       ("dask, 2 workers", lambda: DaskExecutor(workers=2))):
        with make() as ex:
            if name != "local":  # warm the workers up too: compile time is not throughput
                ex.map(_warm, [t for spec in policies.values()
                               for t in rollout_tasks(cfg, d / "m.h5", d / "r.h5", [5], [0], 7, 20, spec)] * 4)
            t = time.perf_counter()
            runs = ev.run(ex, cfg, str(d / "m.h5"), str(d / "r.h5"), policies, counts, ids, 7, cfg.scenario.horizon_eval)
            rate[name] = total / (time.perf_counter() - t)
            results[name] = json.dumps(ev.compare(runs), sort_keys=True)  # NaN TOs compare as text
        print(f"  {name:<16} {rate[name]:6.2f} episodes/s ({total} episodes: 3 policies x N in {counts} x {episodes})", flush=True)
    same = results["local"] == results["dask, 1 worker"] == results["dask, 2 workers"]
    print(f"ratios: dask 2 workers / 1 worker {rate['dask, 2 workers'] / rate['dask, 1 worker']:.2f}x, "
          f"dask 1 worker / local {rate['dask, 1 worker'] / rate['local']:.2f}x; metrics identical: {same}")


def _warm(task):
    """A short rollout in a worker: numba compiles, torch loads, the inputs are read once."""
    from stages.exec import run_task

    run_task(task)
    return os.getpid()


if __name__ == "__main__":
    main()
