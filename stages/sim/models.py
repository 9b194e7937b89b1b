"""The robot models by name (``robot.model`` in the config): the disk and the car."""

from __future__ import annotations

from stages.sim.car import CarRobot
from stages.sim.robots import DiskRobot, RobotModel

ROBOT_MODELS = {"disk": DiskRobot.from_config, "car": CarRobot.from_config}  # robot.model -> factory(config)


def robot_model(config) -> RobotModel:
    return ROBOT_MODELS[config.robot.model](config)
