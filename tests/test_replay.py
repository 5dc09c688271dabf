"""Independent replay of plans in MuJoCo (``prepush verify``): real MuJoCo, short plans.

The scenarios are built here, with the numbers of the paper's square prism (Table I) and
the finger and pusher parameters the built-ins used when these tests were written, so that
a re-derived built-in does not change what the tests test.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from planner.cli import main
from planner.mechanics import geometry
from planner.mechanics.stable_push import StablePushModel
from planner.plan import Plan, Push, pose_error
from planner.planning import plan_regrasp
from planner.replay import (
    ReplaySettings,
    build_model,
    closed_form_hold_force,
    gravity_hold_threshold,
    replay_plan,
)
from planner.replay.run import PushProfile
from planner.scenario import Scenario, parse_scenario

mujoco = pytest.importorskip("mujoco")

G = 9.81
MASS = 0.202  # kg: the Al 6061 square prism, 100 x 25 x 25 mm
HALF_L, HALF_H = 0.05, 0.0125
RADIUS, GRIP, MU_F = 0.006, 9.0, 0.5  # finger patch radius (m), grip per finger (N), friction


def prism(
    pusher_friction: float = 0.6, start=(0.0, 0.0, 0.0), goal=(0.02, 0.0, 0.0), **fingers
) -> Scenario:
    """The square prism in the grasp, COM at the object origin, with left, right and
    bottom line pushers, the paper's point-contact patch."""
    x, z = HALF_L, HALF_H
    pushers = {
        "left": [[-x, -z], [-x, z]],
        "right": [[x, -z], [x, z]],
        "bottom": [[-0.02, -z], [0.02, -z]],
    }
    return parse_scenario(
        {
            "name": "test-square-prism",
            "object": {
                "profile": [[-x, -z], [x, -z], [x, z], [-x, z]],
                "thickness": 0.025,
                "mass": MASS,
            },
            "fingers": {
                "center": [0, 0],
                "radius": RADIUS,
                "grip_force": GRIP,
                "friction": MU_F,
                # The paper's point model: the one the previous built-ins used.
                "model": "points",
                **fingers,
            },
            "pushers": [
                {"name": n, "segment": seg, "friction": pusher_friction}
                for n, seg in pushers.items()
            ],
            "start": list(start),
            "goal": list(goal),
            # No grasp-alone hold demand: these scenarios exist to show plans that fail it.
            "planner": {"max_switch_overs": 1, "margin": 0.15, "hold_margin": None},
        }
    )


def previous_builtin(name: str) -> Scenario:
    """The three scenarios the replay's fixes were found on (the previous built-ins)."""
    return {
        SQUARE: lambda: prism(0.6),
        LOW: lambda: prism(0.2),
        PIVOT: lambda: prism(0.6, goal=(0, 0, math.pi / 2), grip_force=30.0, friction=0.8, rings=1),
    }[name]()


SQUARE = "square-prism-offset-high-friction"
LOW = "square-prism-offset-low-friction"
PIVOT = "square-prism-pivot"
NO_RELEASE = ReplaySettings(release=0.0)


def straight_plan(scenario: Scenario, pusher: str, end, steps: int) -> Plan:
    """A plan by hand: one push moving the object linearly from the start to ``end``."""
    start = np.asarray(scenario.start, dtype=float)
    poses = [
        tuple(float(v) for v in start + (np.asarray(end) - start) * j / steps)
        for j in range(steps + 1)
    ]
    spec = next(p for p in scenario.spec.pushers if p.name == pusher)
    pts = np.asarray(spec.segment if spec.segment is not None else [spec.point], dtype=float)
    push = Push(
        pusher=pusher,
        poses=poses,
        pusher_path=[
            [tuple(float(v) for v in p) for p in geometry.to_gripper(np.asarray(q), pts)]
            for q in poses
        ],
        sticking_points=[0] * steps,
    )
    return Plan(
        scenario=scenario.spec,
        start=tuple(start),
        goal=poses[-1],
        found=True,
        pushes=[push],
        final_pose=poses[-1],
        final_error=pose_error(poses[-1], poses[-1]),
    )


def with_pushers(scenario: Scenario, **changes) -> Scenario:
    pushers = [{**p.model_dump(mode="json"), **changes} for p in scenario.spec.pushers]
    return scenario.with_changes(pushers=pushers)


@pytest.fixture(scope="module")
def square() -> Scenario:
    return previous_builtin(SQUARE)


@pytest.fixture(scope="module")
def side_push(square) -> Plan:
    return straight_plan(square, "left", (0.008, 0.0, 0.0), 8)


@pytest.fixture(scope="module")
def side_push_report(side_push):
    return replay_plan(side_push)


def test_model_follows_the_recipe(square):
    rm = build_model(square)
    m = rm.model
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == pytest.approx(10)
    # noslip converged: its stopping test is scaled by 1/(meaninertia nv), which the heavy
    # pushers inflate, so the tolerance is tiny and the sweep count does the stopping.
    assert m.opt.noslip_iterations == 100
    assert m.opt.noslip_tolerance <= 1e-12
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep == pytest.approx(5e-4)
    # Contacts only as explicit pairs, each with the recipe's solref/solimp and friction.
    assert m.npair > 0 and np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    np.testing.assert_allclose(m.pair_solref, np.tile([0.002, 1.0], (m.npair, 1)))
    np.testing.assert_allclose(m.pair_solimp, np.tile([0.99, 0.999, 1e-4, 0.5, 2], (m.npair, 1)))
    mus = set(np.round(m.pair_friction[:, 0], 6))
    assert mus == {square.spec.fingers.friction, square.spec.pushers[0].friction}
    # 19 pad spheres a finger, the first at the patch centre.
    pads = [m.geom(g).name for g in range(m.ngeom) if m.geom(g).name.endswith("_pad")]
    assert len(pads) == 38
    # The object's joints are q = (x, z, theta): its frame follows R(theta) of DESIGN.md.
    data = mujoco.MjData(m)
    q = np.array([0.01, -0.004, 0.3])
    data.qpos[rm.object_qpos] = q
    mujoco.mj_kinematics(m, data)
    body = m.body("object").id
    xmat = data.xmat[body].reshape(3, 3)
    np.testing.assert_allclose(xmat[[0, 2]][:, [0, 2]], geometry.rotation(q[2]), atol=1e-12)
    np.testing.assert_allclose(data.xpos[body][[0, 2]], q[:2], atol=1e-12)


def test_push_profile_rests_at_turns_and_hits_every_pose():
    poses = np.array([[0, 0, 0], [1e-3, 0, 0], [2e-3, 0, 0], [2e-3, 1e-3, 0]], dtype=float)
    prof = PushProfile(poses, step_duration=0.1, ramp=0.05)
    assert [(a, n) for a, n, _, _ in prof.runs] == [(0, 2), (2, 1)]  # cut at the 90 deg turn
    assert prof.duration == pytest.approx(0.25 + 0.15)
    for t, want in ((0.0, poses[0]), (0.25, poses[2]), (prof.duration, poses[3])):
        q, v = prof.at(t)
        np.testing.assert_allclose(q, want, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    _, v = prof.at(0.125)  # cruise: one step per step_duration
    np.testing.assert_allclose(v, [0.01, 0, 0])
    q0, v = prof.step(0.01, 5e-4)
    np.testing.assert_allclose(q0 + 5e-4 * v, prof.at(0.01 + 5e-4)[0], atol=1e-15)


def test_stable_side_push_passes(side_push_report):
    r = side_push_report
    assert r.passed and r.verdict == "passed", r.reason
    assert r.final_error["position_m"] < 5e-4
    assert r.final_error["angle_rad"] < math.radians(0.5)
    assert r.max_pusher_slip_m < 5e-5
    (push,) = r.pushes
    assert push.grasp_kept and push.min_margin == pytest.approx(0.63, abs=0.05)
    # Time-averaged pusher force: it carries the weight and the fingers' sliding friction
    # (2 mu_f F_grip = 9 N) along +X of the object frame.
    fx, fz, _ = push.mean_wrench
    assert fz == pytest.approx(square_weight(), rel=0.1)
    assert fx == pytest.approx(9.0, rel=0.15)
    d = r.to_dict()
    assert {"passed", "final_error", "max_pusher_slip_m", "pushes"} <= set(d)
    assert set(d["final_error"]) == {"position_m", "angle_rad"}
    json.dumps(d)


def square_weight() -> float:
    s = previous_builtin(SQUARE)
    return s.mass * s.spec.gravity


def test_pusher_friction_far_below_need_fails_by_slip(square):
    weak = with_pushers(square, friction=0.1)  # the side push needs about 0.21
    assert StablePushModel(weak).check(weak.start, [1e-3, 0, 0]).pushers[0].margin < 0
    r = replay_plan(straight_plan(weak, "left", (0.008, 0.0, 0.0), 8), NO_RELEASE)
    assert not r.passed and r.verdict == "failed"
    assert "slipped" in r.pushes[0].reason and "push 1 (left)" in r.reason
    assert r.max_pusher_slip_m > 5e-4  # ten times the slip tolerance
    assert r.final_error["position_m"] > 5e-4


def test_line_pusher_that_cannot_balance_the_torque_fails(square):
    # Only the top quarter of the left face pushes: the line of the needed force passes
    # below it, so the object turns in the grasp.
    short = square.with_changes(
        pushers=[
            {"name": "top-left", "segment": [[-0.05, 0.006], [-0.05, 0.0125]], "friction": 0.6}
        ]
    )
    check = StablePushModel(short).check(short.start, [1e-3, 0, 0])
    assert not check.stable
    r = replay_plan(straight_plan(short, "top-left", (0.006, 0.0, 0.0), 6), NO_RELEASE)
    assert not r.passed
    assert r.final_error["angle_rad"] > math.radians(0.5)
    assert "off the plan" in r.reason


def test_gravity_hold_threshold_matches_closed_form(square):
    result = gravity_hold_threshold(square, rel_tol=0.01)
    assert result.closed_form == pytest.approx(
        square.mass * square.spec.gravity / (2 * square.spec.fingers.friction)
    )
    assert result.closed_form == closed_form_hold_force(square)
    assert abs(result.ratio - 1.0) < 0.05


def test_close_to_the_friction_boundary_is_marginal(side_push):
    # The side push spares 63% of the pusher friction; asking for 70% makes it marginal.
    r = replay_plan(side_push, ReplaySettings(marginal_margin=0.7, release=0.0))
    assert r.passed and r.verdict == "marginal"
    assert "spares only" in r.reason
    assert r.to_dict()["verdict"] == "marginal"


def test_a_planned_regrasp_replays():
    # A goal the grasp holds alone: |f|/f_max + |tau|/tau_max = 0.22 + 0.55 < 1 (see
    # test_a_grasp_that_holds_passes_release), so the release passes too.
    scenario = prism(0.6, goal=(0.01, 0.0, 0.0)).with_changes(
        planner={"seed": 1, "time_limit": 2.0}
    )
    plan = plan_regrasp(scenario)
    assert plan.found
    r = replay_plan(plan)
    assert r.verdict in ("passed", "marginal"), r.reason
    assert r.final_error["position_m"] < 5e-4
    assert r.final_error["angle_rad"] < math.radians(0.5)
    assert all(p.max_slip_m < 5e-5 for p in r.pushes)


def test_verify_command_json_and_exit_status(tmp_path, capsys, square):
    path = tmp_path / "plan.json"
    straight_plan(square, "left", (0.004, 0.0, 0.0), 4).save(path)
    assert main(["verify", str(path), "--json", "--release", "0.2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True
    assert out["release"]["passed"] is True and out["release"]["duration_s"] == pytest.approx(0.2)
    assert set(out["final_error"]) == {"position_m", "angle_rad"}
    assert len(out["pushes"]) == 1 and out["pushes"][0]["pusher"] == "left"

    weak = tmp_path / "weak.json"
    straight_plan(with_pushers(square, friction=0.1), "left", (0.004, 0.0, 0.0), 4).save(weak)
    assert main(["verify", str(weak), "--release", "0"]) == 1
    text = capsys.readouterr().out
    assert "FAILED" in text and "slipped" in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such plan file"),
        ("{not json", "is not JSON"),
        ('{"hello": 1}', "is not a plan"),
    ],
)
def test_verify_command_refuses_bad_input(tmp_path, capsys, content, message):
    path = tmp_path / "plan.json"
    if content is not None:
        path.write_text(content)
    assert main(["verify", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_verify_command_refuses_a_plan_without_pushes(tmp_path, capsys, square):
    path = tmp_path / "none.json"
    Plan(
        scenario=square.spec, start=(0, 0, 0), goal=(0.02, 0, 0), found=False, reason="time limit"
    ).save(path)
    assert main(["verify", str(path)]) == 2
    assert "no pushes" in capsys.readouterr().err


def test_planner_imports_without_mujoco():
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import planner.replay, planner.cli, planner.plan\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_bench_summary(square):
    from planner.replay import replay_summary

    none = Plan(scenario=square.spec, start=(0, 0, 0), goal=(0.02, 0, 0), found=False)
    assert replay_summary(none)["verdict"] == "none"
    s = replay_summary(
        straight_plan(square, "left", (0.003, 0.0, 0.0), 3), ReplaySettings(release=0.2)
    )
    assert s["verdict"] == "passed" and s["cell"].startswith("pass ")
    assert s["final_error_mm"] < 0.5 and s["max_slip_mm"] < 0.05
    assert s["release_drift"][0] < 0.02 and s["release_drift"][1] < 0.02  # mm, deg
    assert s["gap_drift"] is None and s["switch"] == "make" and "release" in s["cell"]


def settled_push_contacts(scenario: Scenario, pusher: str, **options):
    """A model with ``pusher`` pressed 2 um into the object at its start pose after the
    grip has settled, and the pusher's contact rows: (rm, data, [efc address of each])."""
    rm = build_model(scenario, **options)
    m = rm.model
    i = [p.name for p in rm.pushers].index(pusher)
    q0 = np.asarray(scenario.start, dtype=float)
    data = rm.new_data(start=q0)
    for n in range(400):
        if n < 200:
            data.qpos[rm.object_qpos] = q0
            data.qvel[rm.object_qvel] = 0.0
        rm.place(data, i, q0 + 2e-6 * np.r_[rm.pushers[i].normal, 0.0], np.zeros(3))
        mujoco.mj_step(m, data)
    mujoco.mj_forward(m, data)
    rows = [
        int(data.contact[c].efc_address)
        for c in range(data.ncon)
        if {int(g) for g in data.contact[c].geom} & rm.pusher_geoms[i]
    ]
    return rm, data, rows


def friction_mobility(rm, data, rows) -> np.ndarray:
    """(k, 2) diagonal of J M^-1 J^T along each pusher contact's two friction directions."""
    m = rm.model
    jac = np.zeros((data.nefc, m.nv))
    mujoco.mju_sparse2dense(
        jac, data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind
    )
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, mass)
    a = jac @ np.linalg.solve(mass, jac.T)
    return np.array([[a[r + 1, r + 1], a[r + 2, r + 2]] for r in rows])


def test_every_pusher_friction_direction_can_move():
    # With planar joints only, nothing moves along Y, one of each pusher contact's two
    # friction directions; MuJoCo's noslip QCQP (det < 1e-10) then zeroes that contact's
    # friction whenever it reaches the cone, and a low-friction pusher slips. The pushers'
    # Y joint gives that direction mobility.
    scenario = previous_builtin(LOW)
    rm, data, rows = settled_push_contacts(scenario, "left")
    assert len(rows) == 5
    assert friction_mobility(rm, data, rows).min() > 1e-5
    rm, data, rows = settled_push_contacts(scenario, "left", pusher_y_joint=False)
    assert friction_mobility(rm, data, rows)[:, 0].max() == 0.0  # the defect, for the record


def diagonal_low_friction_push() -> Plan:
    """The low-friction plan's first push, shortened: right and ~12 deg down, turning."""
    scenario = previous_builtin(LOW)
    end = (0.00782, -0.00164, 0.01252)  # 8 of the plan's 1 mm steps
    return straight_plan(scenario, "left", end, 8)


def test_low_friction_diagonal_push_does_not_slip():
    plan = diagonal_low_friction_push()
    r = replay_plan(plan, NO_RELEASE)
    (push,) = r.pushes
    assert push.min_margin > 0.6  # the pusher needs < 40% of its friction
    assert r.passed, r.reason
    assert push.max_slip_m < 2e-5  # 5.8e-5 without the pushers' Y joint
    # The replay's time-averaged pusher force is the mechanics' witness wrench.
    scenario = Scenario(plan.scenario)
    q = np.asarray(plan.pushes[0].poses)
    witness = np.mean(
        [
            StablePushModel(scenario).check(q[j], q[j + 1] - q[j]).pushers[0].wrench
            for j in range(len(q) - 1)
        ],
        axis=0,
    )
    np.testing.assert_allclose(push.mean_wrench[:2], witness[:2], atol=0.15)
    assert push.friction_ratio < 0.1


def test_pivot_about_the_sticking_centre_point_holds():
    # A pure rotation about the finger centre: stable only through the centre point's
    # sticking friction (paper IV-E). MuJoCo's sticking contacts creep at v = R f / b
    # unless the noslip pass converges; unconverged (10 sweeps, tolerance 1e-6) this
    # slipped 0.48 mm in the first 0.4 rad.
    scenario = previous_builtin(PIVOT)
    plan = straight_plan(scenario, "right", (0.0, 0.0, 0.4), 12)
    model = StablePushModel(scenario)
    q = np.asarray(plan.pushes[0].poses)
    checks = [model.check(q[j], q[j + 1] - q[j]) for j in range(len(q) - 1)]
    assert all(c.sticking.sum() == 1 and c.pushers[1].stable for c in checks)
    r = replay_plan(plan, NO_RELEASE)
    assert r.passed, r.reason
    assert r.max_pusher_slip_m < 5e-5
    assert r.final_error["angle_rad"] < math.radians(0.1)


# --- What a robot does: release, break-before-make switch-overs, a dense pad -------------
#
# Closed forms, derived here: two uniform-pressure discs of radius R, each pressed with F,
# friction mu, transmit at most the force F_MAX = 2 mu F (every point sliding the same
# way) and at most the torque TAU_MAX = 2 * (2/3) mu F R about the patch centre (every
# point sliding on its circle; a uniform disc's mean radius is 2R/3). Their set of
# transmittable (force, torque) is convex, so it contains the diamond
# |f| / F_MAX + |tau| / TAU_MAX <= 1: a grasp whose gravity load is inside it holds. A
# torque above TAU_MAX cannot be held whatever the force.
F_MAX = 2 * MU_F * GRIP  # 9 N
TAU_MAX = 2 * (2 / 3) * MU_F * GRIP * RADIUS  # 0.036 N m


def gravity_load(offset: float) -> tuple[float, float]:
    """(force, torque about the patch centre) of the weight with the COM ``offset`` m
    to the side of the finger centre."""
    return MASS * G, MASS * G * offset


def holds_surely(offset: float) -> bool:
    f, tau = gravity_load(offset)
    return f / F_MAX + tau / TAU_MAX <= 1.0


def cannot_hold(offset: float) -> bool:
    return gravity_load(offset)[1] > TAU_MAX


def test_a_grasp_that_holds_passes_release(side_push_report):
    # The side push ends with the fingers 8 mm from the COM: 0.22 + 0.44 = 0.66 <= 1.
    assert holds_surely(0.008)
    rel = side_push_report.release
    assert rel is not None and rel.where == "release" and rel.pusher == "left"
    assert rel.passed and rel.grasp_kept, rel.reason
    assert rel.duration_s == pytest.approx(1.0, abs=1e-3)
    assert rel.drift["position_m"] < 2e-5 and rel.drift["angle_rad"] < math.radians(0.02)
    assert side_push_report.to_dict()["release"]["passed"] is True
    assert rel.hold_margin > 0.3  # the mechanics' limit surface agrees (diamond: >= 0.34)


def test_a_grasp_that_cannot_hold_fails_on_release():
    # Fingers end 20 mm from the COM: 0.202 * 9.81 * 0.020 = 0.0396 N m > 0.036 N m.
    assert cannot_hold(0.020) and not cannot_hold(0.016)
    plan = straight_plan(prism(0.6, start=(0.016, 0.0, 0.0)), "left", (0.020, 0.0, 0.0), 4)
    r = replay_plan(plan, ReplaySettings(release=0.5))
    (push,) = r.pushes
    assert push.passed, push.reason  # the push itself is fine: the pusher held the object
    assert r.release is not None and not r.release.passed
    assert not r.passed and r.verdict == "failed"
    assert "release (left withdrawn): the grasp alone let the object drift" in r.reason
    # The prism swings about the fingers: degrees, not the contacts' micrometres.
    assert r.release.drift["angle_rad"] > math.radians(5.0)
    assert r.release.drift["position_m"] > 1e-3
    assert r.release.hold_margin < 0  # the mechanics' limit surface agrees


def two_push_plan(scenario: Scenario, switch_x: float, end_x: float, steps: int = 6) -> Plan:
    """Left pusher from the start to x = switch_x, then the right one back to end_x."""
    first = straight_plan(scenario, "left", (switch_x, 0.0, 0.0), steps)
    back = straight_plan(
        scenario.with_changes(start=[switch_x, 0.0, 0.0]), "right", (end_x, 0.0, 0.0), steps
    )
    return first.model_copy(
        update={
            "pushes": [*first.pushes, *back.pushes],
            "switch_overs": 1,
            "goal": back.goal,
            "final_pose": back.final_pose,
        }
    )


def test_a_switch_over_at_an_unholdable_pose_fails_with_gap(tmp_path, capsys):
    # Left pushes the fingers out to 20 mm from the COM, where the grasp cannot hold
    # alone; right pushes them back to 16 mm. Handed over in one step, the plan passes;
    # break before make, the prism swings in the gap.
    assert cannot_hold(0.020)
    plan = two_push_plan(prism(0.6, start=(0.016, 0.0, 0.0)), 0.020, 0.016, steps=4)
    make = replay_plan(plan, NO_RELEASE)
    assert make.passed and make.settings.switch == "make" and not make.gaps, make.reason
    path = tmp_path / "plan.json"
    plan.save(path)
    assert main(["verify", str(path), "--switch", "gap", "--gap", "0.3", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is False and out["verdict"] == "failed"
    (gap,) = out["gaps"]
    assert gap["where"] == "switch-over 1" and gap["pusher"] == "left"
    assert gap["next_pusher"] == "right" and gap["passed"] is False
    assert gap["duration_s"] == pytest.approx(0.3, abs=1e-3)
    assert gap["drift"]["angle_rad"] > math.radians(2.0)
    assert "switch-over 1 (left withdrawn)" in out["reason"]
    assert len(out["pushes"]) == 1  # the replay stops: the rest starts off the plan
    assert out["release"] is None


def test_a_switch_over_at_a_holdable_pose_passes_with_gap():
    # Switch at 6 mm (0.22 + 0.33 <= 1), end at 2 mm: the grasp holds in the gap, the
    # right pusher arrives from 1 mm away and the plan replays as planned.
    assert holds_surely(0.006)
    plan = two_push_plan(prism(0.6), 0.006, 0.002)
    r = replay_plan(plan, ReplaySettings(switch="gap", gap=0.2, release=0.2))
    assert r.passed, r.reason
    (gap,) = r.gaps
    assert gap.passed and gap.pusher == "left" and gap.next_pusher == "right"
    assert gap.drift["position_m"] < 2e-5 and gap.drift["angle_rad"] < math.radians(0.02)
    assert [p.pusher for p in r.pushes] == ["left", "right"]
    assert all(p.max_slip_m < 5e-5 for p in r.pushes)
    assert r.final_error["position_m"] < 5e-4 and r.release.passed


def test_dense_pad_is_the_physical_pad_whatever_the_discretisation():
    from planner.replay.model import DENSE_PAD_SPHERES, pad_layout

    coarse, fine = prism(rings=1).spec.fingers, prism(rings=4).spec.fingers
    pts, groups = pad_layout(coarse, "dense")
    np.testing.assert_array_equal(pts, pad_layout(fine, "dense")[0])
    assert len(pts) == DENSE_PAD_SPHERES >= 40
    assert sorted(k for g in groups for k in g) == list(range(len(pts)))
    r = np.hypot(*pts.T)
    assert r.max() < RADIUS and r.min() > 0.05 * RADIUS  # no centre point
    # Uniform pressure over the disc: the mean radius of a uniform disc is 2R/3 (pure
    # torque) and its pressure centre is its centre (pure force).
    assert r.mean() == pytest.approx(2 * RADIUS / 3, rel=2e-3)
    np.testing.assert_allclose(pts.mean(axis=0), 0.0, atol=0.01 * RADIUS)
    assert len(pad_layout(coarse, "scenario")[0]) == 7


def test_dense_pad_holds_the_closed_form_force_and_torque():
    from planner.replay import torque_hold_threshold

    scenario = prism()
    force = gravity_hold_threshold(scenario, pads="dense", rel_tol=0.02)
    assert force.closed_form == pytest.approx(MASS * G / (2 * MU_F))  # m g <= 2 mu F
    assert force.ratio == pytest.approx(1.0, abs=0.03)
    torque = torque_hold_threshold(scenario, pads="dense", rel_tol=0.02)
    assert torque.closed_form == pytest.approx(TAU_MAX)
    assert torque.ratio == pytest.approx(1.0, abs=0.03)


def test_the_pivot_slips_on_a_dense_pad():
    # The pivot sticks through the centre point that carries 1/7 of the grip; a real pad
    # has no such point, and the same push slips (the issue: 3.7 mm / 5.1 deg over 90 deg).
    plan = straight_plan(previous_builtin(PIVOT), "right", (0.0, 0.0, 0.4), 12)
    r = replay_plan(plan, ReplaySettings(pads="dense", release=0.0))
    assert not r.passed
    assert r.max_pusher_slip_m > 2e-4


def test_replay_settings_refuse_nonsense(tmp_path, capsys, side_push):
    with pytest.raises(ValueError, match="switch"):
        ReplaySettings(switch="both")
    with pytest.raises(ValueError, match="pads"):
        ReplaySettings(pads="foam")
    with pytest.raises(ValueError, match="release"):
        ReplaySettings(release=-1.0)
    path = tmp_path / "plan.json"
    side_push.save(path)
    assert main(["verify", str(path), "--drift-tolerance", "0", "1"]) == 2
    assert "--drift-tolerance" in capsys.readouterr().err
    assert main(["verify", str(path), "--gap", "-1"]) == 2
    assert "gap" in capsys.readouterr().err
    for step in ("0.002", "1e-6", "nan"):
        assert main(["verify", str(path), "--timestep", step]) == 2
        assert "timestep must be 2e-05 to 0.001 s" in capsys.readouterr().err


def test_slip_is_counted_from_the_first_touch():
    """Open loop, a pusher starts at the planned pose: where the object rests 0.3 mm off
    it, the pusher closes the gap moving 12 deg off the face's normal and lands
    0.3 tan(12 deg) = 0.064 mm along the face (more than the 0.05 mm slip tolerance) with
    no load. That is where it lands, not slip; once pressing it sticks."""
    square = previous_builtin(SQUARE)
    first = straight_plan(square, "left", (0.004, 0.0, 0.0), 4)
    phi = math.radians(-12.0)
    start = np.array([0.004 - 0.3e-3 / math.cos(phi), 0.0, 0.0])
    end = start + 4e-3 * np.array([math.cos(phi), math.sin(phi), 0.0])
    second = straight_plan(
        square.with_changes(start=[float(v) for v in start]), "left", end, 4
    ).pushes[0]
    plan = first.model_copy(update={"pushes": [first.pushes[0], second]})
    r = replay_plan(plan, NO_RELEASE)
    landed = r.pushes[1]
    assert landed.landing_m == pytest.approx(0.3e-3 * math.tan(-phi), rel=0.2)
    assert landed.max_slip_m < 1e-5
    assert r.passed, r.reason
