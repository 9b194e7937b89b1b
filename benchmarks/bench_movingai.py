"""Benchmark (not a test): the expert and the default GNN on MovingAI benchmark maps (`make movingai`).

Scenes: every ``.map`` of ``--maps-dir`` (by default ../shared/maps/movingai) whole if no side exceeds
``--whole`` cells, and ``--windows`` seeded windows of each ``--sizes`` cells cut out of it
(``stages.scenes.gridmaps.windows``: at least half free, the largest free region kept). Each scene is
written as a ``.map`` file and the pipeline runs on them through the CLI, so every step leaves its
artefact: ``maps import``, ``routers build``, ``instances generate`` per robot count (``--episodes``
per scene, so each rollout names its instances), and ``evaluate --instances`` (GNN, expert, greedy on
the same instances) with a horizon from the scenes: 3 x the largest side over a step's length. The config
(configs/movingai.yaml) is the default one with ``routers.cover_range`` 350: open rooms get routers. The
report (OUT/report.md, OUT/movingai.json) gives SR per scene and robot count with the expert's failures.
``--whole-maps 5,15`` runs every map whole as well (under OUT/whole/, its own horizon: 3 x 15 900 / 3 steps for
the 530-cell map).

``--lanes K`` adds K seeded grids of 32 cells of each LANES family (under OUT/lanes/, at ``--lane-robots``):
one-lane mazes, rooms with one-cell doors (7 x 7 and 3 x 3-cell rooms) and random grids with a fifth of
the cells blocked. A passage one cell (30 units) wide admits one robot of radius 10 at a time, so robots
meeting in one must give way (``capt.unjam``). Their horizon is 3 x the longest start-to-target path of the instances' optimal
assignments (a maze's paths run to many times its side), over a step's length.

Usage: python benchmarks/bench_movingai.py [--maps-dir DIR] [--sizes 32,48,64] [--windows 2] [--whole 84]
[--robots 5,15,50] [--whole-maps 5,15] [--lanes 10] [--lane-robots 5,15] [--episodes 2] [--checkpoint MODEL.pt] [--seed 7] [--config configs/movingai.yaml] [--out data/movingai]
"""

import argparse
import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def gnnnav(*args):
    """One CLI command; a failure stops the benchmark with the command's own message."""
    cmd = [sys.executable, "-c", "from gnnnav_cli.main import app; app()", *map(str, args)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"gnnnav {' '.join(map(str, args))}: {(r.stderr or r.stdout).strip()}")
    return r.stdout


def scenes(maps_dir: Path, sizes, count: int, whole: int, seed: int, out: Path) -> list[Path]:
    from stages.scenes.gridmaps import to_movingai, windows
    from stages.scenes.imports import read_movingai

    out.mkdir(parents=True, exist_ok=True)
    files = []
    for k, path in enumerate(sorted(maps_dir.glob("*.map"))):
        grid = read_movingai(path)
        if max(grid.shape) <= whole:
            files.append(out / path.name)
            files[-1].write_text(to_movingai(grid))
        for size in sizes:
            if size >= max(grid.shape):  # the whole map, or no room for a window
                continue
            for j, (r, c, win) in enumerate(windows(grid, size, count, np.random.default_rng([seed, k, size]))):
                files.append(out / f"{path.stem}-w{size}-r{r}c{c}.map")
                files[-1].write_text(to_movingai(win))
    return files


# The one-lane families of --lanes: name, generator kind, GridMapsConfig (32 cells; the benchmark map they are like)
LANES = (("maze1", "maze", {"corridor": 1}),  # maze-32-32-1 style: one-cell corridors
         ("rooms1", "rooms", {"door": 1}),  # 7 x 7-cell rooms, one-cell doors
         ("rooms3", "rooms", {"room": 3, "door": 1, "extra_doors": 0.5}),  # like room-32-32-4: 3 x 3-cell rooms
         ("random20", "random", {"blocked": 0.2}))  # like random-32-32-20: one-cell gaps between blocked cells


def lane_scenes(count: int, seed: int, out: Path) -> list[Path]:
    """``count`` grids of each of the LANES families, 32 cells, as .map files."""
    from stages.config import GridMapsConfig
    from stages.scenes.gridmaps import draw, to_movingai

    out.mkdir(parents=True, exist_ok=True)
    files = []
    for j, (name, kind, keys) in enumerate(LANES):
        rng = np.random.default_rng([seed, j])
        g = GridMapsConfig(cells=32, **keys)
        for k in range(count):
            files.append(out / f"{name}-{k:02d}.map")
            files[-1].write_text(to_movingai(draw(kind, rng, g)))
    return files


def path_horizon(cfg, maps_path: Path, routers_path: Path, inst_path: Path) -> int:
    """3 x the longest start-to-target graph distance of the instances' optimal assignments (Eq. 1), in steps."""
    from scipy.optimize import linear_sum_assignment

    from stages.artefacts import read_instances, read_maps, read_routers
    from stages.policies.expert import BIG, CaptParams, ExpertBatch
    from stages.scenes.plan import plan_map

    maps = {m.map_id: m for m in read_maps(maps_path)}
    graphs = read_routers(routers_path)
    longest = 0.0
    for map_id, starts, targets, _ in read_instances(inst_path)[0].by_episode().values():
        plan = plan_map(maps[map_id], graphs[map_id], cfg.robot.radius, cfg.orca.buffer)
        cost = ExpertBatch([plan], targets[None], CaptParams.from_config(cfg)).distances(starts[None])[0][0]
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, BIG))
        longest = max(longest, float(cost[rows, cols].max()))
    return min(cfg.sim.max_steps, math.ceil(3 * longest / cfg.step_length))


def run_set(files, out: Path, counts, episodes: int, seed: int, cfg, conf, checkpoint, by_paths: bool = False) -> dict:
    """maps import -> routers build -> per robot count instances generate and evaluate --instances, under ``out``;
    the horizon from the largest side, or (``by_paths``) per robot count from the instances' paths."""
    from stages.artefacts import read_maps, read_rollouts

    out.mkdir(parents=True, exist_ok=True)
    gnnnav("maps", "import", *files, *conf, "--out", out / "maps.h5")
    gnnnav("routers", "build", *conf, "--maps", out / "maps.h5", "--out", out / "routers.h5")
    maps = read_maps(out / "maps.h5")
    names = {m.map_id: m.attrs["source"].removesuffix(".map") for m in maps}
    horizon = min(cfg.sim.max_steps, math.ceil(3 * max(max(m.width, m.height) for m in maps) / cfg.step_length))
    result = {"checkpoint": checkpoint, "scenes": len(files), "seed": seed, "cells": {}}
    for n in counts:
        inst = out / f"instances-{n}.h5"
        gnnnav("instances", "generate", *conf, "--maps", out / "maps.h5", "--robots", n, "--episodes", episodes * len(maps),
               "--seed", seed, "--out", inst)
        if by_paths:
            horizon = path_horizon(cfg, out / "maps.h5", out / "routers.h5", inst)
        gnnnav("evaluate", *conf, "--checkpoint", checkpoint, "--maps", out / "maps.h5", "--routers", out / "routers.h5",
               "--instances", inst, "--horizon", horizon, "--out", out / f"eval-{n}")
        cells = defaultdict(dict)
        for policy in ("expert", "gnn", "greedy"):
            eps, _ = read_rollouts(out / f"eval-{n}" / f"{policy}.h5")
            by = defaultdict(list)
            for e in eps:
                by[names[e.map_id]].append(e)
            for scene, es in by.items():
                cells[scene][policy] = {"sr": float(np.mean([e.success for e in es])), "episodes": len(es),
                                        "failures": {f: sum(e.failure == f for e in es) for f in ("collision", "deadlock", "timeout")}}
        metrics = json.loads((out / f"eval-{n}" / "metrics.json").read_text())
        result["cells"][n] = {"horizon": horizon, "scenes": cells, "all": {p: {k: metrics["policies"][p][str(n)][k] for k in ("success_rate", "success_rate_se")}
                                                       for p in ("expert", "gnn", "greedy")}}
        s = result["cells"][n]["all"]
        print(f"N={n:<3} SR expert {s['expert']['success_rate']:.3f} ± {s['expert']['success_rate_se']:.3f}   GNN "
              f"{s['gnn']['success_rate']:.3f} ± {s['gnn']['success_rate_se']:.3f}   greedy {s['greedy']['success_rate']:.3f}", flush=True)
    return result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--maps-dir", default=str(ROOT.parent / "shared" / "maps" / "movingai"))
    ap.add_argument("--sizes", default="32,48,64")
    ap.add_argument("--windows", type=int, default=2)
    ap.add_argument("--whole", type=int, default=84)
    ap.add_argument("--robots", default="5,15,50")
    ap.add_argument("--whole-maps", default="", help="robot counts on every map whole (for example 5,15; none by default)")
    ap.add_argument("--lanes", type=int, default=0, help="grids with one-cell passages (LANES), this many of each family")
    ap.add_argument("--lane-robots", default="5,15")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per scene and robot count")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="data/movingai")
    ap.add_argument("--config", default=str(ROOT / "configs" / "movingai.yaml"))
    a = ap.parse_args()
    from stages.config import load_config
    from stages.policies.registry import default_checkpoint

    cfg = load_config(a.config)
    conf = ("--config", a.config)
    checkpoint = a.checkpoint or str(default_checkpoint(cfg))
    out = Path(a.out)
    files = scenes(Path(a.maps_dir), [int(s) for s in a.sizes.split(",")], a.windows, a.whole, a.seed, out / "scenes")
    if not files:
        sys.exit(f"{a.maps_dir}: no .map files (or none large enough for a window)")
    print(f"{len(files)} scenes from {a.maps_dir}; GNN {checkpoint}", flush=True)
    result = run_set(files, out, [int(s) for s in a.robots.split(",") if s], a.episodes, a.seed, cfg, conf, checkpoint)
    if a.whole_maps:
        whole = sorted(Path(a.maps_dir).glob("*.map"))
        print(f"{len(whole)} whole maps", flush=True)
        result["whole"] = run_set(whole, out / "whole", [int(s) for s in a.whole_maps.split(",")], a.episodes, a.seed, cfg, conf,
                                  checkpoint)
    if a.lanes:
        lanes = lane_scenes(a.lanes, a.seed, out / "lanes" / "scenes")
        print(f"{len(lanes)} one-lane scenes", flush=True)
        result["lanes"] = run_set(lanes, out / "lanes", [int(s) for s in a.lane_robots.split(",")], a.episodes, a.seed, cfg, conf,
                                  checkpoint, by_paths=True)
    (out / "movingai.json").write_text(json.dumps(result, indent=1))
    (out / "report.md").write_text(report(result) + (("\n## Whole maps\n\n" + report(result["whole"], head=False)) if a.whole_maps else "")
                                   + (("\n## One-lane corridors\n\n" + report(result["lanes"], head=False)) if a.lanes else ""))
    print(f"wrote {out / 'report.md'} and {out / 'movingai.json'}")


def report(result, head: bool = True) -> str:
    counts = list(result["cells"])
    lines = ([f"# MovingAI benchmark: expert and GNN ({result['checkpoint']})", ""] if head else []) + [
             f"{result['scenes']} scenes, instance seed {result['seed']} "
             "(`python benchmarks/bench_movingai.py`). SR over all scenes (± SE), H the horizon in steps:", "",
             "| robots | H | expert | GNN | greedy |", "|---|---|---|---|---|"]
    for n in counts:
        s = result["cells"][n]["all"]
        lines.append(f"| {n} | {result['cells'][n]['horizon']} | " + " | ".join(f"{s[p]['success_rate']:.3f} ± {s[p]['success_rate_se']:.3f}" for p in ("expert", "gnn", "greedy")) + " |")
    lines += ["", "Per scene: SR of the expert / the GNN (expert failures: deadlock d, timeout t, collision c).", "",
              "| scene | " + " | ".join(f"N = {n}" for n in counts) + " |", "|---|" + "---|" * len(counts)]
    for scene in sorted({s for n in counts for s in result["cells"][n]["scenes"]}):
        row = []
        for n in counts:
            c = result["cells"][n]["scenes"].get(scene)
            if c is None:
                row.append("–")
                continue
            f = c["expert"]["failures"]
            why = " ".join(f"{v}{k[0]}" for k, v in f.items() if v)
            row.append(f"{c['expert']['sr']:.2f} / {c['gnn']['sr']:.2f}" + (f" ({why})" if why else ""))
        lines.append(f"| {scene} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
