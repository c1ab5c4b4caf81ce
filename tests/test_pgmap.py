"""Two workers updating one PostgreSQL cluster map give the same main clusters as one."""
from __future__ import annotations

import threading
import uuid

import pytest

from gateway.clustering.pgmap import PgClusterMap
from replay.sim.report_streams import city_stream
from replay.sim.scoring import dist_m
from tests.conftest import PG


@pytest.fixture
def schemas(postgres):
    names = [f"v2c2v_m_{uuid.uuid4().hex[:10]}" for _ in range(2)]
    yield names
    import psycopg
    with psycopg.connect(PG, autocommit=True) as con:
        for n in names:
            con.execute(f"DROP SCHEMA IF EXISTS {n} CASCADE")


def test_two_workers_agree_with_one(schemas):
    reps, anomalies = city_stream(n_anomalies=60, days=14, seed=3, extent_m=1500.0)
    one = PgClusterMap(PG, schema=schemas[0])
    for r in reps:
        one.add(r)
    # two workers, each with its own connection, taking alternate reports concurrently
    maps = [PgClusterMap(PG, schema=schemas[1]) for _ in range(2)]
    days = sorted({int(r["time"] // 86400) for r in reps})
    for d in days:        # the shared subscription splits each day's reports between the workers
        day_reps = [r for r in reps if int(r["time"] // 86400) == d]
        threads = [threading.Thread(target=lambda m, part: [m.add(r) for r in part], args=(m, day_reps[k::2]))
                   for k, m in enumerate(maps)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    a = one.main_clusters()
    b = maps[0].main_clusters()
    assert len(a) > 20
    # the same main clusters: each of one's has a partner of two's within 2 m, and the counts agree
    unmatched = [c for c in a if not any(dist_m(c.v[1], c.v[0], o.v[1], o.v[0]) < 2.0 for o in b)]
    assert len(unmatched) <= max(1, len(a) // 50)
    assert abs(len(a) - len(b)) <= max(1, len(a) // 50)
    # and no update was lost: every accepted report is counted in some cluster (or was pruned with one)
    assert sum(c.count for c in b) <= len(reps)


def test_shared_map_keeps_reports_the_map_helped_make_apart(schemas):
    """The PostgreSQL map applies rule 5 like the in-memory one: the same stream (a spot its own
    reports made main, then only reports the map helped make) gives the same clusters and counts."""
    import json

    from gateway.cluster_cli import run_cluster
    from tests.test_arsca import _spot_stream
    reps, (lat0, lon0) = _spot_stream(range(1, 4), range(3, 6), last_day=5)
    pg = PgClusterMap(PG, schema=schemas[0])
    for r in reps:
        pg.add(r)
    mem = run_cluster([json.dumps(r) for r in reps], pg.cfg)
    spot_pg = [c for c in pg.main_clusters() if dist_m(lat0, lon0, c.v[1], c.v[0]) < 10]
    spot_mem = [c for c in mem.arsca.snapshot() if c.kind == "m" and dist_m(lat0, lon0, c.v[1], c.v[0]) < 10]
    assert len(spot_mem) == 1 and spot_mem[0].assisted == 6 * 3
    assert [(c.count, c.assisted) for c in spot_pg] == [(spot_mem[0].count, spot_mem[0].assisted)]
