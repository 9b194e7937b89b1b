"""The car modulator: ORCA for car-like robots, after Alonso-Mora et al., "Reciprocal collision
avoidance for multiple car-like robots" (ICRA 2012; the paper's [4]).

A car cannot take ORCA's holonomic velocity directly. It follows the holonomic trajectory
p(t) = p0 + u t with a tracking controller, and stays within a tracking error E of it. So:

1. every car is planned as a disk of radius (circumscribed radius + E + orca.buffer);
2. u is restricted to the velocities the car can track within E from its current heading:
   ``trackable_speeds`` finds, for each angle between u and the heading, the top speed whose
   tracking error over ORCA's time horizon stays within E (simulated with the same controller);
3. the tracking controller turns u into the car's control (v, delta).

Where this simplifies the paper's method (measured in the README, *Car-like robots*):

* the trackable set enters the linear program as a speed bound, the one the preferred velocity's
  direction allows; ORCA may then turn u off that direction, and u is scaled down along it to the
  bound of its own direction. Alonso-Mora et al. use a convex polygon inside the set as
  constraints;
* the error bound assumes u is held over the horizon from the car's current heading, at the
  car's current speed taken as zero (a car at speed tracks better than from rest).

Added to it (``modulate``, ``safe``, ``manoeuvres``):

* a K-turn when the preferred velocity is more than ``car.turn_angle`` off the axis: full lock
  along the way the centre then moves, legs reversing when blocked; and one round when the way is
  behind the car and it has reversed toward it for ``REVERSE_PATIENCE`` steps (a car facing away
  from a long way would reverse all of it at the reverse speed, off the rear axis at a crawl), its
  first leg forward (in reverse a turn's legs keep the straight bound, 0.3 a step: at the turn speed
  they rocked in tight places);
* the velocity the car's centre actually gets is checked against ORCA's obstacle constraints
  and its speed scaled down until they accept it: a car moves along its axis, not along u;
* a car refused every speed (it drifted into the padding around an obstacle) backs out for a few
  steps instead of standing there for good;
* a turn's leg that stops turning the axis toward the wanted direction reverses (a target inside the
  full-lock circle is never faced by driving on);
* a car that stays near one point searches a short manoeuvre of arcs on its exact rectangle
  (``stages.sim.manoeuvre``, ``car.manoeuvre_depth``) and drives it;
* last, a car whose next step would bring its rectangle within MARGIN + one top-speed step of another
  car's, as that one stands now, is held (``manoeuvre.closing_in``): ORCA plans disks, a turning
  rectangle can swing a corner into a neighbour, and both cars decide in the same step.

Shapes: B environments, N cars each; positions, velocities (B, N, 2); headings (B, N);
controls (B, N, 2) = v, delta.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from stages.sim import manoeuvre
from stages.sim.car import CarRobot, slip
from stages.sim.collisions import _segments
from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.orca import OrcaModulator, compute_velocities

ANGLES = 73  # grid of |angle(u) - heading| over [0, pi] for the trackable speeds (2.5 degrees)
SPEEDS = 61
ESCAPE = 0.5  # fraction of the turn speed a car refused every speed backs out at
BACK_STEPS = 8  # and for that many steps
HOLD = 8  # steps a turn manoeuvre goes on after its reason went away
STUCK_STEPS, STUCK_RADIUS = 30, 6.0  # a car that stayed this many steps within this radius of one point searches a manoeuvre
LEG_PATIENCE = 20  # steps a turn's leg goes on without turning the axis closer to the wanted direction
REVERSE_PATIENCE = 20  # steps a car reverses toward a way behind it before it turns round instead
ARC_STEPS = 6  # steps of one arc of a manoeuvre, driven at the reverse top speed either way
MARGIN = 1.0  # the rectangle grown by this much must clear obstacles along a manoeuvre, and the other cars' rectangles
WAIT = 10  # steps a manoeuvre waits for a car in its way before it is dropped
ALIGNED = 0.3  # rad: a manoeuvre is done when the car faces within this of where it wants to go


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def track(car: CarRobot, heading: np.ndarray, aim: np.ndarray, steps_ahead: float, dt: float) -> np.ndarray:
    """The tracking controller: pure pursuit of the point ``aim`` (relative to the car, (..., 2)),
    which the holonomic reference reaches ``steps_ahead`` steps from now. Forward when the point is
    ahead, reverse when it is behind; speed the reference's, projected on the direction of motion.

    Shapes: heading (...), aim (..., 2) -> control (..., 2) = v, delta."""
    dist = np.linalg.norm(aim, axis=-1)
    alpha = _wrap(np.arctan2(aim[..., 1], aim[..., 0]) - heading)
    back = np.abs(alpha) > np.pi / 2
    alpha = np.where(back, _wrap(alpha - np.pi), alpha)
    speed = dist / (steps_ahead * dt) * np.cos(alpha)
    speed = np.minimum(speed, np.where(back, car.reverse_speed, car.max_speed))
    kappa = 2 * np.sin(alpha) / np.maximum(dist, 1e-9)  # the circle through the car and the aim point
    beta = np.arcsin(np.clip(kappa * car.wheelbase / 2, -1.0, 1.0))
    delta = np.clip(np.arctan(2 * np.tan(beta)), -car.max_steer, car.max_steer)
    return np.stack([np.where(back, -speed, speed), np.where(back, -delta, delta)], axis=-1)


def tracking_error(car: CarRobot, angle: np.ndarray, speed: np.ndarray, horizon: float, steps_ahead: float, dt: float) -> np.ndarray:
    """Largest distance between a car starting at rest (heading 0) and the holonomic reference
    p(t) = u t it tracks over ``horizon`` steps, u at ``angle`` to the heading with ``speed``.
    Shapes: angle, speed (K,) -> (K,)."""
    u = speed[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    state = np.zeros((len(angle), 3))
    worst = np.zeros(len(angle))
    for k in range(int(np.ceil(horizon))):
        aim = u * (k + steps_ahead) * dt - state[:, :2]
        state = car.step(state[:, None], track(car, state[:, 2], aim, steps_ahead, dt)[:, None], dt)[:, 0]
        worst = np.maximum(worst, np.linalg.norm(state[:, :2] - u * (k + 1) * dt, axis=-1))
    return worst


@functools.lru_cache(maxsize=16)
def trackable_speeds(car: CarRobot, track_error: float, horizon: float, steps_ahead: float, dt: float) -> np.ndarray:
    """(ANGLES,) the top speed trackable within ``track_error`` at each |angle| of a grid over [0, pi]:
    the largest grid speed such that it and every slower one stay within the bound."""
    angles = np.linspace(0, np.pi, ANGLES)
    speeds = np.linspace(0, car.max_speed, SPEEDS)
    a, s = np.meshgrid(angles, speeds, indexing="ij")
    ok = (tracking_error(car, a.ravel(), s.ravel(), horizon, steps_ahead, dt) <= track_error).reshape(a.shape)
    first_bad = np.where(ok.all(axis=1), SPEEDS, np.argmin(ok, axis=1))
    return speeds[np.maximum(first_bad - 1, 0)]


class CarOrcaModulator(Modulator):
    """``sim.modulator: car-orca``: holonomic ORCA at radius (footprint + E), velocities limited to
    what the car tracks within E, then the tracking controller. Outputs the cars' (v, delta)."""

    name = "car-orca"

    def __init__(self, orca: OrcaModulator, car: CarRobot, track_error: float, steps_ahead: float, turn_angle: float,
                 edges: tuple | None = None, manoeuvre_depth: int = 0):
        """``edges``: ``stages.sim.collisions._segments`` of the environments' maps, for the manoeuvre
        search of ``manoeuvre_depth`` arcs (0 or no edges: no search)."""
        self.orca, self.car, self.E, self.ahead = orca, car, track_error, steps_ahead
        self.edges, self.depth = edges, manoeuvre_depth if edges is not None else 0
        p = orca.params
        self.dt = p.time_step
        self.limits = trackable_speeds(car, track_error, p.time_horizon, steps_ahead, p.time_step)
        self.turn_angle = turn_angle
        self.walls_only = dataclasses.replace(p, max_neighbors=0)  # ORCA's obstacle constraints alone (_accepted)
        # a full-lock arc of length s leaves its tangent by about s^2 / (2 R): within E over ORCA's horizon
        self.turn_speed = min(car.max_speed, car.reverse_speed, np.sqrt(2 * car.turning_radius * track_error) / (p.time_horizon * self.dt))
        # per car: +1 forward, -1 reverse leg of a turn; turning; steps the turn goes on; its last angle
        self.sense, self.turning, self.left, self.alpha = None, None, None, None
        self.reversing, self.about = None, None  # per car: steps it reversed toward a way behind it; turning round
        self.backing, self.back = None, None  # per car: steps left backing out of an obstacle's padding, and how
        self.best, self.since = None, None  # per car: the turn leg's smallest |angle| to the wanted direction, steps since
        # per car: where it has stayed near and for how long; its manoeuvre's controls, the next one, steps it waited
        self.anchor, self.still, self.queue, self.qpos, self.qlen, self.wait = (None,) * 6

    @staticmethod
    def for_maps(config, maps) -> "CarOrcaModulator":
        c = config.car
        return CarOrcaModulator(OrcaModulator.for_maps(config, maps), CarRobot.from_config(config), c.track_error, c.lookahead,
                                c.turn_angle, _segments(maps), c.manoeuvre_depth)

    def speed_limit(self, angle: np.ndarray) -> np.ndarray:
        """Trackable top speed at ``angle`` (radians, any) between a velocity and the heading: the
        smaller of the two grid neighbours, so never above the measured bound."""
        x = np.abs(_wrap(angle)) / np.pi * (ANGLES - 1)
        lo = np.floor(x).astype(int)
        return np.minimum(self.limits[lo], self.limits[np.minimum(lo + 1, ANGLES - 1)])

    def holonomic(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        """ORCA's velocity u (B, N, 2) for each car, trackable within E (module docstring)."""
        th = snapshot.heading
        limit = self.speed_limit(np.arctan2(preferred[..., 1], preferred[..., 0]) - th)
        o = self.orca
        u = compute_velocities(snapshot.position, snapshot.velocity, preferred, o.obstacles, o.params, active=snapshot.active,
                               radius=snapshot.radius + self.E + o.buffer, speed_limit=limit)
        s = np.linalg.norm(u, axis=-1)
        bound = self.speed_limit(np.arctan2(u[..., 1], u[..., 0]) - th)
        return u * np.minimum(1.0, bound / np.maximum(s, 1e-12))[..., None]

    def modulate(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        th = snapshot.heading
        if self.sense is None or self.sense.shape != th.shape:
            self.sense, self.turning = np.ones(th.shape), np.zeros(th.shape, bool)
            self.left, self.alpha = np.zeros(th.shape, int), np.zeros(th.shape)
            self.backing, self.back = np.zeros(th.shape, int), np.zeros(th.shape + (2,))
            self.anchor, self.still = snapshot.position.copy(), np.zeros(th.shape, int)
            self.best, self.since = np.zeros(th.shape), np.zeros(th.shape, int)
            self.queue = np.zeros(th.shape + (max(self.depth, 1) * ARC_STEPS, 2))
            self.qpos, self.qlen, self.wait = np.zeros(th.shape, int), np.zeros(th.shape, int), np.zeros(th.shape, int)
            self.reversing, self.about = np.zeros(th.shape, int), np.zeros(th.shape, bool)
        alpha = _wrap(np.arctan2(preferred[..., 1], preferred[..., 0]) - th)
        moving = np.linalg.norm(preferred, axis=-1) > 1e-9
        behind = moving & (np.abs(alpha) >= np.pi - self.turn_angle)
        # reversing is for a short way back: cars facing away at the start reversed their whole route, 0.3-1.5
        # units a step (measured, random start headings), so one that has reversed this long turns round
        self.reversing = np.where(behind & ~self.turning, self.reversing + 1, 0)
        self.about = (self.about | (self.reversing >= REVERSE_PATIENCE)) & behind
        wants = (((np.abs(alpha) > self.turn_angle) & (np.abs(alpha) < np.pi - self.turn_angle)) | self.about) & moving
        # a turn goes on for HOLD steps after its last reason: backing off a corner flips the expert's
        # waypoint between the corner and the leg after it, which would end the turn every few steps
        self.left = np.where(wants, HOLD, np.maximum(self.left - 1, 0))
        self.alpha = np.where(wants, alpha, self.alpha)
        turning = self.left > 0
        alpha = np.where(wants, alpha, self.alpha)
        # a turn starts forward when the wanted direction is ahead of the axis, in reverse when behind
        # (turning round starts forward: a reverse leg is tracked at 0.3 a step, a forward one at the turn speed)
        self.sense = np.where(turning & ~self.turning, np.where((np.abs(alpha) < np.pi / 2) | self.about, 1.0, -1.0), self.sense)
        # a leg that has not brought the axis closer to the wanted direction for LEG_PATIENCE steps reverses:
        # a target inside the full-lock circle is never faced by driving on (measured: cars circling one)
        fresh = turning & ~self.turning
        closer = np.abs(alpha) < self.best - 0.05
        self.best = np.where(fresh | closer, np.abs(alpha), self.best)
        self.since = np.where(fresh | closer, 0, self.since + 1)
        circling = turning & (self.since >= LEG_PATIENCE)
        self.sense = np.where(circling, -self.sense, self.sense)
        self.since = np.where(circling, 0, self.since)
        self.turning = turning
        # forward with the wheels toward the wanted direction, or reverse with them away: both turn the axis
        # toward it. A turning car asks ORCA for the velocity that full lock gives its centre: along
        # theta + beta (ahead) or against it (reverse), the direction its centre actually moves
        steer = np.sign(alpha) * self.sense * self.car.max_steer
        move = th + slip(steer)
        way = self.sense[..., None] * np.stack([np.cos(move), np.sin(move)], axis=-1)
        pref = np.where(turning[..., None], self.turn_speed * way, preferred)
        u = self.holonomic(snapshot, pref)
        along = np.clip(np.sum(u * way, axis=-1), 0.0, self.turn_speed)  # ORCA's speed along the way the turn goes
        turn = np.stack([self.sense * along, steer], axis=-1)
        control = np.where(turning[..., None], turn, track(self.car, th, u * self.ahead * self.dt, self.ahead, self.dt))
        control = self.safe(snapshot, control)
        blocked = turning & (np.abs(control[..., 0]) < 0.05 * self.turn_speed)
        self.sense = np.where(blocked, -self.sense, self.sense)  # the next leg of a K-turn
        if self.depth:
            control = self.manoeuvres(snapshot, preferred, control)
        control = np.where(snapshot.active[..., None], control, 0.0)
        car = self.car
        # the most another car can close in by in this same step: its top speed (a bicycle has no acceleration
        # bound, and a car held one step starts again the next: two cars halted head-on both drove on, measured)
        step = np.where(snapshot.active, car.max_speed * self.dt, 0.0)

        def closing_in(c: np.ndarray) -> np.ndarray:
            return manoeuvre.closing_in(snapshot.position, th, c, snapshot.active, step, car.length / 2, car.width / 2, MARGIN,
                                        car.wheelbase)

        halt = closing_in(control)
        if np.any(halt):
            # a halted car tries its wheels straight: full lock swung its nose into the neighbour while straight
            # on (or back) moved it clear (measured: two cars 22 apart, each waiting for the other, for 450 steps)
            straight = control.copy()
            straight[..., 1] = 0.0
            clear = halt & ~closing_in(straight) & self._accepted(snapshot, straight)
            control = np.where(clear[..., None], straight, control)
            halt &= ~clear
        control[..., 0] = np.where(halt, 0.0, control[..., 0])
        return control

    def _others(self, snapshot: Snapshot, b: int, i: int) -> np.ndarray:
        """(M, 3) poses of the cars car i of environment b senses (within ORCA's neighbour distance)."""
        p = snapshot.position[b]
        near = np.linalg.norm(p - p[i], axis=-1) <= self.orca.params.neighbor_dist
        near[i] = False
        near &= snapshot.active[b]
        return np.ascontiguousarray(np.concatenate([p[near], snapshot.heading[b, near, None]], axis=-1))

    def _edges(self, b: int) -> tuple:
        segs, ring_of, off = self.edges
        return segs[off[b]:off[b + 1]], ring_of[off[b]:off[b + 1]]

    def manoeuvres(self, snapshot: Snapshot, preferred: np.ndarray, control: np.ndarray) -> np.ndarray:
        """``control`` where no manoeuvre runs. A car that stayed STUCK_STEPS within STUCK_RADIUS of one
        point while it wants to move searches one (``stages.sim.manoeuvre.plan``); a car with one
        drives its next step if its rectangle then clears obstacles and the other cars as they
        stand now, else waits, and drops it after WAIT steps."""
        pos, th = snapshot.position, snapshot.heading
        moved = np.linalg.norm(pos - self.anchor, axis=-1) > STUCK_RADIUS
        self.anchor = np.where(moved[..., None], pos, self.anchor)
        self.still = np.where(moved, 0, self.still + 1)
        wants = snapshot.active & (np.linalg.norm(preferred, axis=-1) > 1e-9)
        car, hl, hw = self.car, self.car.length / 2, self.car.width / 2
        pad = float(snapshot.radius.max()) + self.E + self.orca.buffer
        for b, i in zip(*np.nonzero(wants & (self.still >= STUCK_STEPS) & (self.qpos >= self.qlen))):
            segs, ring_of = self._edges(b)
            want = np.arctan2(preferred[b, i, 1], preferred[b, i, 0])
            seq, _ = manoeuvre.plan(pos[b, i, 0], pos[b, i, 1], th[b, i], want, segs, ring_of, self._others(snapshot, b, i), hl, hw,
                                    MARGIN, 2 * MARGIN, car.wheelbase, car.max_steer, car.reverse_speed, ARC_STEPS, self.depth,
                                    ALIGNED, pad)
            arcs = manoeuvre.PRIMITIVES[seq[seq >= 0]] * np.array([car.reverse_speed, car.max_steer])
            self.queue[b, i, :len(arcs) * ARC_STEPS] = np.repeat(arcs, ARC_STEPS, axis=0)
            self.qpos[b, i], self.qlen[b, i], self.wait[b, i], self.still[b, i] = 0, len(arcs) * ARC_STEPS, 0, 0
        for b, i in zip(*np.nonzero(snapshot.active & (self.qpos < self.qlen))):
            segs, ring_of = self._edges(b)
            c = self.queue[b, i, self.qpos[b, i]]
            x, y, t = manoeuvre._arc(pos[b, i, 0], pos[b, i, 1], th[b, i], c[0], c[1], car.wheelbase)
            if manoeuvre.rect_free(x, y, t, hl, hw, 0.0, segs, ring_of, self._others(snapshot, b, i), MARGIN):
                control[b, i], self.qpos[b, i], self.wait[b, i] = c, self.qpos[b, i] + 1, 0
            else:
                control[b, i] = 0.0
                self.wait[b, i] += 1
                if self.wait[b, i] > WAIT:
                    self.qlen[b, i] = self.qpos[b, i]
            # the turn and backing rules start afresh after a manoeuvre
            self.left[b, i], self.turning[b, i], self.backing[b, i], self.sense[b, i] = 0, False, 0, 1.0
            self.anchor[b, i], self.still[b, i] = pos[b, i], 0
        return control

    def _accepted(self, snapshot: Snapshot, control: np.ndarray) -> np.ndarray:
        """(B, N): the velocity each car's centre has under ``control`` is one ORCA's obstacle constraints
        accept unchanged (the other cars left out, as in ``safe``)."""
        o = self.orca
        state = np.concatenate([snapshot.position, snapshot.heading[..., None]], axis=-1)
        trial = self.car.velocity(state, control)
        got = compute_velocities(snapshot.position, snapshot.velocity, trial, o.obstacles, self.walls_only,
                                 active=snapshot.active, radius=snapshot.radius + self.E + o.buffer,
                                 speed_limit=np.full(snapshot.heading.shape, self.car.max_speed))
        return np.linalg.norm(got - trial, axis=-1) < 1e-6

    def safe(self, snapshot: Snapshot, control: np.ndarray) -> np.ndarray:
        """``control`` with its speed scaled to the largest of 1, 3/4, 1/2, 1/4, 1/10 (else 0) at which the
        velocity the car's centre then has is one ORCA's obstacle constraints accept unchanged. A car
        moves along its axis (+ beta), not along u: re-planned every step, the gap between the two
        would add up and carry it into the padding around an obstacle (measured: a centre 6 units
        from one). Other cars are left out of this check: a car cannot step sideways, so two cars
        meeting head-on would both stop, while ORCA's reciprocity alone kept every pair apart."""
        scale = np.zeros(snapshot.heading.shape)
        for frac in (0.1, 0.25, 0.5, 0.75, 1.0):
            scale = np.where(self._accepted(snapshot, control * np.array([frac, 1.0])), frac, scale)
        # a car whose every speed is refused has drifted into the padding around an obstacle, where ORCA
        # accepts only velocities that do not close in: it backs out for BACK_STEPS steps (measured: cars
        # that stopped instead stood 14.1 from an obstacle for the last 400 steps of an episode)
        stuck = (scale == 0) & (np.abs(control[..., 0]) > 1e-9)
        self.backing = np.where(stuck, 0, self.backing)
        v = -np.sign(control[..., 0]) * ESCAPE * self.turn_speed
        # the first accepted of: wheels turned the other way (the axis goes on turning the way it wanted),
        # the same way (back along the arc it came in on), straight
        for steer in (-control[..., 1], control[..., 1], np.zeros_like(scale)):
            new = stuck & (self.backing == 0)
            if not np.any(new):
                break
            trial = np.stack([v, steer], axis=-1)
            ok = new & self._accepted(snapshot, trial)
            self.back = np.where(ok[..., None], trial, self.back)
            self.backing = np.where(ok, BACK_STEPS, self.backing)
        if np.any(self.backing > 0):
            free = (self.backing > 0) & self._accepted(snapshot, self.back)
            control = np.where(free[..., None], self.back, control)
            scale = np.where(free, 1.0, scale)
            self.backing = np.where(free, self.backing - 1, 0)
        return control * np.stack([scale, np.ones_like(scale)], axis=-1)
