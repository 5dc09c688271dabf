"""Bad scenarios are refused with a message that names the field (DESIGN.md §4)."""

from __future__ import annotations

import copy
import json
import subprocess

import pytest
from conftest import CHECK_ARGS, run_prepush
from mechanics_support import box_doc, segment

from planner.scenario import ScenarioError, parse_scenario


def errors_of(doc) -> list[tuple[str, str]]:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc)
    assert info.value.errors, "a refusal lists its reasons"
    return info.value.errors


def assert_names(doc, field: str, *words: str) -> None:
    errors = errors_of(doc)
    hits = [(f, r) for f, r in errors if f.startswith(field) or field in r]
    assert hits, f"no error names {field!r}: {errors}"
    text = " ".join(r.lower() for _, r in hits)
    for w in words:
        assert w in text, f"{w!r} not in {hits}"


def changed(path: str, value, doc=None) -> dict:
    doc = copy.deepcopy(doc or box_doc())
    *parents, last = path.split(".")
    node = doc
    for p in parents:
        node = node[int(p)] if p.isdigit() else node[p]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return doc


_DELETE = object()


def test_the_base_document_is_valid():
    scenario = parse_scenario(box_doc())
    assert scenario.mass == pytest.approx(0.202)


@pytest.mark.parametrize("mass", [0.0, -0.1])
def test_non_positive_mass(mass):
    assert_names(changed("object.mass", mass), "object.mass", "must be >= 0.0001 kg", "0.1 g")


@pytest.mark.parametrize("path", ["fingers.friction", "pushers.0.friction", "pushers.2.friction"])
def test_negative_friction(path):
    assert_names(changed(path, -0.1), path, "must be >= 0 and <= 5", "friction coefficient")


def test_non_positive_grip_force_radius_thickness_and_step():
    for path in ("fingers.grip_force", "fingers.radius", "object.thickness", "time_step"):
        assert_names(changed(path, 0.0), path, "must be >=")


def test_self_intersecting_profile():
    bow_tie = [[-0.05, -0.0125], [0.05, 0.0125], [0.05, -0.0125], [-0.05, 0.0125]]
    assert_names(changed("object.profile", bow_tie), "object.profile", "simple")


def test_too_few_profile_vertices():
    assert_names(changed("object.profile", [[0, 0], [1, 0]]), "object.profile", "at least 3")


def test_pusher_off_the_boundary():
    doc = box_doc(pushers=[segment("inside", (-0.04, -0.01), (-0.04, 0.01), 0.6)])
    assert_names(doc, "pushers.0.segment", "inside", "edge")
    doc = box_doc(pushers=[{"name": "float", "point": [0.0, 0.0], "friction": 0.6}])
    assert_names(doc, "pushers.0.point", "edge")


def test_pusher_across_two_edges():
    doc = box_doc(pushers=[segment("corner", (-0.05, 0.0), (0.0, -0.0125), 0.6)])
    assert_names(doc, "pushers.0.segment", "edge")


def test_point_pusher_on_a_corner():
    # On a corner the inward normal is not defined (each edge gives another one).
    doc = box_doc(pushers=[{"name": "corner", "point": [0.05, 0.0125], "friction": 0.6}])
    assert_names(doc, "pushers.0.point", "corner")


def test_pusher_with_both_or_no_geometry():
    doc = box_doc()
    doc["pushers"][0]["point"] = [-0.05, 0.0]
    assert_names(doc, "pushers.0", "exactly one")
    doc = box_doc()
    del doc["pushers"][0]["segment"]
    assert_names(doc, "pushers.0", "exactly one")


def test_duplicate_pusher_names():
    doc = box_doc()
    doc["pushers"][1]["name"] = "left"
    assert_names(doc, "pushers.1.name", "unique", "pushers.0")


def test_finger_patch_off_the_object_at_start_or_goal():
    assert_names(changed("start", [0.2, 0.0, 0.0]), "start", "off the object")
    assert_names(changed("goal", [0.2, 0.0, 0.0]), "goal", "off the object")
    # The patch overhangs an edge: the goal is blamed when the start is fine.
    assert_names(changed("goal", [0.048, 0.0, 0.0]), "goal", "reaches past", "2 mm")
    # Too big a patch for the box's height.
    assert_names(changed("fingers.radius", 0.02), "fingers.radius", "reaches past")


@pytest.mark.parametrize(
    "path, value",
    [
        ("object.mass", float("nan")),
        ("object.mass", float("inf")),
        ("fingers.grip_force", float("inf")),
        ("goal.0", float("nan")),
        ("start.2", float("inf")),
        ("object.profile.0", [float("nan"), 0.0]),
        ("pushers.0.friction", float("nan")),
    ],
)
def test_nan_and_inf(path, value):
    field = ".".join(path.split(".")[:2]) if path.startswith(("object", "pushers")) else path
    errors = errors_of(changed(path, value))
    assert any(f.startswith(field.split(".")[0]) for f, _ in errors), errors
    assert any("finite" in r.lower() for _, r in errors), errors


@pytest.mark.parametrize(
    "path, value",
    [
        ("start", [0.0, 0.0]),
        ("goal", [0.0, 0.0, 0.0, 0.0]),
        ("fingers.center", [0.0]),
        ("object.com", [0.0, 0.0, 0.0]),
        ("pushers.0.segment", [[-0.05, -0.0125]]),
    ],
)
def test_wrong_array_lengths(path, value):
    errors = errors_of(changed(path, value))
    assert any(f.startswith(path) for f, _ in errors), errors


@pytest.mark.parametrize(
    "path", ["colour", "object.colour", "fingers.colour", "pushers.0.colour", "planner.colour"]
)
def test_unknown_keys(path):
    doc = box_doc(planner={"seed": 1})
    errors = errors_of(changed(path, "red", doc))
    assert any(f == path and "extra" in r.lower() for f, r in errors), errors


def test_missing_required_fields():
    for path in ("object.mass", "fingers.grip_force", "goal", "pushers.0.friction"):
        errors = errors_of(changed(path, _DELETE))
        assert any(f == path and "required" in r.lower() for f, r in errors), (path, errors)


def test_all_problems_reported_at_once():
    doc = changed("object.mass", -1.0, changed("fingers.friction", -1.0))
    fields = {f for f, _ in errors_of(doc)}
    assert {"object.mass", "fingers.friction"} <= fields


def test_json_text_is_validated_too():
    text = json.dumps(changed("object.mass", 0.0))
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="my.json")
    assert "my.json" in str(info.value) and "object.mass" in str(info.value)


def run_check(path) -> subprocess.CompletedProcess:
    return run_prepush("check", str(path), *CHECK_ARGS)


def test_cli_refuses_a_bad_scenario_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(changed("object.mass", -0.2)))
    out = run_check(bad)
    assert out.returncode != 0
    assert "object.mass" in out.stderr and "bad.json" in out.stderr
    assert "Traceback" not in out.stderr
    assert out.stdout == ""


def test_cli_refuses_a_file_that_is_not_json(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{ not json")
    out = run_check(bad)
    assert out.returncode != 0
    assert "not JSON" in out.stderr and "Traceback" not in out.stderr


def test_cli_names_a_missing_scenario(tmp_path):
    out = run_check(tmp_path / "nowhere.json")
    assert out.returncode != 0
    assert "nowhere" in out.stderr and "Traceback" not in out.stderr


def test_cli_accepts_a_good_file(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(box_doc()))
    out = run_check(good)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["stable"] is True
