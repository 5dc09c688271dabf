"""Planning jobs on a real uvicorn process: submit, stream events, fetch, cancel, batch."""

from __future__ import annotations

import threading

from conftest import FINAL, QUICK, UNREACHABLE, read_events, wait_for_batch, wait_for_job

from planner.plan import Plan


def submit(api, **body) -> str:
    r = api.post("/api/plans", json={"scenario": QUICK, **body})
    assert r.status_code == 202, r.text
    sub = r.json()
    assert r.headers["location"] == sub["url"] == f"/api/plans/{sub['id']}"
    assert sub["events"] == f"{sub['url']}/events"
    return sub["id"]


def test_submit_and_fetch_the_plan(api):
    job_id = submit(api, time_limit=20.0, seed=3)
    job = wait_for_job(api, job_id)
    assert job["status"] == "done", job
    assert job["overrides"] == {"time_limit": 20.0, "seed": 3}
    plan = Plan.model_validate(job["plan"])
    assert plan.seed == 3
    assert plan.scenario.name == QUICK
    assert job["summary"]["found"] == plan.found
    assert job["summary"]["pushes"] == len(plan.pushes)
    assert job["progress"]["fraction"] == 1.0
    # The plan document alone, as `prepush plan --out` writes it.
    doc = api.get(f"/api/plans/{job_id}/plan").json()
    assert Plan.model_validate(doc) == plan
    # Listed, most recent first.
    listed = api.get("/api/plans", params={"status": "done"}).json()["jobs"]
    assert job_id in [j["id"] for j in listed]
    assert all(j["plan"] is None for j in listed)


def test_events_stream_while_running(api):
    # An unreachable goal: the planner uses its whole (short) budget and reports as it goes.
    job_id = submit(api, **UNREACHABLE, time_limit=1.0)
    events = read_events(api, f"/api/plans/{job_id}/events")
    names = [e for e, _ in events]
    assert names[0] == "status"
    assert names[-1] == "done"
    assert "progress" in names and "tree" in names
    progress = [d for e, d in events if e == "progress"]
    assert all(0.0 <= p["fraction"] <= 1.0 for p in progress)
    assert [p["nodes"] for p in progress] == sorted(p["nodes"] for p in progress)
    tree = [d for e, d in events if e == "tree"]
    edges = [edge for t in tree for edge in t["edges"]]
    assert all(len(edge) == 2 and len(edge[0]) == 3 for edge in edges)
    assert sum(len(t["labels"]) for t in tree) == len(edges)
    assert len(tree) < len(edges)  # batched, not one event per node
    done = events[-1][1]
    assert done["status"] == "done"
    assert done["summary"]["found"] is False
    # What blocked the search, in the summary as in the reason.
    blocked = done["summary"]["blocked"]
    assert blocked["kind"] == "stalled" and blocked["message"] in done["summary"]["reason"]
    assert f"{blocked['position_m'] * 1e3:.1f} mm" in done["summary"]["reason"]
    job = wait_for_job(api, job_id)
    assert job["plan"]["reason"] == done["summary"]["reason"]
    # A finished job's stream is its status and the end.
    again = read_events(api, f"/api/plans/{job_id}/events")
    assert [e for e, _ in again] == ["status", "done"]


def test_best_cost_event(api):
    job_id = submit(api, time_limit=20.0)
    events = read_events(api, f"/api/plans/{job_id}/events")
    job = wait_for_job(api, job_id)
    if job["summary"]["found"]:
        best = [d for e, d in events if e == "best"]
        # Either streamed live, or the job finished before we subscribed (status, done).
        assert best or [e for e, _ in events] == ["status", "done"]


def test_cancel_running_and_queued(api):
    # Two long jobs fill both workers; a third waits in the queue.
    long = {**UNREACHABLE, "time_limit": 30.0}
    a, b, c = (submit(api, **long) for _ in range(3))
    wait_for_job(api, a, statuses={"running"})
    wait_for_job(api, b, statuses={"running"})
    assert api.get(f"/api/plans/{c}").json()["status"] == "queued"
    # The server answers while both workers plan.
    assert api.get("/api/health").json()["running"] == 2
    r = api.post("/api/check", json={"scenario": QUICK, "pose": [0, 0, 0], "motion": [1e-3, 0, 0]})
    assert r.status_code == 200
    # Someone is watching a's events when it is cancelled.
    seen: list = []
    watcher = threading.Thread(
        target=lambda: seen.extend(read_events(api, f"/api/plans/{a}/events")), daemon=True
    )
    watcher.start()
    r = api.delete(f"/api/plans/{c}")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    for job_id in (a, b):
        r = api.delete(f"/api/plans/{job_id}")
        assert r.status_code in (200, 202), r.text
        job = wait_for_job(api, job_id)
        assert job["status"] == "cancelled"
        assert job["cancel_requested"] is True
        assert job["plan"]["reason"] == "cancelled"
    watcher.join(30)
    assert seen and seen[-1][0] == "done" and seen[-1][1]["status"] == "cancelled"
    # A DELETE of a finished job deletes it, plan and all.
    r = api.delete(f"/api/plans/{a}")
    assert r.status_code == 204
    assert api.get(f"/api/plans/{a}").status_code == 404


def test_batch_grid(api):
    grid = {"pusher_friction": [0.3, 0.6], "grip_force": [9.6, 12.0]}
    r = api.post("/api/batches", json={"scenario": QUICK, "grid": grid, "time_limit": 5.0})
    assert r.status_code == 202, r.text
    sub = r.json()
    assert sub["size"] == 4 and len(sub["jobs"]) == 4
    batch = wait_for_batch(api, sub["id"])
    assert batch["summary"]["total"] == 4
    assert batch["summary"]["all_finished"] is True
    assert sum(batch["summary"]["by_status"].values()) == 4
    combos = {
        (i["overrides"]["pusher_friction"], i["overrides"]["grip_force"]) for i in batch["items"]
    }
    assert combos == {(0.3, 9.6), (0.3, 12.0), (0.6, 9.6), (0.6, 12.0)}
    assert [i["index"] for i in batch["items"]] == [0, 1, 2, 3]
    assert all(i["overrides"]["time_limit"] == 5.0 for i in batch["items"])
    for item in batch["items"]:
        assert item["status"] == "done"
        job = api.get(f"/api/plans/{item['job_id']}").json()
        assert job["batch_id"] == sub["id"]
        pushers = job["plan"]["scenario"]["pushers"]
        assert {p["friction"] for p in pushers} == {item["overrides"]["pusher_friction"]}
        assert job["plan"]["scenario"]["fingers"]["grip_force"] == item["overrides"]["grip_force"]
    found = sum(1 for i in batch["items"] if i["found"])
    assert batch["summary"]["found"] == found


def test_batch_goals_and_items_and_cancel(api):
    goals = [[0.01, 0, 0], [0.015, 0, 0], [0.02, 0, 0]]
    r = api.post("/api/batches", json={"scenario": QUICK, "goals": goals, "time_limit": 5.0})
    assert r.status_code == 202, r.text
    batch = wait_for_batch(api, r.json()["id"])
    assert [i["overrides"]["goal"] for i in batch["items"]] == goals
    # Batch items share one scenario: the second one plans towards a goal out of reach.
    items = [{"seed": 1}, {"seed": 2, "goal": UNREACHABLE["goal"], "time_limit": 30.0}]
    r = api.post("/api/batches", json={"scenario": UNREACHABLE["scenario"], "items": items})
    assert r.status_code == 202, r.text
    batch_id = r.json()["id"]
    second = r.json()["jobs"][1]
    wait_for_job(api, second, statuses={"running"} | FINAL)
    r = api.delete(f"/api/batches/{batch_id}")
    assert r.status_code == 200
    batch = wait_for_batch(api, batch_id)
    assert batch["items"][1]["status"] == "cancelled"
    assert batch["items"][0]["overrides"] == {"seed": 1}


def test_a_plan_above_the_threshold_is_found_and_its_summary_says_so(api):
    """A random pivot goal whose every plan switches pushers (threshold 0): the job is
    done with a plan, and the summary carries the threshold, that it was not met, when
    the first plan came and each improvement's switch-overs, ending with the plan's."""
    r = api.post(
        "/api/plans",
        json={
            "scenario": "square-prism-pivot",
            "goal": [0.0066, 0.0006, -1.0158],
            "seed": 1,
            # An iteration budget, not a time budget: a loaded machine still gets plans.
            "time_limit": 60.0,
            "max_iterations": 300,
        },
    )
    assert r.status_code == 202, r.text
    job = wait_for_job(api, r.json()["id"])
    summary = job["summary"]
    assert job["status"] == "done" and summary["found"] is True
    assert summary["threshold"] == 0 and summary["threshold_met"] is False
    assert summary["reason"] == "iteration limit" and summary["switch_overs"] > 0
    history = summary["history"]
    assert history and history[-1]["switch_overs"] == summary["switch_overs"]
    sw = [h["switch_overs"] for h in history]
    assert sw == sorted(sw, reverse=True)
    assert summary["first_plan_time_s"] == history[0]["time_s"] < summary["planning_time_s"]
