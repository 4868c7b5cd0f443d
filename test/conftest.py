"""Shared fixtures: the project's own config files (config/) are the reference parameters."""

from pathlib import Path

import pytest

from vmpc_ros.core.params import load_vehicle

CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.fixture(scope="session")
def sedan():
    return load_vehicle(CONFIG / "vehicle_sedan.yaml")


@pytest.fixture(scope="session")
def chassis():
    return load_vehicle(CONFIG / "vehicle_chassis.yaml")


@pytest.fixture(scope="session")
def controller_file():
    return CONFIG / "controller.yaml"
