"""Per-job overhead of the job manager, and the live scene's re-plan latency.

    .venv/bin/python benchmarks/bench_engine.py [--jobs 40] [--cancels 10] [--replans 20] [--busy]
        [--only jobs|cancel|scene ...] [--json FILE]

- **Per-job overhead**: one :class:`server.workers.JobManager` with one worker runs
  ``--jobs`` trivial plans (a 1 mm slide of the quick built-in, a few ms of planning) one
  after the other; for each it times submit -> running event -> done event and subtracts
  the plan's own ``planning_time_s``. The remainder is what the engine costs per job;
  ``submit_call`` is the part spent in ``submit`` itself (validating the overrides and
  storing the job, before the engine sees it).
- **Cancel**: ``--cancels`` times, a running plan is cancelled; the time from ``cancel``
  until its job has finished as cancelled (the task stopped and its partial plan came back).
- **Scene re-plan**: the scene's default scenario re-planned ``--replans`` times, stopping
  at the first plan as the scene does, timed from submit to the finished plan: through
  the scene's old planning process (``server/scene_worker.py`` read from git history,
  where it was deleted) and, alternately, through :class:`server.engine.ScenePlanner`
  (a Dask actor on the engine's one worker), so that both see the same load. With
  ``--busy``, again while a long plan task keeps that worker busy.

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
import subprocess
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
            to_start, to_done, overhead, submit = [], [], [], []
            for _ in range(jobs):
                t0 = time.perf_counter()
                job_id = manager.submit(scenario, TRIVIAL)
                submit.append(time.perf_counter() - t0)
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
        "submit_call": _stats(submit),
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


def old_plan_worker():
    """The scene's old planning process, ``server/scene_worker.py`` as it was before the
    scene moved onto the engine (read from git history, imported from a temporary dir)."""
    root = Path(__file__).resolve().parent.parent
    git = ["git", "-C", str(root)]
    gone = subprocess.run(
        [*git, "log", "-1", "--format=%H", "--diff-filter=D", "--", "server/scene_worker.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    rev = f"{gone}^" if gone else "HEAD"
    text = subprocess.run(
        [*git, "show", f"{rev}:server/scene_worker.py"], capture_output=True, text=True, check=True
    ).stdout
    where = Path(tempfile.mkdtemp(prefix="prepush-bench-"))
    (where / "old_scene_worker.py").write_text(text)
    sys.path.insert(0, str(where))  # spawned children inherit sys.path
    import old_scene_worker

    return old_scene_worker.PlanWorker


def scene_replan(replans: int, busy: bool = False) -> dict:
    """The scene's re-plan (stop at the first plan) through the old planning process and
    through :class:`server.engine.ScenePlanner` (a Dask actor on the engine's one worker),
    alternately, so both see the same load. With ``busy``, a long plan task keeps the
    engine's worker planning meanwhile (the actor then shares its process)."""
    from server.engine import Engine, ScenePlanner

    PlanWorker = old_plan_worker()
    events: queue.Queue = queue.Queue()
    engine = Engine.start(workers=1, scene=True)
    worker = PlanWorker(events.put)
    actor = ScenePlanner(engine, events.put)
    scenario_json = load_scenario(QUICK).to_json()
    if busy:
        spec = load_scenario(QUICK).spec.model_dump(mode="json")
        spec["pushers"] = [p for p in spec["pushers"] if p["name"] == "bottom"]
        spec["goal"] = UNREACHABLE_GOAL
        spec["planner"]["time_limit"] = 600.0
        engine.submit(
            "bench-busy", json.dumps(spec), {}, on_event=lambda m: None, on_done=lambda o: None
        )

    def replan(planner) -> tuple[float, float]:
        t0 = time.perf_counter()
        job = planner.submit(scenario_json, {"first_plan": True})
        while True:
            msg = events.get(timeout=60)
            if msg[1] == job and msg[0] in ("done", "error"):
                break
        assert msg[0] == "done", msg
        return time.perf_counter() - t0, json.loads(msg[2]["plan"])["planning_time_s"]

    rows: dict[str, list[tuple[float, float]]] = {"process": [], "actor": []}
    try:
        for k in range(replans + 1):
            w = replan(worker)
            a = replan(actor)
            if k == 0:
                continue  # warm-up
            rows["process"].append(w)
            rows["actor"].append(a)
    finally:
        worker.close()
        actor.close()
        if busy:
            engine.cancel("bench-busy")
        engine.close()
    out = {}
    for kind, values in rows.items():
        out[kind] = {
            "replan": _stats([t for t, _ in values]),
            "planning": _stats([p for _, p in values]),
            "overhead": _stats([t - p for t, p in values]),
        }
    out["actor_minus_process_ms"] = (
        out["actor"]["replan"]["median_ms"] - out["process"]["replan"]["median_ms"]
    )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--replans", type=int, default=20)
    ap.add_argument("--cancels", type=int, default=10)
    ap.add_argument(
        "--busy", action="store_true", help="also re-plan while a long task keeps the worker busy"
    )
    ap.add_argument(
        "--only",
        action="append",
        choices=("jobs", "cancel", "scene"),
        help="run only these parts (repeat); e.g. jobs and cancel on an older commit",
    )
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    only = set(args.only or ("jobs", "cancel", "scene"))
    out = {
        "load": os.getloadavg(),
        "jobs": asyncio.run(job_overhead(args.jobs)) if "jobs" in only else {},
        "cancel": asyncio.run(cancel_latency(args.cancels)) if "cancel" in only else {},
        "scene": scene_replan(args.replans) if "scene" in only else {},
        "scene_busy": scene_replan(args.replans, busy=True) if args.busy else {},
    }
    print(f"load average {out['load'][0]:.2f}")
    for scene in ("scene", "scene_busy"):
        if out[scene]:
            print(
                f"{scene}: actor - process, median: {out[scene]['actor_minus_process_ms']:.1f} ms"
            )
    parts = [
        ("job", out["jobs"], ("submit_call", "submit_to_running", "submit_to_done", "overhead")),
        ("job", out["cancel"], ("cancel_to_stopped",)),
    ]
    for scene in ("scene", "scene_busy"):
        for kind, part in out[scene].items():
            if isinstance(part, dict):
                what = f"{scene.replace('_', ' ')} re-plan via {kind}"
                parts.append((what, part, ("replan", "planning", "overhead")))
    for what, part, names in parts:
        for name in names:
            if name not in part:
                continue
            st = part[name]
            print(f"{what} {name}: median {st['median_ms']:.1f} ms, p90 {st['p90_ms']:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
