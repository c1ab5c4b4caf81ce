"""Followers of the report store (gateway/store_follow.py) and the mode service's preview that they
feed: each row taken once as it arrives, the same map as the live service's, and a refresh that never
holds up an answer."""
from __future__ import annotations

import threading
import time

import pytest

from gateway.clustering.service import ClusterService
from gateway.link.modes_responder import PreviewSource
from gateway.store import SqliteReportStore
from gateway.store_follow import ArrivalCursor, MapFollower, SegmentFollower
from replay.sim.report_streams import city_stream
from tests.waiting import wait_until


def test_a_cursor_takes_each_row_once_and_one_that_committed_late():
    """Rows stamped by two workers whose clocks differ: one stamped earlier than the latest taken
    comes in later (its transaction committed last). Within the overlap it is taken, once."""
    rows: list[tuple[float, str, dict]] = []
    fetch = lambda since: sorted(r for r in rows if since is None or r[0] >= since)      # noqa: E731
    cur = ArrivalCursor(fetch, overlap_s=5.0)
    rows += [(100.0, "a", {"k": "a"}), (101.0, "b", {"k": "b"})]
    assert [o["k"] for o in cur.take()] == ["a", "b"]
    assert cur.take() == []
    rows += [(99.0, "late", {"k": "late"}), (102.0, "c", {"k": "c"})]      # 'late' was stamped at 99
    assert [o["k"] for o in cur.take()] == ["late", "c"]
    rows += [(90.0, "too-late", {"k": "too-late"})]                       # beyond the overlap: documented
    assert cur.take() == [] and cur.taken == 4
    with pytest.raises(ValueError, match="overlap"):
        ArrivalCursor(fetch, overlap_s=-1.0)


def test_the_map_follower_keeps_the_live_services_map(report_store):
    """Reports come into the store in batches (some twice: QoS 1). After each batch the follower's
    main clusters are the live service's (``gateway serve`` adds each report as it is stored), and a
    follower that starts on a full store has the rebuilt map."""
    store = report_store
    reps, _ = city_stream(n_anomalies=12, days=12, seed=8, extent_m=1000.0)
    live = ClusterService()
    follower = MapFollower(store)
    batches = [reps[i:i + 150] for i in range(0, len(reps), 150)]
    for k, batch in enumerate(batches):
        new = [r for r, ok in zip(batch, store.put_many(batch, 1000.0 + k)) if ok]
        live.add_many(new)
        if k % 3 == 1:
            store.put_many(batch, 1000.5 + k)                   # delivered again: no new rows
        now = batch[-1]["time"]
        live.advance_to(now)
        assert follower.features(now) == live.features(kind="main")
    assert follower.cursor.taken == len(reps) == store.count()
    assert len(live.features(kind="main")) >= 5
    rebuilt = ClusterService()
    rebuilt.rebuild(store)
    rebuilt.advance_to(reps[-1]["time"])
    assert MapFollower(store).features(reps[-1]["time"]) == rebuilt.features(kind="main")


def test_the_segment_follower_grows_one_list_and_the_preview_reindexes_only_then(tmp_path):
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    from tests.test_store import _seg as seg
    from gateway.preview.records import validate_segment
    store.put_segments_many([validate_segment(seg(k)) for k in range(3)], 1.0)
    follower = SegmentFollower(store)
    source = PreviewSource(follower.segments, lambda now: [], refresh_s=1.0)
    index = source.get(0.0)[0]
    assert len(index) == 3
    assert source.get(5.0)[0] is index                          # refreshed, nothing new: the same index
    store.put_segments_many([validate_segment(seg(3))], 2.0)
    assert len(source.get(10.0)[0]) == 4 and follower.cursor.taken == 4


def test_a_slow_refresh_never_holds_up_an_answer():
    """Started, the preview refreshes in its own thread: while a refresh is stuck in the store,
    ``get`` answers at once from the last view; a failed refresh keeps it."""
    gate, calls = threading.Event(), []

    def clusters(now):
        calls.append(now)
        if len(calls) == 2:
            gate.wait(10)                                        # the store is slow this time
        if len(calls) == 3:
            raise OSError("the store went away")
        return [{"n": len(calls)}]
    source = PreviewSource(lambda: [], clusters, refresh_s=0.05).start()
    try:
        assert source.clusters == [{"n": 1}]
        assert wait_until(lambda: len(calls) == 2, 5)           # the second refresh is stuck
        t0 = time.perf_counter()
        assert source.get(time.time())[1] == [{"n": 1}]
        assert time.perf_counter() - t0 < 0.5                   # not waiting for it (bound far above a dict read)
        gate.set()
        assert wait_until(lambda: source.failures >= 1 and len(calls) >= 4, 5)
        assert wait_until(lambda: source.clusters and source.clusters[0]["n"] >= 4, 5)
    finally:
        gate.set()
        source.stop()
    with pytest.raises(ValueError, match="refresh"):
        PreviewSource(lambda: [], clusters, refresh_s=0)


def test_an_extended_index_is_the_index_of_all_and_leaves_the_old_one_as_it_was():
    """``PreviewIndex.extended`` (what a refresh does with new segments) gives the index built from
    all of them, query for query, and the index a reader may still be walking does not change."""
    import numpy as np

    from benchmarks.preview_refresh import city_segments
    from gateway.preview.index import PreviewIndex
    segs = city_segments(400, 1.765e9, extent_m=1500.0, seed=3)
    whole = PreviewIndex(segs)
    part = PreviewIndex(segs[:300])
    grid_before = {k: list(v) for k, v in part._grid.items()}
    ext = part.extended(segs[300:])
    assert len(part) == 300 and part._grid == grid_before          # untouched
    assert len(ext) == len(whole) == 400 and ext._grid == whole._grid
    for name in ("A", "B", "L", "D", "dx", "odo", "b0"):
        assert np.array_equal(getattr(ext, name), getattr(whole, name), equal_nan=True), name
    covered = 0.0
    for s in segs[::37]:
        a, b = ext.query(s["lat"], s["lon"], s["heading_deg"], 150.0), whole.query(s["lat"], s["lon"], s["heading_deg"], 150.0)
        assert a.coverage == b.coverage and np.array_equal(a.slope, b.slope) and a.b0 == b.b0
        covered += a.coverage
    assert covered > 5                                          # the queries walk the segments
    assert len(PreviewIndex([]).extended(segs[:5])) == 5
