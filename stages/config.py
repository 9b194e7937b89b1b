"""Typed configuration: one dataclass per stage, loaded strictly from YAML.

Unknown keys and wrong types are errors that name the key path, e.g.
``configs/x.yaml: maps.sets.train.count: expected int, got 'ten'``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

from stages.errors import GnnnavError


@dataclass
class RobotConfig:
    model: str = "disk"  # the robot model: disk, car (stages/sim/models.py), an entry point of gnnnav.robots or module:Class
    radius: float = 10.0  # r: a disk's radius; a car is planned (routers, ORCA) as a disk of this radius
    margin: float = 2.0  # extra clearance so straight segments between waypoints stay drivable

    @property
    def clearance(self) -> float:
        """Inflation of obstacles for the configuration free space."""
        return self.radius + self.margin

    def out_of_range(self) -> list[tuple[str, str]]:
        from stages import plugins

        if plugins.known("robots", self.model, plugins.ROBOT_MODELS):
            return []
        return [("model", f"one of {', '.join(plugins.ROBOT_MODELS)}, an entry point of gnnnav.robots or an importable module:Class")]


@dataclass
class CarConfig:
    """Car-like robots (robot.model: car): the kinematic bicycle and its footprint (stages/sim/car.py),
    and the tracking of the car modulator (stages/sim/modulators/car.py)."""

    length: float = 20.0  # footprint along the heading
    width: float = 12.0
    wheelbase: float = 14.0
    max_steer: float = 0.6  # rad, |delta| limit; minimum turning radius of the centre ~ wheelbase / (2 sin atan(tan(0.6) / 2))
    reverse_speed: float = 0.5  # top speed in reverse, as a fraction of sim.speed
    track_error: float = 2.0  # E: the holonomic velocity ORCA picks must be trackable within E
    lookahead: float = 4.0  # steps ahead on the holonomic reference the tracking controller aims at
    turn_angle: float = 0.8  # rad: a preferred velocity further than this off the axis (ahead or behind) starts a turn
    manoeuvre_depth: int = 4  # arcs a stuck car's manoeuvre search chains (stages/sim/manoeuvre.py); 0: no search

    @property
    def circumscribed(self) -> float:
        return math.hypot(self.length / 2, self.width / 2)


@dataclass
class ScenarioConfig:
    """Problem constants of section VII (used by the expert and learner stages)."""

    comm_range: float = 700.0  # d_l
    sensing_range: float = 80.0  # d_s; reach tolerance is d_s / 8
    horizon_train: int = 500  # H during training
    horizon_eval: int = 600  # H at test time
    comm_interval: int = 20  # H0
    start_heading: Literal["random", "zero"] = "random"  # robots with a heading (cars) start facing a seeded random direction, or +x; a disk has none


@dataclass
class GridConfig:
    """Grid-like scenes: axis-aligned blocks and walls on a coarse lattice (training kind)."""

    cell: float = 100.0  # lattice pitch; 700 / 100 = 7 x 7 cells
    block_prob: float = 0.4  # chance a lattice cell holds an obstacle
    min_fill: float = 0.5  # obstacle side as a fraction of the cell, lower bound
    max_fill: float = 0.9
    wall_prob: float = 0.35  # chance an obstacle extends into a wall to its right or top neighbour

    def out_of_range(self) -> list[tuple[str, str]]:
        return [("max_fill", "a fraction >= min_fill")] if self.max_fill < self.min_fill else []


@dataclass
class IrregularConfig:
    """Irregular scenes: rotated non-convex star-shaped obstacles (test kind)."""

    cell: float = 140.0  # one obstacle per lattice cell at most
    block_prob: float = 0.7
    min_radius: float = 0.2  # star radius as a fraction of the cell
    max_radius: float = 0.5
    vertices: int = 9  # star polygon vertex count (>= 5)

    def out_of_range(self) -> list[tuple[str, str]]:
        return [("max_radius", "a fraction >= min_radius")] if self.max_radius < self.min_radius else []


@dataclass
class GridMapsConfig:
    """MovingAI-style benchmark grids (stages/scenes/gridmaps.py), imported at imports.cell_size units per cell."""

    cells: int = 32  # cells per side (32 x 30 units = 960 units)
    blocked: float = 0.1  # random kind: chance a cell is blocked (the benchmark's random-32-32-10 / -20)
    room: int = 7  # rooms kind: free cells per room side
    door: int = 2  # rooms kind: door width in cells
    extra_doors: float = 0.3  # rooms kind: chance of a door in a wall off the spanning tree of doors
    corridor: int = 2  # maze kind: corridor width in cells (the benchmark's maze-32-32-2)
    cave_fill: float = 0.45  # game kind: initial blocked fraction of the cave automaton
    cave_steps: int = 4  # game kind: automaton steps


@dataclass
class MapSetConfig:
    """One named set of maps; the optional keys override maps.* for this set only."""

    kind: Literal["grid", "irregular", "random", "rooms", "maze", "game", "files"] = "grid"
    count: int = 8  # maps (kind files: every map of the files, count ignored)
    seed: int = 0
    size: float | None = None  # grid / irregular: scene side (maps.width x maps.height otherwise)
    block_prob: float | None = None  # grid / irregular: obstacle density (maps.grid / maps.irregular block_prob otherwise)
    cells: int | None = None  # random / rooms / maze / game: cells per side (maps.grids.cells otherwise)
    blocked: float | None = None  # random: blocked fraction (maps.grids.blocked otherwise)
    max_robots: int | None = None  # robots each scene must fit (maps.max_robots otherwise)
    files: list[str] = field(default_factory=list)  # kind files: maps to import, relative to the config file

    def out_of_range(self) -> list[tuple[str, str]]:
        return [("files", "a list of map files with kind files, and only then")] if (self.kind == "files") != bool(self.files) else []


@dataclass
class MapsConfig:
    width: float = 700.0
    height: float = 700.0
    max_robots: int = 15  # scenes must fit this many robots and as many targets at once
    max_attempts: int = 200  # regenerations allowed per scene before giving up
    max_side: float = 20000.0  # scenes wider or taller are refused (the generators' work grows with the area)
    grid: GridConfig = field(default_factory=GridConfig)
    irregular: IrregularConfig = field(default_factory=IrregularConfig)
    grids: GridMapsConfig = field(default_factory=GridMapsConfig)
    sets: dict[str, MapSetConfig] = field(default_factory=dict)

    def out_of_range(self) -> list[tuple[str, str]]:
        limit = f"at most maps.max_side = {self.max_side:g} (raise it if you mean it)"
        return [(k, limit) for k in ("width", "height") if getattr(self, k) > self.max_side] + \
            [(f"sets.{name}.size", limit) for name, s in self.sets.items() if s.size is not None and s.size > self.max_side]


@dataclass
class ImportConfig:
    cell_size: float = 30.0  # units per grid cell: > 2 x clearance so one-cell corridors admit a robot
    ros_units_per_meter: float = 50.0  # ROS maps: a 0.2 m robot radius becomes 10 units


@dataclass
class RoutersConfig:
    min_width: float = 4.0  # free-space slivers thinner than this are dropped (morphological opening)
    boundary_spacing: float = 6.0  # sample spacing on the free-space boundary for the medial axis
    prune_length: float = 20.0  # skeleton leaf branches shorter than this are spurs of the sampling
    chain_tolerance: float = 4.0  # max deviation when straightening skeleton chains
    check_samples: int = 4000  # points per map sampled by `gnnnav routers check`
    components: Literal["largest", "error"] = "largest"  # disconnected free space: keep largest or fail
    cover_range: float = 0.0  # > 0: more routers until every triangle centroid and corner of C sees one within this (open rooms; 0: Algorithm 1 only)


@dataclass
class SimConfig:
    """The simulator: time step, speed limit, batching, how a stuck episode is named."""

    speed: float = 3.0  # max speed per step; a 700 x 700 detour fits well inside H = 500
    dt: float = 1.0
    modulator: Literal["orca", "car-orca", "learned"] = "orca"  # M of section VI (stages/sim/modulators); car-orca for cars;
    # learned: the network N_M of nm.checkpoint on the robot's LiDAR scan (the end-to-end mode)
    batch: int = 32  # environments simulated in lockstep
    # and at most this many robots: a batch of N-robot episodes holds min(batch, batch_robots // N), at least one. A
    # batch runs until its last episode ends, every environment stepped and (GNN) communicating to the end, so fewer
    # episodes a batch waste less and hold less memory; the episodes are the same (docs/scale.md, 2026-12-25)
    batch_robots: int = 200
    deadlock_window: int = 50  # no unreached robot moved more than one radius in this many steps
    max_steps: int = 100000  # horizons above this are refused: trajectories are preallocated for the horizon


@dataclass
class OrcaConfig:
    """ORCA, the analytic modulator (stages/sim/modulators/orca.py)."""

    buffer: float = 0.5  # ORCA plans with radius r + buffer; collisions are judged at r
    time_horizon: float = 10.0  # tau (steps), agents
    time_horizon_obst: float = 5.0  # tau (steps), obstacles
    max_neighbors: int = 10  # agents considered, within the sensing range d_s


@dataclass
class CaptConfig:
    """Graph-CAPT (Algorithm 2), the centralized expert; the choices are explained in stages/policies/expert.py."""

    direct_edges: bool = True  # robot-target edges when mutually visible (paper: routers only)
    lookahead: int = 8  # head for the farthest visible node among the next ones on the path
    reassign_every: int = 1  # steps between Hungarian re-assignments (paper: every step)
    square_weight: float = 0.0  # Hungarian cost e + w e^2: breaks hand-off ties
    switch_margin: float = 0.05  # re-assign only when the optimum is this fraction better than the current
    via_hold: float = 10.0  # keep the current router while its path is at most this much longer
    handoff_after: int = 20  # stalled steps before swapping targets with a parked robot in the way (0: off)
    handoff_cone: float = 180.0  # degrees: the parked robot must lie this close to the way to the stalled one's waypoint (180: anywhere)
    enter_relays: bool = True  # robots enter the router graph at its polyline vertices too, not only at routers
    unjam: bool = True  # stalled robots blocking one another in a cycle (head-on in a one-lane corridor) pass their targets round it (needs handoff_after > 0)
    pass_radius: float = 0.0  # a path node this close counts as passed, and the route is kept (cars: configs/car.yaml; 0: off)
    park_radius: float = 0.0  # a robot this close to its assigned target stops there (cars: configs/car.yaml; 0: off)
    carry_costs: bool = False  # e_ij at most last step's plus the distance moved (cars: configs/car.yaml)
    hold_hidden: bool = False  # a kept route's hidden next node stays the waypoint while the car nears it (cars: configs/car.yaml)
    hold_ahead: bool = False  # a path point further on that went out of sight stays the waypoint while the robot nears it, not the node behind it (crowds: configs/scale.yaml)
    handoff_passing: bool = False  # a stalled robot also hands off to a stalled robot over its target, as to a parked one (crowds: configs/scale.yaml)
    spare_stuck: bool = False  # with unjam: a robot that gave way and could not move (a wall behind it) is spared the next time, its blocker backs away instead (crowds: configs/scale.yaml)
    count_after_yield: bool = False  # with unjam: a robot backing away after taking a parked robot's target is not stalled; its stall count starts afresh when it is done (crowds: configs/scale.yaml)


@dataclass
class RolloutConfig:
    """Defaults of `gnnnav expert rollout` and `gnnnav rollout`."""

    robots: list[int] = field(default_factory=lambda: [5])  # robot counts (--robots)
    episodes: int = 20  # episodes per robot count (--episodes)
    horizon: int = 500  # H (--horizon; evaluation uses scenario.horizon_eval)
    seed: int = 0  # instance seed (--seed)


LOCALITY_KEYS = ("sense_k", "router_k", "router_robots", "target_k", "router_targets", "route_routers")  # learn keys of the bounds
# on what a node hears (stages/nn/graphs.py, Locality), in Locality's field order


@dataclass
class LearnConfig:
    """GNN (Eq. 2-3) and DAgger (Algorithm 3). Paper defaults in configs/paper.yaml."""

    robots: int = 5  # robots per training environment (and per validation episode)
    robot_mix: list[int] = field(default_factory=list)  # if given, training episode e has robot_mix[e % len] robots instead
    hidden: int = 64  # |h|
    layers: int = 2  # depth of N_a and N_r
    head_layers: int = 2  # depth of N_u
    head: Literal["pointer", "mlp"] = "pointer"  # how N_u names the waypoint (stages/gnn.py)
    aggregate: Literal["sum", "sum+max"] = "sum"  # Eq. 2 sums the messages; sum+max also keeps their element-wise max
    loss: Literal["mse", "ce"] = "mse"  # Eq. 3's squared error, or cross-entropy over which sender is the waypoint (pointer head)
    passes: int = 1  # message exchanges per communication round (paper: 1)
    warmup_passes: int = 6  # exchanges before the first move, so target news reaches robots first
    position_scale: float = 100.0  # relative positions enter the blocks divided by this
    sense_range: float = 80.0  # robots also hear targets they sense within this range (d_s); 0: Eq. 2 only
    sense_k: int = 0  # a robot hears at most this many targets, the nearest it sees (0: all; stages/nn/graphs.py, Locality)
    router_k: int = 0  # a robot talks to at most this many routers, the nearest it sees within d_l (0: all)
    router_robots: int = 0  # a router talks to at most this many robots, the nearest (0: all)
    target_k: int = 0  # a target talks to at most this many routers, the nearest it sees within d_l (0: all)
    router_targets: int = 0  # a router talks to at most this many targets, the nearest (0: all)
    route_routers: int = 0  # with route_passes: a robot's messages come from at most this many routers of least route excess
    # besides its router_k nearest; every router in sight still relays its route field (stages/nn/graphs.py, Locality)
    relays: bool = False  # the routers' polyline vertices join the GNN as relay routers (stages/nn/graphs.py)
    route_passes: int = 0  # > 0: routers and targets also relay a distance to the nearest free target, this many exchanges per round (stages/nn/model.py)
    route_prior: float = 0.0  # with route_passes: the initial weight (learned) on a sender's route excess in a travelling robot's logit; <= 0
    route_target: Literal["nearest", "assigned", "matched", "auction"] = "nearest"  # with route_passes: a travelling robot's field leads to the nearest free target, the one the relayed assignment gives it, the one bounded proposal rounds match it to (stages/nn/route.py), or the one a bounded auction over each robot's route_k nearest gives it (stages/nn/auction.py)
    route_rounds: int = 4  # route_target matched: proposal rounds, auction: bidding rounds (point-crowd.pt: 1024; docs/scale.md), per communication round
    route_k: int = 8  # route_target auction: the free targets (distance, target) each node relays, its nearest
    pretrain_envs: int = 500  # D
    dagger_envs: int = 10  # D'
    rounds: int = 100  # I
    gamma: float = 0.94  # beta <- beta * gamma after each round
    dagger_policy: Literal["blend", "learner"] = "blend"  # rounds > 0: Algorithm 3's per-step blend, or the GNN alone driving 1 - beta of the episodes
    epochs: int = 5  # E
    pretrain_epochs: int = 5  # epochs of the supervised pre-training (round 0); the paper uses E
    lr: float = 1e-3
    dagger_lr: float = 0.0  # Adam's learning rate in rounds > 0 (0: lr), so on-policy data fine-tunes instead of washing out
    dagger_keep_parked: bool = False  # dagger_policy learner: the labeller leaves robots on targets there (CaptParams.keep_parked)
    dagger_robots: list[int] = field(default_factory=list)  # rounds > 0: robot counts of the new episodes (e % len), instead of robot_mix / robots
    batch: int = 2  # environments per gradient step (small: many steps per epoch)
    augment: bool = False  # each training episode in one of the 8 symmetries of the square, drawn per step
    threads: int = 1  # torch intra-op threads: more than the free cores stalls it (README, where the time goes)
    ema_decay: float = 0.999  # rollouts, validation and the shipped policy use this moving average of the weights; 0: the raw weights
    val_episodes: int = 50  # after every round, the GNN alone on this many unseen instances of the training maps; best.pt keeps the best
    val_robots: int | list[int] = 0  # robots per validation episode (0: learn.robots), or a list: episode e has val_robots[e % len] (as robot_mix); 5-robot validation does not predict 15-robot SR
    seed: int = 0

    def out_of_range(self) -> list[tuple[str, str]]:
        """(key, what was expected) for each value out of its range (the keys added with the learner issue)."""
        bad = []
        if not 0.0 <= self.gamma <= 1.0:
            bad.append(("gamma", "a number in [0, 1]"))
        if not self.dagger_lr >= 0.0:
            bad.append(("dagger_lr", "0 (use lr) or a positive learning rate"))
        if any(n < 1 for n in self.robot_mix):
            bad.append(("robot_mix", "robot counts of 1 or more"))
        if any(n < 1 for n in self.dagger_robots):
            bad.append(("dagger_robots", "robot counts of 1 or more"))
        if self.loss == "ce" and self.head != "pointer":
            bad.append(("loss", "mse with head mlp (ce names a sender: it needs head pointer)"))
        if self.route_passes and self.head != "pointer":
            bad.append(("route_passes", "0 with head mlp (the route distances score senders: they need head pointer)"))
        if not self.route_prior <= 0.0 or (self.route_prior and not self.route_passes):
            bad.append(("route_prior", "a number <= 0, and 0 unless route_passes > 0 (it weighs the route field)"))
        if self.route_target != "nearest" and not self.route_passes:
            bad.append(("route_target", "nearest unless route_passes > 0 (it chooses where the route field leads)"))
        if self.route_routers and not self.route_passes:
            bad.append(("route_routers", "0 unless route_passes > 0 (it keeps the routers of least route excess)"))
        return bad


@dataclass
class EvaluateConfig:
    """Scenarios of `gnnnav evaluate` (Tables III-V: robot counts; Fig. 6: the d_l sweep of `--sweep`)."""

    robots: list[int] = field(default_factory=lambda: [3, 5, 7, 9, 11, 13, 15])  # --robots
    episodes: int = 100  # per robot count (--episodes)
    seed: int = 7  # instance seed (--seed)
    comm_ranges: list[float] = field(default_factory=lambda: [100.0, 200.0, 400.0, 700.0])  # d_l values of --sweep
    sweep_robots: list[int] = field(default_factory=lambda: [5])  # robot counts of --sweep (the paper: 5)


@dataclass
class RenderConfig:
    max_maps: int = 6  # maps drawn per PNG when no --map-id is given
    dpi: int = 110


@dataclass
class LidarConfig:
    """The LiDAR of the end-to-end mode (stages/sim/lidar.py)."""

    beams: int = 64  # K beams over 360 degrees, in the robot's frame
    range: float = 0.0  # d_s of the scan (0: scenario.sensing_range)


@dataclass
class NMConfig:
    """The learned modulator N_M(u, L) (stages/sim/modulators/learned.py) and its data and training
    (`gnnnav modulator dataset / train`)."""

    checkpoint: str = ""  # N_M's weights for sim.modulator: learned (--modulator-checkpoint)
    shield: bool = True  # project out what of N_M's velocity would close a beam's gap by more than half in a step (own scan)
    hidden: int = 128
    layers: int = 3  # hidden layers of the MLP
    perturb: float = 0.5  # share of recorded steps whose preferred velocity is redrawn at random (diversity)
    record: float = 0.05  # share of (step, robot) pairs kept as samples
    safety: float = 300.0  # weight of the loss on closing speed along a beam beyond the shield's rule (stages/learn/modulator.py); 0: L2 alone
    safety_clearance: float = 2.0  # units that rule keeps free beyond the radius in the loss (the shield keeps 0.5; 4 deadlocked: docs/end-to-end.md)
    epochs: int = 30
    lr: float = 0.001
    batch: int = 512
    seed: int = 0


@dataclass
class GnnConfig:
    """Run-time rules of the GNN's controller (stages/policies/gnn.py), beside the network: what a robot
    does that no layer decides."""

    give_way: bool = True  # robots stalled in one-lane passages make room for one another (stages/policies/giveway.py)
    give_way_after: int = 20  # steps a robot must have stood (moved under STILL) before it asks
    give_way_steps: int = 10  # steps a robot asked backs away
    follow_field: bool = True  # a robot lost (stayed within 2 radii for lost_rounds rounds, or in a cycle of 2 or 4 rounds, on no target) follows its route field's best sender (stages/policies/lost.py)
    lost_rounds: int = 5  # rounds a robot must have stayed put to count as lost
    follow_rounds: int = 3  # rounds a lost robot follows the field
    round_interval: int = 0  # steps between the controller's rounds; 0: scenario.comm_interval (H0, the training data's). configs/car.yaml: 10
    hold_parked: bool = True  # a robot on a target (that target's nearest robot, within reach) stays there unless give_way asks it to move (stages/policies/gnn.py)


@dataclass
class ExecConfig:
    """Where the stages that are parallel over independent items run (stages/exec/): here, one task
    after another, or on Dask workers. It never changes an artefact, so no artefact hashes it."""

    executor: Literal["local", "dask"] = "local"  # --executor
    scheduler: str = ""  # a running Dask scheduler (tcp://host:8786; --scheduler); empty: start a LocalCluster here
    workers: int = 0  # LocalCluster worker processes (--workers; 0: one per core)
    retries: int = 2  # Dask reruns a task that raised this many times (a task whose worker died is rerun anyway)
    chunk: int = 1  # a rollout task is this many batches of episodes (sim.batch, sim.batch_robots)
    timeout: float = 10.0  # seconds to wait for --scheduler to answer


@dataclass
class Config:
    seed: int = 0
    robot: RobotConfig = field(default_factory=RobotConfig)
    car: CarConfig = field(default_factory=CarConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    maps: MapsConfig = field(default_factory=MapsConfig)
    imports: ImportConfig = field(default_factory=ImportConfig)
    routers: RoutersConfig = field(default_factory=RoutersConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    orca: OrcaConfig = field(default_factory=OrcaConfig)
    capt: CaptConfig = field(default_factory=CaptConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    learn: LearnConfig = field(default_factory=LearnConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    nm: NMConfig = field(default_factory=NMConfig)
    gnn: GnnConfig = field(default_factory=GnnConfig)
    exec: ExecConfig = field(default_factory=ExecConfig)

    @property
    def step_length(self) -> float:
        """How far a robot moves in one step at full speed (speed x dt)."""
        return self.sim.speed * self.sim.dt

    @property
    def reach_tolerance(self) -> float:
        """A robot within d_s / 8 of a target has reached it (I_reach, section VI)."""
        return self.scenario.sensing_range / 8

    @property
    def label_reach(self) -> float:
        """L: how far a robot gets in one communication interval (speed x dt x H0)."""
        return self.step_length * self.scenario.comm_interval

    def out_of_range(self) -> list[tuple[str, str]]:
        """Horizons within sim.max_steps (the one limit on memory preallocated per episode)."""
        limit = f"at most sim.max_steps = {self.sim.max_steps} (raise it if you mean it)"
        bad = [(f"scenario.{k}", limit) for k in ("horizon_train", "horizon_eval") if getattr(self.scenario, k) > self.sim.max_steps] + \
            [("rollout.horizon", limit)] * (self.rollout.horizon > self.sim.max_steps)
        car = self.robot.model == "car"
        if self.sim.modulator == "learned" and not self.nm.checkpoint:
            bad.append(("nm.checkpoint", "N_M's weights (gnnnav modulator train) with sim.modulator: learned"))
        if self.sim.modulator == "learned" and car:
            bad.append(("sim.modulator", "orca-like for disks only: learned is trained on disk robots"))
        elif car != (self.sim.modulator == "car-orca"):
            bad.append(("sim.modulator", "car-orca with robot.model: car, and only then (ORCA alone drives disks)"))
        c = self.car
        if car and self.robot.radius < c.circumscribed + c.track_error:
            bad.append(("robot.radius", f"at least {c.circumscribed + c.track_error:.2f} for this car (its circumscribed radius "
                                        f"{c.circumscribed:.2f} + car.track_error): routes and ORCA plan with a disk of that radius"))
        if c.wheelbase > c.length:
            bad.append(("car.wheelbase", "at most car.length"))
        return bad

    def sections(self, *names: str) -> dict:
        """The named sections' effective settings, for provenance hashing."""
        return {n: dataclasses.asdict(getattr(self, n)) for n in names}

    def simulation(self) -> dict:
        """What any rollout depends on (``SIMULATION``), and with a learned modulator whether its shield is on
        (its weights are an input): a run with --no-shield never passes for one with it."""
        out = self.sections(*SIMULATION)
        if self.sim.modulator == "learned":
            out["nm_shield"] = self.nm.shield
        return out


# What an artefact depends on, for its config_sha256.
SIMULATION = ("robot", "car", "scenario", "sim", "orca", "capt", "gnn")  # any rollout (a learned modulator: its checkpoint is an input)

# Keys of configs written before the sections were split (gnnnav 0.1), where they went (gnnnav 0.2).
LEGACY = {
    ("expert", "speed"): ("sim", "speed"), ("expert", "dt"): ("sim", "dt"), ("expert", "batch"): ("sim", "batch"),
    ("expert", "deadlock_window"): ("sim", "deadlock_window"),
    ("expert", "orca_buffer"): ("orca", "buffer"), ("expert", "time_horizon"): ("orca", "time_horizon"),
    ("expert", "time_horizon_obst"): ("orca", "time_horizon_obst"), ("expert", "max_neighbors"): ("orca", "max_neighbors"),
    **{("expert", k): ("capt", k) for k in ("direct_edges", "lookahead", "reassign_every", "square_weight", "switch_margin",
                                              "via_hold", "handoff_after")},
    **{("expert", k): ("rollout", k) for k in ("robots", "episodes", "horizon", "seed")},
    ("imports", "simplify"): None,  # never read
}


def translate_legacy(data: dict) -> dict:
    """A config mapping in the layout before the split (as stored in old checkpoints) in today's layout."""
    out = copy.deepcopy({k: v for k, v in data.items() if k != "expert"})
    for (section, key), target in LEGACY.items():
        src = data.get(section)
        if isinstance(src, dict) and key in src:
            if section != "expert":
                out[section].pop(key)
            if target is not None:
                out.setdefault(target[0], {})[target[1]] = src[key]
    return out


# The packaged copy of configs/default.yaml: the one source of the defaults a config file leaves out.
PACKAGED_DEFAULT = Path(__file__).with_name("default.yaml")


def load_config(path: str | Path, defaults: str | Path | None = PACKAGED_DEFAULT) -> Config:
    """The config of a YAML file; every key it leaves out takes the value of ``defaults`` (the packaged
    default config; None: the dataclasses' own defaults), so a short user config runs the packaged recipe,
    not an older one the dataclasses still describe for checkpoints that predate it."""
    path = Path(path)
    data = _read_yaml(path)
    _refuse_legacy(data, str(path))
    if defaults is not None and path.resolve() != Path(defaults).resolve():
        data = overlay(_read_yaml(Path(defaults)), data, Config)
    return from_dict(Config, data, str(path), "")


def overlay(base, data, cls):
    """``data`` over ``base``, section by section: a dataclass section merges key by key, any other value
    (a number, a list, the named map sets of ``maps.sets``) replaces the base's whole. Values of other
    types than a mapping are left for ``from_dict`` to refuse, naming the key."""
    if not isinstance(base, dict) or not isinstance(data, dict):
        return data
    hints = typing.get_type_hints(cls)
    out = dict(base)
    for key, value in data.items():
        sub = hints.get(key)
        out[key] = overlay(base.get(key), value, sub) if dataclasses.is_dataclass(sub) and key in base else value
    return out


def _read_yaml(path: Path):
    if not path.exists():
        raise GnnnavError(f"{path}: config file not found")
    if not path.is_file():
        raise GnnnavError(f"{path}: expected a YAML config file, got a folder")
    try:
        text = path.read_text()
    except (UnicodeDecodeError, OSError) as e:
        raise GnnnavError(f"{path}: not a readable YAML text file ({type(e).__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise GnnnavError(f"{path}:{where} malformed YAML: {getattr(e, 'problem', None) or e}") from None
    return {} if data is None else data


def _refuse_legacy(data, file: str) -> None:
    """A config file in the layout before the split gets told where its first old key went."""
    if not isinstance(data, dict):
        return
    for section, keys in data.items():
        for key in keys if isinstance(keys, dict) else ():
            if (section, key) in LEGACY:
                target = LEGACY[section, key]
                where = f"moved to {target[0]}.{target[1]}" if target else "removed (it was never read)"
                raise GnnnavError(f"{file}: {section}.{key}: {where}; the expert section was split into sim, orca, capt and rollout")


def from_dict(cls, data, file: str, prefix: str):
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise GnnnavError(f"{file}: {prefix or '<root>'}: expected a mapping, got {_show(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise GnnnavError(f"{file}: {_join(prefix, str(unknown[0]))}: unknown key (allowed: {', '.join(sorted(names))})")
    kwargs = {k: _coerce(hints[k], v, file, _join(prefix, k)) for k, v in data.items()}
    out = cls(**kwargs)
    for key, expected in _out_of_range(out) + getattr(out, "out_of_range", lambda: [])():
        value = functools.reduce(lambda o, k: o[k] if isinstance(o, dict) else getattr(o, k), key.split("."), out)
        raise GnnnavError(f"{file}: {_join(prefix, key)}: expected {expected}, got {_show(value)}")
    return out


# Ranges of the numeric keys, checked when a config loads (every float must also be finite); a list
# value is checked element by element. Classes' own ``out_of_range`` add cross-key and newer checks.
_POSITIVE = (lambda v: v > 0, "a positive number")
_NONNEG = (lambda v: v >= 0, "0 or more")
_FRACTION = (lambda v: 0 <= v <= 1, "a number in [0, 1]")
_COUNT = (lambda v: v >= 1, "an integer >= 1")
_SEED = (lambda v: 0 <= v < 2**63, "an integer in [0, 2^63)")
RANGES = {
    Config: {"seed": _SEED},
    RobotConfig: {"radius": _POSITIVE, "margin": _NONNEG},
    CarConfig: {"length": _POSITIVE, "width": _POSITIVE, "wheelbase": _POSITIVE,
                "max_steer": (lambda v: 0 < v < 1.5, "a steering limit in (0, 1.5) rad"), "reverse_speed": _FRACTION,
                "track_error": _POSITIVE, "lookahead": (lambda v: v >= 1, "1 or more (steps)"),
                "turn_angle": (lambda v: 0 < v < 1.5, "an angle in (0, 1.5) rad"),
                "manoeuvre_depth": (lambda v: 0 <= v <= 6, "0 to 6 (arcs)")},
    ScenarioConfig: {"comm_range": _NONNEG, "sensing_range": _POSITIVE, "horizon_train": _COUNT, "horizon_eval": _COUNT,
                       "comm_interval": _COUNT},
    GridConfig: {"cell": _POSITIVE, "block_prob": _FRACTION, "min_fill": _FRACTION, "max_fill": _FRACTION, "wall_prob": _FRACTION},
    IrregularConfig: {"cell": _POSITIVE, "block_prob": _FRACTION, "min_radius": _FRACTION, "max_radius": _FRACTION,
                        "vertices": (lambda v: v >= 5, "an integer >= 5")},
    GridMapsConfig: {"cells": _COUNT, "blocked": _FRACTION, "room": _COUNT, "door": _COUNT, "extra_doors": _FRACTION,
                       "corridor": _COUNT, "cave_fill": _FRACTION, "cave_steps": _NONNEG},
    MapSetConfig: {"count": _COUNT, "seed": _SEED, "size": _POSITIVE, "block_prob": _FRACTION, "cells": _COUNT,
                     "blocked": _FRACTION, "max_robots": _COUNT},
    MapsConfig: {"width": _POSITIVE, "height": _POSITIVE, "max_robots": _COUNT, "max_attempts": _COUNT, "max_side": _POSITIVE},
    ImportConfig: {"cell_size": _POSITIVE, "ros_units_per_meter": _POSITIVE},
    RoutersConfig: {"min_width": _NONNEG, "cover_range": _NONNEG, "boundary_spacing": _POSITIVE, "prune_length": _NONNEG, "chain_tolerance": _NONNEG,
                      "check_samples": _COUNT},
    SimConfig: {"speed": _POSITIVE, "dt": _POSITIVE, "batch": _COUNT, "batch_robots": _COUNT, "deadlock_window": _COUNT,
                "max_steps": _COUNT},
    OrcaConfig: {"buffer": _NONNEG, "time_horizon": _POSITIVE, "time_horizon_obst": _POSITIVE, "max_neighbors": _NONNEG},
    CaptConfig: {"lookahead": _COUNT, "reassign_every": _COUNT, "square_weight": _NONNEG, "switch_margin": _NONNEG,
                   "via_hold": _NONNEG, "handoff_after": _NONNEG,
                   "handoff_cone": (lambda v: 0 < v <= 180, "degrees in (0, 180]"), "pass_radius": _NONNEG,
                   "park_radius": _NONNEG},
    RolloutConfig: {"robots": _COUNT, "episodes": _COUNT, "horizon": _COUNT, "seed": _SEED},
    LearnConfig: {"robots": _COUNT, "hidden": _COUNT, "layers": _COUNT, "head_layers": _COUNT, "passes": _COUNT,
                    "warmup_passes": _NONNEG, "route_passes": _NONNEG, "route_rounds": _NONNEG, "route_k": _COUNT, "sense_k": _NONNEG, "router_k": _NONNEG, "router_robots": _NONNEG, "target_k": _NONNEG, "router_targets": _NONNEG, "route_routers": _NONNEG, "position_scale": _POSITIVE, "sense_range": _NONNEG, "pretrain_envs": _COUNT,
                    "dagger_envs": _NONNEG, "rounds": _NONNEG, "epochs": _NONNEG, "pretrain_epochs": _NONNEG, "lr": _POSITIVE,
                    "batch": _COUNT, "threads": _COUNT, "ema_decay": (lambda v: 0 <= v < 1, "a number in [0, 1)"),
                    "val_episodes": _NONNEG, "val_robots": _NONNEG, "seed": _SEED},
    EvaluateConfig: {"robots": _COUNT, "episodes": _COUNT, "seed": _SEED, "comm_ranges": _NONNEG, "sweep_robots": _COUNT},
    RenderConfig: {"max_maps": _COUNT, "dpi": _COUNT},
    LidarConfig: {"beams": _COUNT, "range": _NONNEG},
    NMConfig: {"hidden": _COUNT, "layers": _COUNT, "perturb": _FRACTION, "record": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
               "safety": _NONNEG, "safety_clearance": _NONNEG, "epochs": _COUNT, "lr": _POSITIVE, "batch": _COUNT, "seed": _SEED},
    GnnConfig: {"give_way_after": _COUNT, "give_way_steps": _COUNT, "lost_rounds": _COUNT, "follow_rounds": _COUNT,
                "round_interval": _NONNEG},
    ExecConfig: {"workers": _NONNEG, "retries": _NONNEG, "chunk": _COUNT, "timeout": _POSITIVE},
}


def _out_of_range(obj) -> list[tuple[str, str]]:
    """(key, what was expected) for each numeric value of ``obj`` outside ``RANGES`` or not finite."""
    bad = []
    rules = RANGES.get(type(obj), {})
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        items = value if isinstance(value, list) else [value]
        numbers = [v for v in items if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
            bad.append((f.name, "a finite number"))
        elif f.name in rules and not all(rules[f.name][0](v) for v in numbers):
            bad.append((f.name, rules[f.name][1]))
    return bad


def _coerce(tp, value, file: str, key: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, file, key)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise GnnnavError(f"{file}: {key}: expected one of {', '.join(map(str, allowed))}, got {_show(value)}")
        return value
    if origin is dict:
        _, vt = typing.get_args(tp)
        if not isinstance(value, dict):
            raise GnnnavError(f"{file}: {key}: expected a mapping, got {_show(value)}")
        return {str(k): _coerce(vt, v, file, f"{key}.{k}") for k, v in value.items()}
    if origin is list:
        (it,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise GnnnavError(f"{file}: {key}: expected a list, got {_show(value)}")
        return [_coerce(it, v, file, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        args = [a for a in args if a is not type(None)]
        # int | list[int]: a list takes the list form, anything else the first other
        return _coerce(next((a for a in args if (typing.get_origin(a) is list) == isinstance(value, list)), args[0]),
                       value, file, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise GnnnavError(f"{file}: {key}: expected true or false, got {_show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise GnnnavError(f"{file}: {key}: expected int, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise GnnnavError(f"{file}: {key}: expected a number, got {_show(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise GnnnavError(f"{file}: {key}: expected a string, got {_show(value)}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")  # a programming error, not user input


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
