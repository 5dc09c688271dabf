"""Independent replay of plans in MuJoCo (``prepush verify``): real MuJoCo, short plans."""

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
from planner.scenario import Scenario, load_scenario

mujoco = pytest.importorskip("mujoco")

SQUARE = "square-prism-offset-high-friction"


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
    return load_scenario(SQUARE)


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
    s = load_scenario(SQUARE)
    return s.mass * s.spec.gravity


def test_pusher_friction_far_below_need_fails_by_slip(square):
    weak = with_pushers(square, friction=0.1)  # the side push needs about 0.22
    assert StablePushModel(weak).check(weak.start, [1e-3, 0, 0]).pushers[0].margin < 0
    r = replay_plan(straight_plan(weak, "left", (0.008, 0.0, 0.0), 8))
    assert not r.passed and r.verdict == "failed"
    assert "slipped" in r.pushes[0].reason and "push 1 (left)" in r.reason
    assert r.max_pusher_slip_m > 1e-3
    assert r.final_error["position_m"] > 1e-3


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
    r = replay_plan(straight_plan(short, "top-left", (0.006, 0.0, 0.0), 6))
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
    r = replay_plan(side_push, ReplaySettings(marginal_margin=0.7))
    assert r.passed and r.verdict == "marginal"
    assert "spares only" in r.reason
    assert r.to_dict()["verdict"] == "marginal"


def test_a_planned_regrasp_replays():
    scenario = load_scenario(SQUARE).with_changes(planner={"seed": 1, "time_limit": 2.0})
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
    assert main(["verify", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True
    assert set(out["final_error"]) == {"position_m", "angle_rad"}
    assert len(out["pushes"]) == 1 and out["pushes"][0]["pusher"] == "left"

    weak = tmp_path / "weak.json"
    straight_plan(with_pushers(square, friction=0.1), "left", (0.004, 0.0, 0.0), 4).save(weak)
    assert main(["verify", str(weak)]) == 1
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
    s = replay_summary(straight_plan(square, "left", (0.003, 0.0, 0.0), 3))
    assert s["verdict"] == "passed" and s["cell"].startswith("pass ")
    assert s["final_error_mm"] < 0.5 and s["max_slip_mm"] < 0.05


LOW = "square-prism-offset-low-friction"
PIVOT = "square-prism-pivot"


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
    scenario = load_scenario(LOW)
    rm, data, rows = settled_push_contacts(scenario, "left")
    assert len(rows) == 5
    assert friction_mobility(rm, data, rows).min() > 1e-5
    rm, data, rows = settled_push_contacts(scenario, "left", pusher_y_joint=False)
    assert friction_mobility(rm, data, rows)[:, 0].max() == 0.0  # the defect, for the record


def diagonal_low_friction_push() -> Plan:
    """The low-friction plan's first push, shortened: right and ~12 deg down, turning."""
    scenario = load_scenario(LOW)
    end = (0.00782, -0.00164, 0.01252)  # 8 of the plan's 1 mm steps
    return straight_plan(scenario, "left", end, 8)


def test_low_friction_diagonal_push_does_not_slip():
    plan = diagonal_low_friction_push()
    r = replay_plan(plan)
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
    # slipped 0.48 mm in the first 0.4 rad. The paper's point model of the patch (one
    # ring, 30 N, rubber 0.8: the built-in pivot before issue 9), on purpose.
    scenario = load_scenario(PIVOT).with_changes(
        fingers={
            "model": "points",
            "rings": 1,
            "grip_force": 30.0,
            "friction": 0.8,
            "radius": 0.006,
        }
    )
    plan = straight_plan(scenario, "right", (0.0, 0.0, 0.4), 12)
    model = StablePushModel(scenario)
    q = np.asarray(plan.pushes[0].poses)
    checks = [model.check(q[j], q[j + 1] - q[j]) for j in range(len(q) - 1)]
    assert all(c.sticking.sum() == 1 and c.pushers[1].stable for c in checks)
    r = replay_plan(plan)
    assert r.passed, r.reason
    assert r.max_pusher_slip_m < 5e-5
    assert r.final_error["angle_rad"] < math.radians(0.1)
