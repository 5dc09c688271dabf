"""The job manager: planning jobs queued in SQLite, run as tasks on the Dask engine.

:class:`JobManager` owns the queue of the :class:`~server.jobs.JobStore` (the record of
truth), hands jobs to the :class:`~server.engine.Engine` as worker threads come free
, persists every state change, fans events
out to subscribers (the SSE endpoint, the scene) and enforces the time budget with a
watchdog. A job is ``running`` from the moment its task starts on a worker; a task whose
worker dies is run again by Dask (bounded), and its result is written once.

All :class:`JobManager` methods must be called on the event loop's thread.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import os
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from server.engine import (
    Engine,
    Outcome,
    decode_tree,
    finite,
    job_error_message,
    usable_cores,
)

__all__ = ["JobManager", "QueueFullError", "job_error_message", "plan_summary"]
from server.jobs import INTERRUPTED_MESSAGE, JobStore

log = logging.getLogger("uvicorn.error")

DB_PROGRESS_INTERVAL = 1.0
"""Seconds between progress writes to the database for one job."""
REPLAY_EDGES = 20_000
"""Tree edges kept per running job for late subscribers (~400 bytes each in memory); a
subscriber that comes later than that sees the tree from where it joined."""
SUBSCRIBER_QUEUE = 4096
REFRESH_INTERVAL = 1.0
"""Seconds between looks at the cluster's size."""


def default_workers() -> int:
    env = os.environ.get("PREPUSH_WORKERS")
    if env:
        return max(1, int(env))
    return usable_cores()


# ---------------------------------------------------------------------------- live state


@dataclass
class _Live:
    """What the manager keeps in memory about a queued or running job."""

    id: str
    time_limit: float
    status: str = "queued"
    progress: dict[str, Any] = field(default_factory=dict)
    worker: str | None = None
    dispatched: bool = False
    attempts: int = 0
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
        cluster: str | None = None,
        engine: Engine | None = None,
        max_queued: int = 10_000,
        budget_grace: float = 10.0,
        cancel_grace: float = 5.0,
        scene: bool = False,
    ):
        """``cluster``: a Dask scheduler's address, else an embedded cluster of
        ``workers`` processes is started; ``engine``: one already running (not closed
        by :meth:`stop`); ``scene``: place the live scene's actor before queued jobs
        take the workers."""
        self.store = store
        self.size = workers or default_workers()
        self.cluster = cluster
        self.max_queued = max_queued
        self.budget_grace = budget_grace
        self.cancel_grace = cancel_grace
        self.engine: Engine | None = engine
        self._owns_engine = engine is None
        self._scene = scene
        self.loop: asyncio.AbstractEventLoop | None = None
        self._queue: collections.deque[str] = collections.deque()
        self._live: dict[str, _Live] = {}
        self._in_flight = 0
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
        if self.engine is None:
            try:
                self.engine = await asyncio.to_thread(
                    Engine.start, self.cluster, workers=self.size, scene=self._scene
                )
            except OSError as exc:
                where = f"the Dask scheduler at {self.cluster}" if self.cluster else "Dask"
                raise RuntimeError(f"cannot plan on {where}: {exc}") from exc
        self._dispatch()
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
        if self.engine is not None:
            for live in self._live.values():
                if live.dispatched:
                    self.engine.cancel(live.id, started=live.status == "running")
            if self._owns_engine:
                await asyncio.to_thread(self.engine.close)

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
        from server.models import prepare_rows

        rows = prepare_rows(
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
        """Queue rows made by :func:`server.models.prepare_rows` (which may run in a
        thread); a "refused" row is stored finished, not queued."""
        queued = sum(row.get("status", "queued") == "queued" for row in rows)
        if len(self._queue) + queued > self.max_queued:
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
            if row.get("status", "queued") != "queued":
                continue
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
        """Cancel a queued or running job (a running one stops within milliseconds: its
        task's Dask Event is set); returns the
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
            if live.dispatched and self.engine is not None:
                self.engine.cancel(job_id, started=False)
            else:
                with contextlib.suppress(ValueError):
                    self._queue.remove(job_id)
            self._finish(live, "cancelled", error=None)
        elif live.status == "running" and live.cancel_sent is None:
            self._cancel_task(live)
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
        """Queue and cluster sizes (``workers``: what an embedded cluster was started
        with, else the workers connected now)."""
        engine = self.engine
        connected = 0 if engine is None else engine.workers
        expected = engine.expected_workers if engine is not None else None
        return {
            "queued": sum(1 for v in self._live.values() if v.status == "queued"),
            "running": sum(1 for v in self._live.values() if v.status == "running"),
            "workers": connected if expected is None else expected,
            "workers_alive": connected,
            "workers_ready": connected,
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

    def _capacity(self) -> int:
        """Tasks this manager keeps on the cluster: one per worker thread (the rest wait
        here, in the order of the store, and can be cancelled without a round trip)."""
        nthreads = self.engine.nthreads if self.engine is not None else 0
        return max(nthreads, 1)

    def _dispatch(self) -> None:
        if self.engine is None or self.closing:
            return
        while self._queue and self._in_flight < self._capacity():
            job_id = self._queue.popleft()
            live = self._live[job_id]
            scenario_json = self.store.scenario_of(job_id)
            if scenario_json is None:
                continue
            self.engine.submit(
                job_id,
                scenario_json,
                {},
                on_event=lambda msg, j=job_id: self._post(self._on_event, j, msg),
                on_done=lambda out, j=job_id: self._post(self._on_done, j, out),
            )
            live.dispatched = True
            self._in_flight += 1

    def _post(self, fn, *args) -> None:
        """From the engine's threads onto the loop."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # loop closed at shutdown
            loop.call_soon_threadsafe(self._guarded, fn, *args)

    def _guarded(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # never let one event kill the loop's callback
            log.exception("while handling a planner event")

    def _cancel_task(self, live: _Live) -> None:
        live.cancel_sent = time.monotonic()
        if self.engine is not None:
            self.engine.cancel(live.id)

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
        if live.dispatched:
            live.dispatched = False
            self._in_flight -= 1
            self._dispatch()

    def _on_event(self, job_id: str, msg: dict[str, Any]) -> None:
        live = self._live.get(job_id)
        if live is None or not live.dispatched:
            return
        if msg["kind"] == "start":
            self._on_start(live, msg)
        elif msg["kind"] == "progress" and live.status == "running":
            self._on_progress(live, msg)

    def _on_start(self, live: _Live, msg: dict[str, Any]) -> None:
        live.attempts += 1
        live.worker = msg.get("worker")
        live.started = time.monotonic()
        self.store.mark_running(live.id, live.attempts)
        if live.attempts == 1:
            live.status = "running"
        else:
            # Its worker died and Dask runs it again: the tree starts over.
            log.warning("job %s: attempt %d on %s", live.id, live.attempts, live.worker)
            live.replay.clear()
            live.replay_edges = 0
            live.best_cost = None
            live.progress = {}
        self._emit(live, "running", {"worker": live.worker, "attempt": live.attempts})

    def _on_progress(self, live: _Live, msg: dict[str, Any]) -> None:
        progress = msg["progress"]
        live.progress = progress
        view = self._progress_view(live)
        edges, labels = decode_tree(msg)
        if len(edges):
            keep = live.replay_edges + len(edges) <= REPLAY_EDGES
            if keep:
                live.replay_edges += len(edges)
            tree = {
                "edges": edges.astype(float).round(6).tolist(),
                "labels": labels.tolist(),
            }
            self._emit(live, "tree", tree, replay=keep)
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
            self.store.set_progress(live.id, view)

    def _on_done(self, job_id: str, outcome: Outcome) -> None:
        live = self._live.get(job_id)
        if live is None or not live.dispatched:
            return
        if outcome.status == "failed":
            self._finish(live, "failed", error=live.kill_reason or outcome.error)
            return
        if outcome.status == "cancelled" or outcome.result is None:
            status = "cancelled" if live.cancel_requested else "failed"
            self._finish(live, status, error=None if live.cancel_requested else "task lost")
            return
        plan_json = outcome.result["plan"]
        summary = plan_summary(json.loads(plan_json))
        if outcome.result["cancelled"] and live.cancel_requested:
            status, error = "cancelled", None
        elif outcome.result["cancelled"]:
            status, error = "failed", live.kill_reason or "stopped by the server"
        else:
            status, error = "done", None
        self._finish(live, status, error=error, plan_json=plan_json, summary=summary)

    async def _watch(self) -> None:
        """Follow the cluster's size; enforce time budgets: cancel a plan that overruns,
        give up on one that ignores it."""
        last_refresh = 0.0
        while True:
            await asyncio.sleep(0.5)
            try:
                now = time.monotonic()
                if self.engine is not None and now - last_refresh >= REFRESH_INTERVAL:
                    last_refresh = now
                    await asyncio.to_thread(self.engine.refresh)
                    self._dispatch()
                self._watch_once()
            except Exception:
                log.exception("watchdog")

    def _watch_once(self) -> None:
        if self.engine is None:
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
                self._cancel_task(live)
            elif live.cancel_sent is not None and now - live.cancel_sent > self.cancel_grace:
                live.kill_reason = live.kill_reason or "the planner did not stop in time"
                self.engine.abandon(live.id, live.worker)
                self._finish(live, "failed", error=live.kill_reason)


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
        "blocked": plan.get("blocked"),
        **threshold_summary(plan),
    }


def threshold_summary(plan: dict[str, Any]) -> dict[str, Any]:
    """The switch-over threshold and how the search got to its plan: whether the plan
    is at or under it, and each improvement of the best plan (time, switch-overs)."""
    history = plan.get("history") or []
    return {
        "threshold": plan.get("threshold"),
        "threshold_met": bool(plan.get("threshold_met")),
        "first_plan_time_s": finite(history[0]["time_s"]) if history else None,
        "history": [
            {"time_s": finite(h["time_s"]), "switch_overs": h["switch_overs"]} for h in history
        ],
    }


def _done_data(job: dict[str, Any]) -> dict[str, Any]:
    return {"status": job["status"], "summary": job.get("summary") or {}, "error": job["error"]}


def _new_id() -> str:
    return secrets.token_hex(8)
