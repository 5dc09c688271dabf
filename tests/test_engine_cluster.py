"""The Dask engine against a real cluster: ``dask scheduler`` and two ``dask worker``
processes on loopback, ``prepush serve --cluster`` on them, and ``prepush sweep``'s own
embedded cluster; results equal under the same seeds, a worker killed mid-batch loses
and duplicates nothing, a server restarted mid-batch resumes its queue, a DELETE stops a
running task. Every process started here is stopped by its PID."""

from __future__ import annotations

import contextlib
import copy
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from conftest import (
    FINAL,
    LOOPBACK,
    QUICK,
    UNREACHABLE,
    free_port,
    wait_for_batch,
    wait_for_job,
)

BIN = Path(sys.executable).parent
SWEEP = {
    "grid": {"pusher_friction": [0.5, 0.6, 0.7, 0.8, 0.9], "grip_force": [9.0, 12.0]},
    "goals": [[0.005, 0.0, 0.0]],
    "trials": 10,
    "seed": 3,
    "time_limit": 30.0,
    "max_iterations": 400,
}
"""100 quick plans (1 mm to 5 mm slides of the high-friction square), each stopped by the
goal or by its iteration budget, never by the clock: the same seeds give the same plans."""
TIMING = {"planning_time_s", "history"}


@dataclass
class Cluster:
    address: str
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen]
    log_dir: Path

    def log(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-3000:] for p in self.log_dir.glob("*.log"))


def _spawn(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    with open(log, "ab") as f:
        return subprocess.Popen(
            cmd,
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env={**os.environ, **(env or {})},
        )


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _connected_workers(address: str) -> int:
    import distributed

    with distributed.Client(address, timeout=10) as client:
        return len(client.nthreads())


def start_worker(address: str, log_dir: Path, name: str) -> subprocess.Popen:
    cmd = [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny"]
    cmd += ["--host", LOOPBACK, "--no-dashboard", "--name", name]
    return _spawn(cmd, log_dir / f"{name}.log")


@contextlib.contextmanager
def dask_cluster(log_dir: Path, workers: int = 2):
    port = free_port()
    address = f"tcp://{LOOPBACK}:{port}"
    cmd = [str(BIN / "dask"), "scheduler", "--host", LOOPBACK, "--port", str(port)]
    scheduler = _spawn([*cmd, "--no-dashboard"], log_dir / "scheduler.log")
    cluster = Cluster(address, scheduler, [], log_dir)
    try:
        cluster.workers = [start_worker(address, log_dir, f"w{i}") for i in range(workers)]
        deadline = time.monotonic() + 90
        while True:
            with contextlib.suppress(Exception):
                if _connected_workers(address) == workers:
                    break
            assert time.monotonic() < deadline, f"the cluster did not come up:\n{cluster.log()}"
            time.sleep(0.5)
        yield cluster
    finally:
        for w in cluster.workers:
            _stop(w)
        _stop(scheduler)


@pytest.fixture
def cluster(tmp_path):
    log_dir = tmp_path / "dask"
    log_dir.mkdir()
    with dask_cluster(log_dir) as c:
        yield c


def _batch(api: httpx.Client, body: dict) -> dict:
    r = api.post("/api/batches", json={"scenario": QUICK, **body})
    assert r.status_code == 202, r.text
    return r.json()


def _without_timing(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in TIMING}


def _csv_rows(text: str) -> list[dict]:
    import csv
    import io

    return list(csv.DictReader(io.StringIO(text)))


def test_external_cluster_batch_equals_embedded_sweep(cluster, server_factory, tmp_path):
    """100 plans through `prepush serve --cluster` on `dask scheduler` + 2 `dask worker`,
    and the same sweep through `prepush sweep` on its embedded cluster: the same table
    (timings aside) and the same plans."""
    server = server_factory(tmp_path / "ext.db", extra_args=["--cluster", cluster.address])
    api = server.client()
    health = api.get("/api/health").json()
    assert health["workers"] == 2, health
    batch = _batch(api, SWEEP)
    assert batch["size"] == 100
    done = wait_for_batch(api, batch["id"])
    assert done["summary"]["by_status"] == {"done": 100}, done["summary"]

    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps(SWEEP["goals"]))
    out = tmp_path / "embedded.csv"
    cmd = [str(BIN / "prepush"), "sweep", QUICK, "--goals", str(goals), "--trials", "10"]
    cmd += ["--grid", "pusher_friction=0.5:0.9:5", "--grid", "grip_force=9,12", "--seed", "3"]
    cmd += ["--time-limit", "30", "--max-iterations", "400", "--workers", "2", "--out", str(out)]
    cmd += ["--quiet"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert run.returncode == 0, run.stderr[-3000:]

    served = _csv_rows(api.get(f"/api/batches/{batch['id']}/table").text)
    local = _csv_rows(out.read_text())
    assert len(served) == len(local) == 100
    strip = lambda r: {k: v for k, v in r.items() if k != "planning_time_s"}  # noqa: E731
    assert [strip(r) for r in served] == [strip(r) for r in local]
    # Seeds differ across trials, so the plans are not all one plan.
    assert len({r["iterations"] + r["tree_size"] + r["cost"] for r in local}) > 1

    # The plans themselves (every push, every pose), not only their summaries.
    for job_id in done["items"][::10]:
        plan = api.get(f"/api/plans/{job_id['job_id']}/plan").json()
        assert plan["found"]
        assert plan["seed"] == SWEEP["seed"] + job_id["index"] % 10


def _worker_mid_job(cluster: Cluster, api: httpx.Client, at_most: float) -> subprocess.Popen:
    """The `dask worker` process whose job (the scheduler's task ``plan-<job>-...``)
    started at most ``at_most`` s ago, once there is one: killed now, it dies mid-job,
    not between two (where Dask would have nothing to run again)."""
    import distributed

    deadline = time.monotonic() + 120
    with distributed.Client(cluster.address, timeout=10) as client:
        names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
        while True:
            for address, keys in client.processing().items():
                if len(keys) != 1 or not str(keys[0]).startswith("plan-"):
                    continue
                job = api.get(f"/api/plans/{str(keys[0])[5:].rsplit('-', 1)[0]}").json()
                started = job.get("started_at")
                if job.get("status") == "running" and time.time() - started < at_most:
                    return cluster.workers[int(str(names[address])[1:])]
            assert time.monotonic() < deadline, "no worker started a job"
            time.sleep(0.02)


def test_killed_worker_mid_batch_loses_nothing(cluster, server_factory, tmp_path):
    """SIGKILL one of the two `dask worker` processes while the batch runs: Dask runs its
    task again on the other, every job ends done exactly once."""
    server = server_factory(tmp_path / "kill.db", extra_args=["--cluster", cluster.address])
    api = server.client()
    body = {**UNREACHABLE, "time_limit": 0.6, "goals": [UNREACHABLE["goal"]] * 12}
    body.pop("goal")
    batch = _batch(api, body)
    # Kill a worker while both are busy and work is still queued: one whose job (0.6 s of
    # planning) started under 0.2 s ago.
    deadline = time.monotonic() + 120
    while True:
        s = api.get(f"/api/batches/{batch['id']}").json()["summary"]["by_status"]
        if s.get("running", 0) == 2 and s.get("done", 0) >= 1:
            break
        assert time.monotonic() < deadline, s
        time.sleep(0.05)
    victim = _worker_mid_job(cluster, api, at_most=0.2)
    victim.kill()
    victim.wait(10)
    done = wait_for_batch(api, batch["id"])
    assert done["summary"]["by_status"] == {"done": 12}, done["items"]
    with sqlite3.connect(server.db) as con:
        rows = con.execute(
            "SELECT batch_index, status, plan IS NOT NULL, attempts FROM jobs WHERE batch_id=?",
            (batch["id"],),
        ).fetchall()
    assert sorted(r[0] for r in rows) == list(range(12))  # none lost, none duplicated
    assert all(status == "done" and has_plan for _, status, has_plan, _ in rows)
    assert "attempt 2" in server.log()  # the lost task really ran again
    # ... and the store counts it: the killed worker's job ran twice, the others once.
    attempts = sorted(r[3] for r in rows)
    assert attempts[0] == 1 and attempts[-1] == 2, attempts
    again = [i for i in done["items"] if i["attempts"] == 2]
    assert again, done["items"]


def test_restarted_server_resumes_queued_work(cluster, server_factory, tmp_path):
    """Kill `prepush serve --cluster` mid-batch and start it again on the same store: the
    jobs it was running are marked interrupted, the queued ones run."""
    db = tmp_path / "restart.db"
    first = server_factory(db, extra_args=["--cluster", cluster.address])
    api = first.client()
    body = {**UNREACHABLE, "time_limit": 0.5, "goals": [UNREACHABLE["goal"]] * 8}
    body.pop("goal")
    batch = _batch(api, body)
    wait_for_job(api, batch["jobs"][0], statuses={"running"} | FINAL)
    first.kill()
    with sqlite3.connect(db) as con:
        queued = {
            r[0]
            for r in con.execute(
                "SELECT id FROM jobs WHERE batch_id=? AND status='queued'", (batch["id"],)
            )
        }
    assert queued, "the batch ended before the server was killed"

    second = server_factory(db, extra_args=["--cluster", cluster.address])
    api = second.client()
    done = wait_for_batch(api, batch["id"])
    by_id = {item["job_id"]: item for item in done["items"]}
    assert len(by_id) == 8
    assert all(by_id[j]["status"] == "done" for j in queued)
    assert {item["status"] for item in done["items"]} <= {"done", "interrupted"}


def test_a_task_whose_workers_keep_dying_fails_with_the_reason(tmp_path):
    """Dask's retry bound set to 0 (``distributed.scheduler.allowed-failures``): the worker
    killed under a running plan fails the job at once, saying why and how often."""
    import dask
    import distributed  # noqa: F401  (its defaults in dask.config before the override)

    from server.engine import Engine

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        engine = Engine.start(workers=1)
    try:
        started, done = [], []
        spec = copy.deepcopy(UNREACHABLE["scenario"])
        spec["goal"] = UNREACHABLE["goal"]
        spec["planner"]["time_limit"] = 60.0
        engine.submit(
            "doomed",
            json.dumps(spec),
            {},
            on_event=lambda m: started.append(m) if m["kind"] == "start" else None,
            on_done=done.append,
        )
        deadline = time.monotonic() + 60
        while not started:
            assert time.monotonic() < deadline, "the task did not start"
            time.sleep(0.05)
        os.kill(started[0]["pid"], signal.SIGKILL)
        while not done:
            assert time.monotonic() < deadline, "the task did not end"
            time.sleep(0.05)
        assert done[0].status == "failed"
        assert "died on each of its 1 attempts" in done[0].error, done[0].error
        assert "allowed-failures = 0" in done[0].error
    finally:
        engine.close()


def test_delete_stops_a_running_task(server_factory, tmp_path):
    """DELETE of a running plan: its worker is told at once and the task stops (the benchmark
    measures how fast; here, loosely, within the DELETE's own 2 s wait)."""
    server = server_factory(tmp_path / "cancel.db", env={"PREPUSH_WORKERS": "1"})
    api = server.client()
    r = api.post("/api/plans", json={**UNREACHABLE, "time_limit": 30.0})
    job_id = r.json()["id"]
    wait_for_job(api, job_id, statuses={"running"})
    time.sleep(0.3)
    t0 = time.monotonic()
    r = api.delete(f"/api/plans/{job_id}")
    elapsed = time.monotonic() - t0
    assert r.status_code == 200, r.text  # 202 would mean still running after 2 s
    job = r.json()
    assert job["status"] == "cancelled"
    assert job["plan"]["reason"] == "cancelled"
    assert elapsed < 2.0
    # The single worker is free again at once: the next plan starts and finishes.
    nxt = api.post("/api/plans", json={"scenario": QUICK, "time_limit": 20.0}).json()["id"]
    assert wait_for_job(api, nxt)["status"] == "done"
