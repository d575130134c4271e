"""Shared fixtures. Keeps every test on 127.0.0.1 and MAVLink 2."""

import os
from pathlib import Path

import pytest

# pymavlink picks its wire version at import time.
os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def paper_params():
    from hmmpc_common.vehicle import load_vehicle

    return load_vehicle(CONFIGS / "vehicles" / "paper_quad.toml")


@pytest.fixture(scope="session")
def x500_params():
    from hmmpc_common.vehicle import load_vehicle

    return load_vehicle(CONFIGS / "vehicles" / "x500.toml")
