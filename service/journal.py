"""SQLite journal (stdlib ``sqlite3``, WAL): accepted measurements and published poses.

Measurements are stored as rows of the fusion measurement log (``docs/CONTRACTS.md``,
"Measurement log"), one JSON object each, in arrival order per vehicle. Replaying them
into a fresh ``FusionEngine`` rebuilds the same trajectory after a restart, even after
``kill -9``: each row is committed before its effect is published. Published poses are
unique per (vehicle, kind, stamp), so a restarted service never re-publishes a stamp.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path

_SCHEMA = """
CREATE TABLE IF NOT EXISTS measurements (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    vehicle TEXT NOT NULL,
    type TEXT NOT NULL,
    stamp REAL NOT NULL,
    data TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS measurements_vehicle ON measurements(vehicle, seq);
CREATE TABLE IF NOT EXISTS poses (
    vehicle TEXT NOT NULL,
    kind TEXT NOT NULL,
    stamp REAL NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (vehicle, kind, stamp)
);
"""


class Journal:
    """Thread-safe append-only journal; ``path=":memory:"`` for tests without restarts."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable across process crashes
        self._db.executescript(_SCHEMA)

    def append(self, vehicle: str, *records: dict) -> None:
        """Journal measurement-log records (``type``, ``stamp``, fields) in one transaction."""
        rows = [(vehicle, r["type"], float(r["stamp"]), json.dumps(r)) for r in records]
        with self._lock:
            self._db.execute("BEGIN")
            self._db.executemany("INSERT INTO measurements(vehicle, type, stamp, data) VALUES (?, ?, ?, ?)", rows)
            self._db.execute("COMMIT")

    def measurements(self, vehicle: str) -> Iterator[dict]:
        """Records of one vehicle in arrival order."""
        with self._lock:
            rows = self._db.execute("SELECT data FROM measurements WHERE vehicle = ? ORDER BY seq",
                                    (vehicle,)).fetchall()
        for (data,) in rows:
            yield json.loads(data)

    def record_pose(self, vehicle: str, kind: str, stamp: float, data: dict) -> bool:
        """Store a published pose; False when this (vehicle, kind, stamp) was already published."""
        with self._lock:
            cur = self._db.execute("INSERT OR IGNORE INTO poses(vehicle, kind, stamp, data) VALUES (?, ?, ?, ?)",
                                   (vehicle, kind, float(stamp), json.dumps(data)))
            return cur.rowcount == 1

    def published_stamps(self, vehicle: str, kind: str) -> list[float]:
        with self._lock:
            rows = self._db.execute("SELECT stamp FROM poses WHERE vehicle = ? AND kind = ? ORDER BY stamp",
                                    (vehicle, kind)).fetchall()
        return [r[0] for r in rows]

    def published(self, vehicle: str, kind: str) -> list[dict]:
        """The published poses of one vehicle and kind, in stamp order, as :meth:`record_pose` stored them."""
        with self._lock:
            rows = self._db.execute("SELECT data FROM poses WHERE vehicle = ? AND kind = ? ORDER BY stamp",
                                    (vehicle, kind)).fetchall()
        return [json.loads(d) for (d,) in rows]

    def vehicles(self) -> list[str]:
        with self._lock:
            return [r[0] for r in self._db.execute("SELECT DISTINCT vehicle FROM measurements").fetchall()]

    def close(self) -> None:
        with self._lock:
            self._db.close()
