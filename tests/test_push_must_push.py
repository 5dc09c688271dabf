"""A push must push (issue 14): where the grasp alone holds the object at rest, a pusher
that, moving with the planned motion, advances into the object at none of its points (it
leaves it, or slides along it) does not set it moving, whatever its friction.

The closed form: a material point p of the object (object frame) moves with the pose
q = (x, z, theta); over a small motion dq its gripper-frame displacement is
to_gripper(q + dq, p) - to_gripper(q, p), and its advance into the object is that
displacement along the inward normal R(theta) n. Derived here by finite differences of
the placement (DESIGN.md §1), not with the model's formula.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from planner.mechanics import geometry
from planner.mechanics.motion_cone import MotionCones
from planner.mechanics.stable_push import StablePushModel
from planner.plan import Plan, Push, pose_error
from planner.scenario import load_scenario

# The T-shape's right-web pusher in a plan of the old check (random goal 8, goal seed 0):
# three 1 mm steps turning the object clockwise about a point near the web's upper end.
# The check kept every step with 21-36% of the friction to spare, and MuJoCo left the
# object where it was (the grasp held it; the pusher slid 1.5 mm along the web and off).
T_POSES = [
    (0.00430085981659246, -0.005862501048758504, -0.3113436078505297),
    (0.004660768972260329, -0.006563039035906446, -0.34004025810069805),
    (0.005020678127928198, -0.007263577023054388, -0.3687369083508663),
    (0.005405181076750103, -0.00795585748099919, -0.3971961766921829),
]


def advance_by_hand(scenario, pusher: str, q, dq, eps: float = 1e-6) -> float:
    """Largest advance of the pusher's ends into the object per unit metric step, from
    finite differences of the placement."""
    spec = next(p for p in scenario.spec.pushers if p.name == pusher)
    ends = np.asarray(spec.segment if spec.segment is not None else [spec.point], float)
    model = StablePushModel(scenario)
    normal = model.pushers[model.names.index(pusher)].normals[0]
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    moved = geometry.to_gripper(q + eps * dq, ends) - geometry.to_gripper(q, ends)
    inward = geometry.rotation(q[2]) @ normal
    step = math.sqrt(dq[0] ** 2 + dq[1] ** 2 + (scenario.rho * dq[2]) ** 2)
    return float((moved @ inward).max() / (eps * step))


@pytest.mark.parametrize(
    "name, pusher, q, dq",
    [
        ("t-shape", "right-web", T_POSES[0], np.subtract(T_POSES[1], T_POSES[0])),
        ("t-shape", "bottom-web", (0.001, -0.002, 0.3), (2e-4, 1e-4, -0.02)),
        ("square-prism-offset-low-friction", "left", (0.0, 0.0, -0.4), (1e-3, -2e-4, 0.01)),
        ("square-prism-pivot", "right", (0.0, 0.0, 0.7), (0.0, 0.0, 0.03)),
    ],
)
def test_approach_is_how_fast_the_pushers_ends_advance(name, pusher, q, dq):
    scenario = load_scenario(name)
    model = StablePushModel(scenario)
    got = model.approach(np.asarray(q), np.asarray(dq))[0, model.names.index(pusher)]
    assert got == pytest.approx(advance_by_hand(scenario, pusher, q, dq), abs=1e-6)
    check = model.check(np.asarray(q), np.asarray(dq))
    assert check.pushers[model.names.index(pusher)].approach == pytest.approx(got)


def test_a_pusher_that_leaves_a_held_object_does_not_push():
    scenario = load_scenario("t-shape")
    paper = StablePushModel(scenario, margin=0.15, must_push=False)
    model = StablePushModel(scenario, margin=0.15)
    i = model.names.index("right-web")
    for a, b in itertools.pairwise(T_POSES):
        q, dq = np.asarray(a), np.subtract(b, a)
        # Both ends of the web leave the object (by hand), the grasp holds it alone...
        assert advance_by_hand(scenario, "right-web", q, dq) < -0.02
        assert model.grasp_hold(q).holds
        # ... so the friction balance (eq. 8, 9) alone is not enough.
        assert paper.feasible_pushers(q, dq)[0, i]
        assert not model.feasible_pushers(q, dq)[0, i]
        verdict = model.check(q, dq).pushers[i]
        assert not verdict.stable and verdict.margin > 0.15 and verdict.approach < 0


def test_lowering_onto_the_pusher_where_the_grasp_cannot_hold_is_a_push():
    """The grip too weak for the weight: resting is no solution, the object follows the
    retreating bottom pusher down (2 mu F < m g: 2 * 0.4 * 1.2 = 0.96 N < 1.98 N)."""
    scenario = load_scenario("square-prism-offset-low-friction").with_changes(
        fingers={"grip_force": 1.2}, planner={"hold_margin": None}
    )
    model = StablePushModel(scenario)
    q, dq = np.zeros(3), np.array([0.0, -1e-3, 0.0])
    i = model.names.index("bottom")
    assert not model.grasp_hold(q).holds
    assert model.approach(q, dq)[0, i] == pytest.approx(-1.0)
    assert model.check(q, dq).pushers[i].stable and model.feasible_pushers(q, dq)[0, i]


def test_motion_cones_hold_only_motions_that_push():
    """The cones and steering agree with the check: the old step is outside right-web's
    set (and inside the paper's), and a steered step towards it pushes."""
    scenario = load_scenario("t-shape")
    q, dq = np.asarray(T_POSES[0]), np.subtract(T_POSES[1], T_POSES[0])
    model = StablePushModel(scenario, margin=0.15)
    paper = StablePushModel(scenario, margin=0.15, must_push=False)
    i = model.names.index("right-web")
    step = float(np.linalg.norm(dq * [1, 1, scenario.rho]))
    cones, paper_cones = MotionCones(model, step), MotionCones(paper, step, shrink=0.0)
    u = dq * [1, 1, scenario.rho] / step
    assert paper_cones.at(q).contains(u)[i]
    assert not cones.at(q).contains(u)[i]
    only = np.where(np.arange(len(model.names)) == i, 0.0, -np.inf)
    got = cones.steer(q, dq, only)
    assert got is not None  # the web can still turn the object, pushing
    assert got[0] == i and model.approach(q, got[1])[0, i] > 0
    assert model.feasible_pushers(q, got[1])[0, i]


def t_shape_push_plan() -> Plan:
    scenario = load_scenario("t-shape")
    spec = next(p for p in scenario.spec.pushers if p.name == "right-web")
    ends = np.asarray(spec.segment, dtype=float)
    push = Push(
        pusher="right-web",
        poses=T_POSES,
        pusher_path=[
            [tuple(float(v) for v in p) for p in geometry.to_gripper(np.asarray(q), ends)]
            for q in T_POSES
        ],
        sticking_points=[0] * (len(T_POSES) - 1),
    )
    return Plan(
        scenario=scenario.spec,
        start=T_POSES[0],
        goal=T_POSES[-1],
        found=True,
        pushes=[push],
        final_pose=T_POSES[-1],
        final_error=pose_error(T_POSES[-1], T_POSES[-1]),
    )


@pytest.mark.parametrize("options", [{}, {"timestep": 2.5e-4}])
def test_mujoco_leaves_the_object_where_the_pusher_leaves_it(options):
    """The independent check: replayed from rest, the object stays in the grasp (it ends
    where it started, not where the plan goes), the pusher slides along the web; the same
    with half the time step."""
    from planner.replay import ReplaySettings, replay_plan

    report = replay_plan(t_shape_push_plan(), ReplaySettings(release=0.0, **options))
    (push,) = report.pushes
    travel = pose_error(T_POSES[0], T_POSES[-1])["position_m"]
    assert not report.passed
    assert push.max_slip_m > 1e-3  # the pusher slid over a millimetre
    assert pose_error(report.final_pose, T_POSES[0])["position_m"] < 0.05 * travel
