"""The durable job store: planning jobs and batches in one SQLite file (WAL mode).

Every state change is committed as it happens (queued, running, progress now and then,
done/failed/cancelled), so a restart finds finished jobs and their plans unchanged. On
opening, jobs left ``running`` by a previous process are marked ``interrupted``; jobs still
``queued`` stay queued and the job manager runs them again.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    batch_id TEXT,
    batch_index INTEGER,
    status TEXT NOT NULL,
    scenario_name TEXT NOT NULL,
    scenario TEXT NOT NULL,
    overrides TEXT NOT NULL,
    time_limit REAL NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    progress TEXT,
    summary TEXT,
    plan TEXT,
    error TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
CREATE INDEX IF NOT EXISTS jobs_batch ON jobs (batch_id, batch_index);
CREATE TABLE IF NOT EXISTS batches (
    id TEXT PRIMARY KEY,
    scenario_name TEXT NOT NULL,
    created_at REAL NOT NULL,
    size INTEGER NOT NULL,
    request TEXT NOT NULL
);
"""

INTERRUPTED_MESSAGE = "the server stopped while this plan was running"

_JOB_COLUMNS = (
    "id, batch_id, batch_index, status, scenario_name, overrides, time_limit, created_at, "
    "started_at, finished_at, progress, summary, error, cancel_requested"
)


class JobStore:
    """Thread-safe access to the SQLite file (one connection guarded by a lock)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if str(path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self.journal_mode = str(mode).lower()
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA busy_timeout=5000")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_SCHEMA)
            row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if row is None:
                self._db.execute(
                    "INSERT INTO meta (key, value) VALUES ('schema', ?)", (str(SCHEMA_VERSION),)
                )
            elif int(row[0]) > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{path}: job store schema {row[0]} is newer than this server's "
                    f"({SCHEMA_VERSION})"
                )

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ recovery

    def recover(self) -> tuple[int, list[str]]:
        """After a restart: mark jobs left running as interrupted; return their count and
        the ids of queued jobs, oldest first, to be run again."""
        now = time.time()
        with self._lock, self._db:
            cur = self._db.execute(
                "UPDATE jobs SET status='interrupted', finished_at=?, error=? "
                "WHERE status='running'",
                (now, INTERRUPTED_MESSAGE),
            )
            interrupted = cur.rowcount
            # A queued job whose cancel was asked for but not completed is cancelled now.
            self._db.execute(
                "UPDATE jobs SET status='cancelled', finished_at=? "
                "WHERE status='queued' AND cancel_requested=1",
                (now,),
            )
            queued = [
                r[0]
                for r in self._db.execute(
                    "SELECT id FROM jobs WHERE status='queued' ORDER BY seq"
                ).fetchall()
            ]
        return interrupted, queued

    # ------------------------------------------------------------------ writes

    def insert_jobs(self, jobs: Iterable[dict[str, Any]], batch: dict[str, Any] | None = None):
        """Insert queued jobs (and their batch) in one transaction."""
        with self._lock, self._db:
            if batch is not None:
                self._db.execute(
                    "INSERT INTO batches (id, scenario_name, created_at, size, request) "
                    "VALUES (:id, :scenario_name, :created_at, :size, :request)",
                    {**batch, "request": json.dumps(batch["request"])},
                )
            self._db.executemany(
                "INSERT INTO jobs (id, batch_id, batch_index, status, scenario_name, scenario,"
                " overrides, time_limit, created_at, progress, summary) VALUES (:id, "
                ":batch_id, :batch_index, 'queued', :scenario_name, :scenario, :overrides, "
                ":time_limit, :created_at, '{}', '{}')",
                [
                    {
                        "batch_id": None,
                        "batch_index": None,
                        **job,
                        "overrides": json.dumps(job["overrides"]),
                    }
                    for job in jobs
                ],
            )

    def mark_running(self, job_id: str) -> None:
        with self._lock, self._db:
            self._db.execute(
                "UPDATE jobs SET status='running', started_at=? WHERE id=? AND status='queued'",
                (time.time(), job_id),
            )

    def set_progress(self, job_id: str, progress: dict[str, Any]) -> None:
        with self._lock, self._db:
            self._db.execute(
                "UPDATE jobs SET progress=? WHERE id=? AND status='running'",
                (json.dumps(progress), job_id),
            )

    def set_cancel_requested(self, job_id: str) -> None:
        with self._lock, self._db:
            self._db.execute("UPDATE jobs SET cancel_requested=1 WHERE id=?", (job_id,))

    def finish(
        self,
        job_id: str,
        status: str,
        *,
        progress: dict[str, Any] | None = None,
        summary: dict[str, Any] | None = None,
        plan_json: str | None = None,
        error: str | None = None,
    ) -> bool:
        """Move a job that is not finished yet to a final status; False if it already was."""
        with self._lock, self._db:
            cur = self._db.execute(
                "UPDATE jobs SET status=?, finished_at=?, progress=COALESCE(?, progress), "
                "summary=COALESCE(?, summary), plan=?, error=? "
                "WHERE id=? AND status IN ('queued', 'running')",
                (
                    status,
                    time.time(),
                    None if progress is None else json.dumps(progress),
                    None if summary is None else json.dumps(summary),
                    plan_json,
                    error,
                    job_id,
                ),
            )
            return cur.rowcount == 1

    # ------------------------------------------------------------------ reads

    def get(self, job_id: str, *, with_plan: bool = True) -> dict[str, Any] | None:
        cols = _JOB_COLUMNS + (", plan" if with_plan else "")
        with self._lock:
            row = self._db.execute(f"SELECT {cols} FROM jobs WHERE id=?", (job_id,)).fetchone()
        return None if row is None else _job(row)

    def scenario_of(self, job_id: str) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT scenario FROM jobs WHERE id=?", (job_id,)).fetchone()
        return None if row is None else row[0]

    def plan_json(self, job_id: str) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT plan FROM jobs WHERE id=?", (job_id,)).fetchone()
        return None if row is None else row[0]

    def list(self, *, status: str | None = None, limit: int = 50) -> list[dict[str, Any]]:
        where, params = ("WHERE status=?", [status]) if status else ("", [])
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs {where} ORDER BY seq DESC LIMIT ?",
                [*params, limit],
            ).fetchall()
        return [_job(r) for r in rows]

    def count(self, status: str) -> int:
        with self._lock:
            return int(
                self._db.execute("SELECT COUNT(*) FROM jobs WHERE status=?", (status,)).fetchone()[
                    0
                ]
            )

    def counts(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()
        return {r[0]: int(r[1]) for r in rows}

    def get_batch(self, batch_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute(
                "SELECT id, scenario_name, created_at, size FROM batches WHERE id=?", (batch_id,)
            ).fetchone()
            if row is None:
                return None
            items = self._db.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs WHERE batch_id=? ORDER BY batch_index",
                (batch_id,),
            ).fetchall()
        return {**dict(row), "items": [_job(r) for r in items]}


def _job(row: sqlite3.Row) -> dict[str, Any]:
    out = dict(row)
    out["overrides"] = json.loads(out["overrides"])
    out["progress"] = json.loads(out["progress"] or "{}")
    out["summary"] = json.loads(out["summary"] or "{}")
    out["cancel_requested"] = bool(out["cancel_requested"])
    out["scenario"] = out.pop("scenario_name")
    return out
