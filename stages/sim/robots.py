"""Robot models: how a state advances under a control, and the footprint collisions are
judged on (VMAS's ``Dynamics`` is the model).

Every model is batch-first and stateless; the simulator holds the state. A new kind
of robot (the car of ``stages/sim/car.py``: state x, y, heading; control speed, steering)
is a new subclass registered in ``stages/sim/models.py``, chosen by ``robot.model``.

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
    oriented = False  # has a heading of its own, which instances may draw (scenario.start_heading)

    @abstractmethod
    def initial_state(self, positions: np.ndarray, headings: np.ndarray | None = None) -> np.ndarray:
        """Robots at rest at ``positions`` (B, N, 2) facing ``headings`` (B, N) radians (None: +x; a
        model that is not ``oriented`` ignores them) -> state (B, N, state_size)."""

    @abstractmethod
    def position(self, state: np.ndarray) -> np.ndarray:
        """Reference point (B, N, 2): what reaches targets, what policies and modulators see."""

    @abstractmethod
    def heading(self, state: np.ndarray) -> np.ndarray:
        """Heading angle (B, N) in radians."""

    @abstractmethod
    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        """State after ``dt`` under ``control`` (B, N, control_size), clipped to the model's own limits."""

    @abstractmethod
    def velocity(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        """Velocity (B, N, 2) of the reference point in ``state`` under ``control``: what the other
        robots' modulators see as this robot's velocity."""

    @property
    @abstractmethod
    def footprint_radius(self) -> float:
        """Radius of the smallest disk around the reference point that covers the footprint."""

    @abstractmethod
    def collision_judge(self, maps):
        """The judge of this footprint for the environments' ``maps`` (one per environment): an
        object whose ``step(x, active, heading)`` returns (B, 2) overlap counts."""

    def attrs(self) -> dict:
        """Footprint and limits the rollouts artefact stores with each episode (beside attr ``robot``)."""
        return {}


@dataclass
class DiskRobot(RobotModel):
    """Holonomic disk: state = position, control = velocity (clipped to max_speed).

    A disk has no heading of its own; ``heading`` reports 0 (the rollouts' ``headings`` of disks are 0).
    """

    radius: float
    max_speed: float
    name: str = "disk"
    state_size: int = 2
    control_size: int = 2

    @staticmethod
    def from_config(config) -> "DiskRobot":
        return DiskRobot(config.robot.radius, config.sim.speed)

    def initial_state(self, positions: np.ndarray, headings: np.ndarray | None = None) -> np.ndarray:
        return positions.copy()

    def position(self, state: np.ndarray) -> np.ndarray:
        return state

    def heading(self, state: np.ndarray) -> np.ndarray:
        return np.zeros(state.shape[:-1])

    def step(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        return state + clip_norm(control, self.max_speed) * dt

    def velocity(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        return control

    @property
    def footprint_radius(self) -> float:
        return self.radius

    def collision_judge(self, maps) -> CollisionJudge:
        return CollisionJudge(maps, self.radius)
