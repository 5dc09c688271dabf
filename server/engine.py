"""Planning on Dask distributed: one engine for API jobs, batches, sweeps and the live scene.

- :meth:`Engine.start` connects a :class:`distributed.Client` to an existing scheduler
  (``address``: ``tcp://HOST:PORT``, started with ``dask scheduler`` / ``dask worker`` or
  dask-jobqueue) or, without one, starts an embedded :class:`distributed.LocalCluster`:
  worker processes of one thread each, as many as the usable cores.
- A plan is one task, :func:`run_plan`, on a worker. While it runs it logs worker events
  on the topic :data:`TOPIC` (``start`` once per attempt, then ``progress`` with the tree
  edges added since the last report); the client receives them through
  :meth:`distributed.Client.subscribe_topic` and hands each to the job's ``on_event``.
- Cancelling runs :func:`cancel_here` on the task's worker (:meth:`distributed.Client.run`,
  on the worker's event loop beside the plan; on every worker if the task has not
  started): the planner's ``should_stop`` reads a set in the worker's memory, no RPC in
  the planning loop. A task that has not started is also dropped from the scheduler.
- The live scene plans through a :class:`SceneActor` on a worker (a Dask actor): its
  calls go straight from the server's client to that worker, without the scheduler's
  task bookkeeping; :class:`ScenePlanner` is the scene's side of it.
- A worker that dies takes its task with it; the scheduler runs the task again elsewhere,
  at most ``distributed.scheduler.allowed-failures`` times (then ``KilledWorker``).

Callbacks (``on_event``, ``on_done``) run on the client's threads: callers hand them on
to their own loop or queue. Nothing here imports FastAPI.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import logging
import os
import secrets
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger("uvicorn.error")

TOPIC = "prepush-plan"
"""Worker events of every plan (the scheduler keeps the last
``distributed.admin.low-level-log-length`` of them)."""
PLAN_RESOURCE = "prepush-plan"
SCENE_RESOURCE = "prepush-scene"
"""Dask worker resources of an embedded cluster's plan workers and its scene worker."""
PROGRESS_INTERVAL = 0.2
"""Seconds between progress events of a plan (tree edges are batched in them)."""


def usable_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def job_error_message(exc: BaseException) -> str:
    """What a failed job's ``error`` tells its user: the exception's message, never a
    traceback (file paths of the server; the log has it)."""
    text = str(exc).strip() or "no message"
    text = text if len(text) <= 1000 else text[:1000] + "…"
    return f"the planner failed: {type(exc).__name__}: {text}"


def finite(x: Any) -> float | None:
    """JSON-safe float: None for None, inf and NaN."""
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


# ============================================================================ worker side


_CANCELLED: collections.OrderedDict[str, None] = collections.OrderedDict()
"""Jobs asked to stop, in this worker process (set by :func:`cancel_here`, read by the
plan's ``should_stop``: a dict lookup, no RPC in the planning loop)."""
CANCELLED_KEPT = 10_000
"""Cancelled job ids a worker remembers (a cancel may arrive before its task starts)."""


def cancel_here(*jobs: str) -> None:
    """Mark ``jobs`` cancelled in this worker process; run by :meth:`distributed.Client.run`
    on the worker's event loop, so it never waits behind a plan."""
    for job in jobs:
        _CANCELLED[job] = None
    while len(_CANCELLED) > CANCELLED_KEPT:
        _CANCELLED.popitem(last=False)


def _yield_to_api() -> None:
    """Embedded workers plan at a lower priority (``PREPUSH_WORKER_NICE``), so the server
    they share the machine with stays responsive; once per process."""
    global _NICED
    if _NICED:
        return
    _NICED = True
    with contextlib.suppress(OSError, AttributeError, ValueError):
        os.nice(int(os.environ.get("PREPUSH_WORKER_NICE", "0")))


_NICED = False


def warm() -> int:
    """Import the planner before the first plan."""
    import planner.planning  # noqa: F401

    _yield_to_api()
    return os.getpid()


def plan_here(
    scenario_json: str,
    options: dict[str, Any],
    *,
    emit: Callable[[dict[str, Any]], None],
    stopped: Callable[[], bool],
    source: str,
) -> dict[str, Any]:
    """One plan in this process, wherever it runs (a task or the scene's actor).

    ``options``: ``first_plan`` (stop at the first plan that reaches the goal),
    ``best_plans`` (each progress event after the best plan changed carries it as
    ``best_plan``, JSON: the scene plays it while the search goes on),
    ``progress_interval`` (s between progress events) and planner overrides. ``emit``
    gets each progress event: the planner's counters and the tree edges (E, 2, 3)
    (parent q, child q; m, m, rad) added since the last one, as little-endian bytes.
    Returns ``{"plan": JSON, "first_plan": bool}``; raises on a scenario the planner
    refuses."""
    from planner.planning import plan_regrasp
    from planner.scenario import parse_scenario

    options = dict(options)
    first_plan = bool(options.pop("first_plan", False))
    best_plans = bool(options.pop("best_plans", False))
    interval = float(options.pop("progress_interval", PROGRESS_INTERVAL))
    found = False
    last = 0.0
    edges: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    best: list[str] = []  # the best plan so far (JSON), until it is sent

    def on_progress(p) -> None:
        nonlocal found, last
        found = found or p.best_cost is not None
        if len(p.new_edges):
            edges.append(p.new_edges)
            labels.append(p.new_labels)
        if best_plans and p.best_plan is not None:
            best[:] = [p.best_plan.model_dump_json()]
        now = time.monotonic()
        if not p.done and now - last < interval and not best:
            return
        last = now
        e = np.concatenate(edges) if edges else np.zeros((0, 2, 3))
        lab = np.concatenate(labels) if labels else np.zeros(0, dtype=int)
        edges.clear()
        labels.clear()
        progress = {
            "iteration": int(p.iteration),
            "nodes": int(p.nodes),
            "elapsed": float(p.elapsed),
            "best_cost": finite(p.best_cost),
            "best_switch_overs": p.best_switch_overs,
            "temperature": finite(p.temperature),
            "done": bool(p.done),
        }
        if best:
            progress["best_plan"] = best.pop()
        emit(
            {
                "kind": "progress",
                "progress": progress,
                "edges": e.astype("<f4").tobytes(),
                "labels": lab.astype("<i2").tobytes(),
            }
        )

    def should_stop() -> bool:
        return stopped() or (first_plan and found)

    scenario = parse_scenario(scenario_json, source=source)
    plan = plan_regrasp(scenario, on_progress=on_progress, should_stop=should_stop, **options)
    return {
        "plan": plan.model_dump_json(),
        "first_plan": first_plan and found and plan.reason == "cancelled",
    }


def run_plan(job: str, scenario_json: str, options: dict[str, Any]) -> dict[str, Any]:
    """One plan as a Dask task: worker events on :data:`TOPIC` (``start`` once per
    attempt, then ``progress``), stopped by :func:`cancel_here`. Returns
    :func:`plan_here`'s result and ``cancelled``."""
    import distributed

    _yield_to_api()
    worker = distributed.get_worker()
    worker.log_event(
        TOPIC, {"job": job, "kind": "start", "worker": worker.address, "pid": os.getpid()}
    )

    def stopped() -> bool:
        return job in _CANCELLED

    try:
        out = plan_here(
            scenario_json,
            options,
            emit=lambda msg: worker.log_event(TOPIC, {"job": job, **msg}),
            stopped=stopped,
            source=f"job {job}",
        )
        return {**out, "cancelled": stopped()}
    finally:
        _CANCELLED.pop(job, None)


class SceneActor:
    """The live scene's planner on a worker (a Dask actor): one plan at a time on its own
    thread, the newest job wins. Calls come straight from the server's client (no
    scheduler hop); :meth:`plan` and :meth:`stop` are coroutines on the worker's event
    loop, so a stop never waits behind a running plan."""

    def __init__(self):
        self._latest = 0
        self._stopped = 0
        self._thread = concurrent.futures.ThreadPoolExecutor(1, "prepush-scene-plan")

    async def plan(self, job: int, topic: str, scenario_json: str, options: dict) -> dict:
        """Plan ``job`` (after the running one stops: a newer job stops it). Progress
        events go to ``topic`` numbered from 1 (``seq``); the result says how many
        (``events``), so the client can hand them on before the result. Returns
        ``{"status": "done", "plan", "first_plan", "stopped"}``, ``{"status":
        "cancelled"}`` (superseded before it started) or ``{"status": "error",
        "error"}``."""
        import asyncio

        import distributed

        self._latest = max(self._latest, job)
        worker = distributed.get_worker()
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(
            self._thread, self._plan, worker, job, topic, scenario_json, options
        )

    async def stop(self, job: int) -> None:
        """Stop ``job`` and every older one."""
        self._stopped = max(self._stopped, job)

    def _superseded(self, job: int) -> bool:
        return self._latest > job or self._stopped >= job

    def _plan(self, worker, job: int, topic: str, scenario_json: str, options: dict) -> dict:
        from planner.scenario import ScenarioError

        if self._superseded(job):
            return {"status": "cancelled", "events": 0}
        seq = 0

        def emit(msg: dict[str, Any]) -> None:
            nonlocal seq
            seq += 1
            worker.log_event(topic, {"job": job, "seq": seq, **msg})

        try:
            out = plan_here(
                scenario_json,
                options,
                emit=emit,
                stopped=lambda: self._superseded(job),
                source="scene",
            )
        except ScenarioError as exc:
            return {"status": "error", "error": str(exc), "events": seq}
        except Exception as exc:
            log.warning("scene plan failed", exc_info=True)
            return {"status": "error", "error": job_error_message(exc), "events": seq}
        return {"status": "done", **out, "stopped": self._superseded(job), "events": seq}


def decode_tree(msg: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The edges (E, 2, 3) (parent q, child q; m, m, rad) and labels (E,) of a progress
    event."""
    edges = np.frombuffer(msg["edges"], dtype="<f4").reshape(-1, 2, 3)
    labels = np.frombuffer(msg["labels"], dtype="<i2")
    return edges, labels


# ============================================================================ client side


@dataclass(frozen=True)
class Outcome:
    """How a task ended: ``status`` done (``result`` set), failed (``error``) or cancelled."""

    status: str
    result: dict[str, Any] | None = None
    error: str | None = None


@dataclass
class _Task:
    future: Any
    on_event: Callable[[dict[str, Any]], None]
    on_done: Callable[[Outcome], None]
    worker: str | None = None
    """The worker running the current attempt (from its ``start`` event)."""


class Engine:
    """A Dask client (and the embedded cluster it owns, if any) running plans."""

    def __init__(self, client, cluster=None, expected_workers: int | None = None):
        self.client = client
        self.cluster = cluster
        self.address = client.scheduler.address
        self.expected_workers = expected_workers
        self._tasks: dict[str, _Task] = {}
        self._cancelled: set[str] = set()
        """Jobs asked to stop (a retried attempt is told again when it starts)."""
        self._lock = threading.Lock()
        self._control = concurrent.futures.ThreadPoolExecutor(1, "prepush-engine-control")
        self.workers = 0
        self.nthreads = 0
        self.closed = False
        self._scene_nanny = None
        self._scene_resources: dict[str, float] | None = None
        self._plan_resources: dict[str, float] | None = None
        self.scene_actor: tuple[Any, Any] | None = None
        """(future, actor) of a :class:`SceneActor` made by ``start(scene=True)``, for
        the first :class:`ScenePlanner` to take."""
        client.subscribe_topic(TOPIC, self._on_topic)
        self.refresh()

    @classmethod
    def start(
        cls, address: str | None = None, *, workers: int | None = None, scene: bool = False
    ) -> Engine:
        """Connect to ``address``, or start an embedded cluster of ``workers`` (default:
        the usable cores) worker processes; with ``scene``, also place the live scene's
        actor (while every worker thread is free: an actor is made by a task). Blocking:
        call it off the event loop."""
        import dask
        import distributed

        if address:
            client = distributed.Client(address, timeout=30)
            engine = cls(client)
        else:
            n = workers or usable_cores()
            # One task per worker thread: a lost worker takes no queued task with it.
            dask.config.set({"distributed.scheduler.worker-saturation": 1.0})
            cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                # Dask's HTTP server (health, and the dashboard if bokeh is installed) on
                # a free loopback port.
                dashboard_address="127.0.0.1:0",
                silence_logs=logging.ERROR,
                env={"PREPUSH_WORKER_NICE": os.environ.get("PREPUSH_WORKER_NICE", "5")},
                # Plans only where this resource is: not in the scene's worker.
                resources={PLAN_RESOURCE: 1},
            )
            # Results and the scene's actor calls straight from the workers (loopback),
            # not relayed by the scheduler. (On a cluster, Dask's own setting decides:
            # distributed.client.direct-to-workers.)
            client = distributed.Client(cluster, direct_to_workers=True)
            engine = cls(client, cluster, expected_workers=n)
        engine.warm()
        if scene:
            if not address:
                engine.start_scene_worker()
            try:
                engine.scene_actor = engine.new_scene_actor(timeout=SCENE_PLACE_S)
            except Exception as exc:  # a busy cluster: the scene places it when it plans
                log.warning("the scene's planner is not placed yet: %s", exc)
        return engine

    def start_scene_worker(self) -> None:
        """One more worker process in the embedded cluster, for the live scene's actor
        alone (plans need :data:`PLAN_RESOURCE`, which it lacks): a re-plan in the scene
        never shares a process, and its interpreter lock, with a batch plan."""
        import distributed

        async def start():
            return await distributed.Nanny(
                self.address,
                nthreads=1,
                host="127.0.0.1",
                name="prepush-scene",
                resources={SCENE_RESOURCE: 1},
                dashboard=False,
                silence_logs=logging.ERROR,
                # The scene plans at the server's priority, as its own process did.
                env={"PREPUSH_WORKER_NICE": "0"},
            )

        self._scene_nanny = self.client.sync(start)
        # The planner imported before the first re-plan, not during it.
        with contextlib.suppress(Exception):
            self.client.run(warm, workers=[self._scene_nanny.worker_address])
        self._scene_resources = {SCENE_RESOURCE: 1}
        self._plan_resources = {PLAN_RESOURCE: 1}
        self.refresh()

    def new_scene_actor(self, timeout: float | None = None) -> tuple[Any, Any]:
        """A :class:`SceneActor` on some worker: (its future, the actor). Blocking: an
        actor is made by a task, which waits for a free worker thread (``timeout`` s)."""
        future = self.client.submit(
            SceneActor,
            actor=True,
            key=f"prepush-scene-{secrets.token_hex(4)}",
            priority=100,
            resources=self._scene_resources,
        )
        try:
            return future, future.result(timeout=timeout)
        except TimeoutError:
            future.release()
            raise TimeoutError(f"no worker thread was free within {timeout:g} s") from None
        except BaseException:
            future.release()
            raise

    # ------------------------------------------------------------------ state

    def warm(self) -> None:
        with contextlib.suppress(Exception):
            self.client.run(warm)
        self.refresh()

    def refresh(self) -> None:
        """Update the worker and thread counts (blocking RPC: off the event loop)."""
        try:
            nthreads = self.client.nthreads()
        except Exception:
            return
        if self._scene_nanny is not None:  # not a worker for plans
            nthreads.pop(self._scene_nanny.worker_address, None)
        self.workers = len(nthreads)
        self.nthreads = sum(nthreads.values())

    # ------------------------------------------------------------------ tasks

    def submit(
        self,
        job: str,
        scenario_json: str,
        options: dict[str, Any],
        *,
        on_event: Callable[[dict[str, Any]], None],
        on_done: Callable[[Outcome], None],
        priority: int = 0,
    ) -> None:
        """Run :func:`run_plan` for ``job`` (a unique key); thread-safe."""
        import distributed

        with self._lock:
            if job in self._tasks:
                raise ValueError(f"job {job!r} is already submitted")
            future = self.client.submit(
                run_plan,
                job,
                scenario_json,
                options,
                # unique per submission: a job queued again after a restart is a new task
                key=f"plan-{job}-{secrets.token_hex(4)}",
                priority=priority,
                pure=False,
                resources=self._plan_resources,
            )
            self._tasks[job] = _Task(future, on_event, on_done)

        def done(fut: distributed.Future) -> None:
            outcome = _outcome(fut)
            with self._lock:
                task = self._tasks.pop(job, None)
                self._cancelled.discard(job)
            if task is not None:
                task.on_done(outcome)

        future.add_done_callback(done)

    def cancel(self, job: str, *, started: bool = True) -> None:
        """Ask the job's task to stop (its result still arrives); with ``started=False``
        it is also dropped from the scheduler, and ``on_done`` is not called."""
        with self._lock:
            task = self._tasks.get(job) if started else self._tasks.pop(job, None)
            if task is None or self.closed:
                return
            self._cancelled.add(job)
            worker = task.worker
        # A task not started yet may start anywhere: every worker remembers the cancel.
        self._later(self._send_cancel, [job], worker)
        if not started:
            self._later(task.future.cancel)

    def abandon(self, job: str, worker: str | None) -> None:
        """Give up on a task that ignores its cancel: drop it, restart its worker."""
        with self._lock:
            task = self._tasks.pop(job, None)
        if task is not None:
            self._later(task.future.cancel)
        if worker:
            self._later(self._restart, worker)

    def _later(self, fn, *args) -> None:
        """Run a blocking control call (an RPC) on the engine's control thread."""
        with contextlib.suppress(RuntimeError):  # closed
            self._control.submit(fn, *args)

    def _send_cancel(self, jobs: list[str], worker: str | None) -> None:
        """Tell ``worker`` (None: every worker) to stop ``jobs``: one RPC, run on the
        worker's event loop beside the plan."""
        with contextlib.suppress(Exception):
            self.client.run(cancel_here, *jobs, workers=None if worker is None else [worker])

    def _restart(self, worker: str) -> None:
        try:
            self.client.restart_workers([worker], raise_for_error=False)
        except Exception as exc:
            log.warning("could not restart Dask worker %s: %s", worker, exc)

    def _on_topic(self, event) -> None:
        _, msg = event
        job = msg.get("job")
        with self._lock:
            task = self._tasks.get(job)
            if task is not None and msg.get("kind") == "start":
                task.worker = msg.get("worker")
                if job in self._cancelled:  # a retried attempt: tell its new worker
                    self._later(self._send_cancel, [job], task.worker)
        if task is not None:
            try:
                task.on_event(msg)
            except Exception:
                log.exception("while handling a plan event")

    def close(self) -> None:
        """Cancel what is left, disconnect, and stop the embedded cluster (if any)."""
        if self.closed:
            return
        self.closed = True
        with self._lock:
            jobs = list(self._tasks)
            self._tasks.clear()
        self._control.shutdown(wait=True)
        if jobs:
            self._send_cancel(jobs, None)
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(TOPIC)
        if self._scene_nanny is not None:
            with contextlib.suppress(Exception):
                self.client.sync(self._scene_nanny.close, timeout=10)
        with contextlib.suppress(Exception):
            self.client.close(timeout=5)
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close(timeout=10)


SCENE_PLACE_S = 60.0
"""Seconds the scene's actor may wait for a free worker thread to be made on."""
SCENE_FLUSH_S = 1.0
"""Seconds a scene result waits for its last progress events (they travel through the
scheduler, the result straight from the worker)."""


class ScenePlanner:
    """The live scene's side of its :class:`SceneActor`: one plan at a time, the newest
    wins.

    :meth:`submit` starts a job (stopping the running one) and returns its number;
    :meth:`cancel` stops it. ``sink`` receives, on the client's thread and in this order,
    ``("progress", job, dict)`` (the planner's counters, ``new_edges`` (E, 2, 3) and
    ``new_labels`` (E,)), then ``("done", job, {"plan": JSON, "stopped_by": None | "user" |
    "first plan"})``, ``("error", job, message)`` or ``("cancelled", job, None)``.

    Without an ``engine`` it starts its own (one embedded worker) and closes it with
    itself. If the actor's worker dies, a new actor is made and the job runs again once.
    """

    def __init__(self, engine: Engine | None, sink: Callable[[tuple], None]):
        self._owns_engine = engine is None
        self.engine = engine if engine is not None else Engine.start(workers=1)
        self._client = self.engine.client
        self._sink = sink
        self._topic = f"prepush-scene-{secrets.token_hex(4)}"
        self._lock = threading.Lock()
        self._job = 0
        self._seen: dict[int, int] = {}
        """Progress events handed on, per job (client thread only)."""
        self._waiting: dict[int, tuple[int, tuple]] = {}
        """Results waiting for their last progress events: job -> (events, message)."""
        self._finished = 0
        """The newest job whose result was handed on (later events of it are dropped)."""
        self.closed = False
        self._future, self._actor = self.engine.scene_actor or (None, None)
        self.engine.scene_actor = None
        self._placing = None
        """An asyncio.Lock (made on the client's loop): one actor placed at a time."""
        self._client.subscribe_topic(self._topic, self._on_topic)

    # ------------------------------------------------------------------ scene's thread

    def submit(self, scenario_json: str, overrides: dict | None = None) -> int:
        """Start a job (the running one stops); returns its number."""
        with self._lock:
            self._job += 1
            job = self._job
        self._client.loop.add_callback(self._run, job, scenario_json, dict(overrides or {}))
        return job

    def cancel(self) -> None:
        """Stop the running job (its partial plan still arrives)."""
        self._client.loop.add_callback(self._stop, self._job)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._actor is not None:
            with contextlib.suppress(Exception):
                self._actor.stop(self._job).result(timeout=5)
        with contextlib.suppress(Exception):
            self._client.unsubscribe_topic(self._topic)
        if self._future is not None:
            with contextlib.suppress(Exception):
                self._future.release()
        if self._owns_engine:
            self.engine.close()

    # ------------------------------------------------------------------ client's thread

    async def _stop(self, job: int) -> None:
        if self._actor is not None:
            with contextlib.suppress(Exception):
                await self._actor.stop(job)

    async def _placed(self):
        """The actor, placed first if there is none (after a start on a busy cluster, or
        when its worker was lost)."""
        import asyncio

        if self._placing is None:
            self._placing = asyncio.Lock()
        async with self._placing:
            if self._actor is None:
                self._future, self._actor = await asyncio.to_thread(
                    self.engine.new_scene_actor, SCENE_PLACE_S
                )
            return self._actor

    def _lost(self, actor) -> None:
        if actor is not None and actor is self._actor:
            with contextlib.suppress(Exception):
                self._future.release()
            self._future, self._actor = None, None

    async def _run(self, job: int, scenario_json: str, options: dict) -> None:
        options = {"progress_interval": 0.0, **options}
        for attempt in (1, 2):
            actor = None
            try:
                actor = await self._placed()
                out = await actor.plan(job, self._topic, scenario_json, options)
                break
            except Exception as exc:  # no free worker, or the actor's worker is gone
                if self.closed or job != self._job or attempt == 2 or actor is None:
                    what = "was lost" if actor is not None else "could not be placed"
                    self._hand_on(job, 0, ("error", job, f"the scene's planner {what}: {exc}"))
                    return
                log.warning("the scene's planner was lost (%s): placing a new one", exc)
                self._lost(actor)
        if out["status"] == "done":
            stopped_by = "user" if out["stopped"] else "first plan" if out["first_plan"] else None
            msg = ("done", job, {"plan": out["plan"], "stopped_by": stopped_by})
        elif out["status"] == "error":
            msg = ("error", job, out["error"])
        else:
            msg = ("cancelled", job, None)
        self._hand_on(job, out["events"], msg)

    def _hand_on(self, job: int, events: int, msg: tuple) -> None:
        """Hand ``msg`` (a job's result) on once its ``events`` progress events have."""
        if self._seen.get(job, 0) >= events:
            self._finish(job, msg)
            return
        self._waiting[job] = (events, msg)
        self._client.loop.call_later(SCENE_FLUSH_S, self._flush, job)

    def _flush(self, job: int) -> None:
        waiting = self._waiting.pop(job, None)
        if waiting is not None:
            self._finish(job, waiting[1])

    def _finish(self, job: int, msg: tuple) -> None:
        self._waiting.pop(job, None)
        self._seen.pop(job, None)
        self._finished = max(self._finished, job)
        self._sink(msg)

    def _on_topic(self, event) -> None:
        _, msg = event
        job = msg["job"]
        if job <= self._finished and job not in self._waiting:
            return
        edges, labels = decode_tree(msg)
        self._sink(("progress", job, {**msg["progress"], "new_edges": edges, "new_labels": labels}))
        self._seen[job] = self._seen.get(job, 0) + 1
        waiting = self._waiting.get(job)
        if waiting is not None and self._seen[job] >= waiting[0]:
            self._finish(job, waiting[1])


def _outcome(fut) -> Outcome:
    if fut.status == "finished":
        try:
            return Outcome("done", result=fut.result())
        except Exception as exc:  # lost between finishing and being fetched
            return Outcome("failed", error=f"the result could not be fetched ({exc})")
    if fut.status == "cancelled":
        return Outcome("cancelled")
    try:
        exc = fut.exception()
    except Exception as err:
        exc = err
    return Outcome("failed", error=_describe(exc, fut))


def _describe(exc: BaseException | None, fut) -> str:
    import dask
    import distributed

    if isinstance(exc, distributed.KilledWorker):
        retries = dask.config.get("distributed.scheduler.allowed-failures")
        with contextlib.suppress(Exception):  # the scheduler's own bound, if it came along
            retries = int(exc.allowed_failures)
        return (
            f"the planner's worker process died on each of its {retries + 1} attempts "
            f"(distributed.scheduler.allowed-failures = {retries})"
        )
    if exc is None:
        return f"the task ended as {fut.status}"
    tb = None
    with contextlib.suppress(Exception):
        tb = fut.traceback()
    log.warning(
        "plan task failed:\n%s", "".join(traceback.format_exception(type(exc), exc, tb, limit=8))
    )
    return job_error_message(exc)
