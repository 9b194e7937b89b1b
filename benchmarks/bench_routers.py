"""Benchmark (not a test): seconds per map of `routers build` on the paper's 700 x 700 scenes.

Runs in one process on one core (OMP/BLAS threads pinned to 1), times each stage of
Algorithm 1 separately, and prints per-kind means. Usage: python benchmarks/bench_routers.py [maps per kind]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys
import time

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import numpy as np

from stages.scenes import routers as R
from stages.config import load_config
from stages.geometry.polygons import configuration_space
from stages.geometry.visibility import Visibility
from stages.scenes.maps import generate


def timed_build(m, cfg):
    t = [time.perf_counter()]
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg, m.map_id)
    sight = Visibility(space)
    t.append(time.perf_counter())
    sv, se = R.medial_axis(space, sight, cfg.routers)
    t.append(time.perf_counter())
    verts, tris, off = R.triangulate(space, sv, se)
    t.append(time.perf_counter())
    vis = R.triangle_visibility(sight, sv, verts, tris)
    sv, se, vis, _ = R._cover_all(sight, sv, se, vis, verts, tris, off)
    t.append(time.perf_counter())
    keep = R.greedy_routers(vis)
    edges, _ = R.router_edges(sight, sv, se, keep)
    t.append(time.perf_counter())
    return np.diff(t), len(keep)


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    cfg = load_config("configs/default.yaml")
    names = ["free space", "medial axis", "triangulation", "visibility", "greedy + edges"]
    print(f"routers build, {n} maps per kind, 700 x 700, clearance {cfg.robot.clearance:g}, 1 thread")
    for kind in ("grid", "irregular"):
        maps = generate(cfg, kind, n, 99)
        R.build(maps[0], cfg)  # warm caches and imports
        parts, counts = [], []
        for m in maps:
            p, k = timed_build(m, cfg)
            parts.append(p)
            counts.append(k)
        parts = np.array(parts)
        total = parts.sum(axis=1)
        split = ", ".join(f"{nm} {v * 1e3:.0f} ms" for nm, v in zip(names, parts.mean(axis=0)))
        print(f"  {kind:9s}: {total.mean():.3f} s/map (max {total.max():.3f}); routers {np.mean(counts):.1f} per map [{split}]")


if __name__ == "__main__":
    main()
