"""Modulators behind one interface (``base.Modulator``), chosen by ``sim.modulator``."""

from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.orca import OrcaModulator

__all__ = ["MODULATORS", "Modulator", "OrcaModulator", "Snapshot", "modulator_for"]

MODULATORS = {"orca": OrcaModulator.for_maps}  # sim.modulator -> factory(config, maps)


def modulator_for(config, maps) -> Modulator:
    """The configured modulator, built for the environments' ``maps`` (one per environment)."""
    return MODULATORS[config.sim.modulator](config, maps)
