"""The live scene plans on the Dask engine: a :class:`server.engine.ScenePlanner` calling a
Dask actor in a worker process of its own (a real embedded cluster). Progress arrives
before the result, a newer job or a Stop ends the running one with its partial plan, batch
plans never run in the scene's worker, and a killed scene worker is replaced."""

from __future__ import annotations

import json
import os
import queue
import signal
import time

import pytest
from conftest import QUICK

from planner.scenario import load_scenario
from server.engine import Engine, ScenePlanner

UNREACHABLE_GOAL = [0.02, 0.0, 0.0]


@pytest.fixture(scope="module")
def engine():
    eng = Engine.start(workers=1, scene=True)
    try:
        yield eng
    finally:
        eng.close()


@pytest.fixture
def scene(engine):
    events: queue.Queue = queue.Queue()
    planner = ScenePlanner(engine, events.put)
    try:
        yield planner, events
    finally:
        planner.close()


def _quick() -> str:
    return load_scenario(QUICK).to_json()


def _unreachable() -> str:
    """Only the bottom pusher: the 20 mm slide is never reached, the tree keeps growing."""
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["pushers"] = [p for p in spec["pushers"] if p["name"] == "bottom"]
    spec["goal"] = UNREACHABLE_GOAL
    spec["planner"]["time_limit"] = 30.0
    return json.dumps(spec)


def _until_end(events: queue.Queue, job: int, timeout: float = 60.0) -> list[tuple]:
    """This job's messages up to and including its result."""
    out = []
    deadline = time.monotonic() + timeout
    while True:
        msg = events.get(timeout=max(0.1, deadline - time.monotonic()))
        if msg[1] != job:
            continue
        out.append(msg)
        if msg[0] in ("done", "error", "cancelled"):
            return out


def _scene_worker(engine: Engine) -> str:
    return engine._scene_nanny.worker_address


def test_a_scene_plan_streams_its_tree_then_its_result(engine, scene):
    planner, events = scene
    job = planner.submit(_quick(), {"first_plan": True})
    msgs = _until_end(events, job)
    kinds = [m[0] for m in msgs]
    assert kinds[-1] == "done" and set(kinds[:-1]) == {"progress"}, kinds
    # Every progress event came before the result: the last one is the planner's final.
    assert msgs[-2][2]["done"] is True
    edges = sum(len(m[2]["new_edges"]) for m in msgs[:-1])
    plan = json.loads(msgs[-1][2]["plan"])
    assert plan["found"]
    assert msgs[-1][2]["stopped_by"] in (None, "first plan")
    assert edges == plan["tree_size"] - 1  # the whole tree, each edge once
    time.sleep(0.5)  # nothing of the job trails its result
    assert all(m[1] != job for m in list(events.queue))
    # The actor lives in the scene's own worker process.
    assert set(engine.client.who_has(planner._future).values()) == {(_scene_worker(engine),)}


def test_a_newer_job_or_stop_ends_the_running_one(scene):
    planner, events = scene
    first = planner.submit(_unreachable())
    assert _until_first_progress(events, first)
    second = planner.submit(_quick(), {"first_plan": True})
    msgs = _until_end(events, first, timeout=10)
    assert msgs[-1][0] == "done" and msgs[-1][2]["stopped_by"] == "user"
    assert json.loads(msgs[-1][2]["plan"])["reason"] == "cancelled"
    assert _until_end(events, second)[-1][0] == "done"

    third = planner.submit(_unreachable())
    assert _until_first_progress(events, third)
    t0 = time.monotonic()
    planner.cancel()
    msgs = _until_end(events, third, timeout=10)
    assert msgs[-1][2]["stopped_by"] == "user"
    assert time.monotonic() - t0 < 5.0  # loosely: the benchmark measures it


def _until_first_progress(events: queue.Queue, job: int) -> bool:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        msg = events.get(timeout=60)
        if msg[1] == job and msg[0] == "progress":
            return True
        assert msg[0] != "error", msg
    return False


def test_batch_plans_never_run_in_the_scene_worker(engine, scene):
    planner, events = scene
    done: queue.Queue = queue.Queue()
    starts: list[str] = []
    engine.submit(
        "placement-1",
        _quick(),
        {},
        on_event=lambda m: starts.append(m["worker"]) if m["kind"] == "start" else None,
        on_done=done.put,
    )
    job = planner.submit(_quick(), {"first_plan": True})
    assert _until_end(events, job)[-1][0] == "done"
    assert done.get(timeout=60).status == "done"
    assert starts and _scene_worker(engine) not in starts
    assert engine.nthreads == 1  # the scene's worker is not counted as plan capacity


def test_a_killed_scene_worker_is_replaced(engine, scene):
    planner, events = scene
    victim = _scene_worker(engine)
    pid = engine.client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 60
    while _scene_worker(engine) in (None, victim) or not _alive(engine, _scene_worker(engine)):
        assert time.monotonic() < deadline, "the nanny did not restart the scene worker"
        time.sleep(0.2)
    job = planner.submit(_quick(), {"first_plan": True})
    msgs = _until_end(events, job, timeout=90)
    assert msgs[-1][0] == "done", msgs[-1]
    assert json.loads(msgs[-1][2]["plan"])["found"]


def _alive(engine: Engine, address: str) -> bool:
    return address in engine.client.nthreads()


def test_on_a_busy_cluster_the_scene_says_it_waits_for_a_worker(monkeypatch):
    """No worker of the scene's own (as on an external cluster) and the only worker busy
    with a long plan: the re-plan is refused with the reason, and once the worker is free
    the next one places the actor and plans."""
    import server.engine as engine_mod

    monkeypatch.setattr(engine_mod, "SCENE_PLACE_S", 2.0)
    engine = Engine.start(workers=1)
    events: queue.Queue = queue.Queue()
    planner = ScenePlanner(engine, events.put)
    try:
        started, done = [], queue.Queue()
        engine.submit(
            "long",
            _unreachable(),
            {},
            on_event=lambda m: started.append(m) if m["kind"] == "start" else None,
            on_done=done.put,
        )
        deadline = time.monotonic() + 60
        while not started:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        job = planner.submit(_quick(), {"first_plan": True})
        msg = _until_end(events, job)[-1]
        assert msg[0] == "error" and "could not be placed" in msg[2], msg
        assert "no worker thread was free within 2 s" in msg[2], msg
        engine.cancel("long")
        assert done.get(timeout=30).status == "done"
        job = planner.submit(_quick(), {"first_plan": True})
        assert _until_end(events, job)[-1][0] == "done"
    finally:
        planner.close()
        engine.close()
