"""Shared fixtures: the project's own config files (config/) are the reference parameters."""

import dataclasses
import os
from pathlib import Path

import pytest

from ros_graph import worker_default_domain_id
from vmpc_ros.core.params import load_vehicle

CONFIG = Path(__file__).resolve().parents[1] / "config"

# this pytest process's own domain (per xdist worker) for nodes made in the test process
os.environ["ROS_DOMAIN_ID"] = str(worker_default_domain_id())


@pytest.fixture(scope="session")
def sedan():
    """The paper's Table 1 sedan as the published controller models it: no steering actuator
    and no speed-dependent steering bounds (the vehicle file's optional keys at their defaults)."""
    return table_1_sedan()


def table_1_sedan():
    return dataclasses.replace(load_vehicle(CONFIG / "vehicle_sedan.yaml"), steer_time_constant=0.0,
                               steer_dead_time=0.0, max_lateral_accel=0.0, max_lateral_jerk=0.0)


@pytest.fixture(scope="session")
def sedan_actuated():
    """config/vehicle_sedan.yaml as it is: with the steering actuator and the bounds by speed."""
    return load_vehicle(CONFIG / "vehicle_sedan.yaml")


@pytest.fixture(scope="session")
def chassis():
    return load_vehicle(CONFIG / "vehicle_chassis.yaml")


@pytest.fixture(scope="session")
def controller_file():
    return CONFIG / "controller.yaml"
