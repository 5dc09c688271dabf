"""Planning in worker processes, and the job manager that runs on the server's event loop.

- :class:`WorkerPool` keeps N planner processes (``spawn``), one duplex pipe each. The
  server sends ``run``/``cancel``/``stop``; a worker sends ``progress`` (coalesced, with the
  tree edges added since its last report as plain lists), then ``done`` or ``failed``.
  One reader thread per worker hands every message to the event loop with
  ``loop.call_soon_threadsafe``; planning never runs on the loop.
- :class:`JobManager` owns the queue, dispatches jobs to idle workers, persists every state
  change in the :class:`~server.jobs.JobStore`, fans events out to subscribers (the SSE
  endpoint, the scene) and enforces the time budget with a watchdog.

All :class:`JobManager` methods must be called on the event loop's thread.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import multiprocessing
import os
import secrets
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from server.jobs import INTERRUPTED_MESSAGE, JobStore

log = logging.getLogger("uvicorn.error")

PROGRESS_INTERVAL = 0.2
"""Seconds between progress messages a worker sends (tree edges are batched in them)."""
DB_PROGRESS_INTERVAL = 1.0
"""Seconds between progress writes to the database for one job."""
CANCEL_POLL = 0.01
REPLAY_EDGES = 20_000
"""Tree edges kept per running job for late subscribers (~400 bytes each in memory); a
subscriber that comes later than that sees the tree from where it joined."""
SUBSCRIBER_QUEUE = 4096
MAX_START_CRASHES = 3


def default_workers() -> int:
    env = os.environ.get("PREPUSH_WORKERS")
    if env:
        return max(1, int(env))
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        n = os.cpu_count() or 1
    return max(1, n)


def finite(x: Any) -> float | None:
    """JSON-safe float: None for None, inf and NaN."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def job_error_message(exc: BaseException) -> str:
    """What a failed job's ``error`` tells its user: the exception's message, never a
    traceback (file paths of the server; the log has it)."""
    text = str(exc).strip() or "no message"
    text = text if len(text) <= 1000 else text[:1000] + "…"
    return f"the planner failed: {type(exc).__name__}: {text}"


# ============================================================================ worker side


def _worker_main(conn, index: int) -> None:  # pragma: no cover - runs in a child process
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
    with contextlib.suppress(OSError, AttributeError, ValueError):
        # Planning yields to the API: the server stays responsive while plans run.
        os.nice(int(os.environ.get("PREPUSH_WORKER_NICE", "5")))
    import planner.planning  # noqa: F401  (import once, before the first job)

    try:
        conn.send(("ready", os.getpid()))
    except OSError:
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "stop":
            return
        if msg[0] != "run":
            continue  # a cancel for a job that has already finished
        run = _JobRun(conn, msg[1])
        reply = run.run(msg[2])
        try:
            conn.send(reply)
        except OSError:
            return
        if run.gone:
            return


class _JobRun:
    """One plan in a worker: progress out (coalesced), cancel in (polled)."""

    def __init__(self, conn, job_id: str):
        self.conn = conn
        self.job_id = job_id
        self.cancelled = False
        self.gone = False
        self.last_poll = 0.0
        self.last_send = 0.0
        self.edges: list = []
        self.labels: list = []

    def run(self, scenario_json: str) -> tuple:
        from planner.planning import plan_regrasp
        from planner.scenario import parse_scenario

        try:
            scenario = parse_scenario(scenario_json, source=f"job {self.job_id}")
            plan = plan_regrasp(
                scenario, on_progress=self.on_progress, should_stop=self.should_stop
            )
            return ("done", self.job_id, plan.model_dump_json(), self.cancelled)
        except Exception as exc:
            log.error("plan job %s failed", self.job_id, exc_info=True)  # the server's log
            return ("failed", self.job_id, job_error_message(exc))

    def should_stop(self) -> bool:
        now = time.monotonic()
        if now - self.last_poll < CANCEL_POLL:
            return self.cancelled
        self.last_poll = now
        try:
            while self.conn.poll():
                m = self.conn.recv()
                if m[0] == "stop" or (m[0] == "cancel" and m[1] == self.job_id):
                    self.cancelled = True
                    self.gone = self.gone or m[0] == "stop"
        except (EOFError, OSError):  # the server is gone
            self.cancelled = self.gone = True
        return self.cancelled

    def on_progress(self, p) -> None:
        import numpy as np

        if len(p.new_edges):
            self.edges.append(p.new_edges)
            self.labels.append(p.new_labels)
        now = time.monotonic()
        if not p.done and now - self.last_send < PROGRESS_INTERVAL:
            return
        self.last_send = now
        e = np.concatenate(self.edges) if self.edges else np.zeros((0, 2, 3))
        lab = np.concatenate(self.labels) if self.labels else np.zeros(0, dtype=int)
        self.edges.clear()
        self.labels.clear()
        progress = {
            "iteration": int(p.iteration),
            "nodes": int(p.nodes),
            "elapsed": float(p.elapsed),
            "best_cost": finite(p.best_cost),
            "best_switch_overs": p.best_switch_overs,
            "temperature": finite(p.temperature),
            "done": bool(p.done),
        }
        with contextlib.suppress(OSError):
            self.conn.send(
                ("progress", self.job_id, progress, np.round(e, 6).tolist(), lab.tolist())
            )


# ============================================================================ server side


@dataclass
class _Worker:
    index: int
    generation: int
    process: Any
    conn: Any
    job: str | None = None
    ready: bool = False
    pid: int | None = None
    crashes: int = 0
    """Consecutive deaths of this slot's processes before they became ready."""


class WorkerPool:
    """N planner processes; ``on_message(index, generation, msg)`` runs on the loop."""

    def __init__(
        self,
        size: int,
        loop: asyncio.AbstractEventLoop,
        on_message: Callable[[int, int, tuple], None],
    ):
        self.size = size
        self.loop = loop
        self.on_message = on_message
        self.ctx = multiprocessing.get_context("spawn")
        self.workers: list[_Worker] = []
        self._generation = 0
        self.stopping = False

    def start(self) -> None:
        self.workers = [self._spawn(i) for i in range(self.size)]

    def _spawn(self, index: int) -> _Worker:
        self._generation += 1
        parent, child = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(
            target=_worker_main,
            args=(child, index),
            name=f"prepush-planner-{index}",
            daemon=True,
        )
        proc.start()
        child.close()
        w = _Worker(index, self._generation, proc, parent)
        threading.Thread(
            target=self._read, args=(w,), name=f"prepush-reader-{index}", daemon=True
        ).start()
        return w

    def _read(self, w: _Worker) -> None:
        while True:
            try:
                msg = w.conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # unpicklable message: treat the worker as broken
                log.error("planner worker %d sent a bad message: %s", w.index, exc)
                break
            self._post(w, msg)
        w.process.join(timeout=5)
        self._post(w, ("died", w.process.exitcode))

    def _post(self, w: _Worker, msg: tuple) -> None:
        with contextlib.suppress(RuntimeError):  # loop closed at shutdown
            self.loop.call_soon_threadsafe(self.on_message, w.index, w.generation, msg)

    def respawn(self, index: int) -> _Worker | None:
        """A new process in slot ``index``; None when that slot keeps crashing at start."""
        old = self.workers[index]
        with contextlib.suppress(OSError):
            old.conn.close()
        crashes = 0 if old.ready else old.crashes + 1
        if crashes > MAX_START_CRASHES:
            log.error("planner worker %d keeps dying at start; not restarting it", index)
            return None
        w = self._spawn(index)
        w.crashes = crashes
        self.workers[index] = w
        return w

    def send(self, w: _Worker, msg: tuple) -> bool:
        try:
            w.conn.send(msg)
            return True
        except (OSError, ValueError):
            return False

    def kill(self, w: _Worker) -> None:
        with contextlib.suppress(Exception):
            w.process.kill()

    def alive(self) -> int:
        return sum(1 for w in self.workers if w.process.is_alive())

    def ready(self) -> int:
        return sum(1 for w in self.workers if w.ready and w.process.is_alive())

    async def stop(self, timeout: float = 2.0) -> None:
        self.stopping = True
        for w in self.workers:
            self.send(w, ("stop",))
        deadline = time.monotonic() + timeout
        for w in self.workers:
            remaining = max(0.0, deadline - time.monotonic())
            await asyncio.to_thread(w.process.join, remaining)
            if w.process.is_alive():
                w.process.kill()
                await asyncio.to_thread(w.process.join, 1.0)
            with contextlib.suppress(OSError):
                w.conn.close()


# ---------------------------------------------------------------------------- live state


@dataclass
class _Live:
    """What the manager keeps in memory about a queued or running job."""

    id: str
    time_limit: float
    status: str = "queued"
    progress: dict[str, Any] = field(default_factory=dict)
    worker: int | None = None
    started: float | None = None
    cancel_requested: bool = False
    cancel_sent: float | None = None
    kill_reason: str | None = None
    last_db_write: float = 0.0
    best_cost: float | None = None
    replay: list[dict[str, Any]] = field(default_factory=list)
    replay_edges: int = 0
    subscribers: set[Subscription] = field(default_factory=set)
    finished: asyncio.Event = field(default_factory=asyncio.Event)


class Subscription:
    """Events of one job: ``status`` first, then ``tree``/``progress``/``best``, ``done``
    last. Iterate with ``async for``, or call :meth:`next` with a timeout (None on timeout).
    """

    _CLOSED = object()

    def __init__(self, manager: JobManager, job_id: str, initial: list[dict[str, Any]]):
        self._manager = manager
        self.job_id = job_id
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=SUBSCRIBER_QUEUE)
        self._initial = collections.deque(initial)
        self.closed = False
        self.dropped = 0

    def _put(self, event: dict[str, Any] | object) -> None:
        try:
            self._queue.put_nowait(event)
        except asyncio.QueueFull:
            if event is Subscription._CLOSED or (
                isinstance(event, dict) and event["event"] == "done"
            ):
                # Make room: the end of the stream must arrive.
                with contextlib.suppress(asyncio.QueueEmpty):
                    self._queue.get_nowait()
                self._queue.put_nowait(event)
            else:
                self.dropped += 1

    async def next(self, timeout: float | None = None) -> dict[str, Any] | None:
        """The next event; None on timeout. Raises StopAsyncIteration at the end."""
        if self._initial:
            ev = self._initial.popleft()
        elif self.closed:
            raise StopAsyncIteration
        else:
            try:
                ev = await asyncio.wait_for(self._queue.get(), timeout)
            except TimeoutError:
                return None
        if ev is Subscription._CLOSED:
            self.close()
            raise StopAsyncIteration
        if ev["event"] == "done":
            self.close()
        return ev

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> dict[str, Any]:
        while True:
            ev = await self.next(timeout=None)
            if ev is not None:
                return ev

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._manager._unsubscribe(self)


# ---------------------------------------------------------------------------- manager


class QueueFullError(Exception):
    pass


class JobManager:
    """Jobs on the event loop: submit, get, cancel, subscribe (see module docstring)."""

    def __init__(
        self,
        store: JobStore,
        *,
        workers: int | None = None,
        max_queued: int = 10_000,
        budget_grace: float = 10.0,
        cancel_grace: float = 5.0,
    ):
        self.store = store
        self.size = workers or default_workers()
        self.max_queued = max_queued
        self.budget_grace = budget_grace
        self.cancel_grace = cancel_grace
        self.pool: WorkerPool | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._queue: collections.deque[str] = collections.deque()
        self._live: dict[str, _Live] = {}
        self._watchdog: asyncio.Task | None = None
        self.closing = False
        self.recovered = {"interrupted": 0, "requeued": 0}

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        interrupted, queued = self.store.recover()
        self.recovered = {"interrupted": interrupted, "requeued": len(queued)}
        for job_id in queued:
            job = self.store.get(job_id, with_plan=False)
            if job is not None:
                self._live[job_id] = _Live(job_id, job["time_limit"])
                self._queue.append(job_id)
        self.pool = WorkerPool(self.size, self.loop, self._on_message)
        self.pool.start()
        self._watchdog = asyncio.create_task(self._watch(), name="prepush-watchdog")

    async def stop(self) -> None:
        """Running jobs become interrupted; queued ones stay queued for the next start."""
        self.closing = True
        self.close_streams()
        if self._watchdog is not None:
            self._watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watchdog
        for live in list(self._live.values()):
            if live.status == "running":
                self.store.finish(
                    live.id, "interrupted", progress=live.progress, error=INTERRUPTED_MESSAGE
                )
                live.status = "interrupted"
        if self.pool is not None:
            await self.pool.stop()

    def close_streams(self) -> None:
        """End every event stream now (server shutdown: open streams block it)."""
        self.closing = True
        for live in self._live.values():
            for sub in list(live.subscribers):
                sub._put(Subscription._CLOSED)

    def close_streams_threadsafe(self) -> None:
        if self.loop is not None and not self.loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self.close_streams)

    # ------------------------------------------------------------------ public API

    def submit(self, scenario, overrides: dict[str, Any] | None = None) -> str:
        """Queue a plan of ``scenario`` (a :class:`planner.scenario.Scenario`) with
        ``overrides`` (see :class:`server.models.Overrides`) applied; returns the job id.
        Raises :class:`server.models.InputError` for bad overrides."""
        return self.submit_many(scenario, [overrides or {}])[1][0]

    def submit_many(
        self,
        scenario,
        items: list[dict[str, Any]],
        *,
        batch_request: dict[str, Any] | None = None,
        max_time_limit: float | None = None,
        field_prefix: Callable[[int], str] | None = None,
    ) -> tuple[str | None, list[str]]:
        """Queue one job per overrides dict; a batch when ``batch_request`` is given.
        All or nothing: the overrides of every item are validated first."""
        rows = prepare_jobs(
            scenario, items, max_time_limit=max_time_limit, field_prefix=field_prefix
        )
        return self.submit_prepared(scenario.name, rows, batch_request=batch_request)

    def submit_prepared(
        self,
        scenario_name: str,
        rows: list[dict[str, Any]],
        *,
        batch_request: dict[str, Any] | None = None,
    ) -> tuple[str | None, list[str]]:
        """Queue rows made by :func:`prepare_jobs` (which may run in a thread)."""
        if len(self._queue) + len(rows) > self.max_queued:
            raise QueueFullError(
                f"{len(self._queue)} plans are queued; the server holds at most {self.max_queued}"
            )
        now = time.time()
        batch_id = None if batch_request is None else _new_id()
        rows = [
            {
                **row,
                "id": _new_id(),
                "batch_id": batch_id,
                "batch_index": None if batch_id is None else i,
                "created_at": now,
            }
            for i, row in enumerate(rows)
        ]
        batch = (
            None
            if batch_id is None
            else {
                "id": batch_id,
                "scenario_name": scenario_name,
                "created_at": now,
                "size": len(rows),
                "request": batch_request,
            }
        )
        self.store.insert_jobs(rows, batch)
        for row in rows:
            self._live[row["id"]] = _Live(row["id"], row["time_limit"])
            self._queue.append(row["id"])
        self._dispatch()
        return batch_id, [r["id"] for r in rows]

    def get(self, job_id: str, *, with_plan: bool = True) -> dict[str, Any] | None:
        """The job record (plan parsed when done), with live progress while it runs."""
        job = self.store.get(job_id, with_plan=with_plan)
        if job is None:
            return None
        self._overlay(job)
        if with_plan:
            plan = job.pop("plan", None)
            job["plan"] = None if plan is None else json.loads(plan)
        return job

    def _overlay(self, job: dict[str, Any]) -> None:
        live = self._live.get(job["id"])
        if live is not None and live.status == "running" and job["status"] == "running":
            job["progress"] = self._progress_view(live)
            job["cancel_requested"] = job["cancel_requested"] or live.cancel_requested

    def list(self, *, status: str | None = None, limit: int = 50) -> list[dict[str, Any]]:
        jobs = self.store.list(status=status, limit=limit)
        for job in jobs:
            self._overlay(job)
        return jobs

    def get_batch(self, batch_id: str) -> dict[str, Any] | None:
        batch = self.store.get_batch(batch_id)
        if batch is not None:
            for job in batch["items"]:
                self._overlay(job)
        return batch

    def cancel(self, job_id: str) -> dict[str, Any] | None:
        """Cancel a queued or running job (a running one stops within ~50 ms); returns the
        job record, None if there is no such job. Finished jobs are left as they are."""
        job = self.store.get(job_id, with_plan=False)
        if job is None:
            return None
        live = self._live.get(job_id)
        if live is None or job["status"] not in ("queued", "running"):
            return self.get(job_id)
        live.cancel_requested = True
        self.store.set_cancel_requested(job_id)
        if live.status == "queued":
            with contextlib.suppress(ValueError):
                self._queue.remove(job_id)
            self._finish(live, "cancelled", error=None)
        elif live.status == "running" and live.cancel_sent is None:
            self._send_cancel(live)
        return self.get(job_id)

    def cancel_batch(self, batch_id: str) -> dict[str, Any] | None:
        batch = self.store.get_batch(batch_id)
        if batch is None:
            return None
        for job in batch["items"]:
            if job["status"] in ("queued", "running"):
                self.cancel(job["id"])
        return self.get_batch(batch_id)

    async def wait(self, job_id: str, timeout: float | None = None) -> bool:
        """Wait until the job is finished; False on timeout."""
        live = self._live.get(job_id)
        if live is None:
            return True
        try:
            await asyncio.wait_for(live.finished.wait(), timeout)
            return True
        except TimeoutError:
            return False

    def subscribe(self, job_id: str) -> Subscription | None:
        """Events of a job, starting with a ``status`` snapshot (None: no such job). A
        finished job gives ``status`` then ``done``; a running one replays its tree."""
        job = self.get(job_id, with_plan=False)
        if job is None:
            return None
        job.pop("plan", None)
        initial: list[dict[str, Any]] = [{"event": "status", "data": job}]
        live = self._live.get(job_id)
        if live is None or live.status not in ("queued", "running") or self.closing:
            initial.append({"event": "done", "data": _done_data(job)})
            return Subscription(self, job_id, initial)
        initial.extend(live.replay)
        sub = Subscription(self, job_id, initial)
        live.subscribers.add(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        live = self._live.get(sub.job_id)
        if live is not None:
            live.subscribers.discard(sub)

    def stats(self) -> dict[str, int]:
        return {
            "queued": len(self._queue),
            "running": sum(1 for v in self._live.values() if v.status == "running"),
            "workers": self.size,
            "workers_alive": self.pool.alive() if self.pool else 0,
            "workers_ready": self.pool.ready() if self.pool else 0,
        }

    # ------------------------------------------------------------------ internals

    def _progress_view(self, live: _Live) -> dict[str, Any]:
        p = dict(live.progress)
        p.pop("done", None)
        elapsed = float(p.get("elapsed", 0.0))
        p["fraction"] = min(1.0, elapsed / live.time_limit) if live.time_limit > 0 else 0.0
        return p

    def _emit(self, live: _Live, event: str, data: dict[str, Any], replay: bool = False):
        ev = {"event": event, "data": data}
        if replay:
            live.replay.append(ev)
        for sub in list(live.subscribers):
            sub._put(ev)

    def _dispatch(self) -> None:
        if self.pool is None or self.closing:
            return
        for w in self.pool.workers:
            if not self._queue:
                return
            if w.job is not None or not w.process.is_alive():
                continue
            job_id = self._queue.popleft()
            live = self._live[job_id]
            scenario_json = self.store.scenario_of(job_id)
            if scenario_json is None or not self.pool.send(w, ("run", job_id, scenario_json)):
                self._queue.appendleft(job_id)
                continue
            w.job = job_id
            live.status = "running"
            live.worker = w.index
            live.started = time.monotonic()
            self.store.mark_running(job_id)
            self._emit(live, "running", {"worker": w.index})

    def _send_cancel(self, live: _Live) -> None:
        live.cancel_sent = time.monotonic()
        if self.pool is not None and live.worker is not None:
            self.pool.send(self.pool.workers[live.worker], ("cancel", live.id))

    def _finish(
        self,
        live: _Live,
        status: str,
        *,
        error: str | None,
        plan_json: str | None = None,
        summary: dict[str, Any] | None = None,
    ) -> None:
        progress = self._progress_view(live) if live.progress else None
        if status == "done" and progress is not None:
            progress["fraction"] = 1.0
        self.store.finish(
            live.id, status, progress=progress, summary=summary, plan_json=plan_json, error=error
        )
        live.status = status
        data = {"status": status, "summary": summary or {}, "error": error}
        self._emit(live, "done", data)
        live.finished.set()
        del self._live[live.id]

    def _worker_for(self, index: int, generation: int):
        if self.pool is None:
            return None
        w = self.pool.workers[index]
        return w if w.generation == generation else None

    def _on_message(self, index: int, generation: int, msg: tuple) -> None:
        try:
            self._handle(index, generation, msg)
        except Exception:  # never let a bad message kill the loop's callback
            log.exception("while handling planner worker message %r", msg[:2])

    def _handle(self, index: int, generation: int, msg: tuple) -> None:
        w = self._worker_for(index, generation)
        if w is None:
            return
        kind = msg[0]
        if kind == "ready":
            w.ready = True
            w.pid = msg[1]
            self._dispatch()
            return
        if kind == "died":
            self._worker_died(w, msg[1])
            return
        job_id = msg[1]
        live = self._live.get(job_id)
        if live is None or w.job != job_id:
            return
        if kind == "progress":
            _, _, progress, edges, labels = msg
            live.progress = progress
            view = self._progress_view(live)
            if edges:
                keep = live.replay_edges + len(edges) <= REPLAY_EDGES
                if keep:
                    live.replay_edges += len(edges)
                self._emit(live, "tree", {"edges": edges, "labels": labels}, replay=keep)
            self._emit(live, "progress", view)
            if progress.get("best_cost") != live.best_cost:
                live.best_cost = progress.get("best_cost")
                self._emit(
                    live,
                    "best",
                    {
                        "best_cost": live.best_cost,
                        "best_switch_overs": progress.get("best_switch_overs"),
                        "elapsed": progress.get("elapsed"),
                    },
                    replay=True,
                )
            now = time.monotonic()
            if now - live.last_db_write >= DB_PROGRESS_INTERVAL:
                live.last_db_write = now
                self.store.set_progress(job_id, view)
            return
        w.job = None
        if kind == "done":
            _, _, plan_json, cancelled = msg
            plan = json.loads(plan_json)
            summary = plan_summary(plan)
            if cancelled and live.cancel_requested:
                self._finish(live, "cancelled", error=None, plan_json=plan_json, summary=summary)
            elif cancelled:
                self._finish(
                    live,
                    "failed",
                    error=live.kill_reason or "stopped by the server",
                    plan_json=plan_json,
                    summary=summary,
                )
            else:
                self._finish(live, "done", error=None, plan_json=plan_json, summary=summary)
        elif kind == "failed":
            self._finish(live, "failed", error=str(msg[2]))
        self._dispatch()

    def _worker_died(self, w, exitcode) -> None:
        assert self.pool is not None
        job_id, w.job = w.job, None
        live = self._live.get(job_id) if job_id else None
        if self.pool.stopping or self.closing:
            return
        if live is not None:
            if live.cancel_requested:
                self._finish(live, "cancelled", error=None)
            else:
                reason = live.kill_reason or f"the planner process died (exit code {exitcode})"
                self._finish(live, "failed", error=reason)
        log.warning("planner worker %d exited (%s); starting a new one", w.index, exitcode)
        self.pool.respawn(w.index)

    async def _watch(self) -> None:
        """Enforce time budgets: cancel a plan that overruns, kill a worker that ignores it."""
        while True:
            await asyncio.sleep(0.5)
            try:
                self._watch_once()
            except Exception:
                log.exception("watchdog")

    def _watch_once(self) -> None:
        if self.pool is None:
            return
        now = time.monotonic()
        for live in list(self._live.values()):
            if live.status != "running" or live.started is None:
                continue
            overrun = now - live.started > live.time_limit + self.budget_grace
            if overrun and live.cancel_sent is None:
                live.kill_reason = (
                    f"the plan overran its time budget ({live.time_limit:g} s) and was stopped"
                )
                self._send_cancel(live)
            elif live.cancel_sent is not None and now - live.cancel_sent > self.cancel_grace:
                if live.worker is not None:
                    live.kill_reason = live.kill_reason or "the planner did not stop in time"
                    self.pool.kill(self.pool.workers[live.worker])
                    live.cancel_sent = now  # once


def prepare_jobs(
    scenario,
    items: list[dict[str, Any]],
    *,
    max_time_limit: float | None = None,
    field_prefix: Callable[[int], str] | None = None,
) -> list[dict[str, Any]]:
    """Validate each item's overrides against the scenario (raises
    :class:`server.models.InputError`); the rows to queue. Pure: safe in any thread."""
    from server.models import apply_overrides

    rows = []
    for i, changes in enumerate(items):
        sc = apply_overrides(
            scenario,
            changes,
            max_time_limit=max_time_limit,
            prefix=field_prefix(i) if field_prefix else "",
        )
        rows.append(
            {
                "scenario_name": sc.name,
                "scenario": sc.spec.model_dump_json(),
                "overrides": changes,
                "time_limit": float(sc.spec.planner.time_limit),
            }
        )
    return rows


def plan_summary(plan: dict[str, Any]) -> dict[str, Any]:
    err = plan.get("final_error") or {}
    return {
        "found": bool(plan.get("found")),
        "reason": plan.get("reason"),
        "pushes": len(plan.get("pushes") or []),
        "switch_overs": plan.get("switch_overs"),
        "planning_time_s": finite(plan.get("planning_time_s")),
        "iterations": plan.get("iterations"),
        "tree_size": plan.get("tree_size"),
        "cost": finite(plan.get("cost")),
        "final_position_error_m": finite(err.get("position_m")),
        "final_angle_error_rad": finite(err.get("angle_rad")),
    }


def _done_data(job: dict[str, Any]) -> dict[str, Any]:
    return {"status": job["status"], "summary": job.get("summary") or {}, "error": job["error"]}


def _new_id() -> str:
    return secrets.token_hex(8)
