"""The durable job store: planning jobs and batches in one SQLite file (WAL mode).

Every state change is committed as it happens (queued, running, progress now and then,
done/failed/cancelled), so a restart finds finished jobs and their plans unchanged. On
opening, jobs left ``running`` by a previous process are marked ``interrupted``; jobs still
``queued`` stay queued and the job manager runs them again.

Storage grows with what users keep, not with what they send:

- a scenario document is stored once, content-addressed (``scenarios``, by SHA-256); a job
  keeps its hash and the few changes its overrides make (``scenario_changes``), so a batch
  of 200 goals stores its scenario once;
- a plan is stored without its scenario (the job's own, put back when it is read);
- :meth:`JobStore.purge` deletes finished jobs older than ``keep_days`` and the oldest
  finished ones beyond ``max_jobs`` (never a queued or running job), then what no job uses
  any more; :meth:`JobStore.delete` removes one finished job. Freed pages go back to the
  file (``auto_vacuum = INCREMENTAL``).

Older files are migrated when opened, keeping every stored job: schema 1 (a scenario
copy in every job and plan) and schema 2 (no ``attempts`` count).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from planner.scenario import merge_changes

SCHEMA_VERSION = 3


def scenario_doc(base: str, changes: dict[str, Any]) -> str:
    """A job's scenario document (JSON text): the stored ``base`` with its ``changes``
    (a batch row's or sweep cell's overrides, :func:`planner.scenario.merge_changes`)."""
    if not changes:
        return base
    doc = json.loads(base)
    merge_changes(doc, changes)
    return json.dumps(doc, separators=(",", ":"))


_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    batch_id TEXT,
    batch_index INTEGER,
    status TEXT NOT NULL,
    scenario_name TEXT NOT NULL,
    scenario_hash TEXT NOT NULL,
    scenario_changes TEXT NOT NULL DEFAULT '{}',
    overrides TEXT NOT NULL,
    time_limit REAL NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    progress TEXT,
    summary TEXT,
    plan TEXT,
    error TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
CREATE INDEX IF NOT EXISTS jobs_batch ON jobs (batch_id, batch_index);
CREATE INDEX IF NOT EXISTS jobs_finished ON jobs (finished_at);
CREATE TABLE IF NOT EXISTS batches (
    id TEXT PRIMARY KEY,
    scenario_name TEXT NOT NULL,
    created_at REAL NOT NULL,
    size INTEGER NOT NULL,
    request TEXT NOT NULL,
    scenario_hash TEXT
);
CREATE TABLE IF NOT EXISTS scenarios (hash TEXT PRIMARY KEY, doc TEXT NOT NULL);
"""

FINISHED = ("done", "failed", "cancelled", "interrupted", "refused")
"""The final statuses: "refused" is a batch item never queued, its start or goal one the grasp
cannot keep (:func:`server.models.prepare_rows`)."""

INTERRUPTED_MESSAGE = "the server stopped while this plan was running"

_JOB_COLUMNS = (
    "id, batch_id, batch_index, status, scenario_name, overrides, time_limit, created_at, "
    "started_at, finished_at, progress, summary, error, cancel_requested, attempts"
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
            fresh = not self._db.execute(
                "SELECT name FROM sqlite_master WHERE name='jobs'"
            ).fetchone()
            if fresh:  # must precede the first table; old files get it when migrated
                self._db.execute("PRAGMA auto_vacuum=INCREMENTAL")
            version = SCHEMA_VERSION
            if not fresh:
                self._db.execute(
                    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
                )
                row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                version = int(row[0]) if row else 1
            if version > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{path}: job store schema {version} is newer than this server's "
                    f"({SCHEMA_VERSION})"
                )
            if version < 2:
                self._migrate_to_2()
            if version < 3:
                self._migrate_to_3()
            self._db.executescript(_SCHEMA)
            self._db.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES ('schema', ?)",
                (str(SCHEMA_VERSION),),
            )

    def _migrate_to_2(self) -> None:
        """Schema 1 kept a scenario copy in every job and plan: one content-addressed
        copy now, plans without theirs; the file then compacts itself (VACUUM)."""
        db = self._db
        db.execute("BEGIN")
        try:
            db.execute("CREATE TABLE IF NOT EXISTS scenarios (hash TEXT PRIMARY KEY, doc TEXT)")
            db.execute("ALTER TABLE jobs ADD COLUMN scenario_hash TEXT NOT NULL DEFAULT ''")
            db.execute("ALTER TABLE jobs ADD COLUMN scenario_changes TEXT NOT NULL DEFAULT '{}'")
            db.execute("ALTER TABLE batches ADD COLUMN scenario_hash TEXT")
            rows = db.execute("SELECT id, scenario, plan FROM jobs").fetchall()
            for job_id, doc, plan in rows:
                digest = self._put_scenario(doc)
                db.execute(
                    "UPDATE jobs SET scenario_hash=?, plan=? WHERE id=?",
                    (digest, _without_scenario(plan), job_id),
                )
            for batch_id, text in db.execute("SELECT id, request FROM batches").fetchall():
                request = json.loads(text)
                if isinstance(request.get("scenario"), dict):  # its jobs have it
                    text = json.dumps(request["scenario"])
                    digest = hashlib.sha256(text.encode()).hexdigest()
                    request["scenario"] = {"sha256": digest}
                    db.execute(
                        "UPDATE batches SET request=?, scenario_hash=? WHERE id=?",
                        (json.dumps(request), digest, batch_id),
                    )
            db.execute("ALTER TABLE jobs DROP COLUMN scenario")
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise
        db.execute("PRAGMA auto_vacuum=INCREMENTAL")
        db.execute("VACUUM")

    def _migrate_to_3(self) -> None:
        """Schema 3 counts each job's attempts (a task lost with its worker runs again):
        one column, 0 for the jobs stored before it."""
        columns = {r[1] for r in self._db.execute("PRAGMA table_info(jobs)")}
        if "attempts" not in columns:
            self._db.execute("ALTER TABLE jobs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0")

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

    def _put_scenario(self, doc: str) -> str:
        """Store a scenario document once (by its SHA-256); its hash. Lock held."""
        digest = hashlib.sha256(doc.encode()).hexdigest()
        self._db.execute("INSERT OR IGNORE INTO scenarios (hash, doc) VALUES (?, ?)", (digest, doc))
        return digest

    def insert_jobs(self, jobs: Iterable[dict[str, Any]], batch: dict[str, Any] | None = None):
        """Insert queued jobs (and their batch) in one transaction. A job gives its
        scenario as ``base`` (a document) and ``changes`` (merged on top), or as
        ``scenario`` (the whole document); one with ``status`` "refused" (and its
        ``error``) goes in finished."""
        with self._lock, self._db:
            hashes: dict[str, str] = {}

            def put(doc: str) -> str:
                if doc not in hashes:
                    hashes[doc] = self._put_scenario(doc)
                return hashes[doc]

            rows = []
            for job in jobs:
                doc = job.get("base", job.get("scenario"))
                rows.append(
                    {
                        "batch_id": None,
                        "batch_index": None,
                        "status": "queued",
                        "error": None,
                        **{k: v for k, v in job.items() if k not in ("base", "scenario")},
                        "scenario_hash": put(doc),
                        "scenario_changes": json.dumps(job.get("changes") or {}),
                        "overrides": json.dumps(job["overrides"]),
                    }
                )
            if batch is not None:
                request = dict(batch["request"])
                digest = None
                if isinstance(request.get("scenario"), dict):  # inline: stored once, above
                    digest = rows[0]["scenario_hash"] if rows else None
                    request["scenario"] = {"sha256": digest}
                self._db.execute(
                    "INSERT INTO batches (id, scenario_name, created_at, size, request, "
                    "scenario_hash) VALUES (:id, :scenario_name, :created_at, :size, "
                    ":request, :scenario_hash)",
                    {**batch, "request": json.dumps(request), "scenario_hash": digest},
                )
            for row in rows:
                row["finished_at"] = None if row["status"] == "queued" else row["created_at"]
            self._db.executemany(
                "INSERT INTO jobs (id, batch_id, batch_index, status, scenario_name, "
                "scenario_hash, scenario_changes, overrides, time_limit, created_at, "
                "finished_at, progress, summary, error) VALUES (:id, :batch_id, :batch_index, "
                ":status, :scenario_name, :scenario_hash, :scenario_changes, :overrides, "
                ":time_limit, :created_at, :finished_at, '{}', '{}', :error)",
                rows,
            )

    def mark_running(self, job_id: str, attempt: int = 1) -> None:
        """The job's task started (``attempt``: 1, then 2... when Dask runs it again
        after its worker was lost)."""
        with self._lock, self._db:
            self._db.execute(
                "UPDATE jobs SET status='running', started_at=COALESCE(started_at, ?), "
                "attempts=? WHERE id=? AND status IN ('queued', 'running')",
                (time.time(), attempt, job_id),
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
                    _without_scenario(plan_json),
                    error,
                    job_id,
                ),
            )
            return cur.rowcount == 1

    # ------------------------------------------------------------------ reads

    def get(self, job_id: str, *, with_plan: bool = True) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs WHERE id=?", (job_id,)
            ).fetchone()
        if row is None:
            return None
        job = _job(row)
        if with_plan:
            job["plan"] = self.plan_json(job_id)
        return job

    def scenario_of(self, job_id: str) -> str | None:
        """The job's scenario document (JSON text), its overrides applied."""
        with self._lock:
            row = self._db.execute(
                "SELECT s.doc, j.scenario_changes FROM jobs j JOIN scenarios s "
                "ON s.hash = j.scenario_hash WHERE j.id=?",
                (job_id,),
            ).fetchone()
        if row is None:
            return None
        return scenario_doc(row[0], json.loads(row[1] or "{}"))

    def plan_json(self, job_id: str) -> str | None:
        """The plan document (JSON text) with its scenario, None before there is one."""
        with self._lock:
            row = self._db.execute("SELECT plan FROM jobs WHERE id=?", (job_id,)).fetchone()
        if row is None or row[0] is None:
            return None
        plan = json.loads(row[0])
        if plan.get("scenario") is None:
            scenario = self.scenario_of(job_id)
            plan["scenario"] = None if scenario is None else json.loads(scenario)
        return json.dumps(plan, separators=(",", ":"))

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
                "SELECT id, scenario_name, created_at, size, request FROM batches WHERE id=?",
                (batch_id,),
            ).fetchone()
            if row is None:
                return None
            items = self._db.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs WHERE batch_id=? ORDER BY batch_index",
                (batch_id,),
            ).fetchall()
        out = dict(row)
        out["request"] = json.loads(out["request"])
        return {**out, "items": [_job(r) for r in items]}

    def list_batches(self, limit: int = 20) -> list[dict[str, Any]]:
        """The most recent batches first, with their items' counts by status."""
        with self._lock:
            rows = self._db.execute(
                "SELECT b.id, b.scenario_name, b.created_at, b.size, "
                f"SUM(j.status IN {FINISHED}) AS finished, "
                "SUM(j.status = 'done' AND json_extract(j.summary, '$.found')) AS found "
                "FROM batches b LEFT JOIN jobs j ON j.batch_id = b.id "
                "GROUP BY b.id ORDER BY b.created_at DESC LIMIT ?",
                (limit,),
            ).fetchall()
        return [
            {**dict(r), "finished": int(r["finished"] or 0), "found": int(r["found"] or 0)}
            for r in rows
        ]

    # ------------------------------------------------------------------ retention

    def delete(self, job_id: str) -> bool:
        """Remove a finished job (and what only it used); False if there is no such
        finished job."""
        with self._lock, self._db:
            cur = self._db.execute(
                f"DELETE FROM jobs WHERE id=? AND status IN {FINISHED}", (job_id,)
            )
            gone = cur.rowcount == 1
            if gone:
                self._sweep()
        if gone:
            self._compact()
        return gone

    def delete_batch(self, batch_id: str) -> bool:
        """Remove a batch whose jobs are all finished, with them; False otherwise."""
        with self._lock, self._db:
            open_jobs = self._db.execute(
                f"SELECT COUNT(*) FROM jobs WHERE batch_id=? AND status NOT IN {FINISHED}",
                (batch_id,),
            ).fetchone()[0]
            if open_jobs:
                return False
            self._db.execute("DELETE FROM jobs WHERE batch_id=?", (batch_id,))
            gone = self._db.execute("DELETE FROM batches WHERE id=?", (batch_id,)).rowcount
            self._sweep()
        self._compact()
        return gone == 1

    def purge(
        self, *, keep_days: float | None, max_jobs: int | None, now: float | None = None
    ) -> int:
        """Delete finished jobs older than ``keep_days``, then the oldest finished ones
        while more than ``max_jobs`` jobs are stored; never a queued or running job.
        Returns how many jobs were deleted."""
        now = time.time() if now is None else now
        deleted = 0
        with self._lock, self._db:
            if keep_days is not None:
                deleted += self._db.execute(
                    f"DELETE FROM jobs WHERE status IN {FINISHED} AND finished_at < ?",
                    (now - keep_days * 86400.0,),
                ).rowcount
            if max_jobs is not None:
                total = self._db.execute("SELECT COUNT(*) FROM jobs").fetchone()[0]
                if total > max_jobs:
                    deleted += self._db.execute(
                        f"DELETE FROM jobs WHERE seq IN (SELECT seq FROM jobs WHERE status IN "
                        f"{FINISHED} ORDER BY finished_at, seq LIMIT ?)",
                        (total - max_jobs,),
                    ).rowcount
            if deleted:
                self._sweep()
        if deleted:
            self._compact()
        return deleted

    def _sweep(self) -> None:
        """Batches and scenarios no job uses any more. Lock held, in a transaction."""
        self._db.execute(
            "DELETE FROM batches WHERE NOT EXISTS (SELECT 1 FROM jobs WHERE batch_id = batches.id)"
        )
        self._db.execute(
            "DELETE FROM scenarios WHERE NOT EXISTS "
            "(SELECT 1 FROM jobs WHERE scenario_hash = scenarios.hash)"
        )

    def _compact(self) -> None:
        with self._lock:
            self._db.execute("PRAGMA incremental_vacuum")

    def size_bytes(self) -> int:
        """Bytes on disk: the database file and its write-ahead log."""
        if str(self.path) == ":memory:":
            with self._lock:
                pages = self._db.execute("PRAGMA page_count").fetchone()[0]
                size = self._db.execute("PRAGMA page_size").fetchone()[0]
            return int(pages * size)
        total = 0
        for suffix in ("", "-wal"):
            try:
                total += Path(str(self.path) + suffix).stat().st_size
            except OSError:
                pass
        return total


def _without_scenario(plan_json: str | None) -> str | None:
    """A plan document with its scenario left out (the job has it)."""
    if plan_json is None:
        return None
    plan = json.loads(plan_json)
    if "scenario" in plan:
        plan["scenario"] = None
    return json.dumps(plan, separators=(",", ":"))


def _job(row: sqlite3.Row) -> dict[str, Any]:
    out = dict(row)
    out["overrides"] = json.loads(out["overrides"])
    out["progress"] = json.loads(out["progress"] or "{}")
    out["summary"] = json.loads(out["summary"] or "{}")
    out["cancel_requested"] = bool(out["cancel_requested"])
    out["scenario"] = out.pop("scenario_name")
    return out
