"""The job manager's Python API (what the scene reuses: ``app.state.jobs``), in-process,
and the app's scene switch."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import pytest
from conftest import UNREACHABLE_GOAL, UNREACHABLE_SCENARIO

from planner.scenario import parse_scenario
from server.app import SceneUnavailableError, create_app
from server.jobs import JobStore
from server.models import InputError
from server.workers import JobManager


async def _until(predicate, timeout: float = 30.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not predicate():
        assert loop.time() < deadline, "timed out"
        await asyncio.sleep(0.02)


def test_manager_submit_subscribe_cancel(tmp_path):
    async def main() -> None:
        store = JobStore(tmp_path / "jobs.db")
        assert store.journal_mode == "wal"
        jobs = JobManager(store, workers=1)
        await jobs.start()
        try:
            scenario = parse_scenario(UNREACHABLE_SCENARIO)
            job_id = jobs.submit(scenario, {"goal": UNREACHABLE_GOAL, "time_limit": 1.0})
            events = [ev async for ev in jobs.subscribe(job_id)]
            assert events[0]["event"] == "status"
            assert events[-1]["event"] == "done"
            assert {"progress", "tree"} <= {ev["event"] for ev in events}
            job = jobs.get(job_id)
            assert job["status"] == "done"
            assert job["plan"]["found"] is False
            assert job["plan"]["scenario"]["goal"] == UNREACHABLE_GOAL

            long_id = jobs.submit(scenario, {"goal": UNREACHABLE_GOAL, "time_limit": 30.0})
            await _until(lambda: jobs.get(long_id, with_plan=False)["status"] == "running")
            sub = jobs.subscribe(long_id)
            first = await sub.next(timeout=10)
            assert first["event"] == "status" and first["data"]["status"] == "running"
            jobs.cancel(long_id)
            assert await jobs.wait(long_id, timeout=10)
            rest = [ev async for ev in sub]
            assert rest[-1] == {
                "event": "done",
                "data": {
                    "status": "cancelled",
                    "summary": rest[-1]["data"]["summary"],
                    "error": None,
                },
            }
            assert jobs.get(long_id)["status"] == "cancelled"
            assert jobs.subscribe("no-such-job") is None
            assert jobs.get("no-such-job") is None
            with pytest.raises(InputError) as err:
                jobs.submit(scenario, {"grip_force": -1.0})
            assert err.value.errors[0][0] == "grip_force"
        finally:
            await jobs.stop()
            store.close()

    asyncio.run(main())


def test_scene_false_imports_no_viser(tmp_path):
    code = (
        "import sys; from server.app import create_app; "
        f"create_app({str(tmp_path / 'x.db')!r}, scene=False); "
        "print('viser' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_scene_true_without_scene_module_is_a_clear_error(tmp_path, monkeypatch):
    import server

    monkeypatch.setitem(sys.modules, "server.scene", None)  # import now raises ImportError
    monkeypatch.delattr(server, "scene", raising=False)  # (another test's import of it)
    with pytest.raises(SceneUnavailableError, match="--no-scene"):
        create_app(tmp_path / "x.db", scene=True)
