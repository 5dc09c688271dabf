"""Hostile numbers and sizes in a scenario: refused with the field and a physical reason
(DESIGN.md §6), and never a crash of the mechanics (cdd) or a stall of validation."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from planner.scenario import MAX_PROFILE_VERTICES, ScenarioError, load_scenario, parse_scenario

QUICK = "square-prism-offset-high-friction"


def refused(**changes) -> dict[str, str]:
    with pytest.raises(ScenarioError) as err:
        load_scenario(QUICK).with_changes(**changes)
    return dict(err.value.errors)


def pushers_with(friction) -> list[dict]:
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    return [{**p, "friction": friction} for p in spec["pushers"]]


@pytest.mark.parametrize("mu", [1e300, 1e154, 1e6, 5.01, -1e-9])
def test_pusher_friction_out_of_bounds(mu):
    errors = refused(pushers=pushers_with(mu))
    assert "must be >= 0 and <= 5" in errors["pushers.0.friction"]
    assert "friction coefficient" in errors["pushers.0.friction"]


@pytest.mark.parametrize(
    "changes, field, words",
    [
        ({"planner": {"rho": 1e-300}}, "planner.rho", ">= 0.0001 m"),
        ({"fingers": {"grip_force": 1e300}}, "fingers.grip_force", "<= 5000 N"),
        ({"fingers": {"friction": 7.0}}, "fingers.friction", "<= 5"),
        ({"fingers": {"radius": 1e-9}}, "fingers.radius", ">= 0.0001 m"),
        ({"object": {"mass": 1e6}}, "object.mass", "<= 100 kg"),
        ({"object": {"thickness": 5.0}}, "object.thickness", "<= 1 m"),
        ({"time_step": 1e-300}, "time_step", ">= 0.0001 s"),
        ({"gravity": 1e30}, "gravity", "<= 100"),
        ({"planner": {"step": 10.0}}, "planner.step", "<= 0.1 m"),
        (
            {"planner": {"goal_tolerance": {"position": 0.0}}},
            "planner.goal_tolerance.position",
            ">=",
        ),
        ({"planner": {"time_limit": 1e9}}, "planner.time_limit", "<= 3600 s"),
        ({"goal": [1e300, 1e300, 0.0]}, "goal.0", "<= 1 m"),
        ({"start": [0.0, 0.0, 100.0]}, "start.2", "rad"),
    ],
)
def test_every_number_has_physical_bounds(changes, field, words):
    errors = refused(**changes)
    assert field in errors, errors
    assert words in errors[field] and "(" in errors[field]  # the bound and its reason


def test_a_scenario_scaled_by_1e150_is_refused_by_its_sizes():
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    scaled = {**spec, "object": {**spec["object"]}}
    scaled["object"]["profile"] = [[x * 1e150, z * 1e150] for x, z in spec["object"]["profile"]]
    with pytest.raises(ScenarioError) as err:
        parse_scenario(scaled)
    assert any(f.startswith("object.profile.0") and "1 m" in r for f, r in err.value.errors)


@pytest.mark.parametrize("value", ["7", True, "0.5"])
def test_numbers_are_not_coerced_from_strings_or_booleans(value):
    errors = refused(planner={"seed": value})
    assert "JSON number" in errors["planner.seed"]
    errors = refused(fingers={"friction": value})
    assert "JSON number" in errors["fingers.friction"]


def test_the_blamed_field_is_the_one_at_fault():
    # Fingers off the object at the start: the start is wrong, not the fingers.
    assert "off the object" in refused(start=[0.2, 0.0, 0.0])["start"]
    # A goal off the object is refused like the same start.
    assert "off the object" in refused(goal=[0.2, 0.0, 0.0])["goal"]
    # Duplicate pusher names: the duplicated name.
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    pushers = spec["pushers"]
    pushers[2]["name"] = pushers[0]["name"]
    errors = refused(pushers=pushers)
    assert "unique" in errors["pushers.2.name"]


def test_long_texts_are_capped():
    errors = refused(description="x" * 900_000)
    assert "10000" in errors["description"]
    errors = refused(notes={f"k{i}": "v" for i in range(100)})
    assert "notes" in errors


def circle(n: int, r: float = 0.05) -> list[list[float]]:
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1).tolist()


def test_profile_vertex_cap():
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    doc = {**spec, "object": {**spec["object"], "profile": circle(MAX_PROFILE_VERTICES + 1)}}
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert any(f == "object.profile" and "at most" in r for f, r in err.value.errors)


def test_a_profile_at_the_cap_is_accepted():
    # The simple-polygon test is GEOS's now (it was quadratic pure Python: 10 s at 2,500
    # vertices); how long a cap-sized profile takes is in benchmarks/load_check.py.
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    profile = circle(MAX_PROFILE_VERTICES, r=0.02)
    a, b = np.asarray(profile[0]), np.asarray(profile[1])
    doc = {
        **spec,
        "object": {**spec["object"], "profile": profile},
        "fingers": {**spec["fingers"], "radius": 0.005},
        # A point pusher mid-edge (a vertex is a corner).
        "pushers": [{"name": "p", "point": ((a + b) / 2).tolist(), "friction": 0.5}],
        "goal": [0.0, 0.0, 0.0],
    }
    assert len(parse_scenario(doc).profile) == MAX_PROFILE_VERTICES


_CDD_CASES = textwrap.dedent(
    """
    import numpy as np
    from planner.mechanics.friction_cone import (
        ConeError, generalized_friction_cone, irredundant_rays, point_cone_rays)
    from planner.mechanics.stable_push import StablePushModel
    from planner.scenario import Scenario, load_scenario

    # Rays that crashed cdd (SIGSEGV in matrix_canonicalize): all zero, then not finite.
    for rays in (np.zeros((10, 3)), np.full((4, 3), np.nan), np.full((4, 3), np.inf)):
        for f in (generalized_friction_cone, irredundant_rays):
            try:
                f(rays)
                raise SystemExit("accepted bad rays")
            except ConeError:
                pass
    # The requests of issue 10, past validation (model_copy skips it): friction 1e300 and
    # 1e154 on every pusher, rho 1e-300. An error or an answer, never a signal.
    sc = load_scenario("square-prism-offset-high-friction")
    for mu, rho in ((1e300, None), (1e154, None), (0.5, 1e-300)):
        pushers = [p.model_copy(update={"friction": mu}) for p in sc.spec.pushers]
        planner = sc.spec.planner.model_copy(update={"rho": rho})
        spec = sc.spec.model_copy(update={"pushers": pushers, "planner": planner})
        try:
            StablePushModel(Scenario(spec)).check(np.zeros(3), np.array([1e-4, 0, 0]))
        except ValueError:
            pass
    print("survived")
    """
)


def test_hostile_values_never_crash_cdd():
    """In a subprocess, so that a regression fails this test instead of killing pytest."""
    out = subprocess.run(
        [sys.executable, "-c", _CDD_CASES], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    assert out.stdout.strip() == "survived"
