"""One dedicated planning process for the live scene.

Planning is CPU-bound Python: run in the server's process it would stall viser's and
uvicorn's event loops. The scene sends jobs ``(job, scenario JSON, overrides)`` to a spawned
worker process, which streams ``("progress", job, dict)`` and ends each job with
``("done", job, {"plan": JSON, "stopped_by": None | "user" | "first plan"})`` or
``("error", job, message)``. The override ``first_plan`` stops a job at its first plan that
reaches the goal (live tuning). A shared integer holds the job the scene wants: the
planner's ``should_stop`` compares against it, so starting a new job or pressing Stop
cancels the running one within one planner iteration.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import traceback
from typing import Any

NO_JOB = 0


def _progress_dict(p) -> dict[str, Any]:
    return {
        "iteration": p.iteration,
        "nodes": p.nodes,
        "elapsed": p.elapsed,
        "best_cost": p.best_cost,
        "best_switch_overs": p.best_switch_overs,
        "temperature": p.temperature,
        "new_edges": p.new_edges.astype("float32"),
        "new_labels": p.new_labels.astype("int16"),
        "done": p.done,
    }


def worker_main(requests, results, wanted) -> None:
    """Entry point of the worker process (spawn start method: importable, no globals)."""
    from planner.planning import plan_regrasp
    from planner.scenario import ScenarioError, parse_scenario

    results.put(("ready", NO_JOB, None))
    while True:
        msg = requests.get()
        if msg is None:
            return
        job, scenario_json, overrides = msg
        if wanted.value != job:
            results.put(("cancelled", job, None))
            continue
        first_plan = bool(overrides.pop("first_plan", False))
        found = [False]

        def on_progress(p, job=job, found=found) -> None:
            found[0] = found[0] or p.best_cost is not None
            results.put(("progress", job, _progress_dict(p)))

        def should_stop(job=job, found=found, first_plan=first_plan) -> bool:
            return wanted.value != job or (first_plan and found[0])

        try:
            scenario = parse_scenario(scenario_json, source="scene")
            plan = plan_regrasp(
                scenario, on_progress=on_progress, should_stop=should_stop, **overrides
            )
            if wanted.value != job:
                stopped_by = "user"
            elif first_plan and found[0] and plan.reason == "cancelled":
                stopped_by = "first plan"
            else:
                stopped_by = None
            results.put(("done", job, {"plan": plan.model_dump_json(), "stopped_by": stopped_by}))
        except ScenarioError as exc:
            results.put(("error", job, str(exc)))
        except Exception:  # report, keep serving
            results.put(("error", job, traceback.format_exc(limit=4)))


class PlanWorker:
    """The parent's side: submit, cancel, and a thread forwarding results to ``sink``."""

    def __init__(self, sink):
        self._ctx = mp.get_context("spawn")
        self._sink = sink
        self._job = 0
        self._lock = threading.Lock()
        self.wanted = self._ctx.RawValue("q", NO_JOB)
        self.process = None
        self._closing = False
        self._start()

    def _start(self) -> None:
        self.requests = self._ctx.Queue()
        self.results = self._ctx.Queue()
        self.process = self._ctx.Process(
            target=worker_main,
            args=(self.requests, self.results, self.wanted),
            name="prepush-scene-planner",
            daemon=True,
        )
        self.process.start()
        self._relay = threading.Thread(
            target=self._forward, args=(self.results, self.process), daemon=True
        )
        self._relay.start()

    def _forward(self, results, process) -> None:
        while not self._closing:
            try:
                msg = results.get(timeout=0.5)
            except queue.Empty:
                if not process.is_alive():
                    return
                continue
            except (EOFError, OSError):
                return
            self._sink(msg)

    def submit(self, scenario_json: str, overrides: dict | None = None) -> int:
        """Start a job (cancelling the running one); returns its id."""
        with self._lock:
            if self.process is None or not self.process.is_alive():
                self._start()
            self._job += 1
            job = self._job
            self.wanted.value = job
            self.requests.put((job, scenario_json, dict(overrides or {})))
            return job

    def cancel(self) -> None:
        self.wanted.value = NO_JOB

    def close(self, timeout: float = 3.0) -> None:
        self._closing = True
        self.cancel()
        if self.process is None:
            return
        try:
            self.requests.put(None)
        except (OSError, ValueError):
            pass
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(1.0)
