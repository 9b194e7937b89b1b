"""The modulator M: turns every robot's preferred control into the control applied,
from one snapshot of all robots (section VI: ORCA in the partial-analytic mode; a
learned N_M in the end-to-end mode).

A modulator is built once per batch of environments (``Modulator.for_maps``), so it
can precompute what it needs of their obstacles, then called every step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass
class Snapshot:
    """What every robot's sensors report at one step, taken before anyone moves.

    Shapes: position, velocity (B, N, 2); heading (B, N) radians; radius (B, N) the
    footprint radius each robot is planned with; active (B, N) robots that still move
    (an inactive one is no obstacle and stays put).
    """

    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    radius: np.ndarray
    active: np.ndarray


class Modulator(ABC):
    name: str

    @abstractmethod
    def modulate(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        """Applied controls (B, N, 2) for preferred velocities ``preferred`` (B, N, 2)."""
