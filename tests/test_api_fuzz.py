"""Schemathesis fuzzes every operation of the OpenAPI document against a real server on
loopback with all its checks: no 5xx, every response matches the documented status codes,
content types, headers and schemas, schema-invalid data is refused, and so on. Bounded: a
fixed number of examples per operation, derandomized.

Left out, on purpose (see INTENDED):
- ``positive_data_acceptance``: the schema cannot say everything the mechanics require
  (a pusher must lie on the profile, the fingers on the object at the start and goal, a
  scenario name must be a built-in), so schema-valid bodies are refused with a 422 that
  names the field; that is the API's job.
- ``ignored_auth``, ``object_level_authorization``: the API has no authentication (it
  binds loopback; the --host warning says so).
"""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from conftest import LOOPBACK, serve_process
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis.checks import CHECKS as REGISTRY

MAX_EXAMPLES = 25
INTENDED = {"positive_data_acceptance", "ignored_auth", "object_level_authorization"}
CHECKS = [c for c in REGISTRY.get_all() if c.__name__ not in INTENDED]


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    # Small limits so that whatever the fuzzer submits stays cheap.
    env = {
        "PREPUSH_WORKERS": "1",
        "PREPUSH_MAX_TIME_LIMIT": "2",
        "PREPUSH_MAX_BATCH": "4",
        "PREPUSH_MAX_BODY": "65536",
    }
    server = serve_process(tmp_path_factory.mktemp("fuzz") / "jobs.db", env=env)
    assert server.url.startswith(f"http://{LOOPBACK}:")
    yield server
    server.stop()


def _operations() -> list[tuple[str, str]]:
    """(method, path) of every documented operation (the app's document, built in-process
    without starting anything; the test fuzzes the live server's own document)."""
    from server.app import create_app

    doc = create_app(":memory:").openapi()
    return [
        (method.upper(), path)
        for path, item in doc["paths"].items()
        for method in item
        if method in {"get", "post", "put", "patch", "delete"}
    ]


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(f"{fuzz_server.url}/openapi.json")


@pytest.mark.parametrize(("method", "path"), _operations(), ids=lambda v: str(v))
def test_openapi_fuzz(api_schema, fuzz_server, method, path):
    operation = api_schema[path][method]

    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(case=operation.as_strategy())
    def fuzz(case):
        case.call_and_validate(base_url=fuzz_server.url, checks=CHECKS, timeout=30)

    fuzz()
    # Whatever was thrown at it, the server is still up and healthy.
    assert httpx.get(f"{fuzz_server.url}/api/health", timeout=10).status_code == 200
