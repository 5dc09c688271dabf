"""Load check of ``prepush serve`` on loopback: many concurrent check requests and plan
submissions at once; throughput, latency percentiles, and that no job was lost. With
``--hostile`` a second run adds a hostile mix beside the same normal one (profiles past
the vertex cap and at it, full-size batches of an inline scenario with a long
description, huge and non-finite numbers, malformed bodies): /api/health and /api/check
percentiles under both, and the job store's size before and after each.

    .venv/bin/python benchmarks/load_check.py                 # starts its own server
    .venv/bin/python benchmarks/load_check.py --hostile --checks 1000 --plans 20
    .venv/bin/python benchmarks/load_check.py --url http://127.0.0.1:8000

Bounded in count and time (``--checks``, ``--plans``, ``--time-limit``, ``--deadline``).
Only loopback addresses are accepted. Exit status 1 if a job was lost, a request failed
with a 5xx or a transport error, or the deadline passed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlparse

import httpx
import numpy as np

LOOPBACK = {"127.0.0.1", "localhost", "::1"}
FINAL = {"done", "failed", "cancelled", "interrupted"}
QUICK = "square-prism-offset-high-friction"


def percentiles(samples: list[float]) -> dict[str, float | None]:
    if not samples:
        return {"n": 0, "p50_ms": None, "p95_ms": None, "p99_ms": None, "max_ms": None}
    a = np.asarray(samples) * 1e3
    return {
        "n": len(samples),
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p95_ms": round(float(np.percentile(a, 95)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
        "max_ms": round(float(a.max()), 2),
    }


class Recorder:
    def __init__(self) -> None:
        self.latency: dict[str, list[float]] = {}
        self.status: dict[str, dict[int, int]] = {}
        self.errors: list[str] = []

    async def call(self, client: httpx.AsyncClient, kind: str, method: str, url: str, **kw):
        t0 = time.perf_counter()
        try:
            r = await client.request(method, url, **kw)
        except httpx.HTTPError as exc:
            self.errors.append(f"{kind}: {type(exc).__name__}: {exc}")
            return None
        self.latency.setdefault(kind, []).append(time.perf_counter() - t0)
        counts = self.status.setdefault(kind, {})
        counts[r.status_code] = counts.get(r.status_code, 0) + 1
        return r


def check_bodies(n: int, rng: np.random.Generator) -> list[dict]:
    names = ["square-prism-offset-high-friction", "square-prism-offset-low-friction", "t-shape"]
    out = []
    for i in range(n):
        pose = [float(rng.uniform(-3e-3, 3e-3)), float(rng.uniform(-2e-3, 2e-3)), 0.0]
        motion = [float(v) for v in rng.normal(0, 5e-4, 3)]
        out.append({"scenario": names[i % len(names)], "pose": pose, "motion": motion})
    return out


def circle(n: int, r: float = 0.02) -> list[list[float]]:
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1).tolist()


def hostile_bodies(spec: dict, max_batch: int) -> list[tuple[str, str, bytes]]:
    """(kind, path, raw body) of the hostile mix, one round."""
    check = {"pose": [0, 0, 0], "motion": [1e-4, 0, 0]}
    big = {**spec, "object": {**spec["object"], "profile": circle(4000)}}
    ring = circle(1000)
    mid = [(ring[0][0] + ring[1][0]) / 2, (ring[0][1] + ring[1][1]) / 2]
    capped = {
        **spec,
        "object": {**spec["object"], "profile": ring},
        "fingers": {**spec["fingers"], "radius": 0.005},
        "pushers": [{"name": "p", "point": mid, "friction": 0.5}],
        "goal": [0.0, 0.0, 0.0],
    }
    wordy = {**spec, "description": "x" * 10_000}
    goals = [[0.0005 * (i % 20), 0.0, 0.0] for i in range(max_batch)]
    out = [
        ("profile 4000", "/api/check", {"scenario": big, **check}),
        ("profile 1000", "/api/check", {"scenario": capped, **check}),
        ("friction 1e300", "/api/check", {"scenario": QUICK, **check, "pusher_friction": 1e300}),
        ("rho 1e-300", "/api/check", {"scenario": {**spec, "planner": {"rho": 1e-300}}, **check}),
        (
            "big batch",
            "/api/batches",
            {"scenario": wordy, "goals": goals, "time_limit": 0.05, "max_iterations": 20},
        ),
    ]
    raw = [(k, path, json.dumps(b).encode()) for k, path, b in out]
    raw.append(("not utf-8", "/api/check", b'{"scenario": "\xff"}'))
    raw.append(("deep nesting", "/api/check", b"[" * 50_000))
    return raw


async def run_load(url: str, args, hostile: bool = False) -> dict:
    rec = Recorder()
    rng = np.random.default_rng(0)
    limits = httpx.Limits(max_connections=args.concurrency + 8)
    async with httpx.AsyncClient(base_url=url, timeout=60.0, limits=limits) as client:
        scenarios = (await client.get("/api/scenarios")).json()["scenarios"]
        names = [s["name"] for s in scenarios]
        bodies = check_bodies(args.checks, rng)
        queue: asyncio.Queue = asyncio.Queue()
        for b in bodies:
            queue.put_nowait(b)

        async def checker() -> None:
            while True:
                try:
                    body = queue.get_nowait()
                except asyncio.QueueEmpty:
                    return
                await rec.call(client, "check", "POST", "/api/check", json=body)

        job_ids: list[str] = []

        async def submitter() -> None:
            for i in range(args.plans):
                body = {
                    "scenario": names[i % len(names)],
                    "seed": i,
                    "time_limit": args.time_limit,
                }
                r = await rec.call(client, "submit", "POST", "/api/plans", json=body)
                if r is not None and r.status_code == 202:
                    job_ids.append(r.json()["id"])
                await asyncio.sleep(0)

        stop_probe = asyncio.Event()

        async def prober() -> None:
            # Is the server responsive while it plans and checks?
            while not stop_probe.is_set():
                await rec.call(client, "health", "GET", "/api/health")
                await asyncio.sleep(0.05)

        db_before = (await client.get("/api/health")).json().get("db_bytes")
        attackers = []
        if hostile:
            spec = (await client.get(f"/api/scenarios/{QUICK}")).json()
            max_batch = int((await client.get("/api/health")).json()["limits"]["max_batch"])
            mix = hostile_bodies(spec, max_batch)

            async def attacker(k: int) -> None:
                for i in range(args.hostile_rounds):
                    kind, path, raw = mix[(i + k) % len(mix)]
                    r = await rec.call(
                        client,
                        f"hostile {kind}",
                        "POST",
                        path,
                        content=raw,
                        headers={"content-type": "application/json"},
                    )
                    if r is not None and r.status_code == 202 and path == "/api/batches":
                        job_ids.extend(r.json()["jobs"])

            attackers = [attacker(k) for k in range(4)]

        t0 = time.perf_counter()
        probe = asyncio.create_task(prober())
        await asyncio.gather(submitter(), *(checker() for _ in range(args.concurrency)), *attackers)
        load_s = time.perf_counter() - t0

        # Wait for every plan to finish (bounded), polling their status.
        final: dict[str, dict] = {}
        deadline = t0 + args.deadline
        while len(final) < len(job_ids) and time.perf_counter() < deadline:
            for job_id in [j for j in job_ids if j not in final]:
                r = await rec.call(client, "status", "GET", f"/api/plans/{job_id}")
                if r is not None and r.status_code == 200 and r.json()["status"] in FINAL:
                    final[job_id] = r.json()
            await asyncio.sleep(0.2)
        total_s = time.perf_counter() - t0
        stop_probe.set()
        await probe
        missing = []
        for job_id in job_ids:
            if job_id not in final:
                r = await client.get(f"/api/plans/{job_id}")
                missing.append(
                    {
                        "id": job_id,
                        "status": r.json().get("status") if r.status_code == 200 else None,
                    }
                )
        lost = [m for m in missing if m["status"] is None]
        outcomes: dict[str, int] = {}
        for job in final.values():
            outcomes[job["status"]] = outcomes.get(job["status"], 0) + 1
        found = sum(1 for j in final.values() if j["summary"].get("found"))
        db_after = (await client.get("/api/health")).json().get("db_bytes")
        plan_times = [
            j["summary"]["planning_time_s"]
            for j in final.values()
            if j["summary"].get("planning_time_s") is not None
        ]
    n_checks = len(rec.latency.get("check", []))
    return {
        "url": url,
        "concurrency": args.concurrency,
        "checks": {
            "requests": n_checks,
            "throughput_rps": round(n_checks / load_s, 1) if load_s > 0 else None,
            "latency": percentiles(rec.latency.get("check", [])),
            "status": rec.status.get("check", {}),
        },
        "submissions": {
            "requests": len(rec.latency.get("submit", [])),
            "latency": percentiles(rec.latency.get("submit", [])),
            "status": rec.status.get("submit", {}),
        },
        "health_while_loaded": {
            "latency": percentiles(rec.latency.get("health", [])),
            "status": rec.status.get("health", {}),
        },
        "jobs": {
            "submitted": len(job_ids),
            "finished": len(final),
            "outcomes": outcomes,
            "found": found,
            "unfinished_at_deadline": len(missing) - len(lost),
            "lost": len(lost),
            "median_planning_time_s": (
                round(float(np.median(plan_times)), 4) if plan_times else None
            ),
        },
        "hostile": {
            kind.removeprefix("hostile "): {
                "latency": percentiles(rec.latency[kind]),
                "status": rec.status.get(kind, {}),
            }
            for kind in rec.latency
            if kind.startswith("hostile ")
        },
        "db_bytes": {"before": db_before, "after": db_after},
        "load_phase_s": round(load_s, 2),
        "total_s": round(total_s, 2),
        "transport_errors": rec.errors[:10],
        "server_errors": sum(
            n for kind in rec.status.values() for code, n in kind.items() if code >= 500
        ),
        "_job_ids": job_ids,
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(db: Path, workers: int | None, log: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    exe = Path(sys.executable).with_name("prepush")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "planner.cli"]
    cmd += ["serve", "--host", "127.0.0.1", "--port", str(port), "--db", str(db), "--no-scene"]
    env = {**os.environ, "PREPUSH_ACCESS_LOG": "0"}
    if workers:
        env["PREPUSH_WORKERS"] = str(workers)
    with open(log, "ab") as f:
        proc = subprocess.Popen(
            cmd, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            h = httpx.get(f"{url}/api/health", timeout=2).json()
            if h["workers_ready"] == h["workers"]:
                return proc, url
        except (httpx.HTTPError, KeyError, ValueError):
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"the server did not start; see {log}")


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--url", help="an already running server (loopback only)")
    p.add_argument("--checks", type=int, default=2000, help="check requests (default 2000)")
    p.add_argument("--concurrency", type=int, default=32, help="concurrent check clients")
    p.add_argument("--plans", type=int, default=40, help="plan submissions (default 40)")
    p.add_argument("--time-limit", type=float, default=0.5, help="budget per plan, s")
    p.add_argument("--deadline", type=float, default=180.0, help="give up after this, s")
    p.add_argument("--workers", type=int, help="planner processes of the server started")
    p.add_argument("--json", metavar="FILE", help="write the report as JSON")
    p.add_argument(
        "--hostile", action="store_true", help="a second run with the hostile mix beside"
    )
    p.add_argument(
        "--hostile-rounds", type=int, default=20, help="hostile requests per attacker (4 of them)"
    )
    args = p.parse_args(argv)
    if not (0 < args.checks <= 100_000 and 0 <= args.plans <= 2_000):
        p.error("--checks must be 1..100000 and --plans 0..2000")

    proc = None
    tmp = None
    db = None
    if args.url:
        host = urlparse(args.url).hostname
        if host not in LOOPBACK:
            p.error(f"--url must be a loopback address, not {host!r}")
        url = args.url.rstrip("/")
    else:
        tmp = tempfile.TemporaryDirectory(prefix="prepush-load-")
        db = Path(tmp.name) / "load.db"
        proc, url = start_server(db, args.workers, Path(tmp.name) / "server.log")
    try:
        reports = {"normal": asyncio.run(run_load(url, args))}
        if args.hostile:
            reports["hostile"] = asyncio.run(run_load(url, args, hostile=True))
        if db is not None:
            # Every job the server accepted is in the database.
            with sqlite3.connect(db) as con:
                ids = {r[0] for r in con.execute("SELECT id FROM jobs")}
            for report in reports.values():
                report["jobs"]["in_database"] = len(ids & set(report["_job_ids"]))
                report["jobs"]["lost"] += (
                    report["jobs"]["submitted"] - report["jobs"]["in_database"]
                )
    finally:
        if proc is not None:
            stop_server(proc)
        if tmp is not None:
            tmp.cleanup()
    bad = False
    for name, report in reports.items():
        report.pop("_job_ids")
        print(f"== {name} mix")
        bad |= print_report(report)
    if args.json:
        Path(args.json).write_text(json.dumps(reports, indent=1))
    return 1 if bad else 0


def print_report(report: dict) -> bool:
    c, s, h, j = (
        report["checks"],
        report["submissions"],
        report["health_while_loaded"],
        report["jobs"],
    )
    print(f"server {report['url']}  concurrency {report['concurrency']}")
    print(
        f"check:   {c['requests']} requests, {c['throughput_rps']} req/s, "
        f"p50 {c['latency']['p50_ms']} ms, p95 {c['latency']['p95_ms']} ms, "
        f"p99 {c['latency']['p99_ms']} ms, status {c['status']}"
    )
    print(
        f"submit:  {s['requests']} plans, p50 {s['latency']['p50_ms']} ms, "
        f"p95 {s['latency']['p95_ms']} ms, p99 {s['latency']['p99_ms']} ms, status {s['status']}"
    )
    print(
        f"health (while loaded): p50 {h['latency']['p50_ms']} ms, p95 {h['latency']['p95_ms']} "
        f"ms, p99 {h['latency']['p99_ms']} ms, max {h['latency']['max_ms']} ms"
    )
    for kind, v in report["hostile"].items():
        print(
            f"hostile {kind:15s} n {v['latency']['n']:4d}  p50 {v['latency']['p50_ms']} ms  "
            f"p99 {v['latency']['p99_ms']} ms  status {v['status']}"
        )
    db = report["db_bytes"]
    print(f"db size: {db['before']} -> {db['after']} bytes")
    print(
        f"jobs:    {j['submitted']} submitted, {j['finished']} finished {j['outcomes']}, "
        f"{j['found']} found, {j['unfinished_at_deadline']} unfinished, lost = {j['lost']}"
        + (f", {j['in_database']} in the database" if "in_database" in j else "")
    )
    print(
        f"time:    load phase {report['load_phase_s']} s, total {report['total_s']} s; "
        f"5xx {report['server_errors']}, transport errors {len(report['transport_errors'])}"
    )
    bad = j["lost"] or report["server_errors"] or report["transport_errors"]
    return bool(bad or j["unfinished_at_deadline"])


if __name__ == "__main__":
    sys.exit(main())
