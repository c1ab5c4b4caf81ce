"""The anomaly map's cluster state in PostgreSQL, shared by several ingest workers.

Each report is processed in one transaction that first takes the advisory
locks of the 3×3 map tiles around it (``pg_advisory_xact_lock``, in sorted order
so two workers never deadlock), loads the clusters registered in those tiles
(and their rows, so a road agency's repair, :meth:`PgClusterMap.mark_repaired`, waits for it)
into a transient :class:`~gateway.clustering.arsca.Arsca`, applies the report
(catching the loaded clusters up to the map's day first — the lazy decay), and
writes back what changed; the report's id goes into ``map_reports`` in the same
transaction, so a report is applied once however often it is delivered.  Reports in different parts of the city proceed in
parallel; reports near each other are serialised, so no update is lost.  The
map's day and origin live in one row, advanced under a global advisory lock by
the first worker that sees a later day.  Tiles are the ARSCA grid cells, so a
report can only meet clusters in the tiles it locks.

The robust mode's merge of overlapping clusters runs on the clusters of the
locked neighbourhood right after each update (rather than at the end of day).
"""
from __future__ import annotations

import json
import logging
import math
from collections import Counter

from gateway.cluster_cli import assisted_report, cluster_feature
from gateway.clustering.arsca import Arsca, ArscaConfig, Cluster

log = logging.getLogger(__name__)
DAY = 86_400.0
SCHEMA = """
CREATE TABLE IF NOT EXISTS map_state (id INTEGER PRIMARY KEY, day INTEGER NOT NULL, day0 DOUBLE PRECISION NOT NULL,
                                      ref_lat DOUBLE PRECISION NOT NULL);
CREATE TABLE IF NOT EXISTS clusters (cid BIGSERIAL PRIMARY KEY, tx INTEGER NOT NULL, ty INTEGER NOT NULL,
                                     state JSONB NOT NULL);
CREATE INDEX IF NOT EXISTS clusters_tile ON clusters (tx, ty);
CREATE TABLE IF NOT EXISTS map_schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS map_reports (report_id TEXT PRIMARY KEY);
"""
SCHEMA_VERSION = 2      # 2: map_reports, the reports already applied (an add is applied once per report_id)


def _to_json(c: Cluster) -> str:
    return json.dumps({"w": c.w, "v": c.v, "Si": c.Si, "t0": c.t0, "kind": c.kind, "day": c.day,
                       "last_report_day": c.last_report_day, "count": c.count, "labels": dict(c.labels),
                       "demoted_day": c.demoted_day, "peak_rate": c.peak_rate, "report_days": c.report_days,
                       "since_demotion": c.since_demotion, "h_o": c.h_o, "h_m": c.h_m, "assisted": c.assisted})


def _from_json(cid: int, d: dict) -> Cluster:
    c = Cluster(cid, d["w"], list(d["v"]), list(d["Si"]), d["t0"], d["kind"], d["day"], d["last_report_day"],
                d["count"], Counter(d["labels"]))
    c.demoted_day, c.peak_rate, c.report_days, c.since_demotion = (d["demoted_day"], d["peak_rate"],
                                                                    d["report_days"], d["since_demotion"])
    c.h_o, c.h_m = d.get("h_o"), d.get("h_m")
    c.assisted = int(d.get("assisted", 0))      # rows written before assisted reports were told apart: none
    return c


class PgClusterMap:
    """The shared map: ``add`` a report (exactly once per ``report_id``), read its clusters.

    ``dsn`` is a PostgreSQL URL; ``?schema=NAME`` (or ``schema``) keeps the tables in their own schema,
    as for the report store.  A connection the server dropped is opened again on the next call (the
    call that met the failure raises, so an ingest batch is redelivered and a publisher round retried).
    """

    def __init__(self, dsn: str, cfg: ArscaConfig | None = None, schema: str | None = None) -> None:
        from gateway.store import split_schema
        self.cfg = cfg or ArscaConfig()
        self.dsn, url_schema = split_schema(dsn)
        self.schema = schema or url_schema
        self.con = self._connect()
        with self.con.transaction():
            self.con.execute("SELECT pg_advisory_xact_lock(724012)")
            self.con.execute(SCHEMA)
            row = self.con.execute("SELECT COUNT(*) FROM map_schema_version").fetchone()
            if row is None or row[0] == 0:
                self.con.execute("INSERT INTO map_schema_version VALUES (%s)", (SCHEMA_VERSION,))
            else:
                self.con.execute("UPDATE map_schema_version SET version = GREATEST(version, %s)", (SCHEMA_VERSION,))

    def _connect(self):
        import psycopg
        try:
            con = psycopg.connect(self.dsn, autocommit=True, connect_timeout=5)
        except psycopg.OperationalError as exc:
            raise ValueError(f"cannot connect to the PostgreSQL map at {self.dsn}: {exc}") from None
        if self.schema:
            con.execute(f"CREATE SCHEMA IF NOT EXISTS {self.schema}")
            con.execute(f"SET search_path TO {self.schema}")
        return con

    def _live(self):
        """The connection, opened again if the server dropped it."""
        if self.con.closed or self.con.broken:
            log.warning("PostgreSQL map: connection lost; connecting again")
            self.con.close()
            self.con = self._connect()
        return self.con

    def _state(self, t: float, lat: float) -> tuple[int, float, float]:
        """Map day for time ``t`` (creating the map on the first report, advancing the day when needed)."""
        con = self._live()
        row = con.execute("SELECT day, day0, ref_lat FROM map_state WHERE id = 1").fetchone()
        want_day0 = math.floor(t / DAY) * DAY
        if row is None or int((t - row[1]) // DAY) + 1 > row[0]:
            with con.transaction():
                con.execute("SELECT pg_advisory_xact_lock(724013)")
                row = con.execute("SELECT day, day0, ref_lat FROM map_state WHERE id = 1").fetchone()
                if row is None:
                    con.execute("INSERT INTO map_state VALUES (1, 1, %s, %s)", (want_day0, lat))
                    row = (1, want_day0, lat)
                else:
                    day = int((t - row[1]) // DAY) + 1
                    if day > row[0]:
                        con.execute("UPDATE map_state SET day = %s WHERE id = 1", (day,))
                        row = (day, row[1], row[2])
        return row

    def add(self, rep: dict) -> bool:
        """Apply one report in one transaction; False if its ``report_id`` was applied before (a
        redelivery, or a batch the store had taken but the map had not: :class:`PgMapSink`)."""
        t, lon, lat = float(rep["time"]), float(rep["lon"]), float(rep["lat"])
        day, _, ref_lat = self._state(t, lat)
        con = self.con
        a = Arsca(self.cfg, ref_lat=ref_lat)
        a._init_frame(ref_lat)
        cx, cy = a._cell(lon, lat)
        tiles = sorted((cx + i, cy + j) for i in (-1, 0, 1) for j in (-1, 0, 1))
        rid = rep.get("report_id")
        with con.transaction():
            # first, before the tile locks: a second worker with the same report waits here, then skips
            if rid is not None and con.execute("INSERT INTO map_reports VALUES (%s) ON CONFLICT DO NOTHING",
                                               (rid,)).rowcount == 0:
                return False
            for tx, ty in tiles:
                con.execute("SELECT pg_advisory_xact_lock(%s, %s)", (tx, ty))
            rows = con.execute(
                "SELECT cid, state FROM clusters WHERE (tx, ty) IN (SELECT * FROM unnest(%s::int[], %s::int[])) "
                "FOR UPDATE",       # and their rows: a repair (mark_repaired) of one of them waits, or is seen
                ([t_[0] for t_ in tiles], [t_[1] for t_ in tiles])).fetchall()
            before = {}
            for cid, st in rows:
                c = _from_json(cid, st)
                c.cell = a._cell(c.v[0], c.v[1])
                a.clusters[cid] = c
                a._grid.setdefault(c.cell, set()).add(cid)
                before[cid] = st
            a.day = day - 1                      # maintenance has run through yesterday
            a._next = -1                         # a new cluster gets a provisional id, then a row id
            for c in list(a.clusters.values()):
                a._catch_up(c, a.day)
            cid = a.add(day, lon, lat, rep.get("label", ""), assisted_report(rep))
            if a._robust() and a.cfg.merge_at_maintenance and cid in a.clusters:
                a._touched = {cid}
                a._merge_overlapping()
            gone = set(before) - set(a.clusters)
            if gone:
                con.execute("DELETE FROM clusters WHERE cid = ANY(%s)", (list(gone),))
            for c in a.clusters.values():
                if c.cid < 0:
                    con.execute("INSERT INTO clusters (tx, ty, state) VALUES (%s, %s, %s)",
                                (c.cell[0], c.cell[1], _to_json(c)))
                else:
                    con.execute("UPDATE clusters SET tx = %s, ty = %s, state = %s WHERE cid = %s",
                                (c.cell[0], c.cell[1], _to_json(c), c.cid))
        return True

    def mark_repaired(self, cid: int, now: float | None = None) -> bool:
        """A road agency repaired cluster ``cid``: it leaves the main map at once and is pruned ``T_o``
        days later unless reports bring it back (as :meth:`ClusterService.mark_repaired`), under the
        cluster row's lock, so neither it nor a worker's concurrent update is lost.  The day is the map's (its latest report's),
        or ``now``'s if later.  False if there is no such cluster."""
        con = self._live()
        row = con.execute("SELECT day, day0, ref_lat FROM map_state WHERE id = 1").fetchone()
        if row is None:
            return False
        day = int(row[0]) if now is None else max(int(row[0]), int((now - float(row[1])) // DAY) + 1)
        a = Arsca(self.cfg, ref_lat=float(row[2]))
        a._init_frame(float(row[2]))
        with con.transaction():
            # the row's lock: a worker's add that loaded this cluster has it until it commits (then this
            # reads its update, or nothing if it merged the cluster away); one that comes later waits
            st = con.execute("SELECT state FROM clusters WHERE cid = %s FOR UPDATE", (cid,)).fetchone()
            if st is None:
                return False
            c = _from_json(cid, st[0])
            c.cell = a._cell(c.v[0], c.v[1])
            a.clusters[cid] = c
            a._grid.setdefault(c.cell, set()).add(cid)
            if not a._catch_up(c, day - 1):
                con.execute("DELETE FROM clusters WHERE cid = %s", (cid,))
                return False
            c.kind, c.demoted_day, c.since_demotion = "o", day, 0
            c.w = min(c.w, self.cfg.h_m * 0.5)
            con.execute("UPDATE clusters SET state = %s WHERE cid = %s", (_to_json(c), cid))
        return True

    def _caught_up(self, now: float | None) -> tuple[Arsca, list[Cluster], float]:
        """Every cluster of the map caught up through the day before ``now``'s (or, without ``now``, the
        day before the last report's): the map as the in-memory service has it after ``advance_to(now)``.
        Returns the transient ARSCA (for the covariances), the clusters left and the epoch of day 1."""
        con = self._live()
        row = con.execute("SELECT day, day0, ref_lat FROM map_state WHERE id = 1").fetchone()
        a = Arsca(self.cfg, ref_lat=row[2] if row else None)
        if row is None:
            return a, [], 0.0
        day, day0, ref_lat = int(row[0]), float(row[1]), float(row[2])
        if now is not None:
            day = max(day, int((now - day0) // DAY) + 1)
        a._init_frame(ref_lat)
        out = []
        for cid, st in con.execute("SELECT cid, state FROM clusters ORDER BY cid").fetchall():
            c = _from_json(cid, st)
            a.clusters[cid] = c
            c.cell = a._cell(c.v[0], c.v[1])
            a._grid.setdefault(c.cell, set()).add(cid)
            if a._catch_up(c, day - 1):
                out.append(c)
        return a, out, day0

    def main_clusters(self, now: float | None = None) -> list[Cluster]:
        """The main clusters, caught up through the day before ``now``'s (default: the last report's)."""
        return [c for c in self._caught_up(now)[1] if c.kind == "m"]

    def features(self, now: float | None = None, kind: str | None = "main") -> list[dict]:
        """The clusters as the cluster contract's GeoJSON features (``GET /clusters`` of one
        ``gateway serve``; ``cluster_id`` is the row's, stable across workers and restarts):
        ``kind`` "main", "outlier" or None for all.  What ``gateway publish-map`` cuts into tiles."""
        a, clusters, day0 = self._caught_up(now)
        want = {"main": "m", "outlier": "o"}.get(kind) if kind is not None else None
        if kind is not None and want is None:
            raise ValueError(f"kind must be main, outlier or None, got {kind!r}")
        return [cluster_feature(a, c, day0) for c in clusters if want is None or c.kind == want]


class PgMapSink:
    """Ingest sink: store the reports, then add the new ones to the shared PostgreSQL map."""

    def __init__(self, store, cmap: PgClusterMap) -> None:
        self.store, self.cmap = store, cmap

    def put(self, report: dict, received: float) -> bool:
        return self.put_many([report], received)[0]

    def put_many(self, reports: list[dict], received: float) -> list[bool]:
        """Store the batch, then apply every report of it to the map, the ones the store already had
        included: if the map failed after the store took a batch, the redelivered batch finds them
        "stored" but not yet applied, and the map applies each once (:meth:`PgClusterMap.add`)."""
        oks = self.store.put_many(reports, received)
        for r in reports:
            self.cmap.add(r)
        return oks

    def count(self) -> int:
        return self.store.count()
