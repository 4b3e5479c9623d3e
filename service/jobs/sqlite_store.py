"""The job store of `mate serve`: one SQLite file shared by the gateway and its embedded worker processes.

Same operations and same atomicity as the Redis store: each write is one `BEGIN IMMEDIATE` transaction, so a cancel
racing a worker's start cannot both win. WAL mode lets the gateway read while a worker writes.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from service.jobs.record import JobRecord
from service.jobs.store import STAGE_BUCKETS, QueueFull, StageStats, WorkerBeat, stage_stats_from_flat
from service.schemas import JobStatus

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
  id TEXT PRIMARY KEY, owner TEXT NOT NULL, status TEXT NOT NULL, created_at REAL NOT NULL,
  sweep_at REAL, purge_at REAL, data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, created_at);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
CREATE INDEX IF NOT EXISTS jobs_sweep ON jobs (sweep_at);
CREATE TABLE IF NOT EXISTS idempotency (
  owner TEXT NOT NULL, key TEXT NOT NULL, job_id TEXT NOT NULL, expires_at REAL NOT NULL, PRIMARY KEY (owner, key));
CREATE TABLE IF NOT EXISTS finished (status TEXT PRIMARY KEY, n INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS workers (name TEXT PRIMARY KEY, queues TEXT NOT NULL, seen_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS stages (key TEXT PRIMARY KEY, value REAL NOT NULL);
"""


class SqliteJobStore:
    """JobStore in one SQLite file; one connection per thread and per process."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._db().executescript(_SCHEMA)  # idempotent; executescript runs outside any transaction

    def _db(self) -> sqlite3.Connection:
        db: sqlite3.Connection | None = getattr(self._local, "db", None)
        # A forked worker process must not share its parent's connection.
        if db is None or getattr(self._local, "pid", None) != os.getpid():
            db = sqlite3.connect(self.path, timeout=30, isolation_level=None, check_same_thread=False)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")
            self._local.db = db
            self._local.pid = os.getpid()
        return db

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        db = self._db()
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
        except BaseException:
            db.execute("ROLLBACK")
            raise
        db.execute("COMMIT")

    def _load(self, db: sqlite3.Connection, job_id: str) -> JobRecord | None:
        row = db.execute(
            "SELECT data FROM jobs WHERE id = ? AND (purge_at IS NULL OR purge_at > ?)", (job_id, time.time())
        ).fetchone()
        return JobRecord.from_flat(json.loads(row[0])) if row else None

    def ping(self) -> bool:
        try:
            self._db().execute("SELECT 1").fetchone()
            return True
        except sqlite3.Error:
            return False

    def create(
        self, record: JobRecord, idempotency_key: str | None, queue_limit: int, idempotency_ttl_s: int
    ) -> tuple[JobRecord, bool]:
        now = time.time()
        with self._write() as db:
            if idempotency_key:
                row = db.execute(
                    "SELECT job_id FROM idempotency WHERE owner = ? AND key = ? AND expires_at > ?",
                    (record.owner, idempotency_key, now),
                ).fetchone()
                if row:
                    existing = self._load(db, row[0])
                    if existing is not None:
                        return existing, False
            (queued,) = db.execute("SELECT COUNT(*) FROM jobs WHERE status = 'queued'").fetchone()
            if queued >= queue_limit:
                raise QueueFull()
            db.execute(
                "INSERT INTO jobs (id, owner, status, created_at, data) VALUES (?, ?, ?, ?, ?)",
                (record.id, record.owner, record.status.value, record.created_at, json.dumps(record.to_flat())),
            )
            if idempotency_key:
                db.execute(
                    "INSERT OR REPLACE INTO idempotency (owner, key, job_id, expires_at) VALUES (?, ?, ?, ?)",
                    (record.owner, idempotency_key, record.id, now + idempotency_ttl_s),
                )
        return record, True

    def find_idempotent(self, owner: str, idempotency_key: str) -> str | None:
        row = (
            self._db()
            .execute(
                "SELECT job_id FROM idempotency WHERE owner = ? AND key = ? AND expires_at > ?",
                (owner, idempotency_key, time.time()),
            )
            .fetchone()
        )
        return str(row[0]) if row else None

    def get(self, job_id: str) -> JobRecord | None:
        return self._load(self._db(), job_id)

    async def aget(self, job_id: str) -> JobRecord | None:
        return self.get(job_id)  # a local file read of microseconds: not worth a thread hop

    def _set(self, db: sqlite3.Connection, job_id: str, fields: dict[str, str]) -> JobRecord | None:
        row = db.execute("SELECT data FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            return None
        flat = json.loads(row[0])
        flat.update(fields)
        db.execute("UPDATE jobs SET status = ?, data = ? WHERE id = ?", (flat["status"], json.dumps(flat), job_id))
        return JobRecord.from_flat(flat)

    def transition(
        self, job_id: str, allowed: frozenset[JobStatus], to: JobStatus, fields: dict[str, str]
    ) -> JobRecord | None:
        with self._write() as db:
            current = self._load(db, job_id)
            if current is None or current.status not in allowed:
                return None
            record = self._set(db, job_id, {**fields, "status": to.value})
            if to.terminal and current.status != to:
                db.execute(
                    "INSERT INTO finished (status, n) VALUES (?, 1) ON CONFLICT (status) DO UPDATE SET n = n + 1",
                    (to.value,),
                )
            return record

    def update(self, job_id: str, fields: dict[str, str]) -> bool:
        with self._write() as db:
            return self._set(db, job_id, fields) is not None

    def increment_deliveries(self, job_id: str) -> int:
        with self._write() as db:
            current = self._load(db, job_id)
            if current is None:
                return 0
            self._set(db, job_id, {"deliveries": str(current.deliveries + 1)})
            return current.deliveries + 1

    def keep_until(self, job_id: str, sweep_at: float, purge_at: float) -> None:
        with self._write() as db:
            db.execute("UPDATE jobs SET sweep_at = ?, purge_at = ? WHERE id = ?", (sweep_at, purge_at, job_id))
            # Records past their purge time go here, the way Redis expires them.
            db.execute("DELETE FROM jobs WHERE purge_at IS NOT NULL AND purge_at <= ?", (time.time(),))
            db.execute("DELETE FROM idempotency WHERE expires_at <= ?", (time.time(),))

    def due_for_sweep(self, now: float, limit: int = 100) -> list[str]:
        rows = self._db().execute("SELECT id FROM jobs WHERE sweep_at <= ? LIMIT ?", (now, limit)).fetchall()
        return [str(r[0]) for r in rows]

    def swept(self, job_id: str) -> None:
        with self._write() as db:
            db.execute("UPDATE jobs SET sweep_at = NULL WHERE id = ?", (job_id,))

    def list_owner(self, owner: str, limit: int) -> list[JobRecord]:
        rows = (
            self._db()
            .execute(
                "SELECT data FROM jobs WHERE owner = ? AND (purge_at IS NULL OR purge_at > ?) "
                "ORDER BY created_at DESC LIMIT ?",
                (owner, time.time(), limit),
            )
            .fetchall()
        )
        return [JobRecord.from_flat(json.loads(r[0])) for r in rows]

    def counts(self) -> dict[JobStatus, int]:
        db = self._db()
        active = dict(db.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall())
        finished = dict(db.execute("SELECT status, n FROM finished").fetchall())
        out = {JobStatus.queued: int(active.get("queued", 0)), JobStatus.running: int(active.get("running", 0))}
        for status in (JobStatus.succeeded, JobStatus.failed, JobStatus.canceled):
            out[status] = int(finished.get(status.value, 0))
        return out

    def heartbeat(self, name: str, queues: list[str], now: float) -> None:
        with self._write() as db:
            db.execute(
                "INSERT OR REPLACE INTO workers (name, queues, seen_at) VALUES (?, ?, ?)",
                (name, json.dumps(queues), now),
            )

    def forget_worker(self, name: str) -> None:
        with self._write() as db:
            db.execute("DELETE FROM workers WHERE name = ?", (name,))

    def live_workers(self, now: float, max_age_s: float) -> list[WorkerBeat]:
        rows = self._db().execute("SELECT name, queues, seen_at FROM workers WHERE seen_at >= ?", (now - max_age_s,))
        return [WorkerBeat(name=n, queues=json.loads(q), seen_at=float(s)) for n, q, s in rows.fetchall()]

    def record_stage(self, stage: str, seconds: float) -> None:
        keys = [f"{stage}:count", *(f"{stage}:le:{b}" for b in STAGE_BUCKETS if seconds <= b)]
        with self._write() as db:
            for key in keys:
                db.execute(
                    "INSERT INTO stages (key, value) VALUES (?, 1) ON CONFLICT (key) DO UPDATE SET value = value + 1",
                    (key,),
                )
            db.execute(
                "INSERT INTO stages (key, value) VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET value = value + ?",
                (f"{stage}:sum", seconds, seconds),
            )

    def stage_stats(self) -> dict[str, StageStats]:
        rows = self._db().execute("SELECT key, value FROM stages").fetchall()
        return stage_stats_from_flat({k: str(int(v) if not k.endswith(":sum") else v) for k, v in rows})

    def close(self) -> None:
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None
