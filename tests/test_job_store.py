"""The job store's schema: scenarios stored once, plans without a copy, retention that
never touches queued or running jobs, DELETE that purges, and schema-1 files migrated."""

from __future__ import annotations

import json
import sqlite3
import time

from conftest import QUICK

from planner.scenario import load_scenario
from server.jobs import SCHEMA_VERSION, JobStore

DOC = load_scenario(QUICK).spec.model_dump_json()


def row(job_id: str, **extra) -> dict:
    return {
        "id": job_id,
        "scenario_name": QUICK,
        "base": DOC,
        "changes": {"goal": [0.01, 0.0, 0.0]},
        "overrides": {"goal": [0.01, 0.0, 0.0]},
        "time_limit": 1.0,
        "created_at": time.time(),
        **extra,
    }


def plan_for(store: JobStore, job_id: str) -> str:
    scenario = json.loads(store.scenario_of(job_id))
    return json.dumps({"found": True, "scenario": scenario, "pushes": []})


def test_a_scenario_is_stored_once_and_plans_without_it(tmp_path):
    store = JobStore(tmp_path / "jobs.db")
    store.insert_jobs([row(f"j{i}") for i in range(50)])
    for i in range(50):
        store.finish(f"j{i}", "done", plan_json=plan_for(store, f"j{i}"))
    con = sqlite3.connect(tmp_path / "jobs.db")
    assert con.execute("SELECT COUNT(*) FROM scenarios").fetchone()[0] == 1
    stored = con.execute("SELECT plan FROM jobs WHERE id='j3'").fetchone()[0]
    assert json.loads(stored)["scenario"] is None
    # Read back whole, the job's overrides applied.
    plan = json.loads(store.plan_json("j3"))
    assert plan["scenario"]["goal"] == [0.01, 0.0, 0.0]
    assert plan["scenario"]["pushers"] == json.loads(DOC)["pushers"]
    assert json.loads(store.get("j3")["plan"]) == plan


def test_retention_deletes_old_and_excess_finished_jobs_only(tmp_path):
    store = JobStore(tmp_path / "jobs.db")
    store.insert_jobs([row(f"j{i}") for i in range(10)])
    for i in range(6):
        store.finish(f"j{i}", "done", plan_json=plan_for(store, f"j{i}"))
    store.mark_running("j6")  # j6 running, j7..j9 queued
    day = 86400.0
    # Nothing is older than 30 days yet.
    assert store.purge(keep_days=30, max_jobs=None) == 0
    # 40 days on: every finished job goes, the running and queued ones stay.
    assert store.purge(keep_days=30, max_jobs=None, now=time.time() + 40 * day) == 6
    assert {j["id"] for j in store.list(limit=100)} == {"j6", "j7", "j8", "j9"}
    # A cap below the open jobs deletes none of them.
    assert store.purge(keep_days=None, max_jobs=1) == 0
    # The oldest finished first.
    store.insert_jobs([row("k1"), row("k2")])
    store.mark_running("k1")
    store.finish("k1", "done")
    time.sleep(0.01)
    store.mark_running("k2")
    store.finish("k2", "failed", error="x")
    assert store.purge(keep_days=None, max_jobs=5) == 1
    assert store.get("k1") is None and store.get("k2") is not None


def test_delete_purges_a_finished_job_and_what_only_it_used(tmp_path):
    store = JobStore(tmp_path / "jobs.db")
    store.insert_jobs([row("a"), row("b", base=DOC.replace(QUICK, "other"))])
    assert not store.delete("a")  # queued: not deleted
    store.finish("a", "cancelled")
    assert store.delete("a") and store.get("a") is None
    con = sqlite3.connect(tmp_path / "jobs.db")
    assert con.execute("SELECT COUNT(*) FROM scenarios").fetchone()[0] == 1
    assert store.size_bytes() > 0


_SCHEMA_1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
INSERT INTO meta VALUES ('schema', '1');
CREATE TABLE jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, batch_id TEXT,
    batch_index INTEGER, status TEXT NOT NULL, scenario_name TEXT NOT NULL,
    scenario TEXT NOT NULL, overrides TEXT NOT NULL, time_limit REAL NOT NULL,
    created_at REAL NOT NULL, started_at REAL, finished_at REAL, progress TEXT,
    summary TEXT, plan TEXT, error TEXT, cancel_requested INTEGER NOT NULL DEFAULT 0);
CREATE TABLE batches (id TEXT PRIMARY KEY, scenario_name TEXT NOT NULL,
    created_at REAL NOT NULL, size INTEGER NOT NULL, request TEXT NOT NULL);
"""


def test_a_schema_1_file_is_migrated(tmp_path):
    db = tmp_path / "old.db"
    con = sqlite3.connect(db)
    con.executescript(_SCHEMA_1)
    plan = json.dumps({"found": True, "scenario": json.loads(DOC), "pushes": []})
    request = json.dumps({"scenario": json.loads(DOC), "goals": [[0.01, 0, 0]]})
    con.execute("INSERT INTO batches VALUES ('b', ?, 1.0, 2, ?)", (QUICK, request))
    for i in range(2):
        con.execute(
            "INSERT INTO jobs (id, batch_id, batch_index, status, scenario_name, scenario, "
            "overrides, time_limit, created_at, finished_at, progress, summary, plan) "
            "VALUES (?, 'b', ?, 'done', ?, ?, '{}', 1.0, 1.0, 2.0, '{}', '{}', ?)",
            (f"j{i}", i, QUICK, DOC, plan),
        )
    con.commit()
    con.close()
    store = JobStore(db)
    assert json.loads(store.plan_json("j1")) == json.loads(plan)
    assert store.scenario_of("j0") == DOC
    assert store.get_batch("b")["size"] == 2
    store.close()
    con = sqlite3.connect(db)
    assert con.execute("SELECT value FROM meta WHERE key='schema'").fetchone()[0] == str(
        SCHEMA_VERSION
    )
    columns = {r[1] for r in con.execute("PRAGMA table_info(jobs)")}
    assert "scenario" not in columns and "scenario_hash" in columns
    assert con.execute("SELECT COUNT(*) FROM scenarios").fetchone()[0] == 1
    assert con.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental
    assert len(con.execute("SELECT request FROM batches").fetchone()[0]) < 200


def test_a_schema_2_file_gets_attempts_and_keeps_every_job(tmp_path):
    db = tmp_path / "v2.db"
    store = JobStore(db)
    store.insert_jobs([row("done"), row("queued"), row("running")])
    store.finish("done", "done", plan_json=plan_for(store, "done"))
    store.mark_running("running")
    store.close()
    con = sqlite3.connect(db)  # back to schema 2: no attempts column
    con.execute("ALTER TABLE jobs DROP COLUMN attempts")
    con.execute("UPDATE meta SET value='2' WHERE key='schema'")
    con.commit()
    con.close()

    store = JobStore(db)
    assert {j["id"]: j["status"] for j in store.list()} == {
        "done": "done",
        "queued": "queued",
        "running": "running",
    }
    assert json.loads(store.plan_json("done"))["found"] is True
    assert {j["attempts"] for j in store.list()} == {0}  # not known before schema 3
    store.mark_running("queued")
    store.mark_running("queued", attempt=2)  # its worker died; Dask ran it again
    job = store.get("queued")
    assert (job["status"], job["attempts"]) == ("running", 2)
    assert store.finish("queued", "done") and not store.finish("queued", "failed")
    store.close()
    con = sqlite3.connect(db)
    assert con.execute("SELECT value FROM meta WHERE key='schema'").fetchone()[0] == "3"
