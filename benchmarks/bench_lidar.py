"""Benchmark (not a test): LiDAR rays per second (stages/sim/lidar.py), one thread, on the paper's
700 x 700 grid scenes: 32 environments in one call, 64 beams, range d_s = 80, N = 5, 15, 100.
Usage: python benchmarks/bench_lidar.py
"""

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import time

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import numpy as np

from stages.config import load_config
from stages.geometry.points import pack_points
from stages.geometry.polygons import configuration_space
from stages.scenes.maps import generate
from stages.sim.lidar import Lidar


def main():
    cfg = load_config("configs/paper.yaml")
    cfg.maps.max_robots = 100
    maps = generate(cfg, "grid", 8, 4242)
    rng = np.random.default_rng(0)
    beams, reach = 64, cfg.scenario.sensing_range
    print(f"LiDAR, {beams} beams, range {reach:g}, one thread; rays per second (higher is better)")
    for n in (5, 15, 100):
        envs = [maps[k % len(maps)] for k in range(32)]
        x = np.stack([pack_points(configuration_space(m.width, m.height, m.obstacles, cfg)[0], n, 22, rng) for m in envs])
        heading = rng.uniform(-np.pi, np.pi, x.shape[:2])
        lidar = Lidar(envs, beams, reach, radius=cfg.robot.radius)
        lidar.scan(x[:1], heading[:1])  # compile
        reps = 20
        t = time.perf_counter()
        for _ in range(reps):
            lidar.scan(x, heading)
        dt = (time.perf_counter() - t) / reps
        rays = x.shape[0] * n * beams
        print(f"  N={n:<4} {rays / dt / 1e6:6.2f} M rays/s ({dt * 1e3:6.2f} ms per scan of {x.shape[0]} environments x {n} robots)")


if __name__ == "__main__":
    main()
