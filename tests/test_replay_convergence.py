"""The replay's pusher verdict under refinement, against closed forms derived here.

The side push: the left pusher moves the square prism straight along +X while both finger
pads slide. Every finger point slides the same way, so the fingers' friction is
2 mu_f F_grip along -X; the weight m g pulls along -Z. The pusher's face is X = -L/2, its
normal +X and its tangent Z, so it must carry N = 2 mu_f F_grip and T = m g: it sticks iff
its friction is at least T / N = m g / (2 mu_f F_grip) = 0.220. Whatever the number of
spheres along the pusher or the timestep, a pusher 14% above that sticks and one 14%
below slips.

The turning push: a step that turns the object turns the pusher's face against the finger
friction, which stays fixed in the gripper frame while the fingers slide about the same
point; the friction the pusher needs changes along the step. The replay moves the object
through the poses between the planned ones, and reports the mechanics' margin there.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.mechanics import geometry
from planner.mechanics.contacts import disc_points
from planner.replay import ReplaySettings, replay_plan
from planner.replay.model import SOLIMP, SOLREF
from planner.replay.run import _verdict
from tests.test_replay import (
    GRIP,
    LOW,
    MASS,
    MU_F,
    NO_RELEASE,
    previous_builtin,
    prism,
    straight_plan,
    with_pushers,
)

pytest.importorskip("mujoco")

G = 9.81
SIDE_PUSH_NEEDS = MASS * G / (2 * MU_F * GRIP)  # 0.220


def side_push_replay(friction: float, points: int, timestep: float = 5e-4):
    scenario = with_pushers(prism(friction), points=points)
    plan = straight_plan(scenario, "left", (0.006, 0.0, 0.0), 6)
    return replay_plan(plan, ReplaySettings(release=0.0, timestep=timestep), margins=False)


@pytest.mark.parametrize(("points", "timestep"), [(2, 5e-4), (5, 5e-4), (17, 5e-4), (5, 2.5e-4)])
def test_side_push_verdict_is_the_closed_form_whatever_the_discretisation(points, timestep):
    assert SIDE_PUSH_NEEDS == pytest.approx(0.220, abs=1e-3)
    sticks = side_push_replay(1.14 * SIDE_PUSH_NEEDS, points, timestep)
    assert sticks.passed, sticks.reason
    assert sticks.max_pusher_slip_m < 0.4 * sticks.settings.slip_tolerance
    # It carries what the closed form says: T / N = 0.220 (time average over the push).
    assert sticks.pushes[0].friction_ratio == pytest.approx(SIDE_PUSH_NEEDS, rel=0.1)
    slips = side_push_replay(0.86 * SIDE_PUSH_NEEDS, points, timestep)
    assert not slips.passed and "slipped" in slips.reason
    assert slips.max_pusher_slip_m > 2 * slips.settings.slip_tolerance


def finger_friction_needs(scenario, q, dq) -> float:
    """T / N the left pusher needs for the motion dq at q, every finger point sliding:
    the scenario's 19 finger points each pressed with F / 19 on both sides, friction
    opposing their velocity, plus the weight (independent of the planner's mechanics)."""
    f = scenario.spec.fingers
    pts = disc_points(np.asarray(f.center, dtype=float), f.radius, f.rings)
    material = geometry.to_object(q, pts)
    velocity = geometry.to_gripper(q + 1e-6 * dq, material) - pts  # (n, 2) gripper frame
    speed = np.linalg.norm(velocity, axis=1, keepdims=True)
    assert speed.min() > 0.02 * speed.max()  # all slide
    friction = -f.friction * (2 * f.grip_force / len(pts)) * velocity / speed
    weight = np.array([0.0, -scenario.mass * scenario.spec.gravity])
    pusher = geometry.rotation(q[2]).T @ -(friction.sum(axis=0) + weight)  # object frame
    return abs(pusher[1]) / pusher[0]  # the left face: normal +X, tangent Z


def margin(needs: float, mu: float) -> float:
    """The friction fraction to spare (negative: short) as the reports give it:
    1 - needs / mu when the pusher has enough, -(1 - mu / needs) when it has not."""
    return 1 - needs / mu if needs <= mu else -(1 - mu / needs)


def turning_plan(scenario, q0, dq):
    """One step of the left pusher from q0 by dq."""
    return straight_plan(scenario, "left", q0 + dq, 1)


def test_a_turning_step_leaves_the_cone_between_the_planned_poses():
    # One step: 0.65 mm right, 0.25 mm down, -2.9 deg, from the start (pusher friction 0.2).
    scenario = previous_builtin(LOW)
    mu = scenario.spec.pushers[0].friction
    dq = np.array([0.65e-3, -0.25e-3, -0.05])
    q0 = np.asarray(scenario.start, dtype=float)
    at_start, at_end = (finger_friction_needs(scenario, q0 + s * dq, dq) for s in (0.0, 1.0))
    assert at_start < 0.8 * mu < 1.1 * mu < at_end  # 0.143 and 0.249
    r = replay_plan(turning_plan(scenario, q0, dq), NO_RELEASE)
    (push,) = r.pushes
    assert push.min_margin == pytest.approx(margin(at_start, mu), abs=0.03)
    assert push.path_margin.margin == pytest.approx(margin(at_end, mu), abs=0.03)
    assert (push.path_margin.step, push.path_margin.fraction) == (0, 1.0)
    assert r.to_dict()["pushes"][0]["path_margin"]["margin"] < 0
    # A push that fails says where the plan's own mechanics leave the cone.
    failed = replace(push, passed=False, reason="pusher slipped 0.062 mm (limit 0.050)")
    _, verdict, reason, _ = _verdict(NO_RELEASE, turning_plan(scenario, q0, dq), [failed], [])
    assert verdict == "failed"
    assert "friction cone between the planned poses" in reason and "end of step 1" in reason


def test_a_straight_push_has_the_same_margin_between_the_poses():
    # A translation at constant speed: every pose between the planned ones is pushed the
    # same way, so the margin between the poses is the margin at them.
    scenario = prism(0.6)
    r = replay_plan(straight_plan(scenario, "left", (0.003, 0.0, 0.0), 3), NO_RELEASE)
    (push,) = r.pushes
    assert push.path_margin.margin == pytest.approx(push.min_margin, abs=1e-9)
    assert push.path_margin.margin == pytest.approx(1 - SIDE_PUSH_NEEDS / 0.6, abs=0.02)
    assert r.verdict == "passed", r.reason


def test_a_sticking_pushers_slip_is_the_friction_reference_lag():
    """A sticking contact's friction rows follow MuJoCo's reference acceleration -b v_t
    (b = 2 / (dmax timeconst) = 2 / (0.999 * 0.002 s)): each step keeps a fraction 1 - b dt
    of a tangential velocity dv that a change of the face speed gives the contact, so it
    drifts dt dv sum_{n>=1} (1 - b dt)^n = dv (1/b - dt) along the face. What the replay
    reports as the slip of a push that sticks throughout is that lag, summed over its
    speed ramps: it scales as 1/b - dt (0.499 ms at the default 0.5 ms step, 0.749 ms at
    0.25 ms, a ratio of 1.501), and with a deadbeat reference (b = 1/dt) it is gone.

    The plan: random goal 7 of the large rectangle (`prepush bench --random`), three pushes
    with kinks, each more than 10% inside its cone at the planned poses and between them.
    """
    from planner.bench import load_models
    from planner.bench_random import random_goals, run_random_trial

    name = "rectangular-prism-large"
    ((scenario, model),) = load_models([name])
    trial, plan = run_random_trial(scenario, model, 7, random_goals(scenario, 8)[7], None, 5.0)
    assert trial.planned

    def slips(timestep: float, deadbeat: bool = False, margins: bool = False) -> np.ndarray:
        cfg = ReplaySettings(
            release=0.0, timestep=timestep, model_options={"deadbeat_pushers": deadbeat}
        )
        r = replay_plan(plan, cfg, margins=margins)
        assert r.passed, r.reason
        if margins:  # it sticks: inside the cone at the planned poses and between them
            assert all(p.min_margin > 0.1 and p.path_margin.margin > 0.1 for p in r.pushes)
        return np.array([p.max_slip_m for p in r.pushes])

    timeconst, dmax = float(SOLREF.split()[0]), float(SOLIMP.split()[1])
    lag = dmax * timeconst / 2  # 1 / b, s: 0.999 ms
    coarse, fine = slips(5e-4, margins=True), slips(2.5e-4)
    assert coarse.max() > 4e-6  # a few um: the lag of a 16 mm/s face speed ramp
    np.testing.assert_allclose(fine / coarse, (lag - 2.5e-4) / (lag - 5e-4), rtol=0.06)
    assert slips(5e-4, deadbeat=True).max() < 0.15 * coarse.max()
