"""Robot models: how a state advances under a control, and the footprint collisions are
judged on (VMAS's ``Dynamics`` is the model).

Every model is batch-first and stateless; the simulator holds the state. A new kind
of robot (a car: state x, y, heading; control speed, steering) is a new subclass
registered in ``ROBOT_MODELS``, chosen by ``robot.model`` in the config.

Shapes: B environments, N robots each; state (B, N, state_size); positions (B, N, 2);
headings (B, N); controls (B, N, control_size).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from stages.geometry.points import clip_norm
from stages.sim.collisions import CollisionJudge


class RobotModel(ABC):
    """One kind of robot. ``name`` goes into the rollouts artefact (attr ``robot``)."""

    name: str
    state_size: int
    control_size: int

    @abstractmethod
    def initial_state(self, positions: np.ndarray) -> np.ndarray:
        """Robots at rest at ``positions`` (B, N, 2) -> state (B, N, state_size)."""

    @abstractmethod
    def position(self, state: np.ndarray) -> np.ndarray:
        """Reference point (B, N, 2): what reaches targets, what policies and modulators see."""

    @abstractmethod
    def heading(self, state: np.ndarray) -> np.ndarray:
        """Heading angle (B, N) in radians."""

    @abstractmethod
    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        """State after ``dt`` under ``control`` (B, N, control_size), clipped to the model's own limits."""

    @property
    @abstractmethod
    def footprint_radius(self) -> float:
        """Radius of the smallest disk around the reference point that covers the footprint."""

    @abstractmethod
    def collision_judge(self, maps) -> CollisionJudge:
        """The judge of this footprint for the environments' ``maps`` (one per environment)."""


@dataclass
class DiskRobot(RobotModel):
    """Holonomic disk: state = position, control = velocity (clipped to max_speed).

    A disk has no heading of its own; ``heading`` reports 0.
    """

    radius: float
    max_speed: float
    name: str = "disk"
    state_size: int = 2
    control_size: int = 2

    @staticmethod
    def from_config(config) -> "DiskRobot":
        return DiskRobot(config.robot.radius, config.sim.speed)

    def initial_state(self, positions: np.ndarray) -> np.ndarray:
        return positions.copy()

    def position(self, state: np.ndarray) -> np.ndarray:
        return state

    def heading(self, state: np.ndarray) -> np.ndarray:
        return np.zeros(state.shape[:-1])

    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        return state + clip_norm(control, self.max_speed) * dt

    @property
    def footprint_radius(self) -> float:
        return self.radius

    def collision_judge(self, maps) -> CollisionJudge:
        return CollisionJudge(maps, self.radius)


ROBOT_MODELS = {"disk": DiskRobot.from_config}  # robot.model -> factory(config)


def robot_model(config) -> RobotModel:
    return ROBOT_MODELS[config.robot.model](config)
