"""The report store on SQLite and on PostgreSQL (127.0.0.1:5432, as CI has it): same behaviour."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import uuid

import pytest

from gateway.store import open_store

from tests.conftest import PG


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
    request.getfixturevalue("postgres")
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


def _seg(k, t0=1.765e9):
    return {"schema": 1, "vehicle_id": "veh-1", "segment_id": f"veh-1-seg-{k}", "t_start": t0 + 10 * k,
            "t_end": t0 + 10 * k + 7, "lat": 42.3 + k * 1e-3, "lon": -83.2, "lat_end": 42.3 + (k + 1) * 1e-3,
            "lon_end": -83.2, "ri": 0.05, "mean_speed_mps": 14.0, "s_start_m": 100.0 * k, "s_end_m": 100.0 * (k + 1),
            "slope_dx_m": 1.0, "slope": [0.001 * (i % 7) for i in range(100)], "noise_b0": 0.011, "v0_mps": 20.0}


def test_roughness_segments_stored_once_and_read_back_in_time_order(store_url):
    s = open_store(store_url)
    assert s.put_segments_many([_seg(2), _seg(1), _seg(2)], 0.0) == [True, True, False]
    assert s.put_segments_many([_seg(3)], 1.0) == [True]
    assert s.segment_count() == 3
    got = open_store(store_url).all_segments()
    assert [g["segment_id"] for g in got] == ["veh-1-seg-1", "veh-1-seg-2", "veh-1-seg-3"]
    assert got[0]["slope"] == _seg(1)["slope"]                       # the payload round-trips
    assert [g["segment_id"] for g in s.all_segments(since=1.765e9 + 20)] == ["veh-1-seg-2", "veh-1-seg-3"]
    assert s.count() == 0                                            # reports untouched


def test_a_postgresql_url_gives_up_its_schema_and_keeps_its_other_parameters():
    """``?schema=NAME`` is ours, not libpq's: it leaves the URL, the rest (sslmode …) stays; a name that
    could carry SQL is refused."""
    from gateway.store import split_schema
    assert split_schema("postgresql://u@h:5432/db?sslmode=disable&schema=t_1") == (
        "postgresql://u@h:5432/db?sslmode=disable", "t_1")
    assert split_schema("postgresql://u@h/db") == ("postgresql://u@h/db", None)
    with pytest.raises(ValueError, match="schema name"):
        split_schema("postgresql://h/db?schema=x;drop%20table%20reports")
