"""Shared fixtures: the shipped vehicle, the DBC, a private Mosquitto, and the outside data in ../shared/data."""
from __future__ import annotations

import os
from pathlib import Path

import cantools
import pytest

from dbc import DBC_PATH
from onboard.vehicle import load_vehicle

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("V2C2V_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def vehicle():
    return load_vehicle()


@pytest.fixture(scope="session")
def db():
    return cantools.database.load_file(str(DBC_PATH))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The outside reference data; tests that need it skip with a clear message where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"outside reference data not found at {SHARED_DATA} (set V2C2V_SHARED_DATA); "
                    "CI always has it")
    return SHARED_DATA


@pytest.fixture
def broker():
    """A Mosquitto of the test's own on a free loopback port (tests/mqtt_broker.py)."""
    from tests.mqtt_broker import Broker
    b = Broker()
    yield b
    b.close()
