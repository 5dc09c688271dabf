"""Planning on Dask distributed: one engine for API jobs, batches, sweeps and the live scene.

- :meth:`Engine.start` connects a :class:`distributed.Client` to an existing scheduler
  (``address``: ``tcp://HOST:PORT``, started with ``dask scheduler`` / ``dask worker`` or
  dask-jobqueue) or, without one, starts an embedded :class:`distributed.LocalCluster`:
  worker processes of one thread each, as many as the usable cores.
- A plan is one task, :func:`run_plan`, on a worker. While it runs it logs worker events
  on the topic :data:`TOPIC` (``start`` once per attempt, then ``progress`` with the tree
  edges added since the last report); the client receives them through
  :meth:`distributed.Client.subscribe_topic` and hands each to the job's ``on_event``.
- Cancelling sets a :class:`distributed.Event` named after the job; a thread beside the
  task waits on it, and the planner's ``should_stop`` reads its flag (no polling RPC in
  the planning loop). A task that has not started is simply cancelled.
- A worker that dies takes its task with it; the scheduler runs the task again elsewhere,
  at most ``distributed.scheduler.allowed-failures`` times (then ``KilledWorker``).

Callbacks (``on_event``, ``on_done``) run on the client's threads: callers hand them on
to their own loop or queue. Nothing here imports FastAPI.
"""

from __future__ import annotations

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
PROGRESS_INTERVAL = 0.2
"""Seconds between progress events of a plan (tree edges are batched in them)."""
CANCEL_WAIT = 1.0
"""Seconds a cancel watcher waits on the scheduler per round trip."""


def usable_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def cancel_event_name(job: str) -> str:
    return f"prepush-cancel-{job}"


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


class _CancelWatch:
    """The job's cancel flag, set by a thread that waits on the job's Dask Event."""

    def __init__(self, job: str):
        import distributed

        self.flag = threading.Event()
        self._over = threading.Event()
        self._event = distributed.Event(cancel_event_name(job), client=distributed.get_client())
        threading.Thread(target=self._watch, name=f"cancel-{job}", daemon=True).start()

    def _watch(self) -> None:
        while not self._over.is_set():
            try:
                if self._event.wait(timeout=CANCEL_WAIT):
                    self.flag.set()
                    return
            except Exception:  # scheduler gone: the task's result has no taker either
                self.flag.set()
                return

    def close(self) -> None:
        self._over.set()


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
    """Import the planner and connect the worker's client before the first plan."""
    import distributed

    import planner.planning  # noqa: F401

    _yield_to_api()
    distributed.get_client()
    return os.getpid()


def run_plan(job: str, scenario_json: str, options: dict[str, Any]) -> dict[str, Any]:
    """One plan on a Dask worker. ``options``: ``first_plan`` (stop at the first plan
    that reaches the goal), ``progress_interval`` (s), and planner overrides.

    Returns ``{"plan": JSON, "cancelled": bool, "first_plan": bool}``; raises on a
    scenario the planner refuses."""
    import distributed

    from planner.planning import plan_regrasp
    from planner.scenario import parse_scenario

    _yield_to_api()
    worker = distributed.get_worker()
    options = dict(options)
    first_plan = bool(options.pop("first_plan", False))
    interval = float(options.pop("progress_interval", PROGRESS_INTERVAL))
    worker.log_event(
        TOPIC, {"job": job, "kind": "start", "worker": worker.address, "pid": os.getpid()}
    )
    watch = _CancelWatch(job)
    found = False
    last = 0.0
    edges: list[np.ndarray] = []
    labels: list[np.ndarray] = []

    def on_progress(p) -> None:
        nonlocal found, last
        found = found or p.best_cost is not None
        if len(p.new_edges):
            edges.append(p.new_edges)
            labels.append(p.new_labels)
        now = time.monotonic()
        if not p.done and now - last < interval:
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
        worker.log_event(
            TOPIC,
            {
                "job": job,
                "kind": "progress",
                "progress": progress,
                "edges": e.astype("<f4").tobytes(),
                "labels": lab.astype("<i2").tobytes(),
            },
        )

    def should_stop() -> bool:
        return watch.flag.is_set() or (first_plan and found)

    try:
        scenario = parse_scenario(scenario_json, source=f"job {job}")
        plan = plan_regrasp(scenario, on_progress=on_progress, should_stop=should_stop, **options)
    finally:
        watch.close()
    return {
        "plan": plan.model_dump_json(),
        "cancelled": watch.flag.is_set(),
        "first_plan": first_plan and found and plan.reason == "cancelled",
    }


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


class Engine:
    """A Dask client (and the embedded cluster it owns, if any) running plans."""

    def __init__(self, client, cluster=None, expected_workers: int | None = None):
        self.client = client
        self.cluster = cluster
        self.address = client.scheduler.address
        self.expected_workers = expected_workers
        self._tasks: dict[str, _Task] = {}
        self._cancelled: set[str] = set()
        """Jobs whose cancel Event was set (cleared when their task ends)."""
        self._lock = threading.Lock()
        self._control = concurrent.futures.ThreadPoolExecutor(1, "prepush-engine-control")
        self.workers = 0
        self.nthreads = 0
        self.closed = False
        client.subscribe_topic(TOPIC, self._on_topic)
        self.refresh()

    @classmethod
    def start(cls, address: str | None = None, *, workers: int | None = None) -> Engine:
        """Connect to ``address``, or start an embedded cluster of ``workers`` (default:
        the usable cores) worker processes. Blocking: call it off the event loop."""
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
            )
            client = distributed.Client(cluster)
            engine = cls(client, cluster, expected_workers=n)
        engine.warm()
        return engine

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
            )
            self._tasks[job] = _Task(future, on_event, on_done)

        def done(fut: distributed.Future) -> None:
            outcome = _outcome(fut)
            with self._lock:
                task = self._tasks.pop(job, None)
                was_cancelled = job in self._cancelled
                self._cancelled.discard(job)
            if was_cancelled:
                self._later(self._clear_event, job)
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
        self._later(self._set_event, job)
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

    def _set_event(self, job: str) -> None:
        import distributed

        with contextlib.suppress(Exception):
            distributed.Event(cancel_event_name(job), client=self.client).set()

    def _clear_event(self, job: str) -> None:
        import distributed

        with contextlib.suppress(Exception):
            distributed.Event(cancel_event_name(job), client=self.client).clear()

    def _restart(self, worker: str) -> None:
        try:
            self.client.restart_workers([worker], raise_for_error=False)
        except Exception as exc:
            log.warning("could not restart Dask worker %s: %s", worker, exc)

    def _on_topic(self, event) -> None:
        _, msg = event
        with self._lock:
            task = self._tasks.get(msg.get("job"))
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
            tasks = list(self._tasks.items())
            self._tasks.clear()
        for job, _task in tasks:
            self._set_event(job)
        self._control.shutdown(wait=True)
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(TOPIC)
        with contextlib.suppress(Exception):
            self.client.close(timeout=5)
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close(timeout=10)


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
        tries = dask.config.get("distributed.scheduler.allowed-failures")
        return (
            "the planner's worker process died on every attempt "
            f"(Dask gave up after {tries} retries)"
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
