"""Modulators behind one interface (``base.Modulator``), chosen by ``sim.modulator``."""

from stages.sim.modulators.base import Modulator, Snapshot
from stages.sim.modulators.orca import OrcaModulator

__all__ = ["MODULATORS", "Modulator", "OrcaModulator", "Snapshot", "modulator_for"]

def _car_orca(config, maps) -> Modulator:
    from stages.sim.modulators.car import CarOrcaModulator

    return CarOrcaModulator.for_maps(config, maps)


def _learned(config, maps) -> Modulator:
    from stages.sim.modulators.learned import LearnedModulator

    return LearnedModulator.for_maps(config, maps)


MODULATORS = {"orca": OrcaModulator.for_maps, "car-orca": _car_orca, "learned": _learned}  # sim.modulator -> factory(config, maps)


def modulator_for(config, maps) -> Modulator:
    """The configured modulator, built for the environments' ``maps`` (one per environment)."""
    return MODULATORS[config.sim.modulator](config, maps)
