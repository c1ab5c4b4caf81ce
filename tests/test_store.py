"""The report store on SQLite and on PostgreSQL (127.0.0.1:5432, as CI has it): same behaviour."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import uuid

import pytest

from gateway.store import open_store

PG = os.environ.get("V2C2V_TEST_PG", "postgresql://postgres@127.0.0.1:5432/test")


def _pg_url():
    return f"{PG}?schema=v2c2v_t_{uuid.uuid4().hex[:10]}"


def _drop(url):
    import psycopg
    schema = url.split("schema=")[1]
    with psycopg.connect(PG, autocommit=True) as con:
        con.execute(f"DROP SCHEMA IF EXISTS {schema} CASCADE")


@pytest.fixture(params=["sqlite", "postgresql"])
def store_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'r.db'}"
        return
    try:
        import psycopg
        psycopg.connect(PG, connect_timeout=3).close()
    except Exception as exc:   # CI has PostgreSQL at 127.0.0.1:5432; a laptop may not
        pytest.skip(f"PostgreSQL not reachable at {PG}: {exc}")
    url = _pg_url()
    yield url
    _drop(url)


def _rep(k, vid="veh-1"):
    return {"schema": 1, "report_id": f"r-{k}", "vehicle_id": vid, "time": 1.765e9 + k, "lat": 42.3, "lon": -83.2,
            "label": "road_joint", "speed_mps": 5.0, "peak_left_mps": 0.2, "peak_right_mps": 0.2, "extra": {"k": k}}


def test_dedup_by_report_id_and_survives_reopening(store_url):
    s = open_store(store_url)
    assert s.put(_rep(1), 0.0) is True and s.put(_rep(1), 1.0) is False
    assert s.put_many([_rep(2), _rep(1), _rep(3), _rep(3)], 2.0) == [True, False, True, False]
    assert s.count() == 3
    again = open_store(store_url)              # a restart: the schema is there, the data too
    assert again.count() == 3 and again.ids() == {"r-1", "r-2", "r-3"}


def test_concurrent_writers_store_each_report_once(store_url):
    s = open_store(store_url)
    reps = [_rep(k) for k in range(400)]

    def worker(part):
        st = open_store(store_url)
        for i in range(0, len(part), 20):
            st.put_many(part[i:i + 20], 0.0)
    threads = [threading.Thread(target=worker, args=(reps[j::2] + reps[:100],)) for j in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert s.count() == 400


def test_cli_count_and_bad_urls(store_url):
    s = open_store(store_url)
    s.put_many([_rep(k) for k in range(7)], 0.0)
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "reports", "--store", store_url, "--count"],
                        capture_output=True, text=True, timeout=60)
    assert cp.stdout.strip() == "7", cp.stderr
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "reports", "--store", "mysql://x", "--count"],
                        capture_output=True, text=True)
    assert cp.returncode == 2 and "store URL must be" in cp.stderr
