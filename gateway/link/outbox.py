"""The vehicle's durable outbox (SQLite in WAL mode).

A report is committed to disk before :meth:`Outbox.put` returns — it counts as
emitted only then — and leaves the outbox only when the broker has acknowledged
it (:meth:`ack` after PUBACK).  After a reconnect or a crash everything still in
the outbox is sent again; the cloud drops duplicates by ``report_id``.

The outbox is bounded (``max_rows``); when full the policy is explicit and
counted, never silent: ``drop_oldest`` (the default: the newest reports matter
most to the map) or ``refuse_new`` (``put`` raises :class:`OutboxFull`).
Each thread uses its own connection (SQLite connections are not shared).
"""
from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from gateway.sqlite_db import ThreadLocalSqlite

SCHEMA = """
CREATE TABLE IF NOT EXISTS outbox (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    key TEXT NOT NULL UNIQUE,
    topic TEXT NOT NULL,
    payload BLOB NOT NULL,
    enqueued REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS outbox_stats (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS delivered (key TEXT PRIMARY KEY);
"""


class OutboxFull(RuntimeError):
    pass


class Outbox:
    def __init__(self, path: str | Path, max_rows: int = 100_000, policy: str = "drop_oldest") -> None:
        if policy not in ("drop_oldest", "refuse_new"):
            raise ValueError(f"outbox policy must be drop_oldest or refuse_new, got {policy!r}")
        self.path = str(path)
        self.max_rows = max_rows
        self.policy = policy
        self._db = ThreadLocalSqlite(self.path, SCHEMA)
        self._con = self._db.con

    def _bump(self, con: sqlite3.Connection, name: str, n: int = 1) -> None:
        con.execute("INSERT INTO outbox_stats VALUES (?, ?) ON CONFLICT(name) DO UPDATE SET value = value + ?",
                    (name, n, n))

    def put(self, key: str, topic: str, payload: dict, now: float) -> bool:
        """Store durably; False if the key is already queued (a repeat, not a new report)."""
        con = self._con()
        data = json.dumps(payload, separators=(",", ":")).encode()
        con.execute("BEGIN IMMEDIATE")
        try:
            n = con.execute("SELECT COUNT(*) FROM outbox").fetchone()[0]
            if n >= self.max_rows:
                if self.policy == "refuse_new":
                    self._bump(con, "refused_full")
                    con.execute("COMMIT")
                    raise OutboxFull(f"outbox full ({n} rows): report {key} refused")
                con.execute("DELETE FROM outbox WHERE seq IN (SELECT seq FROM outbox ORDER BY seq LIMIT ?)",
                            (n - self.max_rows + 1,))
                self._bump(con, "dropped_oldest", n - self.max_rows + 1)
            if con.execute("SELECT 1 FROM delivered WHERE key = ?", (key,)).fetchone():
                con.execute("COMMIT")
                return False        # acknowledged before (a restarted upload): not sent again
            cur = con.execute("INSERT OR IGNORE INTO outbox (key, topic, payload, enqueued) VALUES (?, ?, ?, ?)",
                              (key, topic, data, now))
            if cur.rowcount:
                self._bump(con, "enqueued")
            con.execute("COMMIT")
            return bool(cur.rowcount)
        except OutboxFull:
            raise
        except Exception:
            con.execute("ROLLBACK")
            raise

    def pending(self, after_seq: int = 0, limit: int = 100) -> list[tuple[int, str, bytes]]:
        return self._con().execute("SELECT seq, topic, payload FROM outbox WHERE seq > ? ORDER BY seq LIMIT ?",
                                   (after_seq, limit)).fetchall()

    def rows(self, seqs: list[int]) -> list[tuple[int, str, bytes]]:
        """The queued rows among ``seqs`` (those not acknowledged meanwhile), in order."""
        if not seqs:
            return []
        q = ",".join("?" * len(seqs))
        return self._con().execute(f"SELECT seq, topic, payload FROM outbox WHERE seq IN ({q}) ORDER BY seq",
                                   list(seqs)).fetchall()

    def ack(self, seqs: list[int]) -> None:
        if not seqs:
            return
        con = self._con()
        con.execute("BEGIN IMMEDIATE")
        con.executemany("INSERT OR IGNORE INTO delivered SELECT key FROM outbox WHERE seq = ?", [(s,) for s in seqs])
        cur = con.executemany("DELETE FROM outbox WHERE seq = ?", [(s,) for s in seqs])
        self._bump(con, "acked", cur.rowcount if cur.rowcount >= 0 else len(seqs))
        con.execute("COMMIT")

    def count(self) -> int:
        return self._con().execute("SELECT COUNT(*) FROM outbox").fetchone()[0]

    def stats(self) -> dict[str, int]:
        return dict(self._con().execute("SELECT name, value FROM outbox_stats").fetchall())

    def close(self) -> None:
        self._db.close()
