"""One SQLite database file used from several threads: a connection per thread, WAL, full sync,
and a versioned schema created on first open (shared by the outbox and the report store)."""
from __future__ import annotations

import sqlite3
import threading


class ThreadLocalSqlite:
    def __init__(self, path: str, schema: str, version: int = 1) -> None:
        self.path = str(path)
        self._local = threading.local()
        con = self.con()
        with con:
            con.executescript(schema + "\nCREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);")
            if con.execute("SELECT COUNT(*) FROM schema_version").fetchone()[0] == 0:
                con.execute("INSERT INTO schema_version VALUES (?)", (version,))

    def con(self) -> sqlite3.Connection:
        """This thread's connection (autocommit mode; callers open their own transactions)."""
        c = getattr(self._local, "con", None)
        if c is None:
            try:
                c = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
                c.execute("PRAGMA journal_mode=WAL")
            except sqlite3.Error as exc:
                raise ValueError(f"cannot open the SQLite database {self.path!r}: {exc}") from None
            c.execute("PRAGMA synchronous=FULL")
            self._local.con = c
        return c

    def close(self) -> None:
        c = getattr(self._local, "con", None)
        if c is not None:
            c.close()
            self._local.con = None
