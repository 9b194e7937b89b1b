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

Added to it (``modulate``, ``safe``):

* a K-turn when the preferred velocity is more than ``car.turn_angle`` off the axis: full lock
  along the way the centre then moves, legs reversing when blocked;
* the velocity the car's centre actually gets is checked against ORCA's obstacle constraints
  and its speed scaled down until they accept it: a car moves along its axis, not along u;
* a car refused every speed (it drifted into the padding around an obstacle) backs out for a few
  steps instead of standing there for good.

Shapes: B environments, N cars each; positions, velocities (B, N, 2); headings (B, N);
controls (B, N, 2) = v, delta.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from stages.sim.car import CarRobot, slip
from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.orca import OrcaModulator, compute_velocities

ANGLES = 73  # grid of |angle(u) - heading| over [0, pi] for the trackable speeds (2.5 degrees)
SPEEDS = 61
ESCAPE = 0.5  # fraction of the turn speed a car refused every speed backs out at
BACK_STEPS = 8  # and for that many steps
HOLD = 8  # steps a turn manoeuvre goes on after its reason went away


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

    def __init__(self, orca: OrcaModulator, car: CarRobot, track_error: float, steps_ahead: float, turn_angle: float):
        self.orca, self.car, self.E, self.ahead = orca, car, track_error, steps_ahead
        p = orca.params
        self.dt = p.time_step
        self.limits = trackable_speeds(car, track_error, p.time_horizon, steps_ahead, p.time_step)
        self.turn_angle = turn_angle
        # a full-lock arc of length s leaves its tangent by about s^2 / (2 R): within E over ORCA's horizon
        self.turn_speed = min(car.max_speed, car.reverse_speed, np.sqrt(2 * car.turning_radius * track_error) / (p.time_horizon * self.dt))
        # per car: +1 forward, -1 reverse leg of a turn; turning; steps the turn goes on; its last angle
        self.sense, self.turning, self.left, self.alpha = None, None, None, None
        self.backing, self.back = None, None  # per car: steps left backing out of an obstacle's padding, and how

    @staticmethod
    def for_maps(config, maps) -> "CarOrcaModulator":
        c = config.car
        return CarOrcaModulator(OrcaModulator.for_maps(config, maps), CarRobot.from_config(config), c.track_error, c.lookahead,
                                c.turn_angle)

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
        alpha = _wrap(np.arctan2(preferred[..., 1], preferred[..., 0]) - th)
        wants = (np.abs(alpha) > self.turn_angle) & (np.abs(alpha) < np.pi - self.turn_angle)
        wants &= np.linalg.norm(preferred, axis=-1) > 1e-9
        # a turn goes on for HOLD steps after its last reason: backing off a corner flips the expert's
        # waypoint between the corner and the leg after it, which would end the turn every few steps
        self.left = np.where(wants, HOLD, np.maximum(self.left - 1, 0))
        self.alpha = np.where(wants, alpha, self.alpha)
        turning = self.left > 0
        alpha = np.where(wants, alpha, self.alpha)
        # a turn starts forward when the wanted direction is ahead of the axis, in reverse when behind
        self.sense = np.where(turning & ~self.turning, np.where(np.abs(alpha) < np.pi / 2, 1.0, -1.0), self.sense)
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
        return np.where(snapshot.active[..., None], control, 0.0)

    def safe(self, snapshot: Snapshot, control: np.ndarray) -> np.ndarray:
        """``control`` with its speed scaled to the largest of 1, 3/4, 1/2, 1/4, 1/10 (else 0) at which the
        velocity the car's centre then has is one ORCA's obstacle constraints accept unchanged. A car
        moves along its axis (+ beta), not along u: re-planned every step, the gap between the two
        would add up and carry it into the padding around an obstacle (measured: a centre 6 units
        from one). Other cars are left out of this check: a car cannot step sideways, so two cars
        meeting head-on would both stop, while ORCA's reciprocity alone kept every pair apart."""
        o = self.orca
        state = np.concatenate([snapshot.position, snapshot.heading[..., None]], axis=-1)
        full = np.full(snapshot.heading.shape, self.car.max_speed)
        walls_only = dataclasses.replace(o.params, max_neighbors=0)

        def accepted(c: np.ndarray) -> np.ndarray:
            trial = self.car.velocity(state, c)
            got = compute_velocities(snapshot.position, snapshot.velocity, trial, o.obstacles, walls_only, active=snapshot.active,
                                     radius=snapshot.radius + self.E + o.buffer, speed_limit=full)
            return np.linalg.norm(got - trial, axis=-1) < 1e-6

        scale = np.zeros(snapshot.heading.shape)
        for frac in (0.1, 0.25, 0.5, 0.75, 1.0):
            scale = np.where(accepted(control * np.array([frac, 1.0])), frac, scale)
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
            ok = new & accepted(trial)
            self.back = np.where(ok[..., None], trial, self.back)
            self.backing = np.where(ok, BACK_STEPS, self.backing)
        if np.any(self.backing > 0):
            free = (self.backing > 0) & accepted(self.back)
            control = np.where(free[..., None], self.back, control)
            scale = np.where(free, 1.0, scale)
            self.backing = np.where(free, self.backing - 1, 0)
        return control * np.stack([scale, np.ones_like(scale)], axis=-1)
