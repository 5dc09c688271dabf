"""The REST API on a real uvicorn process: health, scenarios, check, validation, limits."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import QUICK

from planner.mechanics.stable_push import StablePushModel
from planner.scenario import builtin_names, load_scenario


def fields(response) -> dict[str, str]:
    body = response.json()
    assert set(body) == {"error", "detail"}, body
    assert body["detail"], body
    return {d["field"]: d["reason"] for d in body["detail"]}


def test_health_and_docs(api):
    health = api.get("/api/health").json()
    assert health["status"] == "ok"
    assert health["workers"] == 2
    assert health["limits"]["max_batch"] > 0
    doc = api.get("/openapi.json").json()
    assert "/api/plans/{job_id}/events" in doc["paths"]
    assert "ScenarioSpec" in json.dumps(doc["components"])
    assert api.get("/docs").status_code == 200
    assert api.get("/").status_code == 200


def test_serve_prints_its_addresses(api_server):
    """The addresses printed once uvicorn has bound; no scene line without a scene."""
    log = api_server.log()
    assert f"prepush: API on {api_server.url}/api\n" in log
    assert f"prepush: docs on {api_server.url}/docs\n" in log
    assert f"prepush: job store {api_server.db}\n" in log
    assert "prepush: scene on" not in log


def test_scenarios(api):
    listed = api.get("/api/scenarios").json()["scenarios"]
    assert [s["name"] for s in listed] == builtin_names()
    spec = api.get(f"/api/scenarios/{QUICK}").json()
    assert spec == load_scenario(QUICK).spec.model_dump(mode="json")
    r = api.get("/api/scenarios/no-such-thing")
    assert r.status_code == 404
    assert "no-such-thing" in fields(r)["path.name"]


@pytest.mark.parametrize(
    "pose, motion",
    [([0, 0, 0], [0.001, 0, 0]), ([0.003, -0.001, 0.1], [0, 0.0005, 0.01]), ([0, 0, 0], [0, 0, 0])],
)
def test_check_is_the_cli_answer(api, pose, motion):
    r = api.post("/api/check", json={"scenario": QUICK, "pose": pose, "motion": motion})
    assert r.status_code == 200, r.text
    expected = StablePushModel(load_scenario(QUICK)).check(np.array(pose), np.array(motion))
    assert r.json() == json.loads(json.dumps(expected.to_dict()))


def test_check_inline_scenario_and_overrides(api):
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    body = {"scenario": spec, "pose": [0, 0, 0], "motion": [0.001, 0, 0], "pusher_friction": 0.05}
    r = api.post("/api/check", json=body)
    assert r.status_code == 200, r.text
    expected = (
        StablePushModel(
            load_scenario(QUICK).with_changes(
                pushers=[{**p, "friction": 0.05} for p in spec["pushers"]]
            )
        )
        .check(np.zeros(3), np.array([0.001, 0, 0]))
        .to_dict()
    )
    assert r.json() == json.loads(json.dumps(expected))


def post_raw(api, path: str, text: str):
    return api.post(path, content=text, headers={"content-type": "application/json"})


def test_bad_check_inputs_name_the_field(api):
    ok = {"scenario": QUICK, "pose": [0, 0, 0], "motion": [0.001, 0, 0]}
    # NaN in a pose (JSON has no NaN, but Python's encoder writes it).
    r = post_raw(api, "/api/check", json.dumps({**ok, "pose": [0, float("nan"), 0]}))
    assert r.status_code == 422
    assert "finite" in fields(r)["pose.1"]
    # Wrong array lengths.
    r = api.post("/api/check", json={**ok, "motion": [0.001, 0]})
    assert r.status_code == 422 and "motion.2" in fields(r)
    r = api.post("/api/check", json={**ok, "pose": [0, 0, 0, 0]})
    assert r.status_code == 422 and any(f.startswith("pose") for f in fields(r))
    # Unknown scenario name.
    r = api.post("/api/check", json={**ok, "scenario": "no-such-scenario"})
    assert r.status_code == 422
    assert "no-such-scenario" in fields(r)["scenario"]
    # A bad inline scenario: the scenario's own field paths.
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["object"]["mass"] = -1
    r = api.post("/api/check", json={**ok, "scenario": spec})
    assert r.status_code == 422
    assert "must be >= 0.0001 kg" in fields(r)["scenario.object.mass"]
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["pushers"][0]["segment"] = [[0.5, 0.5], [0.6, 0.6]]
    r = api.post("/api/check", json={**ok, "scenario": spec})
    assert r.status_code == 422
    assert "does not lie on one edge" in fields(r)["scenario.pushers.0.segment"]
    # Bad overrides, missing and unknown fields, not JSON at all.
    r = api.post("/api/check", json={**ok, "grip_force": -2})
    assert r.status_code == 422 and "grip_force" in fields(r)
    r = api.post("/api/check", json={"scenario": QUICK})
    assert r.status_code == 422 and {"pose", "motion"} <= set(fields(r))
    r = api.post("/api/check", json={**ok, "colour": "red"})
    assert r.status_code == 422 and "colour" in fields(r)
    r = post_raw(api, "/api/check", "{not json")
    assert r.status_code == 400 and "JSON" in fields(r)["body"]
    r = api.post("/api/check", json=[1, 2, 3])
    assert r.status_code == 422


def test_start_override_off_the_object_names_start(api):
    body = {"scenario": QUICK, "pose": [0, 0, 0], "motion": [0.001, 0, 0], "start": [0.3, 0, 0]}
    r = api.post("/api/check", json=body)
    assert r.status_code == 422
    assert "start" in fields(r)


def test_unknown_ids_are_404(api):
    for method, path, field in [
        ("GET", "/api/plans/0123456789abcdef", "path.job_id"),
        ("GET", "/api/plans/0123456789abcdef/events", "path.job_id"),
        ("GET", "/api/plans/0123456789abcdef/plan", "path.job_id"),
        ("DELETE", "/api/plans/0123456789abcdef", "path.job_id"),
        ("GET", "/api/batches/0123456789abcdef", "path.batch_id"),
        ("DELETE", "/api/batches/0123456789abcdef", "path.batch_id"),
    ]:
        r = api.request(method, path)
        assert r.status_code == 404, (method, path, r.text)
        assert "0123456789abcdef" in fields(r)[field]
    r = api.get("/api/no/such/route")
    assert r.status_code == 404


def test_limits(api_server, api):
    limits = api.get("/api/health").json()["limits"]
    # Time budget per plan.
    over = limits["max_time_limit"] + 1
    r = api.post("/api/plans", json={"scenario": QUICK, "time_limit": over})
    assert r.status_code == 422
    assert "maximum" in fields(r)["time_limit"]
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["planner"]["time_limit"] = over
    r = api.post("/api/plans", json={"scenario": spec})
    assert r.status_code == 422
    assert "maximum" in fields(r)["scenario.planner.time_limit"]
    # Batch size.
    n = int(limits["max_batch"] ** 0.5) + 1
    grid = {
        "pusher_friction": [0.1 * (i + 1) for i in range(n)],
        "grip_force": list(range(1, n + 1)),
    }
    r = api.post("/api/batches", json={"scenario": QUICK, "grid": grid})
    assert r.status_code == 422
    assert "maximum" in fields(r)["grid"]
    # Request body.
    big = json.dumps({"scenario": QUICK, "pad": "x" * (limits["max_body"] + 10)})
    r = post_raw(api, "/api/plans", big)
    assert r.status_code == 413
    assert "at most" in fields(r)["body"]
    # The server is fine afterwards.
    assert api.get("/api/health").status_code == 200


def test_batch_request_shape_errors(api):
    r = api.post("/api/batches", json={"scenario": QUICK})
    assert r.status_code == 422
    assert "exactly one" in " ".join(fields(r).values())
    r = api.post("/api/batches", json={"scenario": QUICK, "goals": [[0, 0]]})
    assert r.status_code == 422 and "goals.0.2" in fields(r)
    r = api.post("/api/batches", json={"scenario": QUICK, "items": [{"grip_force": 0}]})
    assert r.status_code == 422 and "items.0.grip_force" in fields(r)
    r = api.post("/api/batches", json={"scenario": QUICK, "grid": {}})
    assert r.status_code == 422 and "grid" in fields(r)
