"""Per-job overhead of the job manager, and the live scene's re-plan latency.

    .venv/bin/python benchmarks/bench_engine.py [--jobs 40] [--replans 20] [--json FILE]

- **Per-job overhead**: one :class:`server.workers.JobManager` with one worker runs
  ``--jobs`` trivial plans (a 1 mm slide of the quick built-in, a few ms of planning) one
  after the other; for each it times submit -> running event -> done event and subtracts
  the plan's own ``planning_time_s``. The remainder is what the engine costs per job.
- **Scene re-plan**: the scene's planner (``server.scene``'s ``ScenePlanner`` on the engine,
  or the old ``server.scene_worker.PlanWorker``: whichever this checkout has) re-plans
  the scene's default scenario ``--replans`` times, stopping at the first plan as the
  scene does; each is timed from ``submit`` to the ``done`` message.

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


def _scene_planner(sink):
    try:
        from server.scene_worker import PlanWorker

        return PlanWorker(sink), "scene_worker.PlanWorker"
    except ImportError:
        from server.engine import Engine, ScenePlanner

        engine = Engine.start(workers=1, reserve=1)
        planner = ScenePlanner(engine, sink)
        planner.engine_owned = engine
        return planner, "engine ScenePlanner"


def scene_replan(replans: int) -> dict:
    events: queue.Queue = queue.Queue()
    planner, kind = _scene_planner(events.put)
    scenario_json = load_scenario(QUICK).to_json()
    try:
        times, plan_times = [], []
        for k in range(replans + 1):
            t0 = time.perf_counter()
            job = planner.submit(scenario_json, {"first_plan": True})
            while True:
                msg = events.get(timeout=60)
                if msg[1] == job and msg[0] in ("done", "error"):
                    break
            dt = time.perf_counter() - t0
            assert msg[0] == "done", msg
            if k == 0:
                continue  # warm-up
            times.append(dt)
            plan_times.append(json.loads(msg[2]["plan"])["planning_time_s"])
    finally:
        planner.close()
        engine = getattr(planner, "engine_owned", None)
        if engine is not None:
            engine.close()
    return {
        "kind": kind,
        "replan": _stats(times),
        "planning": _stats(plan_times),
        "overhead": _stats([t - p for t, p in zip(times, plan_times, strict=True)]),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--replans", type=int, default=20)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    out = {
        "load": os.getloadavg(),
        "jobs": asyncio.run(job_overhead(args.jobs)),
        "scene": scene_replan(args.replans),
    }
    j, s = out["jobs"], out["scene"]
    print(f"load average {out['load'][0]:.2f}")
    for what, part, names in (
        ("job", j, ("submit_to_running", "submit_to_done", "overhead")),
        (f"scene ({s['kind']})", s, ("replan", "planning", "overhead")),
    ):
        for name in names:
            st = part[name]
            print(f"{what} {name}: median {st['median_ms']:.1f} ms, p90 {st['p90_ms']:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
