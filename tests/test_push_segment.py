"""A step is a stable push all the way (issue 14): the planner checks it at both ends.

A step that turns the object turns the pusher's face against the finger friction, which
stays fixed in the gripper frame while the fingers slide about the same points, so the
friction the pusher needs changes along the step. The closed form (every finger point
sliding, the weight, no planner code): ``finger_friction_needs`` of
tests/test_replay_convergence.py. For one 2.9 deg step of the left pusher from the start of
the square prism with 0.2 pushers, the pusher needs 0.143 of its normal force at the start
pose and 0.249 at the end: the start-only check (the paper's) accepts the step, the
both-ends check refuses it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.bench import load_models
from planner.bench_random import random_goals, run_random_trial
from planner.mechanics.stable_push import StablePushModel
from planner.plan import recheck
from planner.scenario import Scenario
from tests.test_replay import prism
from tests.test_replay_convergence import finger_friction_needs

TURN = np.array([0.65e-3, -0.25e-3, -0.05])  # 0.65 mm right, 0.25 mm down, -2.9 deg


def test_a_turning_step_that_ends_outside_the_cone_is_refused():
    scenario = prism(0.2)
    mu = scenario.spec.pushers[0].friction
    q0 = np.asarray(scenario.start, dtype=float)
    at_start, at_end = (finger_friction_needs(scenario, q0 + s * TURN, TURN) for s in (0, 1))
    assert at_start < 0.8 * mu < 1.1 * mu < at_end
    model = StablePushModel(scenario)
    left = model.names.index("left")
    assert model.feasible_pushers(q0, TURN)[0, left]
    assert not model.feasible_pushers(q0 + TURN, TURN)[0, left]
    assert not model.feasible_steps(q0, TURN)[0, left]
    # Backwards the same step starts where the friction needed is high: refused at once.
    assert not model.feasible_steps(q0 + TURN, -TURN)[0, left]


def test_a_chain_shares_its_inner_checks_and_agrees_with_step_by_step():
    """Three straight steps of the turning motion from the start, a tenth as long: the
    batch's verdicts are those of the steps one by one."""
    scenario = prism(0.2)
    model = StablePushModel(scenario)
    dq = TURN / 10
    q = np.asarray(scenario.start, dtype=float) + np.arange(12)[:, None] * dq
    batch = model.feasible_steps(q, np.broadcast_to(dq, q.shape))
    one_by_one = np.concatenate([model.feasible_steps(a, dq) for a in q])
    assert (batch == one_by_one).all()
    # Along this turn the needed friction rises past the pusher's: some step fails, and
    # every step the both-ends check keeps has both of its ends accepted.
    left = model.names.index("left")
    assert batch[:, left].any() and not batch[:, left].all()
    starts = model.feasible_pushers(q, np.broadcast_to(dq, q.shape))[:, left]
    ends = model.feasible_pushers(q + dq, np.broadcast_to(dq, q.shape))[:, left]
    assert (batch[:, left] == (starts & ends)).all()


@pytest.mark.parametrize("name, k", [("square-prism-offset-low-friction", 0), ("t-shape", 29)])
def test_planned_steps_hold_between_their_poses(name, k):
    """Two of the random goals whose plans slipped in MuJoCo when the planner checked each
    step at its start (issue 14): every step of the new plan is a stable push at 11 poses
    along it, at the scenario's friction (the plan's 15% margin is kept at the ends)."""
    ((scenario, model),) = load_models([name])
    goal = random_goals(scenario, 50, seed=0)[k]
    _, plan = run_random_trial(scenario, model, k, goal, None, 5.0)
    assert plan.found
    assert all(c.stable and c.grasp_kept for c in recheck(plan))
    exact = StablePushModel(Scenario(plan.scenario))
    for push in plan.pushes:
        i = exact.names.index(push.pusher)
        poses = np.asarray(push.poses, dtype=float)
        for a, b in itertools.pairwise(poses):
            between = a + np.linspace(0, 1, 11)[:, None] * (b - a)
            motion = np.broadcast_to(b - a, between.shape)
            assert exact.feasible_pushers(between, motion)[:, i].all()
