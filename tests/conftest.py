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
PG = os.environ.get("V2C2V_TEST_PG", "postgresql://postgres@127.0.0.1:5432/test")


def absent(what: str) -> None:
    """A resource a test needs is missing: skip on a user's clone, fail where V2C2V_CI is set
    (.ci/run sets it: CI always has PostgreSQL and the outside data, so a skip there hides a fault)."""
    if os.environ.get("V2C2V_CI"):
        pytest.fail(f"{what} (V2C2V_CI is set: CI must have it)")
    pytest.skip(what)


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
        absent(f"outside reference data not found at {SHARED_DATA} (set V2C2V_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def postgres() -> str:
    """The PostgreSQL the tests use (127.0.0.1:5432, or V2C2V_TEST_PG)."""
    try:
        import psycopg
        psycopg.connect(PG, connect_timeout=3).close()
    except Exception as exc:
        absent(f"PostgreSQL not reachable at {PG}: {exc}")
    return PG


@pytest.fixture
def broker():
    """A Mosquitto of the test's own on a free loopback port (tests/mqtt_broker.py)."""
    from tests.mqtt_broker import Broker
    b = Broker()
    yield b
    b.close()


@pytest.fixture(params=["sqlite", "postgresql"])
def report_store(request, tmp_path):
    """A fresh report store of each kind: a SQLite file, and a PostgreSQL schema of its own (dropped after)."""
    from gateway.store import SqliteReportStore, open_store
    if request.param == "sqlite":
        yield SqliteReportStore(str(tmp_path / "cloud.db"))
        return
    request.getfixturevalue("postgres")
    import uuid
    schema = f"v2c2v_s_{uuid.uuid4().hex[:10]}"
    yield open_store(f"{PG}?schema={schema}")
    import psycopg
    with psycopg.connect(PG, autocommit=True) as con:
        con.execute(f"DROP SCHEMA IF EXISTS {schema} CASCADE")
