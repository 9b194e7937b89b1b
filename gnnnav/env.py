"""A batched, steppable form of the CLI's simulator (``stages.sim``), for notebooks and learning.

``NavEnv`` runs B environments of N robots in lockstep with the same parts ``gnnnav rollout``
uses: instances from ``stages.sim.instances`` (episode e: map ``e % len(maps)``, starts and targets
from ``(seed, N, e)``), the robot model of ``robot.model`` (``stages.sim.models``), the modulator of
``sim.modulator`` (``stages.sim.modulators``: ORCA for disks) and the collision judge of the robot
model. One ``step`` is one iteration of ``stages.sim.loop.simulate``: preferred velocities in, every
robot's applied control from one snapshot, then every robot moves; an environment whose targets are
all covered stops there, as in the CLI.

``step_policy(policy)`` hands control to a ``stages.policies`` policy (the greedy baseline, the
expert, the GNN): its controller is bound to the batch as ``stages.sim.rollout.run`` binds it, so a
batch reset with the episode ids and seed of a ``gnnnav rollout`` run (and no more than the CLI's batch of them,
``stages.sim.rollout.batch_size``) reproduces its positions and success exactly (tests/test_env.py checks it).

Observations (one row per robot, decentralized; ``ObservationSpec`` sizes them, ``unpack`` splits them):
  position (2)        the robot's own position (map units)
  velocity (2)        its velocity after the last step (units per time unit; 0 after a reset)
  routers (K_r, 3)    dx, dy, seen: the nearest K_r routers (Algorithm 1's) it has a communication edge
                      to (line of sight in the visibility space, within d_l = scenario.comm_range)
  targets (K_t, 4)    dx, dy, occupied, seen: the nearest K_t targets it senses (line of sight, within
                      min(learn.sense_range, d_l), the GNN's robot-target edges); occupied when some
                      robot is within the reach tolerance of it (a target's processor reports that by radio)
  neighbours (K_n, 5) dx, dy, dvx, dvy, seen: the nearest K_n other robots it senses (line of sight,
                      within d_s = scenario.sensing_range, ORCA's neighbour range), relative velocity
Entries are sorted by distance; unused ones are zero with seen = 0. A robot's row depends only on its
own state, its sensing and its communication edges, and its size 4 + 3 K_r + 4 K_t + 5 K_n does not
depend on N.

Reward of robot i (per step; 0 in a stopped environment): its progress toward the nearest target no
other robot occupies at the start of the step (straight-line distance before minus after, in step
lengths sim.speed x sim.dt, so at most 1), minus ``collision_penalty`` times the overlaps the
collision judge counts in its environment after the step (robot-robot pairs plus robots touching an
obstacle or the wall: the counts the rollouts file's ``collisions`` holds). The penalty is shared by
the environment's robots: the judge counts overlaps per environment, not per robot.

Termination: every robot within the reach tolerance (d_s / 8) of some target (the CLI's stop rule; with
no overlapping robots that is every target covered).
Truncation: the horizon (steps since the environment's reset). Success (``success``) is the CLI's:
all targets covered at the end and no overlap on the way.

Shapes: B environments, N robots each; positions, velocities, actions (B, N, 2); observations
(B, N, D) float32; rewards (B, N); terminated, truncated, running (B,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.artefacts import MapData, RouterGraph
from stages.errors import GnnnavError
from stages.geometry.points import clip_norm
from stages.geometry.polygons import configuration_space
from stages.nn.graphs import Locality, comm_edges, robot_edges
from stages.scenes.plan import MapPlan, plan_map
from stages.sim.instances import seeded_instance
from stages.sim.modulators import modulator_for
from stages.sim.loop import physics_step
from stages.sim.models import robot_model


@dataclass(frozen=True)
class ObservationSpec:
    """How many routers, targets and neighbours one observation row holds (K_r, K_t, K_n): the
    constants that bound its size independently of the number of robots."""

    routers: int = 8
    targets: int = 8
    neighbours: int = 8

    @property
    def fields(self) -> dict[str, tuple[int, ...]]:
        """Field name -> shape, in the order of an observation row."""
        return {"position": (2,), "velocity": (2,), "routers": (self.routers, 3), "targets": (self.targets, 4),
                "neighbours": (self.neighbours, 5)}

    @property
    def size(self) -> int:
        """D, the length of one observation row."""
        return sum(int(np.prod(s)) for s in self.fields.values())


def observation_bounds(spec: ObservationSpec, config) -> tuple[np.ndarray, np.ndarray]:
    """Elementwise (low, high) of an observation row, for a Box space: relative positions within the
    range they are seen in, flags in [0, 1], positions and velocities unbounded. Shapes: -> (D,), (D,)."""
    sc = config.scenario
    seen_in = {"routers": sc.comm_range, "targets": min(config.learn.sense_range, sc.comm_range), "neighbours": sc.sensing_range}
    low, high = [], []
    for name, shape in spec.fields.items():
        lo, hi = np.full(shape, -np.inf), np.full(shape, np.inf)
        if name in seen_in:
            lo[:, :2], hi[:, :2] = -seen_in[name], seen_in[name]
            flags = {"routers": [2], "targets": [2, 3], "neighbours": [4]}[name]
            lo[:, flags], hi[:, flags] = 0.0, 1.0
        low.append(lo.ravel())
        high.append(hi.ravel())
    return np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32)


def unpack(obs: np.ndarray, spec: ObservationSpec = ObservationSpec()) -> dict[str, np.ndarray]:
    """An observation (any leading axes, last axis D) split into its fields.

    Shapes: obs (..., D) -> position (..., 2), velocity (..., 2), routers (..., K_r, 3),
    targets (..., K_t, 4), neighbours (..., K_n, 5).
    """
    out, at = {}, 0
    for name, shape in spec.fields.items():
        n = int(np.prod(shape))
        out[name] = obs[..., at:at + n].reshape(obs.shape[:-1] + shape)
        at += n
    return out


class NavEnv:
    """B environments of N robots on ``maps`` in lockstep, stepped by preferred velocities or by a
    stages policy.

    ``maps``: ``MapData`` list (``gnnnav.load_maps``, ``gnnnav.generate_maps``); ``routers``: map id ->
    ``RouterGraph`` (``gnnnav.load_routers``, ``gnnnav.build_routers``); ``horizon`` defaults to
    ``rollout.horizon`` (as ``gnnnav rollout``); ``seed`` is the instance seed (``--seed``);
    ``num_envs`` the B of a ``reset()`` that names no episodes; ``record``: keep every step's
    positions for ``trajectory`` (off for endless training).

    After ``reset``, the batch's ``episodes`` (ids), ``env_maps`` (``MapData``), ``plans`` and ``graphs``
    (what policies are bound with), ``modulator`` and ``judge`` are attributes too.
    """

    def __init__(self, maps: list[MapData], routers: dict[str, RouterGraph], robots: int, config, *, seed: int = 0,
                 horizon: int | None = None, num_envs: int = 1, observation: ObservationSpec = ObservationSpec(),
                 collision_penalty: float = 1.0, record: bool = True):
        if not maps:
            raise GnnnavError("NavEnv needs at least one map")
        missing = [m.map_id for m in maps if m.map_id not in routers]
        if missing:
            raise GnnnavError(f"routers have no graph for map {missing[0]}; build them with gnnnav.build_routers")
        if min(robots, num_envs, 1 if horizon is None else horizon) < 1:
            raise GnnnavError(f"NavEnv needs robots, num_envs and horizon >= 1, got {robots}, {num_envs} and {horizon}")
        self.maps, self.routers, self.robots, self.config = list(maps), routers, robots, config
        self.seed, self.num_envs, self.spec, self.collision_penalty, self.record = seed, num_envs, observation, collision_penalty, record
        self.horizon = config.rollout.horizon if horizon is None else horizon
        self.robot = robot_model(config)
        self.tol, self.dt, self.speed = config.reach_tolerance, config.sim.dt, config.sim.speed
        self._plans: dict[str, MapPlan] = {}
        self._spaces: dict[str, object] = {}
        self._next_episode = 0
        self.episodes: list[int] = []

    # -- instances --------------------------------------------------------------------------------

    def _map_of(self, episode: int) -> MapData:
        """Map and, on first use, its plan and configuration space (as ``stages.sim.rollout.run`` builds them)."""
        m = self.maps[episode % len(self.maps)]
        if m.map_id not in self._plans:
            c = self.config
            self._plans[m.map_id] = plan_map(m, self.routers[m.map_id], c.robot.radius, c.orca.buffer)
            self._spaces[m.map_id] = configuration_space(m.width, m.height, m.obstacles, c, m.map_id)[0]
        return m

    def _instance(self, episode: int) -> tuple[MapData, np.ndarray, np.ndarray, np.ndarray | None]:
        m = self._map_of(episode)
        return (m, *seeded_instance(self.config, self.robot, self._spaces[m.map_id], self.seed, self.robots, episode))

    def reset(self, episodes: list[int] | None = None, seed: int | None = None) -> np.ndarray:
        """Start a batch: environment b plays episode ``episodes[b]`` (default: the next ``num_envs``
        episode ids, 0, 1, ... after a seed is set). ``seed`` (default: the current one) is the
        instance seed; setting it restarts the default ids at 0. Returns the observations.

        Shapes: -> obs (B, N, D), B = len(episodes).
        """
        if seed is not None:
            self.seed, self._next_episode = seed, 0
        if episodes is None:
            episodes = list(range(self._next_episode, self._next_episode + self.num_envs))
        episodes = [int(e) for e in episodes]
        if not episodes or min(episodes) < 0:
            raise GnnnavError(f"reset: expected episode ids >= 0, got {episodes}")
        self._next_episode = max(episodes) + 1
        drawn = [self._instance(e) for e in episodes]
        self.episodes = episodes
        self.env_maps = [m for m, _, _, _ in drawn]
        self.targets = np.stack([t for _, _, t, _ in drawn])
        B, N = len(episodes), self.robots
        headings = None if drawn[0][3] is None else np.stack([h for _, _, _, h in drawn])
        self._state = self.robot.initial_state(np.stack([s for _, s, _, _ in drawn]), headings)
        self.velocities = np.zeros((B, N, 2))
        self.running = np.ones(B, bool)
        self.steps = np.zeros(B, np.int64)
        self.collisions = np.zeros((B, 2), np.int64)
        self._rebuild()
        self._controller = None
        self._history = [self.positions] if self.record else []
        self._end = np.full(B, -1)
        return self.observe()

    def reset_envs(self, envs: list[int]) -> None:
        """Give environments ``envs`` (batch indices) the next episode ids and fresh instances; the others
        go on (for endless training: the environments' histories are not kept, so it needs record=False).
        The modulator is rebuilt for the batch's maps, so a modulator that remembers the past (car-orca,
        learned) would forget it for the others too: with one, every environment must be reset. A bound
        policy controller is dropped (it is bound to a whole batch: ``reset`` again to use one)."""
        if self.record:
            raise GnnnavError("reset_envs: this NavEnv records trajectories of whole batches; make it with record=False")
        if self.config.sim.modulator != "orca" and len(set(envs)) < len(self.episodes):
            raise GnnnavError(f"reset_envs: sim.modulator {self.config.sim.modulator} keeps per-robot state across steps; "
                              "rebuilding it for new instances would clear the other environments' (use orca, or reset())")
        for b in envs:
            e = self._next_episode
            self._next_episode += 1
            m, starts, targets, headings = self._instance(e)
            self.episodes[b], self.env_maps[b], self.targets[b] = e, m, targets
            self._state[b] = self.robot.initial_state(starts[None], None if headings is None else headings[None])[0]
            self.velocities[b] = 0.0
            self.running[b], self.steps[b], self.collisions[b] = True, 0, 0
        self._rebuild()
        self._controller = None

    def _rebuild(self) -> None:
        self.plans = [self._plans[m.map_id] for m in self.env_maps]
        self.graphs = [self.routers[m.map_id] for m in self.env_maps]
        self.modulator = modulator_for(self.config, self.env_maps)
        self.judge = self.robot.collision_judge(self.env_maps)

    # -- state ------------------------------------------------------------------------------------

    @property
    def positions(self) -> np.ndarray:
        """Robot reference points. Shapes: (B, N, 2)."""
        return self.robot.position(self._state)

    @property
    def headings(self) -> np.ndarray:
        """Headings in radians (0 for disks). Shapes: (B, N)."""
        return self.robot.heading(self._state)

    @property
    def arrived(self) -> np.ndarray:
        """Every robot within the reach tolerance of some target (``simulate``'s stop rule). Shapes: (B,)."""
        d = np.linalg.norm(self.positions[:, :, None] - self.targets[:, None], axis=-1)
        return (d.min(axis=2) < self.tol).all(axis=1)

    @property
    def success(self) -> np.ndarray:
        """The CLI's success: every robot on a target at the end, no overlap on the way. Shapes: (B,)."""
        return self.arrived & (self.collisions.sum(axis=1) == 0)

    def trajectory(self, b: int) -> np.ndarray:
        """Environment b's positions from the batch's reset to its end (or to now), as a rollouts
        file's ``positions``. Shapes: -> (T + 1, N, 2)."""
        if not self.record:
            raise GnnnavError("trajectory: this NavEnv was made with record=False")
        end = self._end[b] if self._end[b] >= 0 else len(self._history) - 1
        return np.stack([h[b] for h in self._history[:end + 1]])

    # -- stepping ---------------------------------------------------------------------------------

    def step(self, actions: np.ndarray):
        """Advance every running environment one step with preferred velocities ``actions``, each
        clipped to sim.speed, through the modulator.

        Shapes: actions (B, N, 2) -> obs (B, N, D), rewards (B, N), terminated (B,), truncated (B,),
        info dict (collisions (B, 2) this step).
        """
        actions = np.asarray(actions, np.float64)
        if actions.shape != self.velocities.shape:
            raise GnnnavError(f"step: expected actions of shape {self.velocities.shape}, got {actions.shape}")
        return self._advance(np.where(self.running[:, None, None], clip_norm(actions, self.speed), 0.0))

    def step_policy(self, policy):
        """One step driven by a ``stages.policies`` policy (``gnnnav.load_policy``): bound to this batch
        on its first step after ``reset``, as ``gnnnav rollout`` binds it, its controller's displacement
        u becomes the preferred velocity u / dt, exactly as in ``stages.sim.loop.simulate``.
        Returns what ``step`` returns."""
        if self._controller is None or self._controller[0] is not policy:
            if self.steps.any():
                raise GnnnavError("step_policy: a policy is bound to a batch at its start; call reset() first")
            self._controller = (policy, policy.controller(self.config, self.plans, self.targets, self.graphs))
        u, _ = self._controller[1].controls(self.positions, self.running)
        return self._advance(u / self.dt)

    def _advance(self, preferred: np.ndarray):
        """One step of ``stages.sim.loop.simulate`` (its ``physics_step``), plus observations and rewards."""
        x0, running = self.positions, self.running
        goal = self._free_targets(x0)
        self._state, self.velocities, _, x, _, hits = physics_step(self.robot, self.modulator, self.judge, self._state,
                                                                   self.velocities, running, preferred, self.dt)
        self.collisions += hits
        self.steps += running
        progress = (np.linalg.norm(goal - x0, axis=-1) - np.linalg.norm(goal - x, axis=-1)) / (self.speed * self.dt)
        rewards = np.where(running[:, None], progress - self.collision_penalty * hits.sum(axis=1)[:, None], 0.0)
        terminated = running & self.arrived
        truncated = running & ~terminated & (self.steps >= self.horizon)
        ended = terminated | truncated
        self.running = running & ~ended
        if self.record:
            self._history.append(x)
            self._end[ended] = len(self._history) - 1
        return self.observe(), rewards, terminated, truncated, {"collisions": hits}

    def _free_targets(self, x: np.ndarray) -> np.ndarray:
        """Each robot's nearest target that no other robot occupies (within the reach tolerance).
        Shapes: x (B, N, 2) -> (B, N, 2)."""
        d = np.linalg.norm(x[:, :, None] - self.targets[:, None], axis=-1)  # (B, robot, target)
        on = d < self.tol
        # another robot on target j: the count of robots on it, less robot i itself
        taken = (on.sum(axis=1)[:, None, :] - on) > 0
        pick = np.where(taken, np.inf, d).argmin(axis=2)
        return np.take_along_axis(self.targets, pick[..., None], axis=1)

    # -- observations -----------------------------------------------------------------------------

    def observe(self) -> np.ndarray:
        """Every robot's observation row (module docstring). Shapes: -> (B, N, D) float32."""
        c, k = self.config, self.spec
        x, vel = self.positions, self.velocities
        B, N = x.shape[:2]
        occupied = (np.linalg.norm(x[:, :, None] - self.targets[:, None], axis=-1) < self.tol).any(axis=1)  # (B, N targets)
        rows = np.zeros((B, N, k.size), np.float32)
        for b, plan in enumerate(self.plans):
            routers = plan.nodes[:plan.n_routers]
            rr, rt = robot_edges(plan, x[b], c.scenario.comm_range, c.learn.sense_range, self.targets[b], routers,
                                 Locality.of(c.learn))
            rn = comm_edges(plan, x[b], c.scenario.sensing_range, x[b]) & ~np.eye(N, dtype=bool)
            parts = [x[b], vel[b],
                     _nearest(routers[None] - x[b][:, None], rr, k.routers),
                     _nearest(self.targets[b][None] - x[b][:, None], rt, k.targets, np.broadcast_to(occupied[b], (N, N))[..., None]),
                     _nearest(x[b][None] - x[b][:, None], rn, k.neighbours, vel[b][None] - vel[b][:, None])]
            rows[b] = np.concatenate([p.reshape(N, -1) for p in parts], axis=1)
        return rows


def _nearest(rel: np.ndarray, seen: np.ndarray, k: int, extra: np.ndarray | None = None) -> np.ndarray:
    """The k nearest seen entries per robot: relative position, ``extra`` columns, then seen = 1; padded
    with zero rows. Shapes: rel (N, M, 2), seen (N, M), extra (N, M, F) -> (N, k, 2 + F + 1)."""
    feats = rel if extra is None else np.concatenate([rel, extra], axis=-1)
    N, M, F = feats.shape
    out = np.zeros((N, k, F + 1))
    order = np.argsort(np.where(seen, np.linalg.norm(rel, axis=-1), np.inf), axis=1, kind="stable")[:, :k]
    keep = np.take_along_axis(seen, order, axis=1)
    out[:, :order.shape[1], :F] = np.where(keep[..., None], np.take_along_axis(feats, order[..., None], axis=1), 0.0)
    out[:, :order.shape[1], F] = keep
    return out
