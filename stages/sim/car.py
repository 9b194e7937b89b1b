"""The car-like robot: a kinematic bicycle with an oriented-rectangle footprint (section VII-D).

Reference point: the centre of the rectangle, halfway between the axles (the centre-of-mass form
of the bicycle, as VMAS's ``kinematic_bicycle``). It is what reaches targets and what policies
and modulators see, so a car and a disk are judged by the same rule. With l_r = l_f = wheelbase / 2
the slip angle is beta = atan(tan(delta) / 2) and

    x' = v cos(theta + beta),  y' = v sin(theta + beta),  theta' = 2 v sin(beta) / wheelbase.

For a control held over a step the centre moves on a circle of radius wheelbase / (2 sin beta)
(or straight), so ``step`` integrates exactly: no integration error to accumulate.

Shapes: state (B, N, 3) = x, y, theta; control (B, N, 2) = v (speed along the heading, negative
in reverse), delta (steering angle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.sim.collisions import RectCollisionJudge
from stages.sim.robots import RobotModel


def slip(delta: np.ndarray) -> np.ndarray:
    """beta of the centre reference for steering angle ``delta`` (l_r = l_f)."""
    return np.arctan(np.tan(delta) / 2)


@dataclass(frozen=True)
class CarRobot(RobotModel):
    """Kinematic bicycle. Cars start at rest facing their instance's headings (+x without them).
    Frozen: the car modulator caches its trackable speeds per car."""

    length: float
    width: float
    wheelbase: float
    max_steer: float
    max_speed: float
    reverse_speed: float  # top speed in reverse (units per time), >= 0
    name: str = "car"
    state_size: int = 3
    control_size: int = 2
    oriented = True

    @staticmethod
    def from_config(config) -> "CarRobot":
        c = config.car
        return CarRobot(c.length, c.width, c.wheelbase, c.max_steer, config.sim.speed, c.reverse_speed * config.sim.speed)

    def initial_state(self, positions: np.ndarray, headings: np.ndarray | None = None) -> np.ndarray:
        th = np.zeros(positions.shape[:-1]) if headings is None else np.broadcast_to(headings, positions.shape[:-1])
        return np.concatenate([positions, th[..., None]], axis=-1)

    def position(self, state: np.ndarray) -> np.ndarray:
        return state[..., :2]

    def heading(self, state: np.ndarray) -> np.ndarray:
        return state[..., 2]

    def limit(self, control: np.ndarray) -> np.ndarray:
        """Speed clipped to [-reverse_speed, max_speed], steering to +-max_steer."""
        return np.stack([np.clip(control[..., 0], -self.reverse_speed, self.max_speed),
                         np.clip(control[..., 1], -self.max_steer, self.max_steer)], axis=-1)

    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        u = self.limit(control)
        v, beta = u[..., 0], slip(u[..., 1])
        th = state[..., 2]
        w = 2 * v * np.sin(beta) / self.wheelbase
        th1 = th + w * dt
        turning = np.abs(w) > 1e-12
        safe_w = np.where(turning, w, 1.0)
        # on the circle: the chord of the arc; straight: v dt along theta + beta
        dx = np.where(turning, v / safe_w * (np.sin(th1 + beta) - np.sin(th + beta)), v * dt * np.cos(th + beta))
        dy = np.where(turning, -v / safe_w * (np.cos(th1 + beta) - np.cos(th + beta)), v * dt * np.sin(th + beta))
        th1 = np.mod(th1 + np.pi, 2 * np.pi) - np.pi
        return np.stack([state[..., 0] + dx, state[..., 1] + dy, th1], axis=-1)

    def velocity(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        u = self.limit(control)
        a = state[..., 2] + slip(u[..., 1])
        return u[..., :1] * np.stack([np.cos(a), np.sin(a)], axis=-1)

    @property
    def turning_radius(self) -> float:
        """Radius of the circle the centre drives at full steering."""
        return self.wheelbase / (2 * np.sin(slip(self.max_steer)))

    @property
    def footprint_radius(self) -> float:
        return float(np.hypot(self.length / 2, self.width / 2))

    def collision_judge(self, maps) -> RectCollisionJudge:
        return RectCollisionJudge(maps, self.length, self.width)

    def attrs(self) -> dict:
        return {"length": self.length, "width": self.width, "wheelbase": self.wheelbase, "max_steer": self.max_steer,
                "max_speed": self.max_speed, "reverse_speed": self.reverse_speed, "reference": "centre"}
