"""Closed-form thresholds of stable pushes of a box, derived by hand (paper §IV-D, Fig. 3).

The box is [-a, a] x [-b, b] with its COM at the centre, held at q = 0 by a finger patch
centred on the COM; every finger point carries 2F/n of normal force, so when all of them
slide the fingers' friction is 2 mu_f F against the motion, with no torque (the patch is
symmetric about its centre). The motion wrench (DESIGN.md §2) is

    W = -2 mu_f F u_hat + (0, -m g) - m dq / h^2,

and the pusher must give P = -W while sticking.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mechanics_support import G, box, point, segment

from planner.mechanics.stable_push import StablePushModel
from planner.scenario import load_scenario

A, B, M, F, MU_F = 0.05, 0.0125, 0.202, 9.0, 0.5
H, D = 0.02, 2e-3  # a short step, so that the inertia term m d / h^2 = 1.01 N matters
INERTIA = M * D / H**2


def verdict(scenario, name, q, dq):
    model = StablePushModel(scenario)
    check = model.check(np.asarray(q, float), np.asarray(dq, float))
    index = model.names.index(name)
    fast = bool(model.feasible_pushers(np.asarray(q, float), np.asarray(dq, float))[0, index])
    v = check.pushers[index]
    assert v.stable == fast, "check() and feasible_pushers() disagree"
    return v, check


def expected_margin(needed: float, mu: float) -> float:
    return 1.0 - needed / mu if needed <= mu else -(1.0 - mu / needed)


# ------------------------------------------------------------------ side push, +X


def side_needed() -> float:
    # Left pusher (normal +X): normal force N = 2 mu_f F + m d/h^2, tangential m g.
    return M * G / (2 * MU_F * F + INERTIA)


def prism(pushers, grip: float = F):
    """The test's prism (A x B half-sizes, mass M, finger friction MU_F, step H)."""
    return box(a=A, b=B, mass=M, grip=grip, mu_f=MU_F, time_step=H, pushers=pushers)


def side_box(mu: float, pushers=None, grip: float = F):
    return prism(pushers or [segment("left", (-A, -B), (-A, B), mu)], grip)


def test_side_push_motion_wrench_by_hand():
    _, check = verdict(side_box(0.6), "left", (0, 0, 0), (D, 0, 0))
    np.testing.assert_allclose(
        check.motion_wrench, (-(2 * MU_F * F + INERTIA), -M * G, 0.0), atol=1e-9
    )
    assert not check.sticking.any()


@pytest.mark.parametrize("factor", [1.001, 1.01, 1.5])
def test_side_push_stable_just_above_threshold(factor):
    needed = side_needed()
    assert needed == pytest.approx(0.197964, abs=1e-6)  # 1.98162 / 10.01
    mu = needed * factor
    v, _ = verdict(side_box(mu), "left", (0, 0, 0), (D, 0, 0))
    assert v.stable
    assert v.margin == pytest.approx(expected_margin(needed, mu), abs=1e-4)
    assert v.margin > 0
    # The witness is the pusher wrench that balances W: (N, m g, 0).
    np.testing.assert_allclose(v.wrench, (2 * MU_F * F + INERTIA, M * G, 0.0), atol=1e-9)


@pytest.mark.parametrize("factor", [0.999, 0.99, 0.5])
def test_side_push_unstable_just_below_threshold(factor):
    needed = side_needed()
    mu = needed * factor
    v, check = verdict(side_box(mu), "left", (0, 0, 0), (D, 0, 0))
    assert not v.stable and not check.stable
    assert v.wrench is None
    assert v.margin == pytest.approx(expected_margin(needed, mu), abs=1e-4)
    assert v.margin < 0


def test_inertia_term_counts():
    # Without the m d/h^2 term the threshold would be m g / (2 mu_f F) = 0.2202; with it
    # 0.1980. A pusher at 0.21 tells them apart.
    assert M * G / (2 * MU_F * F) > 0.21 > side_needed()
    v, _ = verdict(side_box(0.21), "left", (0, 0, 0), (D, 0, 0))
    assert v.stable
    # ... and a slower push (smaller inertia term) with the same pusher is not stable.
    v, _ = verdict(side_box(0.21), "left", (0, 0, 0), (D / 100, 0, 0))
    assert not v.stable


def test_pushing_the_wrong_way_is_never_stable():
    # The left pusher cannot pull: moving -X needs a negative normal force.
    v, _ = verdict(side_box(5.0), "left", (0, 0, 0), (-D, 0, 0))
    assert not v.stable and v.margin == -1.0


# ------------------------------------------------------------------ centre of pressure


def cop_grip_threshold(z_low: float) -> float:
    # Torque about the COM of the left pusher's forces (points at x = -a): the normal
    # forces at heights z_i give sum z_i a_i, the tangential m g at x = -a gives +a m g;
    # balance needs the CoP z* = -a m g / N >= z_low, i.e. N >= a m g / (-z_low).
    n_needed = A * M * G / (-z_low)
    return (n_needed - INERTIA) / (2 * MU_F)


@pytest.mark.parametrize("factor, stable", [(1.002, True), (0.998, False)])
def test_short_side_segment_torque_threshold(factor, stable):
    z_low = -0.006
    grip = cop_grip_threshold(z_low) * factor
    assert cop_grip_threshold(z_low) == pytest.approx(15.5035, abs=1e-3)
    pusher = [segment("left", (-A, z_low), (-A, B), 0.6)]
    v, _ = verdict(side_box(0.6, pushers=pusher, grip=grip), "left", (0, 0, 0), (D, 0, 0))
    assert v.stable is stable
    if stable:
        # Friction is not what limits here: margin = 1 - (m g / N) / 0.6.
        n = 2 * MU_F * grip + INERTIA
        assert v.margin == pytest.approx(1 - M * G / n / 0.6, abs=1e-4)
    else:
        assert v.margin == -1.0  # no friction balances the torque


def test_upper_side_segment_cannot_balance_torque():
    pusher = [segment("left", (-A, 0.002), (-A, B), 0.6)]
    for mu in (0.6, 5.0):
        v, _ = verdict(side_box(mu, pushers=pusher), "left", (0, 0, 0), (D, 0, 0))
        assert not v.stable and v.margin == -1.0
    # The mirror image (a lower side segment) does it: the sign of the torque matters.
    pusher = [segment("left", (-A, -B), (-A, -0.002), 0.6)]
    v, _ = verdict(side_box(0.6, pushers=pusher), "left", (0, 0, 0), (D, 0, 0))
    assert v.stable


# ------------------------------------------------------------------ bottom pusher


def bottom_box(mu: float, grip: float = F):
    return prism([segment("bottom", (-A, -B), (A, -B), mu, points=7)], grip)


def bottom_needed(phi: float) -> float:
    # Motion d (cos phi, sin phi): normal (Z) force 2 mu_f F sin + m g + m d sin / h^2,
    # tangential (X) 2 mu_f F cos + m d cos / h^2.
    normal = 2 * MU_F * F * math.sin(phi) + M * G + INERTIA * math.sin(phi)
    tangential = 2 * MU_F * F * math.cos(phi) + INERTIA * math.cos(phi)
    return tangential / normal


@pytest.mark.parametrize("phi_deg", [45.0, 60.0, 80.0])
@pytest.mark.parametrize("factor", [1.001, 0.999])
def test_bottom_pusher_diagonal_threshold(phi_deg, factor):
    phi = math.radians(phi_deg)
    needed = bottom_needed(phi)
    # The CoP sits at x = -b mu_needed, well inside the bottom side.
    assert B * needed < A
    mu = needed * factor
    dq = (D * math.cos(phi), D * math.sin(phi), 0.0)
    v, _ = verdict(bottom_box(mu), "bottom", (0, 0, 0), dq)
    assert v.stable is (factor > 1)
    assert v.margin == pytest.approx(expected_margin(needed, mu), abs=1e-4)


def test_bottom_pusher_straight_up_needs_no_friction():
    v, _ = verdict(bottom_box(0.0), "bottom", (0, 0, 0), (0, D, 0))
    assert v.stable and v.margin == 1.0
    np.testing.assert_allclose(v.wrench, (0.0, 2 * MU_F * F + M * G + INERTIA, 0.0), atol=1e-9)


def test_lowering_on_the_bottom_pusher_depends_on_gravity():
    # Moving down, the fingers' friction (up) and the inertia term (up) must stay below the
    # weight, or the pusher would have to pull: stable iff 2 mu_f F + m d/h^2 < m g.
    threshold = (M * G - INERTIA) / (2 * MU_F)
    assert threshold == pytest.approx(0.97162, abs=1e-5)
    v, _ = verdict(bottom_box(0.6, grip=threshold * 0.99), "bottom", (0, 0, 0), (0, -D, 0))
    assert v.stable and v.margin == 1.0
    v, _ = verdict(bottom_box(0.6, grip=threshold * 1.01), "bottom", (0, 0, 0), (0, -D, 0))
    assert not v.stable and v.margin == -1.0


# ------------------------------------------------------------------ DESIGN.md §2 facts


def test_square_prism_side_push_high_but_not_low_friction():
    q, dq = np.zeros(3), np.array([1e-3, 0.0, 0.0])
    # 2 mu_f F = 2 * 0.5 * 9.6 N in the assets, h = 0.1 s: needs 0.206 > 0.2.
    needed = 0.202 * 9.81 / (9.6 + 0.202 * 1e-3 / 0.1**2)
    assert 0.2 < needed < 0.6 * 0.85
    high = StablePushModel(load_scenario("square-prism-offset-high-friction"))
    low = StablePushModel(load_scenario("square-prism-offset-low-friction"))
    h_left = high.check(q, dq).pushers[high.names.index("left")]
    l_left = low.check(q, dq).pushers[low.names.index("left")]
    assert h_left.stable and not l_left.stable
    assert h_left.margin == pytest.approx(1 - needed / 0.6, abs=1e-4)
    assert l_left.margin == pytest.approx(-(1 - 0.2 / needed), abs=1e-4)
    assert high.feasible_pushers(q, dq)[0].tolist() == [True, False, False]
    assert low.feasible_pushers(q, dq)[0].tolist() == [False, False, False]


# ------------------------------------------------------------------ pivoting (Fig. 6/7)

RINGS, RADIUS, GRIP_PIVOT, OMEGA = 1, 0.002, 5.0, 0.01


def pivot_box(mu_p: float = 0.6, model: str = "points"):
    """The paper's Fig. 6/7 case in the paper's point model (a sticking centre point)."""
    return box(
        a=A,
        b=B,
        mass=M,
        grip=GRIP_PIVOT,
        mu_f=MU_F,
        radius=RADIUS,
        rings=RINGS,
        pushers=[point("under", (0.0, -B), mu_p)],
        model=model,
    )


def pivot_needed_by_hand(scenario) -> tuple[float, float]:
    """(sx, mu_needed) for the pure rotation by OMEGA about the finger centre (= COM).

    The six ring points (radius r1 = R sqrt(4/7), equal-area rule) slide tangentially and
    give a torque -tau_f = -mu_f (2F/7) 6 r1; inertia adds -I w/h^2; gravity (0, -m g).
    The point pusher at (0, -b) gives (fx, fz) with torque -b fx, so the sticking centre
    point must give sx = -fx = T / b along X, and the pusher needs mu >= sx / (m g - sz)
    with the lowest sz the 16-gon of radius mu_f 2F/7 allows at that sx."""
    h = scenario.spec.time_step
    normal = 2 * GRIP_PIVOT / 7
    r1 = RADIUS * math.sqrt(4 / 7)
    torque = MU_F * normal * 6 * r1 + scenario.inertia * OMEGA / h**2
    sx = torque / B
    radius = MU_F * normal
    # Lower boundary of the 16-gon at x = sx: the edge between vertices at -22.5 and -45 deg.
    (x1, z1), (x2, z2) = (
        (radius * math.cos(math.radians(a)), radius * math.sin(math.radians(a)))
        for a in (-22.5, -45.0)
    )
    assert x2 <= sx <= x1
    sz = z1 + (sx - x1) * (z2 - z1) / (x2 - x1)
    return sx, sx / (M * G - sz)


def test_pivot_about_finger_centre_is_stable_thanks_to_sticking_centre():
    """The paper's check (eq. 8 and 9, ``must_push=False``) finds the pivot stable only
    thanks to the sticking centre point. The point pusher at (0, -b), turning about the
    centre (0, 0), moves along the bottom face ((-w b, 0): no speed along its normal) while
    the grasp alone holds the object at rest, so it does not push: the default check
    rejects it (approach 0)."""
    scenario = pivot_box()
    q, dq = np.zeros(3), np.array([0.0, 0.0, OMEGA])
    default = StablePushModel(scenario).check(q, dq)
    assert default.hold.holds and default.pushers[0].approach == pytest.approx(0.0, abs=1e-12)
    assert not default.stable
    model = StablePushModel(scenario, must_push=False)
    check = model.check(q, dq)
    # Only the centre point sticks.
    assert check.sticking.tolist() == [True] + [False] * 6
    assert check.stable and check.pushers[0].stable
    assert bool(model.feasible_pushers(q, dq)[0, 0])
    # The motion wrench alone is outside the point pusher's cone (paper Fig. 7, left).
    w = np.asarray(check.motion_wrench)
    assert not model.cones[0].contains(-np.array([w[0], w[1], w[2] / model.rho]))
    sx, needed = pivot_needed_by_hand(scenario)
    assert check.pushers[0].margin == pytest.approx(1 - needed / 0.6, abs=1e-4)
    # The witness pusher wrench: fx = -sx, torque -b fx.
    fx, _, ty = check.pushers[0].wrench
    assert fx == pytest.approx(-sx, rel=1e-6)
    assert ty == pytest.approx(B * sx, rel=1e-6)


@pytest.mark.parametrize("factor, stable", [(1.001, True), (0.999, False)])
def test_pivot_friction_threshold(factor, stable):
    _, needed = pivot_needed_by_hand(pivot_box())
    model = StablePushModel(pivot_box(needed * factor), must_push=False)  # the paper's check
    v = model.check(np.zeros(3), np.array([0.0, 0.0, OMEGA])).pushers[0]
    assert v.stable is stable
    assert bool(model.feasible_pushers(np.zeros(3), np.array([0.0, 0.0, OMEGA]))[0, 0]) is stable


@pytest.mark.parametrize("model", ["disc", "ellipsoid"])
@pytest.mark.parametrize("mu_p", [0.6, 5.0])
def test_pivot_about_finger_centre_is_not_stable_with_a_continuous_patch(model, mu_p):
    """No point of a continuous patch carries a finite share of the grip: rotating about
    the patch centre, the patch gives a pure torque and no force, so the point pusher at
    (0, -b) must give (0, m g) and, for the torque, a force -T/b along X that nothing
    balances: not stable for any pusher friction."""
    model_ = StablePushModel(pivot_box(mu_p, model=model))
    check = model_.check(np.zeros(3), np.array([0.0, 0.0, OMEGA]))
    assert not check.sticking.any()
    assert not check.stable
    tau = 2 / 3 * MU_F * 2 * GRIP_PIVOT * RADIUS  # the patch's pure-rotation torque
    np.testing.assert_allclose(check.motion_wrench[:2], (0.0, -M * G), atol=1e-9)
    inertia = model_.inertia * OMEGA / model_.h**2
    assert check.motion_wrench[2] == pytest.approx(-(tau + inertia), rel=1e-5)


@pytest.mark.parametrize("offset", [(2e-6, 0), (-2e-6, 0), (0, 2e-6), (0, -2e-6)])
def test_pivot_with_sliding_centre_is_not_stable(offset):
    # A translation of 2 um on top of the rotation: the centre point now slides (its
    # speed is 1e-3 of the step scale only below ~0.3 um), all else barely changes.
    model = StablePushModel(pivot_box())
    dq = np.array([offset[0], offset[1], OMEGA])
    check = model.check(np.zeros(3), dq)
    assert not check.sticking.any()
    assert not check.stable
    assert not model.feasible_pushers(np.zeros(3), dq).any()
