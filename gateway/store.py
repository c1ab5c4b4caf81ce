"""Durable store of anomaly reports (deduplicated by ``report_id``) and of the roughness
segments vehicles upload for the road preview (by ``segment_id``).

``sqlite:///PATH`` (the default: one file, no server, WAL) or a PostgreSQL URL
(``postgresql://user@host:port/db``, psycopg 3) for deployments with several
ingest workers; both behind :class:`ReportSink`.  The schema carries a version
row so later migrations can tell what they find; ``?schema=NAME`` in a
PostgreSQL URL keeps the tables in their own schema (tests, tenants).
"""
from __future__ import annotations

import json
import logging
import threading
from typing import Any, Callable, Protocol

from gateway.sqlite_db import ThreadLocalSqlite

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS reports (
    report_id TEXT PRIMARY KEY,
    vehicle_id TEXT NOT NULL,
    time REAL NOT NULL,
    lat REAL NOT NULL,
    lon REAL NOT NULL,
    label TEXT NOT NULL,
    payload TEXT NOT NULL,
    received REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS reports_time ON reports (time);
CREATE INDEX IF NOT EXISTS reports_received ON reports (received);
CREATE TABLE IF NOT EXISTS roughness_segments (
    segment_id TEXT PRIMARY KEY,
    vehicle_id TEXT NOT NULL,
    t_start REAL NOT NULL,
    lat REAL,
    lon REAL,
    payload TEXT NOT NULL,
    received REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS roughness_time ON roughness_segments (t_start);
CREATE INDEX IF NOT EXISTS roughness_received ON roughness_segments (received);
CREATE TABLE IF NOT EXISTS map_checkpoint (id INTEGER PRIMARY KEY, taken REAL NOT NULL, state TEXT NOT NULL);
"""


class ReportSink(Protocol):
    def put(self, report: dict, received: float) -> bool: ...
    def count(self) -> int: ...


def _row(r: dict, received: float) -> tuple:
    """A report as the row both stores insert."""
    return (r["report_id"], r["vehicle_id"], float(r["time"]), float(r["lat"]), float(r["lon"]), r["label"],
            json.dumps(r, separators=(",", ":")), received)


def _seg_row(g: dict, received: float) -> tuple:
    """A roughness segment (gateway.preview.records) as the row both stores insert."""
    return (g["segment_id"], g["vehicle_id"], float(g["t_start"]), g.get("lat"), g.get("lon"),
            json.dumps(g, separators=(",", ":")), received)


class _Reads:
    """Reads shared by both stores (``_con()`` gives this thread's connection)."""

    # what each store defines for itself (declared here for the type checker only)
    _PH: str
    _SEG_INSERT: str
    _con: Callable[[], Any]
    _insert_many: Callable[[str, list[tuple]], list[bool]]
    put_many: Callable[[list[dict], float], list[bool]]

    def put_segments_many(self, segments: list[dict], received: float) -> list[bool]:
        """Insert roughness segments once each (by ``segment_id``); per segment, True if new."""
        return self._insert_many(self._SEG_INSERT, [_seg_row(g, received) for g in segments])

    def segment_count(self) -> int:
        return self._con().execute("SELECT COUNT(*) FROM roughness_segments").fetchone()[0]

    def all_segments(self, since: float | None = None) -> list[dict]:
        """Roughness segments (oldest first), those starting at or after ``since`` when given."""
        q = "SELECT payload FROM roughness_segments"
        rows = (self._con().execute(q + " ORDER BY t_start, segment_id").fetchall() if since is None else
                self._con().execute(q + f" WHERE t_start >= {self._PH} ORDER BY t_start, segment_id",
                                    (float(since),)).fetchall())
        return [p if isinstance(p, dict) else json.loads(p) for (p,) in rows]

    def put(self, report: dict, received: float) -> bool:
        """Insert once: True for a new report, False for a duplicate ``report_id``."""
        return self.put_many([report], received)[0]

    def count(self) -> int:
        return self._con().execute("SELECT COUNT(*) FROM reports").fetchone()[0]

    def ids(self) -> set[str]:
        return {r[0] for r in self._con().execute("SELECT report_id FROM reports")}

    def all_reports(self) -> list[dict]:
        rows = self._con().execute("SELECT payload FROM reports ORDER BY time, report_id").fetchall()
        return [p if isinstance(p, dict) else json.loads(p) for (p,) in rows]

    def reports_received_since(self, since: float | None = None) -> list[tuple[float, str, Any]]:
        """(received, report_id, payload) of the reports stored at or after ``since`` (all without it),
        in the order they arrived: what a follower of the store takes (:mod:`gateway.store_follow`).
        The payload is as stored (JSON text, or a dict from PostgreSQL's JSONB)."""
        return self._since("SELECT received, report_id, payload FROM reports", "time, report_id", since)

    def segments_received_since(self, since: float | None = None) -> list[tuple[float, str, Any]]:
        """(received, segment_id, segment) of the roughness segments stored at or after ``since``."""
        return self._since("SELECT received, segment_id, payload FROM roughness_segments", "t_start, segment_id",
                           since)

    def save_checkpoint(self, state: dict, taken: float) -> None:
        """Keep the one-process map's state (:meth:`ClusterService.checkpoint`), replacing the last."""
        text = json.dumps(state, separators=(",", ":"))
        self._insert_many(f"INSERT INTO map_checkpoint VALUES (1, {self._PH}, {self._PH}) ON CONFLICT (id) DO UPDATE "
                          "SET taken = excluded.taken, state = excluded.state", [(float(taken), text)])

    def load_checkpoint(self) -> tuple[float, dict] | None:
        """(when it was taken, the state) of the last checkpoint, or None; a broken one is None, logged."""
        row = self._con().execute("SELECT taken, state FROM map_checkpoint WHERE id = 1").fetchone()
        if row is None:
            return None
        try:
            return float(row[0]), json.loads(row[1])
        except (TypeError, ValueError) as exc:
            log.warning("the map checkpoint is unreadable (%s): rebuilding from the reports", exc)
            return None

    def _since(self, q: str, then_by: str, since: float | None) -> list[tuple[float, str, Any]]:
        order = f" ORDER BY received, {then_by}"        # a batch shares its stamp: then in time order
        rows = (self._con().execute(q + order).fetchall() if since is None else
                self._con().execute(q + f" WHERE received >= {self._PH}" + order, (float(since),)).fetchall())
        return [(float(r), k, p) for r, k, p in rows]      # the payload as stored: decoded by who takes it


class SqliteReportStore(_Reads):
    def __init__(self, path: str) -> None:
        self.path = path
        self._db = ThreadLocalSqlite(path, SCHEMA)
        self._con = self._db.con

    _PH = "?"
    _SEG_INSERT = "INSERT OR IGNORE INTO roughness_segments VALUES (?, ?, ?, ?, ?, ?, ?)"

    def put_many(self, reports: list[dict], received: float) -> list[bool]:
        """Insert a batch in one transaction (one fsync); per report, True if new."""
        return self._insert_many("INSERT OR IGNORE INTO reports VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                                 [_row(r, received) for r in reports])

    def _insert_many(self, sql: str, rows: list[tuple]) -> list[bool]:
        con = self._con()
        out = []
        con.execute("BEGIN IMMEDIATE")
        try:
            for row in rows:
                out.append(con.execute(sql, row).rowcount == 1)
            con.execute("COMMIT")
        except Exception:
            con.execute("ROLLBACK")
            raise
        return out


PG_SCHEMA = """
CREATE TABLE IF NOT EXISTS reports (
    report_id TEXT PRIMARY KEY,
    vehicle_id TEXT NOT NULL,
    time DOUBLE PRECISION NOT NULL,
    lat DOUBLE PRECISION NOT NULL,
    lon DOUBLE PRECISION NOT NULL,
    label TEXT NOT NULL,
    payload JSONB NOT NULL,
    received DOUBLE PRECISION NOT NULL
);
CREATE INDEX IF NOT EXISTS reports_time ON reports (time);
CREATE INDEX IF NOT EXISTS reports_received ON reports (received);
CREATE TABLE IF NOT EXISTS roughness_segments (
    segment_id TEXT PRIMARY KEY,
    vehicle_id TEXT NOT NULL,
    t_start DOUBLE PRECISION NOT NULL,
    lat DOUBLE PRECISION,
    lon DOUBLE PRECISION,
    payload JSONB NOT NULL,
    received DOUBLE PRECISION NOT NULL
);
CREATE INDEX IF NOT EXISTS roughness_time ON roughness_segments (t_start);
CREATE INDEX IF NOT EXISTS roughness_received ON roughness_segments (received);
CREATE TABLE IF NOT EXISTS map_checkpoint (id INTEGER PRIMARY KEY, taken DOUBLE PRECISION NOT NULL,
                                          state TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
"""


def split_schema(url: str) -> tuple[str, str | None]:
    """A PostgreSQL URL without its ``schema=NAME`` query parameter (ours, not libpq's; the other
    parameters, such as ``sslmode``, stay), and the schema; a name that is not letters, digits and _
    is refused (it goes into SQL)."""
    from urllib.parse import parse_qsl, urlencode, urlparse, urlunparse
    u = urlparse(url)
    params = parse_qsl(u.query, keep_blank_values=True)
    schema = next((v for k, v in params if k == "schema"), None)
    if schema is not None and not (schema.replace("_", "").isalnum() and schema.isascii()):
        raise ValueError(f"schema name {schema!r}: letters, digits and _ only")
    rest = urlencode([(k, v) for k, v in params if k != "schema"])
    return urlunparse(u._replace(query=rest)), schema


class PostgresReportStore(_Reads):
    """The same store on PostgreSQL; one connection per thread; ``ON CONFLICT DO NOTHING`` dedups."""

    def __init__(self, url: str) -> None:
        import psycopg
        self.dsn, self.schema = split_schema(url)
        self._psycopg = psycopg
        self._local = threading.local()
        con = self._con()
        with con.transaction():
            con.execute("SELECT pg_advisory_xact_lock(724011)")       # one migrator at a time
            con.execute(PG_SCHEMA)
            if con.execute("SELECT COUNT(*) FROM schema_version").fetchone()[0] == 0:
                con.execute("INSERT INTO schema_version VALUES (1)")

    def _con(self):
        con = getattr(self._local, "con", None)
        if con is None or con.closed:
            try:
                con = self._psycopg.connect(self.dsn, autocommit=True, connect_timeout=5)
            except self._psycopg.OperationalError as exc:
                raise ValueError(f"cannot connect to PostgreSQL at {self.dsn}: {exc}") from None
            if self.schema:
                con.execute(f"CREATE SCHEMA IF NOT EXISTS {self.schema}")
                con.execute(f"SET search_path TO {self.schema}")
            self._local.con = con
        return con

    _PH = "%s"
    _SEG_INSERT = ("INSERT INTO roughness_segments VALUES (%s, %s, %s, %s, %s, %s, %s) "
                   "ON CONFLICT (segment_id) DO NOTHING")

    def put_many(self, reports: list[dict], received: float) -> list[bool]:
        return self._insert_many(
            "INSERT INTO reports VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (report_id) DO NOTHING",
            [_row(r, received) for r in reports])

    def _insert_many(self, sql: str, rows: list[tuple]) -> list[bool]:
        con = self._con()
        out = []
        with con.transaction():
            for row in rows:
                out.append(con.execute(sql, row).rowcount == 1)
        return out


def open_store(url: str) -> "SqliteReportStore | PostgresReportStore":
    if url.startswith("sqlite:///"):
        return SqliteReportStore(url[len("sqlite:///"):])
    if url.startswith(("postgresql://", "postgres://")):
        return PostgresReportStore(url)
    raise ValueError(f"store URL must be sqlite:///FILE or postgresql://…, got {url!r}")
