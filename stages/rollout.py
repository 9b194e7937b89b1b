"""Seeded episodes: sample an instance per episode, run a policy in the simulator.

Episode e with N robots uses map ``e % len(maps)`` and the generator
``SeedSequence([seed, N, e])`` for its starts and targets, so a given
(maps, seed, N, e) is the same instance for every policy and every shard.
Environments are simulated in lockstep batches: ORCA runs once per step for the
whole batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.artefacts import MapData, RouterGraph
from stages.config import Config
from stages.errors import GnnnavError
from stages.expert import CaptParams, ExpertBatch, plan_map
from stages.geometry import configuration_space
from stages.orca import ObstacleSet, OrcaParams, compute_velocities
from stages.sim import CollisionJudge, DiskRobot, sample_instance


@dataclass
class Episode:
    """One rollout. Shapes: targets (N, 2), positions (T+1, N, 2), controls and
    modulated (T, N, 2), assignment (T, N), collisions (T, 2) = robot-robot pairs,
    robots overlapping obstacles at each step."""

    episode_id: str
    map_id: str
    robot: str
    radius: float
    dt: float
    horizon: int
    reach_tolerance: float
    policy: str
    targets: np.ndarray
    positions: np.ndarray
    controls: np.ndarray
    modulated: np.ndarray
    assignment: np.ndarray
    collisions: np.ndarray
    seed: int = 0
    failure: str = ""  # "", "timeout", "deadlock" or "collision"
    attrs: dict = field(default_factory=dict)
    expert_waypoints: np.ndarray | None = None  # (T, N, 2) the expert's next position on path: imitation labels

    @property
    def success(self) -> bool:
        return self.failure == ""

    @property
    def reached(self) -> np.ndarray:
        """(N,) robot within the reach tolerance of some target at the last step."""
        return reached(self.positions[-1], self.targets, self.reach_tolerance)


def reached(x: np.ndarray, targets: np.ndarray, tol: float) -> np.ndarray:
    """I_reach of section VI: robot within ``tol`` (d_s / 8) of some target. Shapes: (N, 2) -> (N,)."""
    return np.linalg.norm(x[:, None] - targets[None], axis=-1).min(axis=1) < tol


def shard_episodes(count: int, shard: tuple[int, int] | None) -> list[int]:
    ids = list(range(count))
    return ids if shard is None else [e for e in ids if e % shard[1] == shard[0]]


def instance_rng(seed: int, robots: int, episode: int) -> np.random.Generator:
    """Starts and targets of episode ``episode`` with ``robots`` robots: the same for every policy."""
    return np.random.default_rng(np.random.SeedSequence([seed, robots, episode]))


def episode_name(robots: int, episode: int) -> str:
    return f"n{robots:03d}-{episode:06d}"


def expert_controller(config: Config, plans, targets: np.ndarray, graphs):
    """The default policy: Graph-CAPT on every environment of a batch."""
    return ExpertBatch(plans, targets, CaptParams.from_config(config))


def run(config: Config, maps: list[MapData], graphs: dict[str, RouterGraph], robots: int, episodes: list[int],
        seed: int, horizon: int, progress=lambda it, total, desc: it, controller=expert_controller) -> list[Episode]:
    """Rollouts of the given episode indices.

    ``controller(config, plans, targets, graphs)`` builds the policy of one batch:
    an object with ``name``, ``controls(x, active) -> (u, assignment)`` and,
    optionally, ``expert_waypoints`` (B, N, 2) refreshed at every step.
    """
    ec = config.expert
    missing = [m.map_id for m in maps if m.map_id not in graphs]
    if missing:
        raise GnnnavError(f"routers file has no graph for map {missing[0]}; rebuild it with gnnnav routers build")
    out: list[Episode] = []
    batches = [episodes[i:i + ec.batch] for i in range(0, len(episodes), ec.batch)]
    plans, spaces = {}, {}
    for batch in progress(batches, len(batches), f"rollout N={robots}"):
        envs = []
        for e in batch:
            m = maps[e % len(maps)]
            if m.map_id not in plans:
                g = graphs[m.map_id]
                plans[m.map_id] = plan_map(m, g, config.robot.radius, ec.orca_buffer)
                spaces[m.map_id] = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)[0]
            starts, targets = sample_instance(spaces[m.map_id], robots, config.robot.radius, config.robot.margin, instance_rng(seed, robots, e))
            envs.append((e, m, starts, targets))
        out.extend(_simulate(config, envs, plans, graphs, horizon, controller))
    return out


def _simulate(config: Config, envs, plans, graphs, horizon: int, controller) -> list[Episode]:
    ec, rc = config.expert, config.robot
    tol = config.scenario.sensing_range / 8
    robot = DiskRobot(rc.radius, ec.speed)
    B, N = len(envs), len(envs[0][2])
    walls = lambda m: np.array([[0, 0], [0, m.height], [m.width, m.height], [m.width, 0]], float)  # clockwise
    obstacles = ObstacleSet.build([[walls(m)] + list(m.obstacles) for _, m, _, _ in envs])
    params = OrcaParams(radius=rc.radius + ec.orca_buffer, max_speed=ec.speed, time_step=ec.dt, time_horizon=ec.time_horizon,
                        time_horizon_obst=ec.time_horizon_obst, neighbor_dist=config.scenario.sensing_range, max_neighbors=ec.max_neighbors)
    targets = np.stack([t for _, _, _, t in envs])
    policy = controller(config, [plans[m.map_id] for _, m, _, _ in envs], targets, [graphs[m.map_id] for _, m, _, _ in envs])
    judge = CollisionJudge([m for _, m, _, _ in envs], rc.radius)
    state = robot.initial_state(np.stack([s for _, _, s, _ in envs]))
    vel = np.zeros_like(state)
    running = np.ones(B, bool)
    end = np.full(B, horizon)
    pos_log = np.zeros((horizon + 1, B, N, 2))
    u_log = np.zeros((horizon, B, N, 2))
    v_log = np.zeros((horizon, B, N, 2))
    a_log = np.zeros((horizon, B, N), np.int64)
    c_log = np.zeros((horizon, B, 2), np.int64)
    w_log = np.zeros((horizon, B, N, 2)) if hasattr(policy, "expert_waypoints") else None
    pos_log[0] = robot.position(state)
    for k in range(horizon):
        x = robot.position(state)
        u, a_log[k] = policy.controls(x, running)
        if w_log is not None:
            w_log[k] = policy.expert_waypoints
        v = compute_velocities(x, vel, u / ec.dt, obstacles, params, active=np.repeat(running[:, None], N, axis=1))
        state = np.where(running[:, None, None], robot.step(state, v, ec.dt), state)
        vel = v
        u_log[k], v_log[k] = u / ec.dt, v
        x = robot.position(state)
        pos_log[k + 1] = x
        c_log[k] = judge.step(x, running)
        done = running & (np.linalg.norm(x[:, :, None] - targets[:, None], axis=-1).min(axis=2) < tol).all(axis=1)
        end[done] = k + 1
        running &= ~done
        if not running.any():
            break
    episodes = []
    for b, (e, m, _, t) in enumerate(envs):
        T = int(end[b])
        pos = pos_log[: T + 1, b]
        col = c_log[:T, b]
        if col.sum() > 0:
            failure = "collision"
        elif reached(pos[-1], t, tol).all():
            failure = ""
        else:
            failure = "deadlock" if _stalled(pos, t, tol, rc.radius, ec.deadlock_window) else "timeout"
        episodes.append(Episode(
            episode_name(N, e), m.map_id, robot.name, rc.radius, ec.dt, horizon, tol, policy.name, t, pos,
            u_log[:T, b], v_log[:T, b], a_log[:T, b], col, failure=failure,
            expert_waypoints=None if w_log is None else w_log[:T, b],
        ))
    return episodes


def _stalled(pos: np.ndarray, targets: np.ndarray, tol: float, radius: float, window: int) -> bool:
    """No unreached robot moved more than one radius over the last ``window`` steps."""
    if len(pos) <= window:
        return False
    todo = ~reached(pos[-1], targets, tol)
    moved = np.linalg.norm(pos[-1] - pos[-1 - window], axis=-1)
    return bool(np.all(moved[todo] < radius))
