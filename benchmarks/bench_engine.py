"""Per-job overhead of the job manager, and the live scene's re-plan latency.

    .venv/bin/python benchmarks/bench_engine.py [--jobs 40] [--cancels 10] [--replans 20]

- **Per-job overhead**: one :class:`server.workers.JobManager` with one worker runs
  ``--jobs`` trivial plans (a 1 mm slide of the quick built-in, a few ms of planning) one
  after the other; for each it times submit -> running event -> done event and subtracts
  the plan's own ``planning_time_s``. The remainder is what the engine costs per job.
- **Cancel**: ``--cancels`` times, a running plan is cancelled; the time from ``cancel``
  until its job has finished as cancelled (the task stopped and its partial plan came back).
- **Scene re-plan**: the scene's default scenario re-planned ``--replans`` times, stopping
  at the first plan as the scene does, timed from submit to the finished plan: through
  the scene's own process (``server.scene_worker.PlanWorker``) and, alternately, as one
  task on the Dask engine (one worker), so that both see the same load.

Medians (and p90) in milliseconds. The same script ran on the commit before the engine
changed, so the two can be compared side by side (see the README).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import queue
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from planner.scenario import load_scenario

QUICK = "square-prism-offset-high-friction"
TRIVIAL = {"goal": [0.001, 0.0, 0.0], "time_limit": 2.0}


def _stats(values: list[float]) -> dict[str, float]:
    values = sorted(values)
    return {
        "median_ms": 1e3 * statistics.median(values),
        "p90_ms": 1e3 * values[int(0.9 * (len(values) - 1))],
        "n": len(values),
    }


async def job_overhead(jobs: int) -> dict[str, dict[str, float]]:
    from server.jobs import JobStore
    from server.workers import JobManager

    with tempfile.TemporaryDirectory() as tmp:
        store = JobStore(Path(tmp) / "bench.db")
        manager = JobManager(store, workers=1)
        await manager.start()
        try:
            scenario = load_scenario(QUICK)
            # Warm the worker (imports, first model build).
            await manager.wait(manager.submit(scenario, TRIVIAL), timeout=60)
            to_start, to_done, overhead = [], [], []
            for _ in range(jobs):
                t0 = time.perf_counter()
                job_id = manager.submit(scenario, TRIVIAL)
                sub = manager.subscribe(job_id)
                started = None
                async for ev in sub:
                    running = ev["event"] == "running" or (
                        ev["event"] == "status" and ev["data"]["status"] == "running"
                    )
                    if running and started is None:
                        started = time.perf_counter()
                t1 = time.perf_counter()
                job = manager.get(job_id)
                assert job["status"] == "done", job
                to_start.append((started or t1) - t0)
                to_done.append(t1 - t0)
                overhead.append(t1 - t0 - job["plan"]["planning_time_s"])
        finally:
            await manager.stop()
            store.close()
    return {
        "submit_to_running": _stats(to_start),
        "submit_to_done": _stats(to_done),
        "overhead": _stats(overhead),
    }


UNREACHABLE_GOAL = [0.02, 0.0, 0.0]


async def cancel_latency(cancels: int) -> dict[str, dict[str, float]]:
    """A running plan (a goal the bottom pusher alone cannot reach, 30 s budget) is
    cancelled; the time from ``cancel`` to its job finishing as cancelled."""
    from server.jobs import JobStore
    from server.workers import JobManager

    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["pushers"] = [p for p in spec["pushers"] if p["name"] == "bottom"]
    from planner.scenario import parse_scenario

    scenario = parse_scenario(json.dumps(spec))
    with tempfile.TemporaryDirectory() as tmp:
        store = JobStore(Path(tmp) / "bench.db")
        manager = JobManager(store, workers=1)
        await manager.start()
        try:
            times = []
            for _ in range(cancels):
                job_id = manager.submit(scenario, {"goal": UNREACHABLE_GOAL, "time_limit": 30.0})
                while manager.get(job_id, with_plan=False)["status"] != "running":
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.3)
                t0 = time.perf_counter()
                manager.cancel(job_id)
                assert await manager.wait(job_id, timeout=30)
                times.append(time.perf_counter() - t0)
                assert manager.get(job_id, with_plan=False)["status"] == "cancelled"
        finally:
            await manager.stop()
            store.close()
    return {"cancel_to_stopped": _stats(times)}


def scene_replan(replans: int) -> dict:
    """The scene's re-plan through its own process (``PlanWorker``) and the same plan as
    a task on the Dask engine (one worker), alternately, so both see the same load."""
    from server.scene_worker import PlanWorker

    events: queue.Queue = queue.Queue()
    worker = PlanWorker(events.put)
    engine = None
    try:
        from server.engine import Engine
    except ImportError:  # the commit before the engine
        Engine = None
    if Engine is not None:
        engine = Engine.start(workers=1)
    scenario_json = load_scenario(QUICK).to_json()

    def via_worker() -> tuple[float, float]:
        t0 = time.perf_counter()
        job = worker.submit(scenario_json, {"first_plan": True})
        while True:
            msg = events.get(timeout=60)
            if msg[1] == job and msg[0] in ("done", "error"):
                break
        assert msg[0] == "done", msg
        return time.perf_counter() - t0, json.loads(msg[2]["plan"])["planning_time_s"]

    def via_engine(k: int) -> tuple[float, float]:
        done: queue.Queue = queue.Queue()
        t0 = time.perf_counter()
        engine.submit(
            f"bench-{os.getpid()}-{k}",
            scenario_json,
            {"first_plan": True, "progress_interval": 0.05},
            on_event=lambda msg: None,
            on_done=done.put,
        )
        out = done.get(timeout=60)
        assert out.status == "done", out
        return time.perf_counter() - t0, json.loads(out.result["plan"])["planning_time_s"]

    rows: dict[str, list[tuple[float, float]]] = {"worker": [], "engine": []}
    try:
        for k in range(replans + 1):
            w = via_worker()
            e = via_engine(k) if engine is not None else None
            if k == 0:
                continue  # warm-up
            rows["worker"].append(w)
            if e is not None:
                rows["engine"].append(e)
    finally:
        worker.close()
        if engine is not None:
            engine.close()
    out = {}
    for kind, values in rows.items():
        if values:
            out[kind] = {
                "replan": _stats([t for t, _ in values]),
                "planning": _stats([p for _, p in values]),
                "overhead": _stats([t - p for t, p in values]),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--replans", type=int, default=20)
    ap.add_argument("--cancels", type=int, default=10)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    out = {
        "load": os.getloadavg(),
        "jobs": asyncio.run(job_overhead(args.jobs)),
        "cancel": asyncio.run(cancel_latency(args.cancels)),
        "scene": scene_replan(args.replans),
    }
    print(f"load average {out['load'][0]:.2f}")
    parts = [
        ("job", out["jobs"], ("submit_to_running", "submit_to_done", "overhead")),
        ("job", out["cancel"], ("cancel_to_stopped",)),
    ]
    for kind, part in out["scene"].items():
        parts.append((f"scene re-plan via {kind}", part, ("replan", "planning", "overhead")))
    for what, part, names in parts:
        for name in names:
            st = part[name]
            print(f"{what} {name}: median {st['median_ms']:.1f} ms, p90 {st['p90_ms']:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
