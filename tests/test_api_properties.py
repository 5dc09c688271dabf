"""Property tests against a real server: random finite and non-finite numbers, long strings
and large arrays put in place of every field of /api/check, /api/plans and /api/batches.
Each answer is a 2xx or a 4xx in the error shape whose fields name the one changed, and
the server's event loop never lags by 1 s meanwhile (its own probe, /api/health's
``loop``). Bounded: a fixed number of examples."""

from __future__ import annotations

import copy
import json
import math

import httpx
import pytest
from conftest import QUICK, health, loop_lag_since, serve_process
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.scenario import load_scenario

EXAMPLES = 60


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    env = {"PREPUSH_WORKERS": "1", "PREPUSH_MAX_TIME_LIMIT": "0.5", "PREPUSH_MAX_BATCH": "8"}
    s = serve_process(tmp_path_factory.mktemp("props") / "jobs.db", env=env)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def probe(server):
    """The server's event-loop tick when the module starts (``/api/health``'s ``loop``):
    :func:`loop_lag_since` gives the worst lag since then."""
    return health(server)["loop"]["tick"]


def _inline() -> dict:
    return load_scenario(QUICK).spec.model_dump(mode="json")


OVERRIDES = {
    "start": [0.0, 0.0, 0.0],
    "goal": [0.01, 0.0, 0.0],
    "pusher_friction": 0.6,
    "finger_friction": 0.5,
    "grip_force": 9.0,
    "seed": 1,
    "time_limit": 0.2,
    "max_iterations": 50,
    "max_switch_overs": 1,
    "margin": 0.1,
}
BASES = {
    "/api/check": {"scenario": _inline(), "pose": [0.0, 0.0, 0.0], "motion": [1e-3, 0, 0]},
    "/api/plans": {"scenario": _inline()},
    "/api/batches": {
        "scenario": _inline(),
        "goals": [[0.01, 0.0, 0.0], [0.005, 0.0, 0.0]],
    },
}


def paths(value, prefix: str = "") -> list[str]:
    """Every field path of a document (dicts and lists, leaves included)."""
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += paths(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(value, list) and len(value) <= 8:
        for i, v in enumerate(value):
            out += paths(v, f"{prefix}.{i}")
    return out


FIELDS = {
    route: sorted(
        set(paths({**base, **OVERRIDES}))
        | (
            {"items.0.grip_force", "items.0.goal.1", "grid.pusher_friction"}
            if "batch" in route
            else set()
        )
    )
    for route, base in BASES.items()
}

hostile = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 1e154, 1e-300, 0.0, -1.0, math.nan, math.inf, -math.inf]),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    st.text(max_size=20),
    st.just("x" * 20_000),
    st.just([0.5] * 20_000),
    st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=6),
    st.just({"a": [1, 2, {"b": None}]}),
    st.none(),
)


def put(doc: dict, path: str, value) -> dict:
    doc = copy.deepcopy(doc)
    *parents, last = path.split(".")
    node = doc
    for p in parents:
        if isinstance(node, list):
            node = node[int(p)]
        else:
            node = node.setdefault(p, {} if not p.isdigit() else [])
            if p == "items" and not node:
                node.append({})
                node = doc["items"]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return doc


def body_for(route: str, path: str, value) -> dict:
    base = {**BASES[route], **OVERRIDES}
    if route == "/api/batches" and path.startswith(("items", "grid")):
        base = {k: v for k, v in base.items() if k != "goals"}
        base[path.split(".")[0]] = [{}] if path.startswith("items") else {}
    return put(base, path, value)


def blames(reported: set[str], path: str) -> bool:
    for f in reported:
        if f == path or f.startswith(path + ".") or (path.startswith(f + ".") and "." in f):
            return True
    # What the mechanics refuse in a scenario that passed its schema is the scenario's.
    return "scenario" in reported and path.startswith("scenario")


def check(server, route: str, path: str, value) -> None:
    body = body_for(route, path, value)
    text = json.dumps(body, allow_nan=True)
    with httpx.Client(base_url=server.url, timeout=60) as c:
        r = c.post(route, content=text, headers={"content-type": "application/json"})
        assert r.status_code < 500, (path, value, r.text[:500])
        if r.status_code in (200, 202):
            if route != "/api/check":  # a plan that happened to be valid: not left running
                for job_id in [r.json()["id"]] if route == "/api/plans" else r.json()["jobs"]:
                    c.delete(f"/api/plans/{job_id}")
            return
        payload = r.json()
        assert set(payload) == {"error", "detail"} and payload["detail"], payload
        reported = {d["field"] for d in payload["detail"]}
        if r.status_code == 422:
            assert blames(reported, path), (path, repr(value)[:80], payload)
        else:
            assert r.status_code in (400, 413), (r.status_code, payload)


STALL_MS = 1000.0

SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)


@pytest.mark.parametrize("route", list(BASES))
def test_every_field_of_every_body(server, probe, route):
    @SETTINGS
    @given(path=st.sampled_from(FIELDS[route]), value=hostile)
    def run(path, value):
        check(server, route, path, value)

    run()
    # Work done on the event loop (planning, cdd, a big validation) stalls it for seconds;
    # the server's probe sees that, and not this machine's load on the client's side.
    assert loop_lag_since(server, probe) < STALL_MS
