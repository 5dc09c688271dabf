"""Issue 10 against a real server: each request that crashed, froze, bloated or blamed the
wrong field, as it was sent; the error shape everywhere; offline docs; Host allow-list;
resumable event streams; storage that grows with what users keep."""

from __future__ import annotations

import json
import sqlite3
import threading
import time

import httpx
import numpy as np
import pytest
from conftest import FINAL, QUICK, UNREACHABLE, health, loop_lag_since, serve_process, wait_for_job

from planner.scenario import load_scenario

CHECK = {"scenario": QUICK, "pose": [0, 0, 0], "motion": [0.0001, 0, 0]}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    env = {
        "PREPUSH_WORKERS": "1",
        "PREPUSH_MAX_TIME_LIMIT": "5",
        "PREPUSH_SSE_KEEPALIVE": "0.5",
        "PREPUSH_MAX_JOBS": "1000",
    }
    s = serve_process(tmp_path_factory.mktemp("hostile") / "jobs.db", env=env)
    yield s
    s.stop()


@pytest.fixture
def api(server):
    with httpx.Client(base_url=server.url, timeout=60.0) as client:
        yield client


def fields(r) -> dict[str, str]:
    body = r.json()
    assert set(body) == {"error", "detail"}, body
    assert body["detail"], body
    return {d["field"]: d["reason"] for d in body["detail"]}


def spec() -> dict:
    return load_scenario(QUICK).spec.model_dump(mode="json")


# ----------------------------------------------------------------------------- 1. crash


@pytest.mark.parametrize(
    "extra, field",
    [
        ({"pusher_friction": 1e300}, "pusher_friction"),
        ({"pusher_friction": 1e154}, "pusher_friction"),
        ({"pusher_friction": 1e6}, "pusher_friction"),
    ],
)
def test_huge_friction_is_refused_not_a_crash(server, api, extra, field):
    r = api.post(
        "/api/check", json={**CHECK, "scenario": "square-prism-offset-high-friction", **extra}
    )
    assert r.status_code == 422, r.text
    assert "<= 5" in fields(r)[field]
    assert server.running and api.get("/api/health").status_code == 200


def test_inline_friction_and_rho_are_refused_not_a_crash(server, api):
    doc = spec()
    doc["pushers"][1]["friction"] = 1e154
    r = api.post("/api/check", json={**CHECK, "scenario": doc})
    assert r.status_code == 422 and "<= 5" in fields(r)["scenario.pushers.1.friction"]
    doc = spec()
    doc["planner"]["rho"] = 1e-300
    for path in ("/api/check", "/api/plans"):
        body = {**CHECK, "scenario": doc} if path == "/api/check" else {"scenario": doc}
        r = api.post(path, json=body)
        assert r.status_code == 422 and "0.0001 m" in fields(r)["scenario.planner.rho"]
    assert server.running


# ----------------------------------------------------------------------------- 2. stall


def circle(n: int, r: float = 0.02) -> list[list[float]]:
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1).tolist()


def test_large_profiles_do_not_stall_the_server(server, api):
    """The 2,500- and 4,000-vertex profiles of the issue (10 s and 30 s on the loop) and a
    40,000-vertex one near the body limit: refused by the cap, and the server's event loop
    never lags by a second while they are in flight (its own probe, ``/api/health``'s
    ``loop``: the client's timings would also count this machine's load). /api/health
    answers throughout."""
    bodies = []
    for n in (2500, 4000, 40_000):
        doc = spec()
        doc["object"]["profile"] = circle(n)
        bodies.append({**CHECK, "scenario": doc})
    answers: list[httpx.Response] = []

    def send() -> None:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            for body in bodies:
                for path in ("/api/check", "/api/plans"):
                    answers.append(c.post(path, content=json.dumps(body), headers=JSON))

    bad = httpx.get(f"{server.url}/api/health", params={"lag_since": -1}, timeout=60)
    assert bad.status_code == 422 and "lag_since" in bad.text, bad.text
    tick = health(server)["loop"]["tick"]
    sender = threading.Thread(target=send)
    sender.start()
    while sender.is_alive():
        health(server)
        time.sleep(0.02)
    sender.join()
    assert loop_lag_since(server, tick) < 1000
    for r in answers:
        assert r.status_code in (413, 422), r.text
        if r.status_code == 422:
            assert "at most 1000" in fields(r)["scenario.object.profile"]


def test_the_loop_probe_sees_a_stall():
    """The probe reports a loop blocked for 0.3 s as a lag of about 0.3 s, since the tick
    before it, and nothing since a later tick."""
    import asyncio

    from server.loop_lag import LoopLag

    async def scenario() -> tuple[dict, dict, dict]:
        lag = LoopLag(tick_s=0.01)
        probe = asyncio.create_task(lag.run())
        await asyncio.sleep(0.05)
        before = lag.report()["tick"]
        time.sleep(0.3)  # blocks the loop, as a parse on it would
        await asyncio.sleep(0.05)
        after = lag.report()["tick"]
        await asyncio.sleep(0.05)
        probe.cancel()
        return lag.report(before), lag.report(after), lag.report()

    stalled, later, plain = asyncio.run(scenario())
    assert 250 <= stalled["worst_since_ms"] < 1000
    assert later["worst_since_ms"] < 250
    assert plain["worst_since_ms"] is None and plain["worst_ms"] >= 250


JSON = {"content-type": "application/json"}


# ----------------------------------------------------------------------------- 3. disk


def test_a_batch_stores_its_scenario_once(server, api):
    """An inline scenario with a long description and a large profile, 200 goals: the
    file grows by about one copy of it, not 200 (it was 362 MB for a 0.9 MB request)."""
    doc = spec()
    doc["description"] = "x" * 10_000
    doc["notes"] = {f"n{i}": "y" * 4000 for i in range(20)}
    goals = [[0.001 * (i % 10), 0.0, 0.0] for i in range(200)]
    body = {"scenario": doc, "goals": goals, "time_limit": 0.05, "max_iterations": 5}
    size = len(json.dumps(body))
    r = api.post("/api/batches", json={**body, "description": "x" * 900_000})
    assert r.status_code in (413, 422)
    before = used_bytes(server.db)
    r = api.post("/api/batches", json=body)
    assert r.status_code == 202, r.text
    batch_id = r.json()["id"]
    deadline = time.monotonic() + 120
    while not api.get(f"/api/batches/{batch_id}").json()["summary"]["all_finished"]:
        assert time.monotonic() < deadline
        time.sleep(0.2)
    with sqlite3.connect(server.db) as con:
        copies = con.execute("SELECT COUNT(*) FROM scenarios WHERE doc LIKE '%xxxxxxxxxx%'")
        assert copies.fetchone()[0] == 1
        plans = con.execute("SELECT plan FROM jobs WHERE batch_id=?", (batch_id,)).fetchall()
        assert all(json.loads(p)["scenario"] is None for (p,) in plans)
        request = con.execute("SELECT request FROM batches WHERE id=?", (batch_id,)).fetchone()
        assert len(request[0]) < 20_000
    grown = used_bytes(server.db) - before
    assert grown < 2 * size + 1_000_000, (grown, size)
    # The plans still come back whole, their scenario with the item's goal.
    item = api.get(f"/api/batches/{batch_id}").json()["items"][7]
    plan = api.get(f"/api/plans/{item['job_id']}/plan").json()
    assert plan["scenario"]["goal"] == goals[7]
    assert plan["scenario"]["description"] == doc["description"]
    # DELETE purges a finished batch: jobs, plans and the scenario no other job uses.
    r = api.delete(f"/api/batches/{batch_id}")
    assert r.status_code == 204
    assert api.get(f"/api/batches/{batch_id}").status_code == 404
    assert api.get(f"/api/plans/{item['job_id']}").status_code == 404
    with sqlite3.connect(server.db) as con:
        assert (
            con.execute("SELECT COUNT(*) FROM jobs WHERE batch_id=?", (batch_id,)).fetchone()[0]
            == 0
        )
        copies = con.execute("SELECT COUNT(*) FROM scenarios WHERE doc LIKE '%xxxxxxxxxx%'")
        assert copies.fetchone()[0] == 0


def used_bytes(db) -> int:
    """Pages in use in the database (the WAL, up to ~4 MB, comes and goes)."""
    with sqlite3.connect(db) as con:
        pages, free, size = (
            con.execute(f"PRAGMA {p}").fetchone()[0]
            for p in ("page_count", "freelist_count", "page_size")
        )
    return (pages - free) * size


def test_delete_purges_a_finished_plan(api):
    r = api.post("/api/plans", json={"scenario": QUICK, "time_limit": 2.0})
    job_id = r.json()["id"]
    assert wait_for_job(api, job_id)["status"] in FINAL
    assert api.delete(f"/api/plans/{job_id}").status_code == 204
    assert api.get(f"/api/plans/{job_id}").status_code == 404
    assert api.delete(f"/api/plans/{job_id}").status_code == 404


# ----------------------------------------------------------------------------- 4. blame


def test_the_right_field_is_blamed(api):
    r = api.post("/api/check", json={**CHECK, "start": [0.2, 0, 0]})
    assert r.status_code == 422 and "off the object" in fields(r)["start"]
    doc = spec()
    doc["pushers"][1]["name"] = doc["pushers"][0]["name"]
    r = api.post("/api/check", json={**CHECK, "scenario": doc})
    assert r.status_code == 422 and "unique" in fields(r)["scenario.pushers.1.name"]
    r = api.post("/api/check", json={**CHECK, "pose": [1e300, 1e300, 0]})
    assert r.status_code == 422
    assert set(fields(r)) == {"pose.0", "pose.1"} and "1 m" in fields(r)["pose.0"]


# ----------------------------------------------------------------------------- 5. plans = check


def test_plans_refuse_what_check_refuses(api):
    scaled = spec()
    scaled["object"]["profile"] = [[x * 1e150, z * 1e150] for x, z in scaled["object"]["profile"]]
    for extra in ({"scenario": scaled}, {"grip_force": 1e300}, {"goal": [0.2, 0, 0]}):
        answers = {}
        for path in ("/api/check", "/api/plans", "/api/batches"):
            body = {"scenario": QUICK, **extra}
            if path == "/api/check":
                body.update(pose=[0, 0, 0], motion=[0.0001, 0, 0])
            if path == "/api/batches":
                body["items"] = [{}]
            r = api.post(path, json=body)
            assert r.status_code == 422, (path, r.text)
            answers[path] = set(fields(r))
        assert answers["/api/check"] == answers["/api/plans"] == answers["/api/batches"], answers


def test_a_job_error_is_a_message_not_a_traceback():
    from server.workers import job_error_message

    try:
        raise ValueError("every pusher cone needs at least one face")
    except ValueError as exc:
        msg = job_error_message(exc)
    assert msg == "the planner failed: ValueError: every pusher cone needs at least one face"
    assert len(job_error_message(RuntimeError("x" * 10_000))) < 1100


# ----------------------------------------------------------------------------- 6. smaller


@pytest.mark.parametrize(
    "extra, field",
    [
        ({"time_limit": True}, "time_limit"),
        ({"time_limit": "1"}, "time_limit"),
        ({"seed": "7"}, "seed"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_no_coercion(api, extra, field):
    r = api.post("/api/plans", json={"scenario": QUICK, **extra})
    assert r.status_code == 422, r.text
    assert field in fields(r)


def test_one_error_shape_for_every_status(server, api):
    # 415: not JSON.
    r = api.post("/api/check", content=b"scenario=x", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "application/json" in fields(r)["header.content-type"]
    r = api.post("/api/check", data={"scenario": QUICK})
    assert r.status_code == 415
    # 400: not UTF-8, not JSON, nested too deep, empty.
    for raw in (b'{"scenario": "\xff\xfe"}', b"{not json", b"[" * 100_000, b""):
        r = api.post("/api/check", content=raw, headers=JSON)
        assert r.status_code == 400, (raw[:20], r.text)
        assert "body" in fields(r)
    # 404, 405, 413, 422.
    assert "path.job_id" in fields(api.get("/api/plans/nope"))
    r = api.put("/api/check", json=CHECK)
    assert r.status_code == 405 and fields(r)
    r = api.post("/api/plans", content=b"x" * (2 << 20), headers=JSON)
    assert r.status_code == 413 and "at most" in fields(r)["body"]
    # A long name is not echoed back whole.
    r = api.post("/api/check", json={**CHECK, "scenario": "n" * 100_000})
    assert r.status_code == 422 and len(r.text) < 2000


def test_docs_are_served_offline(api):
    html = api.get("/docs").text
    assert "cdn" not in html.lower() and "unpkg" not in html.lower()
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css"):
        url = next(part.split('"')[0] for part in html.split('"/')[1:] if asset in part)
        r = api.get("/" + url)
        assert r.status_code == 200 and len(r.content) > 10_000, url
    redoc = api.get("/redoc").text
    assert "redoc.standalone.js" in redoc and "cdn" not in redoc.lower()
    doc = api.get("/openapi.json").json()
    post = doc["paths"]["/api/plans"]["post"]
    assert "Location" in post["responses"]["202"]["headers"]
    schema = post["requestBody"]["content"]["application/json"]["schema"]
    assert schema["$ref"].rsplit("/", 1)[1] in doc["components"]["schemas"]
    for code in ("400", "413", "415", "422", "429"):
        assert code in post["responses"], code


def test_host_allow_list(server):
    r = httpx.get(f"{server.url}/api/health", headers={"host": "evil.example:80"})
    assert r.status_code == 400 and "header.host" in fields(r)
    for host in (f"127.0.0.1:{server.port}", f"localhost:{server.port}"):
        assert httpx.get(f"{server.url}/api/health", headers={"host": host}).status_code == 200


def test_allowed_hosts_widen_with_host():
    from server.app import allowed_hosts

    assert set(allowed_hosts("127.0.0.1")) == {"127.0.0.1", "localhost", "::1"}
    assert "10.1.2.3" in allowed_hosts("10.1.2.3")
    assert allowed_hosts("0.0.0.0") == ["*"]
    assert "robot.lab" in allowed_hosts("0.0.0.0", "robot.lab") and "*" not in allowed_hosts(
        "0.0.0.0", "robot.lab"
    )


# ----------------------------------------------------------------------------- SSE


def read_raw_events(client, path, headers=None, limit=None):
    """[(id, event, data)], comments and retry lines, reading up to ``limit`` events."""
    events, comments, retry = [], [], None
    eid = name = None
    data: list[str] = []
    with client.stream("GET", path, headers=headers or {}, timeout=60) as r:
        assert r.status_code == 200
        for line in r.iter_lines():
            if line.startswith(":"):
                comments.append(line)
            elif line.startswith("retry:"):
                retry = int(line[6:])
            elif line.startswith("id:"):
                eid = line[3:].strip()
            elif line.startswith("event:"):
                name = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
            elif line == "" and name is not None:
                events.append((eid, name, json.loads("\n".join(data))))
                eid, name, data = None, None, []
                if limit is not None and len(events) >= limit:
                    break
    return events, comments, retry


def test_events_have_ids_and_resume_after_the_last_one(api):
    job_id = api.post("/api/plans", json={**UNREACHABLE, "time_limit": 3.0}).json()["id"]
    wait_for_job(api, job_id, statuses={"running"} | FINAL)
    first, _, retry = read_raw_events(api, f"/api/plans/{job_id}/events", limit=3)
    assert retry == 2000
    ids = [e[0] for e in first]
    assert all(ids) and len(set(ids)) == 3
    token = ids[0].split(".")[0]
    assert [int(i.split(".")[1]) for i in ids] == [1, 2, 3]
    rest, _, _ = read_raw_events(
        api, f"/api/plans/{job_id}/events", headers={"Last-Event-ID": ids[-1]}
    )
    # Right after the last one received: no second status snapshot, numbers go on.
    assert rest[0][0] == f"{token}.4" and rest[0][1] != "status"
    assert rest[-1][1] == "done"
    seqs = [int(e[0].split(".")[1]) for e in rest]
    assert seqs == list(range(4, 4 + len(rest)))
    # An unknown id starts over with a snapshot.
    again, _, _ = read_raw_events(
        api, f"/api/plans/{job_id}/events", headers={"Last-Event-ID": "nope.3"}
    )
    assert [e[1] for e in again] == ["status", "done"]


def test_a_quiet_stream_sends_keep_alive_comments(api):
    # One worker, busy: the second job waits in the queue and its stream is quiet.
    busy = api.post("/api/plans", json={**UNREACHABLE, "time_limit": 3.0}).json()["id"]
    queued = api.post("/api/plans", json={**UNREACHABLE, "time_limit": 0.2}).json()["id"]
    _, comments, _ = read_raw_events(api, f"/api/plans/{queued}/events")
    assert ": keep-alive" in comments
    for job_id in (busy, queued):
        wait_for_job(api, job_id)
