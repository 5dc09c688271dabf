"""The job store survives restarts: finished jobs and plans unchanged, running jobs marked
interrupted, queued jobs run again, nothing silently lost."""

from __future__ import annotations

import signal
import sqlite3

from conftest import FINAL, QUICK, UNREACHABLE, wait_for_job

LONG = {**UNREACHABLE, "time_limit": 60.0}


def submit(client, **body) -> str:
    r = client.post("/api/plans", json={"scenario": QUICK, **body})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def test_restart_keeps_done_jobs_and_marks_interrupted(tmp_path, server_factory):
    db = tmp_path / "store.db"
    env = {"PREPUSH_WORKERS": "2"}
    first = server_factory(db, env=env)
    api = first.client()
    done_ids = [submit(api, seed=s, time_limit=20.0) for s in (1, 2)]
    done = {j: wait_for_job(api, j) for j in done_ids}
    assert all(job["status"] == "done" and job["plan"] for job in done.values())
    batch = api.post(
        "/api/batches", json={"scenario": QUICK, "goals": [[0.01, 0, 0]], "time_limit": 20.0}
    ).json()
    wait_for_job(api, batch["jobs"][0])
    batch_before = api.get(f"/api/batches/{batch['id']}").json()
    # Two long plans occupy both workers, a third waits in the queue; then the server dies.
    running = [submit(api, **LONG) for _ in range(2)]
    for j in running:
        wait_for_job(api, j, statuses={"running"})
    queued = submit(api, **LONG)
    assert api.get(f"/api/plans/{queued}").json()["status"] == "queued"
    first.kill()

    # The database is a WAL-mode SQLite file anyone can read.
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        count = con.execute("SELECT COUNT(*) FROM jobs").fetchone()[0]
    assert count == len(done_ids) + 1 + len(running) + 1

    second = server_factory(db, env=env)
    api = second.client()
    for job_id, before in done.items():
        assert api.get(f"/api/plans/{job_id}").json() == before
    assert api.get(f"/api/batches/{batch['id']}").json() == batch_before
    for job_id in running:
        job = api.get(f"/api/plans/{job_id}").json()
        assert job["status"] == "interrupted"
        assert "stopped" in job["error"]
        assert job["plan"] is None
    # The queued job was not lost: it runs on the new server.
    job = wait_for_job(api, queued, statuses={"running"} | FINAL)
    assert job["status"] == "running"
    # A graceful stop while it runs also marks it interrupted.
    # (uvicorn re-raises the signal after its graceful shutdown.)
    assert second.stop() in (0, -signal.SIGTERM)
    assert "Application shutdown complete" in second.log()
    third = server_factory(db, env=env)
    api = third.client()
    assert api.get(f"/api/plans/{queued}").json()["status"] == "interrupted"
    for job_id, before in done.items():
        assert api.get(f"/api/plans/{job_id}").json() == before
    statuses = {j["id"]: j["status"] for j in api.get("/api/plans").json()["jobs"]}
    assert len(statuses) == count
    assert set(statuses.values()) <= FINAL
