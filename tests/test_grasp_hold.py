"""Grasp-alone stability (no pusher) against closed-form thresholds, and its place in the
``prepush check`` answer.

A box with its COM at the origin is held at pose q = (x, 0, 0) by the finger patch at the
gripper origin, so the COM is x from the patch centre: the patch must carry the weight m g
and the torque x m g. Thresholds written out by hand for a uniform disc (N = 2F):
- centred (x = 0): holds iff m g <= 2 mu F (pure force);
- pure torque limit 2 * (2/3) mu F R: the issue's case, 0.202 kg at 20 mm, F = 9 N, mu = 0.5,
  R = 6 mm: 0.0396 N m > 0.036 N m, so it cannot hold even before the weight is counted;
- x = R/3: the wrench (m g, m g R/3) points at the rim-rotation point of the limit curve,
  (8/(3 pi), 8/(9 pi)) mu N (ratio 1/3), so the largest weight held is (16/(3 pi)) mu F;
  for the ellipsoid it is 2 mu F / sqrt(1 + (1/3 / (2/3))^2) = 2 mu F / sqrt(1.25).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mechanics_support import G, box

from planner.cli import main as cli_main
from planner.mechanics.grasp_hold import grasp_hold, hold_margin
from planner.mechanics.limit_surface import patch_limit_surface
from planner.mechanics.stable_push import StablePushModel

R, F, MU, M = 0.006, 9.0, 0.5, 0.202
COM = np.zeros(2)
PATCH = np.zeros(2)


def holds_at(x: float, mass: float, model: str = "disc", grip: float = F) -> tuple[bool, float]:
    s = patch_limit_surface(R, grip, MU, model)
    h = grasp_hold(s, np.array([x, 0.0, 0.0]), COM, PATCH, mass * G)
    return h.holds, h.margin


def test_centred_hold_is_the_pure_force_limit():
    limit = 2 * MU * F / G  # kg
    assert holds_at(0.0, 0.999 * limit)[0]
    assert not holds_at(0.0, 1.001 * limit)[0]
    # margin: friction fraction to spare, 1 - m g / (2 mu F)
    assert holds_at(0.0, M)[1] == pytest.approx(1 - M * G / (2 * MU * F), abs=1e-9)


def test_offset_com_torque_limit_issue_case():
    torque = M * G * 0.020
    assert torque == pytest.approx(0.0396, abs=1e-4)
    assert 2 * (2 / 3) * MU * F * R == pytest.approx(0.036)
    ok, margin = holds_at(0.020, M)
    assert not ok
    # The torque alone needs 0.0396/0.036 = 1.1 of the friction: margin <= -(1 - 1/1.1).
    assert margin < -(1 - 0.036 / torque)
    # A weightless-torque check: 20 mm is held once the grip makes 2 (2/3) mu F R > m g x
    # with the weight's share too (grip 12 N: torque limit 0.048, force 0.18 of 12).
    assert holds_at(0.020, M, grip=12.0)[0]


@pytest.mark.parametrize(
    "model, limit_kg",
    [("disc", 16 / (3 * math.pi) * MU * F / G), ("ellipsoid", 2 * MU * F / math.sqrt(1.25) / G)],
)
def test_combined_force_and_torque_threshold(model, limit_kg):
    x = R / 3
    assert holds_at(x, 0.999 * limit_kg, model)[0]
    assert not holds_at(x, 1.001 * limit_kg, model)[0]
    # On the threshold the margin is zero.
    assert holds_at(x, limit_kg, model)[1] == pytest.approx(0.0, abs=2e-5)


def test_margin_is_a_friction_fraction():
    """Holding with margin m means holding with friction (1 - m) mu, and failing with margin
    -m' means friction mu / (1 - m') would just hold."""
    q = np.array([[0.004, 0.0, 0.3]])
    m = float(hold_margin(patch_limit_surface(R, F, MU), q, COM, PATCH, M * G)[0])
    assert m > 0
    at = patch_limit_surface(R, F, MU * (1 - m))
    assert float(hold_margin(at, q, COM, PATCH, M * G)[0]) == pytest.approx(0.0, abs=1e-9)
    q_far = np.array([[0.03, 0.0, 0.0]])
    m_far = float(hold_margin(patch_limit_surface(R, F, MU), q_far, COM, PATCH, M * G)[0])
    assert m_far < 0
    just = patch_limit_surface(R, F, MU / (1 + m_far))
    assert float(hold_margin(just, q_far, COM, PATCH, M * G)[0]) == pytest.approx(0.0, abs=1e-9)


def test_rotated_pose_uses_the_com_in_the_gripper_frame():
    """COM at (0.01, 0) in the object frame, pose theta = 90 deg: R(theta) takes it to
    (0, -0.01) in the gripper frame (DESIGN.md §1), straight below the patch: no torque."""
    s = patch_limit_surface(R, F, MU)
    h = grasp_hold(s, np.array([0.0, 0.0, math.pi / 2]), np.array([0.01, 0.0]), PATCH, M * G)
    np.testing.assert_allclose(h.wrench, [0.0, M * G, 0.0], atol=1e-12)
    h0 = grasp_hold(s, np.zeros(3), np.array([0.01, 0.0]), PATCH, M * G)
    np.testing.assert_allclose(h0.wrench, [0.0, M * G, -0.01 * M * G], atol=1e-12)


def test_model_and_check_report_the_hold():
    model = StablePushModel(box(grip=F, mu_f=MU, radius=R, mass=M))
    check = model.check(np.array([0.02, 0.0, 0.0]), np.array([1e-3, 0.0, 0.0]))
    assert not check.hold.holds
    assert check.to_dict()["grasp_holds"] is False
    assert model.hold_margins(np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]))[0] > 0.7


def test_cli_check_prints_grasp_holds(tmp_path, capsys):
    doc_path = tmp_path / "box.json"
    from mechanics_support import box_doc

    doc_path.write_text(json.dumps(box_doc(grip=F, mu_f=MU, radius=R, mass=M)))
    assert (
        cli_main(
            ["check", str(doc_path), "--pose", "0.02", "0", "0", "--motion", "0.001", "0", "0"]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["grasp_holds"] is False and out["hold_margin"] < -0.09
    assert (
        cli_main(["check", str(doc_path), "--pose", "0", "0", "0", "--motion", "0.001", "0", "0"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["grasp_holds"] is True
    assert out["hold_margin"] == pytest.approx(1 - M * G / (2 * MU * F), abs=1e-9)


def test_api_refuses_a_goal_the_grasp_cannot_hold_and_check_reports_the_hold(api):
    """25 mm from the COM the built-in square prism's grasp cannot hold with the 15% margin
    (tests/test_planner.py derives it): a plan request is refused with 422 naming goal."""
    body = {"scenario": "square-prism-offset-high-friction", "goal": [0.025, 0.0, 0.0]}
    r = api.post("/api/plans", json=body)
    assert r.status_code == 422, r.text
    detail = {d["field"]: d["reason"] for d in r.json()["detail"]}
    assert "goal" in detail and "cannot hold" in detail["goal"]
    r = api.post(
        "/api/check",
        json={
            "scenario": "square-prism-offset-high-friction",
            "pose": [0.03, 0.0, 0.0],
            "motion": [0.001, 0.0, 0.0],
        },
    )
    assert r.status_code == 200, r.text
    assert r.json()["grasp_holds"] is False and r.json()["hold_margin"] < 0
