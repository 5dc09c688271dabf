"""The built-in scenarios' derivations (their ``notes``), checked against values worked out
here independently of the code under test.

The grasp-alone hold is recomputed from first principles: the patch is a grid of equal
cells of a disc of radius R carrying N = 2F uniformly, and the gauge of the hold wrench w
(about the patch centre) is max over twists t of (w . t) / h(t), where h(t) = sum of
mu N_i |u_i(t)| is the power the patch dissipates (support-function duality of the convex
set of transmissible wrenches). By symmetry the worst twist for a vertical force and a torque
is t = (0, cos b, sin b / R); b is scanned densely.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.scenario import load_scenario

G = 9.81


def hold_gauge_by_hand(radius: float, grip: float, mu: float, weight: float, torque: float):
    n = 240
    x = (np.arange(n) + 0.5) / n * 2 * radius - radius
    px, pz = (a.ravel() for a in np.meshgrid(x, x))
    keep = px**2 + pz**2 <= radius**2
    px, pz = px[keep], pz[keep]
    limit = mu * 2 * grip / len(px)
    best = 0.0
    for b in np.linspace(0.0, math.pi / 2, 361):
        vz, w = math.cos(b), math.sin(b) / radius
        h = limit * np.hypot(w * pz, vz - w * px).sum()
        best = max(best, (weight * vz + abs(torque) * w) / h)
    return best


def margin(gauge: float) -> float:
    return 1 - gauge if gauge <= 1 else -(1 - 1 / gauge)


# (scenario, pose, horizontal COM offset from the finger at that pose in m, margin in notes)
HOLDS = [
    ("square-prism-offset-low-friction", "start", 0.0, 0.79),
    ("square-prism-offset-low-friction", "goal", 0.020, 0.19),
    ("square-prism-offset-high-friction", "goal", 0.020, 0.19),
    ("rectangular-prism-large", "start", 0.0, 0.86),
    ("rectangular-prism-large", "goal", 0.015, 0.44),
    ("t-shape", "start", -0.025, 0.23),
    ("t-shape", "goal", 0.0, 0.90),
    ("square-prism-pivot", "start", 0.0, 0.80),
    ("square-prism-pivot", "goal", 0.0, 0.80),
]


@pytest.mark.parametrize("name, where, offset, stated", HOLDS)
def test_hold_margins_at_start_and_goal(name, where, offset, stated):
    s = load_scenario(name)
    f = s.spec.fingers
    q = s.start if where == "start" else s.goal
    # The COM offset used here is the geometry written out in the notes; check it too.
    c = math.cos(q[2]), math.sin(q[2])
    com_x = c[0] * s.com[0] + c[1] * s.com[1] + q[0]
    assert com_x - f.center[0] == pytest.approx(offset, abs=1e-9)
    weight = s.mass * G
    m = margin(hold_gauge_by_hand(f.radius, f.grip_force, f.friction, weight, offset * weight))
    assert m == pytest.approx(stated, abs=0.01)
    assert m >= s.spec.planner.hold_margin
    text = s.spec.notes["derivation"]
    assert f"{stated:.2f}" in text


def test_the_old_six_mm_square_patch_could_not_hold_the_goal():
    """The issue's numbers: R 6 mm, F 9 N, mu 0.5, 20 mm: 0.0396 N m > 0.036 N m."""
    g = hold_gauge_by_hand(0.006, 9.0, 0.5, 0.202 * G, 0.020 * 0.202 * G)
    assert g > 0.0396 / 0.036


def test_square_prism_side_push_thresholds():
    """All of the patch slides in a straight side push: the left pusher gives the normal
    force mu_f 2F + m d / h^2 and carries the weight by friction."""
    s = load_scenario("square-prism-offset-low-friction")
    f = s.spec.fingers
    needed = s.mass * G / (2 * f.friction * f.grip_force + s.mass * 1e-3 / 0.1**2)
    assert needed == pytest.approx(0.206, abs=5e-4)
    assert needed > 0.2  # the 0.2 pushers cannot (the paper's point)
    assert needed < 0.85 * 0.6  # the 0.6 pushers can, with the planner's margin
    # The least slope of a sinking side push with the robust 0.17: more than the goal
    # tolerance over 20 mm, so one side push cannot end in the goal region.
    k = next(
        k for k in np.arange(0, 0.2, 1e-4) if G * s.mass * math.hypot(1, k) <= 9.6 * (k + 0.17)
    )
    assert k * 0.020 > s.spec.planner.goal_tolerance.position
    assert "0.72 mm" in s.spec.notes["derivation"] and k * 0.020 == pytest.approx(7.2e-4, abs=2e-5)


@pytest.mark.parametrize(
    "name, where, gap_mm",
    [
        # 25 mm tall prism, 8 mm patch at the centre line: 12.5 - 8 = 4.5 mm.
        ("square-prism-offset-low-friction", "goal", 4.5),
        # T: the finger at (25, 10) mm in the 15 mm flange (z 2.5..17.5): 7.5 - 5.
        ("t-shape", "start", 2.5),
        # ... and at (0, -7.7) mm in the 20 mm web: 10 - 5.
        ("t-shape", "goal", 5.0),
    ],
)
def test_clearance_at_start_and_goal(name, where, gap_mm):
    s = load_scenario(name)
    f = s.spec.fingers
    q = s.start if where == "start" else s.goal
    c, sn = math.cos(q[2]), math.sin(q[2])
    dx, dz = f.center[0] - q[0], f.center[1] - q[1]
    centre = np.array([[c * dx - sn * dz, sn * dx + c * dz]])
    gap = float(s.polygon.clearance(centre)[0]) - f.radius
    assert gap * 1e3 == pytest.approx(gap_mm, abs=1e-6)
    assert gap >= s.spec.planner.grasp_clearance
