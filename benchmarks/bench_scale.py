"""Benchmark (not a test): the scale scenarios of configs/scale.yaml and how each cost grows with N.

1. Scenarios: the expert, the GNN (``--checkpoint``, by default the disk default model) and greedy (no
   communication) with 100 and 300 robots on 1400 x 1400 scenes and 1000 on 2400 x 2400 (the sets
   s1400 / s2400), the same instances for all: SR, RR (over collision-free episodes, as in the tables,
   and over all), collision episodes (steps with robot-robot / robot-obstacle overlap, the closest two
   robots came), seconds per environment-step (environments run sim.batch at a time in lockstep), for
   the GNN the ms per communication round of the batch (its environments together) and the bytes a robot receives per round (its
   ``NavGNN.received_bytes``: largest and mean), and the peak resident memory of the process
   that ran it (a fresh process each).
2. Time per step against N in one run, one thread: the full expert step, ORCA alone, one GNN
   communication round (graph construction + one message-passing round; a robot talks every
   H0 steps) and RVO2 (pyrvo, driven from Python), on one environment; a log-log plot.

Usage: python benchmarks/bench_scale.py [--checkpoint MODEL.pt] [--policies expert,gnn,greedy] [--robots 100,300,1000]
[--episodes E] [--episodes-1000 E] [--horizon-1000 H] [--only scenarios|steps] [--out DIR] (defaults: configs/scale.yaml's rollout.episodes and horizon; 2 episodes of H = 2500 with 1000
robots; data/scale).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import multiprocessing as mp
import resource
import time
from pathlib import Path

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import numpy as np

CONFIG = "configs/scale.yaml"
SCENARIOS = ((100, "s1400"), (300, "s1400"), (1000, "s2400"))


def scene_set(cfg, name):
    """(maps, router graphs) of a set of configs/scale.yaml, built here."""
    from stages.scenes import maps as M
    from stages.scenes.routers import build

    spec = cfg.maps.sets[name]
    c = M.for_set(cfg, spec)
    maps = M.generate(c, spec.kind, spec.count, spec.seed)
    return maps, {m.map_id: build(m, c) for m in maps}


def scenario(args):
    """One (policy, N) scenario in its own process: its metrics, seconds per step and peak RSS."""
    policy_name, n, set_name, episodes, horizon, checkpoint = args
    import torch

    from stages.policies.gnn import GNNController

    from stages.config import load_config
    from stages.evaluate.metrics import summarize
    from stages.policies import PolicySpec, build_policy
    from stages.sim import rollout as ro

    torch.set_num_threads(1)
    cfg = load_config(CONFIG)
    maps, graphs = scene_set(cfg, set_name)
    policy = build_policy(PolicySpec(policy_name, checkpoint if policy_name == "gnn" else None))
    rounds = []  # every GNN controller's per-round costs (GNNController.costs)
    made = GNNController.__init__

    def keep(self, *a, **k):
        made(self, *a, **k)
        rounds.append(self.costs)
    GNNController.__init__ = keep
    t = time.perf_counter()
    eps = ro.run(cfg, maps, graphs, n, list(range(episodes)), cfg.evaluate.seed, horizon, policy)
    seconds = time.perf_counter() - t
    later = [c for r in rounds for c in r[1:]]  # rounds after each batch's first (warm-up)
    costs = np.array([c[:3] for c in later]).reshape(-1, 3)
    got = np.array([c[3] for c in later if c[3] is not None]).reshape(-1, 2)
    s = summarize(eps)[n]
    steps = sum(len(e.controls) for e in eps)
    gap = min(_closest(e) for e in eps) - 2 * cfg.robot.radius  # < 0: the deepest robot-robot overlap
    return {"policy": policy_name, "robots": n, "maps": set_name, "episodes": episodes, "horizon": horizon,
            "success_rate": s["success_rate"], "success_rate_se": s["success_rate_se"], "reach_rate": s["reach_rate"],
            "reached_all_episodes": float(np.mean([e.reached.mean() for e in eps])),
            "collision_episodes": s["collision_episodes"],
            "robot_robot_steps": int(sum((np.asarray(e.collisions)[:, 0] > 0).sum() for e in eps)),
            "robot_obstacle_steps": int(sum((np.asarray(e.collisions)[:, 1] > 0).sum() for e in eps)),
            "closest_gap": float(gap), "seconds_per_env_step": seconds / steps,
            "ms_per_round": float(costs[:, 0].mean() * 1e3) if len(costs) else None,
            "received_bytes_max": int(got[:, 0].max()) if len(got) else None,
            "received_bytes_mean": float(got[:, 1].mean()) if len(got) else None,
            "peak_rss_mib": _peak_rss_mib()}


def _peak_rss_mib() -> float:
    """This process's peak resident memory: VmHWM, which starts afresh at exec (ru_maxrss would carry the
    RSS of the parent that forked it)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _closest(e) -> float:
    """The smallest centre distance of two robots over an episode."""
    from scipy.spatial import cKDTree

    return min(cKDTree(p).query(p, k=2)[0][:, 1].min() for p in e.positions)


def step_costs(counts, checkpoint):
    """Seconds per step against N (one environment each, one thread), for the four costs."""
    import torch

    from bench_expert import orca_alone, rvo2
    from stages.config import load_config
    from stages.geometry.points import pack_points
    from stages.geometry.polygons import configuration_space
    from stages.policies import PolicySpec, build_policy
    from stages.policies.expert import ExpertPolicy
    from stages.scenes.plan import plan_map
    from stages.sim import rollout as ro

    torch.set_num_threads(1)
    cfg = load_config(CONFIG)
    sets = {name: scene_set(cfg, name) for name in ("s1400", "s2400")}
    gnn = build_policy(PolicySpec("gnn", checkpoint))
    rows = []
    for n in counts:
        maps, graphs = sets["s2400" if n > 300 else "s1400"]
        m, g = maps[0], graphs[maps[0].map_id]
        steps = 40 if n <= 100 else 10
        ro.run(cfg, [m], graphs, n, [0], 0, 2, ExpertPolicy())  # compile the numba kernels
        took = []
        for h in (steps, 2 * steps):  # the difference leaves out the episode's set-up (sampling, planning)
            t = time.perf_counter()
            ro.run(cfg, [m], graphs, n, [0], 0, h, ExpertPolicy())
            took.append(time.perf_counter() - t)
        expert = (took[1] - took[0]) / steps
        space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
        rng = np.random.default_rng(n)
        sep = 2 * cfg.robot.radius + cfg.robot.margin
        start, goal = pack_points(space, n, sep, rng), pack_points(space, n, sep, rng)
        inst = [(m, start, goal)]
        orca = 1 / (orca_alone(cfg, inst, steps) / n)
        try:
            rvo = 1 / (rvo2(cfg, inst, steps)[0] / n)
        except ImportError:
            rvo = float("nan")
        ctl = gnn.controller(cfg, [plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)], goal[None], [g])
        ctl.communicate(start[None])
        reps = 5 if n <= 300 else 2
        t = time.perf_counter()
        for _ in range(reps):
            ctl.communicate(start[None])
        gnn_round = (time.perf_counter() - t) / reps
        rows.append({"robots": n, "map": f"{m.width:g}x{m.height:g}", "routers": len(g.router_positions),
                     "expert_step": expert, "orca_step": orca, "gnn_round": gnn_round, "rvo2_step": rvo})
        print(f"  N={n:<5} {rows[-1]['map']:>9}: expert step {expert * 1e3:9.2f} ms   ORCA alone {orca * 1e3:8.2f} ms   "
              f"GNN round {gnn_round * 1e3:9.2f} ms   RVO2 (pyrvo) {rvo * 1e3:8.2f} ms   expert/RVO2 speed {rvo / expert:.2f}x",
              flush=True)
    return rows


def plot(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["robots"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    for key, label in (("expert_step", "expert step (visibility + assignment + ORCA)"), ("orca_step", "ORCA alone (ours)"),
                       ("gnn_round", "GNN communication round"), ("rvo2_step", "RVO2 step via pyrvo")):
        ax.loglog(n, [r[key] * 1e3 for r in rows], "o-", label=label)
    ax.set_xlabel("robots N")
    ax.set_ylabel("ms (one environment, one thread)")
    ax.set_title("gnnnav: cost per step against N (one run)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--horizon-1000", type=int, default=2500)
    ap.add_argument("--episodes-1000", type=int, default=2)
    ap.add_argument("--out", default="data/scale")
    ap.add_argument("--only", choices=("scenarios", "steps"), default=None)
    ap.add_argument("--policies", default="expert,gnn,greedy", help="policies of the scenarios, comma-separated")
    ap.add_argument("--checkpoint", default=None, help="the GNN (default: the disk default model, models/README.md)")
    ap.add_argument("--robots", default=None, help="robot counts of the scenarios, e.g. 1000 (default: 100,300,1000)")
    a = ap.parse_args()
    from stages.config import load_config

    from stages.policies.registry import default_checkpoint

    cfg = load_config(CONFIG)
    checkpoint = a.checkpoint or str(default_checkpoint(cfg))
    print(f"GNN: {checkpoint}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"checkpoint": checkpoint}
    if a.only != "scenarios":
        print("time per step against N (one environment, one thread):", flush=True)
        rows = step_costs([5, 15, 50, 100, 300, 1000], checkpoint)
        plot(rows, out / "step-cost.png")
        result["step_costs"] = rows
        print(f"  plot: {out / 'step-cost.png'}")
    if a.only != "steps":
        print("scale scenarios (the same instances for both policies; each in a fresh process):", flush=True)
        ep = a.episodes or cfg.rollout.episodes
        jobs = [(p, n, s, a.episodes_1000 if n >= 1000 else ep, a.horizon_1000 if n >= 1000 else cfg.rollout.horizon, checkpoint)
                for n, s in SCENARIOS for p in a.policies.split(",") if a.robots is None or str(n) in a.robots.split(",")]
        ctx = mp.get_context("spawn")
        result["scenarios"] = []
        for job in jobs:
            with ctx.Pool(1) as pool:
                r = pool.apply(scenario, (job,))
            result["scenarios"].append(r)
            print(f"  N={r['robots']:<5} {r['maps']} {r['policy']:<6} {r['episodes']} episodes, H {r['horizon']}: "
                  f"SR {r['success_rate']:.2f} ± {r['success_rate_se']:.2f}  RR {r['reach_rate']:.3f} (all episodes "
                  f"{r['reached_all_episodes']:.3f})  collision episodes {r['collision_episodes']} (steps robot-robot "
                  f"{r['robot_robot_steps']}, robot-obstacle {r['robot_obstacle_steps']}; closest gap {r['closest_gap']:+.2f})  "
                  f"{r['seconds_per_env_step'] * 1e3:.1f} ms per environment-step" + (
                      f"  {r['ms_per_round']:.1f} ms per GNN round, received per robot and round {r['received_bytes_max']} B "
                      f"max / {r['received_bytes_mean']:.0f} B mean" if r["received_bytes_max"] else "") +
                  f"  peak RSS {r['peak_rss_mib']:.0f} MiB", flush=True)
    (out / "scale.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {out / 'scale.json'}")


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    main()
