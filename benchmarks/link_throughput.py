"""Reports/s through a real Mosquitto (QoS 1) into the cloud store, with one and two ingest workers
on the shared subscription, and upload latency (enqueue → stored) at a steady 1,000 reports/s.

Starts its own Mosquitto on a free loopback port.  Run: python benchmarks/link_throughput.py
"""
from __future__ import annotations

import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from gateway.link.ingest import IngestWorker          # noqa: E402
from gateway.link.outbox import Outbox                # noqa: E402
from gateway.link.uploader import BrokerConfig, Uploader, enqueue_report   # noqa: E402
from gateway.store import SqliteReportStore            # noqa: E402
from tests.mqtt_broker import Broker                   # noqa: E402


def reports(n, vid, t0):
    return [{"schema": 1, "report_id": f"{vid}-{k}", "vehicle_id": vid, "time": t0 + k * 0.01, "lat": 42.3,
             "lon": -83.2, "label": "speed_bump", "speed_mps": 8.0, "peak_left_mps": 1.0, "peak_right_mps": 1.0}
            for k in range(n)]


class TimingStore(SqliteReportStore):
    def __init__(self, path):
        super().__init__(path)
        self.stored_at: dict[str, float] = {}

    def put_many(self, reps, received):
        oks = super().put_many(reps, received)
        now = time.time()
        for r, ok in zip(reps, oks):
            if ok:
                self.stored_at[r["report_id"]] = now
        return oks


def throughput(workers: int, n: int, vehicles: int = 4) -> float:
    b = Broker()
    d = Path(tempfile.mkdtemp())
    try:
        store = TimingStore(str(d / "c.db"))
        ws = [IngestWorker(BrokerConfig("127.0.0.1", b.port), store, worker_id=f"w{i}").start() for i in range(workers)]
        for w in ws:
            w.subscribed.wait(10)
        ups = []
        per = n // vehicles
        for v in range(vehicles):
            ob = Outbox(d / f"o{v}.db")
            for r in reports(per, f"veh-{v}", 1.765e9):
                enqueue_report(ob, r, time.time())
        t = time.perf_counter()
        for v in range(vehicles):
            ups.append(Uploader(f"veh-{v}", str(d / f"o{v}.db"), BrokerConfig("127.0.0.1", b.port)).start())
        while store.count() < per * vehicles and time.perf_counter() - t < 120:
            time.sleep(0.02)
        el = time.perf_counter() - t
        for u in ups:
            u.stop()
        for w in ws:
            w.stop()
        return per * vehicles / el
    finally:
        b.close()


def latency(rate: float, seconds: float) -> tuple[float, float, int]:
    b = Broker()
    d = Path(tempfile.mkdtemp())
    try:
        store = TimingStore(str(d / "c.db"))
        w = IngestWorker(BrokerConfig("127.0.0.1", b.port), store).start()
        w.subscribed.wait(10)
        ob = Outbox(d / "o.db")
        up = Uploader("veh-0", str(d / "o.db"), BrokerConfig("127.0.0.1", b.port)).start()
        up.connected.wait(10)
        n = int(rate * seconds)
        reps = reports(n, "veh-0", 1.765e9)
        sent_at = {}
        t0 = time.perf_counter()
        for k, r in enumerate(reps):
            due = t0 + k / rate
            while time.perf_counter() < due:
                time.sleep(0.0002)
            sent_at[r["report_id"]] = time.time()
            enqueue_report(ob, r, time.time())
        t_end = time.time() + 30
        while store.count() < n and time.time() < t_end:
            time.sleep(0.05)
        up.stop(); w.stop()
        lat = np.array([store.stored_at[k] - sent_at[k] for k in sent_at if k in store.stored_at])
        return float(np.percentile(lat, 50) * 1000), float(np.percentile(lat, 99) * 1000), len(lat)
    finally:
        b.close()


def main() -> None:
    for workers in (1, 2):
        print(f"sustained QoS 1 throughput into the store, {workers} ingest worker(s): {throughput(workers, 8000):,.0f} reports/s")
    p50, p99, n = latency(1000.0, 5.0)
    print(f"upload latency at a steady 1,000 reports/s (enqueue to stored, {n} reports): p50 {p50:.1f} ms, p99 {p99:.1f} ms")


if __name__ == "__main__":
    main()
