"""Benchmark (not a test): robot-steps per second of the expert and of ORCA, next to RVO2.

All in one process, one thread, on the paper's 700 x 700 grid scenes:
* full expert: `rollout.run` (instance sampling, Graph-CAPT visibility + graph
  distances + Hungarian every step, ORCA, integration, collision accounting),
  environments batched `sim.batch` at a time;
* ORCA alone: `orca.compute_velocities` on a batch of environments;
* RVO2 2.0.3 through pyrvo: one environment, the same obstacles, `do_step` with
  and without the Python calls that set preferred velocities and read positions;
* the car expert (configs/car.yaml) beside the disk expert on the same maps.
* the expert at scale: ms per step at 100 / 300 / 1000 robots beside RVO2, and the growth exponent.
Usage: python benchmarks/bench_expert.py [--crowd] (--crowd: the scale part alone)
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import time

__import__("stages")  # before numpy: pins its kernels as the CLI does (stages/__init__.py)
import numpy as np

from stages.policies.expert import ExpertPolicy
from stages.sim import rollout as RO
from stages.config import load_config
from stages.geometry.polygons import configuration_space
from stages.geometry.points import pack_points
from stages.scenes.maps import generate
from stages.sim.modulators.orca import ObstacleSet, OrcaParams, compute_velocities
from stages.scenes.routers import build


def walls(m):
    return np.array([[0, 0], [0, m.height], [m.width, m.height], [m.width, 0]], float)


def instances(cfg, maps, n, count, rng):
    out = []
    for k in range(count):
        m = maps[k % len(maps)]
        space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
        s = pack_points(space, n, 2 * cfg.robot.radius + cfg.robot.margin, rng)
        g = pack_points(space, n, 2 * cfg.robot.radius + cfg.robot.margin, rng)
        out.append((m, s, g))
    return out


def orca_alone(cfg, inst, steps):
    obs = ObstacleSet.build([[walls(m)] + list(m.obstacles) for m, _, _ in inst])
    p = OrcaParams(radius=cfg.robot.radius + cfg.orca.buffer, max_speed=cfg.sim.speed)
    pos = np.stack([s for _, s, _ in inst])
    goal = np.stack([g for _, _, g in inst])
    vel = np.zeros_like(pos)
    compute_velocities(pos, vel, vel, obs, p)  # compile / warm
    t = time.perf_counter()
    for _ in range(steps):
        d = goal - pos
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        pref = np.where(n > p.max_speed, d / np.maximum(n, 1e-12) * p.max_speed, d)
        vel = compute_velocities(pos, vel, pref, obs, p)
        pos = pos + vel
    return pos.shape[0] * pos.shape[1] * steps / (time.perf_counter() - t)


def rvo2(cfg, inst, steps):
    import pyrvo

    m, s, g = inst[0]
    sim = pyrvo.RVOSimulator(1.0, cfg.scenario.sensing_range, cfg.orca.max_neighbors, cfg.orca.time_horizon,
                             cfg.orca.time_horizon_obst, cfg.robot.radius + cfg.orca.buffer, cfg.sim.speed)
    for p in s:
        sim.add_agent(tuple(p))
    sim.add_obstacle([tuple(v) for v in walls(m)])
    for r in m.obstacles:
        sim.add_obstacle([tuple(v) for v in r])
    sim.process_obstacles()
    n = len(s)
    t = time.perf_counter()
    for _ in range(steps):
        for i in range(n):
            x = np.array(sim.get_agent_position(i).to_tuple())
            d = g[i] - x
            L = np.linalg.norm(d)
            sim.set_agent_pref_velocity(i, tuple(d / L * cfg.sim.speed if L > cfg.sim.speed else d))
        sim.do_step()
    with_calls = n * steps / (time.perf_counter() - t)
    t = time.perf_counter()
    for _ in range(steps):
        sim.do_step()
    alone = n * steps / (time.perf_counter() - t)
    return with_calls, alone


def main():
    cfg = load_config("configs/default.yaml")
    cfg.maps.max_robots = 100
    maps = generate(cfg, "grid", 8, 4242)
    graphs = {m.map_id: build(m, cfg) for m in maps}
    rng = np.random.default_rng(0)
    RO.run(cfg, maps[:1], graphs, 5, [0], 0, 20, ExpertPolicy())  # compile numba kernels before timing
    print("one thread; robot-steps per second (higher is better)")
    for n, episodes, horizon in ((5, 64, 200), (15, 64, 200), (100, 8, 100)):
        t = time.perf_counter()
        eps = RO.run(cfg, maps, graphs, n, list(range(episodes)), 1, horizon, ExpertPolicy())
        dt = time.perf_counter() - t
        full = sum(len(e.controls) for e in eps) * n / dt
        inst = instances(cfg, maps, n, cfg.sim.batch if n < 100 else 8, rng)
        orca = orca_alone(cfg, inst, 200)
        line = f"  N={n:<3}  full expert {full / 1e3:8.1f} k   ORCA alone (batch {len(inst)}) {orca / 1e3:8.1f} k"
        try:
            with_calls, alone = rvo2(cfg, inst, 200)
            line += f"   RVO2 via pyrvo {with_calls / 1e3:7.1f} k (do_step alone {alone / 1e3:7.1f} k)"
            line += f"   ratios: expert/RVO2 {full / with_calls:.2f}, ORCA/RVO2 {orca / with_calls:.2f}"
        except ImportError:
            line += "   (pyrvo not installed)"
        print(line)
    car_vs_disk(cfg, maps, graphs)
    crowd_steps()


def crowd_steps(counts=(100, 300, 1000), steps=40):
    """The expert at scale (issue 32): ms per step at 100 / 300 / 1000 robots on configs/scale.yaml's scenes
    (1400 x 1400; 2400 x 2400 for 1000), RVO2 (pyrvo, driven from Python) in the same run on the same
    instance, and the growth exponent d log t / d log N from the first to the last. One expert step is
    its controls (candidates, sparse costs, sparse assignment, waypoints), ORCA and the collision judge
    (``loop.physics_step``), timed after 10 warm-up steps; beside it, the share of robots a step whose
    e_ij were searched exactly (the others re-test the paths they have: ``expert._crowd_costs``)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import CONFIG, scene_set
    from stages.scenes.plan import plan_map
    from stages.sim.instances import instance_rng, sample_instance
    from stages.sim.loop import frozen_heap, physics_step
    from stages.sim.models import robot_model
    from stages.sim.modulators import modulator_for

    cfg = load_config(CONFIG)
    sets = {name: scene_set(cfg, name) for name in ("s1400", "s2400")}
    robot = robot_model(cfg)
    print("the expert at scale (one environment, one thread; ms per step, lower is better)")
    rows = []
    for n in counts:
        maps_, graphs_ = sets["s2400" if n > 300 else "s1400"]
        m = maps_[0]
        plan = plan_map(m, graphs_[m.map_id], cfg.robot.radius, cfg.orca.buffer)
        space = configuration_space(m.width, m.height, m.obstacles, cfg, m.map_id)[0]
        s, g = sample_instance(space, n, cfg.robot.radius, cfg.robot.margin, instance_rng(7, n, 0))
        ex = ExpertPolicy().controller(cfg, [plan], g[None], [graphs_[m.map_id]])
        mod, judge = modulator_for(cfg, [m]), robot.collision_judge([m])
        state, vel, running = robot.initial_state(s[None]), np.zeros((1, n, 2)), np.ones(1, bool)
        took, searched = 0.0, 0
        with frozen_heap():  # as loop.simulate steps
            for k in range(10 + steps):
                searched -= ex._crowd["exact"] if k == 10 else 0
                t = time.perf_counter()
                u, _ = ex.controls(robot.position(state), running)
                state, vel, *_ = physics_step(robot, mod, judge, state, vel, running, u / cfg.sim.dt, cfg.sim.dt)
                took += (time.perf_counter() - t) if k >= 10 else 0.0
        expert = took / steps
        searched += ex._crowd["exact"]
        try:
            with frozen_heap():  # the same for RVO2's Python calls
                rvo = 1 / (rvo2(cfg, [(m, s, g)], steps)[0] / n)
        except ImportError:
            rvo = float("nan")
        rows.append((n, expert, rvo))
        print(f"  N={n:<5} expert step {expert * 1e3:8.2f} ms   RVO2 (pyrvo) {rvo * 1e3:8.2f} ms   expert/RVO2 time {expert / rvo:.2f}"
              f"   exact e_ij searches {searched / steps / n:.1%} of robots a step, dense fall-backs {ex._crowd['dense']}", flush=True)
    (n0, e0, r0), (n1, e1, r1) = rows[0], rows[-1]
    print(f"  growth exponent {n0} -> {n1}: expert {np.log(e1 / e0) / np.log(n1 / n0):.2f}   RVO2 {np.log(r1 / r0) / np.log(n1 / n0):.2f}")
    return rows


def car_vs_disk(disk_cfg, maps, disk_graphs):
    """The car expert (configs/car.yaml: kinematic bicycle, car-orca, routers at the car's clearance)
    beside the disk expert, the same maps and instance seeds, in one run."""
    cfg = load_config("configs/car.yaml")
    graphs = {m.map_id: build(m, cfg) for m in maps}
    RO.run(cfg, maps[:1], graphs, 5, [0], 0, 20, ExpertPolicy())
    print("car expert beside the disk expert (robot-steps per second, one thread)")
    for n in (5, 15):
        rate = {}
        for name, c, g in (("disk", disk_cfg, disk_graphs), ("car", cfg, graphs)):
            t = time.perf_counter()
            eps = RO.run(c, maps, g, n, list(range(64)), 1, 200, ExpertPolicy())
            rate[name] = sum(len(e.controls) for e in eps) * n / (time.perf_counter() - t)
        print(f"  N={n:<3}  disk {rate['disk'] / 1e3:8.1f} k   car {rate['car'] / 1e3:8.1f} k   car/disk {rate['car'] / rate['disk']:.2f}")


if __name__ == "__main__":
    import sys

    crowd_steps() if "--crowd" in sys.argv else main()
