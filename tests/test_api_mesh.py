"""POST /api/scenarios/from-mesh on a real uvicorn process: a mesh in, a scenario out,
bad files refused by field, nothing stored."""

from __future__ import annotations

import pytest
import trimesh
from conftest import wait_for_job
from mesh_support import open_box, ring, stl

from planner.mesh import MAX_MESH_BYTES
from planner.scenario import parse_scenario

ROUTE = "/api/scenarios/from-mesh"


def upload(api, data: bytes, filename: str = "part.stl", **form):
    return api.post(
        ROUTE, files={"file": (filename, data)}, data={k: str(v) for k, v in form.items()}
    )


def fields(response) -> dict[str, str]:
    body = response.json()
    assert set(body) == {"error", "detail"}, body
    return {d["field"]: d["reason"] for d in body["detail"]}


def stored(api) -> list[str]:
    return [j["id"] for j in api.get("/api/plans", params={"limit": 1000}).json()["jobs"]]


def test_mesh_to_scenario_to_plan(api):
    block = stl(trimesh.creation.box((80.0, 25.0, 40.0)))  # mm
    r = upload(api, block, "block.stl", units="mm", density=1400)
    assert r.status_code == 200, r.text
    body = r.json()
    spec = parse_scenario(body["scenario"]).spec  # the one validation path accepts it
    assert spec.object.mass == pytest.approx(1400 * 0.08 * 0.025 * 0.04, rel=1e-9)
    assert body["report"]["units"] == "mm" and body["report"]["prism"] is True
    assert body["report"]["warnings"] == []
    job = api.post("/api/plans", json={"scenario": body["scenario"]}).json()
    done = wait_for_job(api, job["id"])
    assert done["status"] == "done" and done["summary"]["found"], done


def test_bad_meshes_are_refused_by_field_and_nothing_is_stored(api):
    before = stored(api)
    cases = {
        "empty": (upload(api, b"", density=1000), "file", "empty"),
        "not a mesh": (upload(api, b"no mesh here\n" * 30, density=1000), "file", "no triangles"),
        "open": (upload(api, stl(open_box()), density=1000), "file", "not watertight"),
        "type": (upload(api, b"x", "part.step", density=1000), "file", "unsupported file type"),
        "density": (upload(api, stl(open_box()), density=-1), "density", "greater than 0"),
        "neither": (upload(api, stl(open_box())), "density", "exactly one"),
    }
    for what, (r, field, words) in cases.items():
        assert r.status_code == 422, (what, r.text)
        got = fields(r)
        assert field in got and words in got[field], (what, got)
    r = api.post(ROUTE, data={"density": "1000"})
    assert r.status_code == 422 and "file" in fields(r)
    assert stored(api) == before


def test_huge_upload_is_refused_at_once(api):
    before = stored(api)
    r = upload(api, b"\0" * (MAX_MESH_BYTES + (128 << 10)), density=1000)
    assert r.status_code == 413, r.text
    assert "at most" in fields(r)["body"]
    assert api.get("/api/health").json()["status"] == "ok"
    assert stored(api) == before


def test_mm_is_refused_and_a_hole_answered_with_a_warning(api):
    r = upload(api, stl(trimesh.creation.box((100.0, 25.0, 25.0))), density=2700)
    assert r.status_code == 422, r.text  # read as metres: a 100 m part
    assert "almost certainly in mm" in fields(r)["units"]
    r = upload(api, stl(ring()), "ring.stl", density=1000)
    assert r.status_code == 200, r.text
    report = r.json()["report"]
    assert report["section_holes"] == 1
    assert any("hole" in w for w in report["warnings"])
