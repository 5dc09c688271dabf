"""The finger patch's limit surface against closed forms derived by hand, and against a
brute-force sum over a fine grid of the disc (independent of the tabulated 1D integrals).

Uniform disc of radius R, total normal force N, friction mu (both pads: N = 2F):
- pure translation: |f| = mu N;
- pure rotation about the centre: |tau| = mu N / (pi R^2) * integral of r dA = (2/3) mu N R;
- rotation about a point on the rim (d = R): a ray from that point at angle a to the
  diameter cuts a chord of length 2R cos a, so
  |f| = mu N / (pi R^2) * int (2R cos a)^2 / 2 * cos a da = 8/(3 pi) mu N, and the torque
  about the rim point is int (2R cos a)^3 / 3 da = 32 R^3 / 9, about the centre
  32/9 - R * 8/3 ... = 8/(9 pi) mu N R.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.mechanics.limit_surface import LimitSurface, patch_limit_surface

R, F, MU = 0.006, 9.0, 0.5
N = 2 * F


def disc(model="disc") -> LimitSurface:
    return patch_limit_surface(R, F, MU, model)


def brute_force_wrench(twist, n: int = 600) -> np.ndarray:
    """Friction wrench of a grid of equal cells covering the disc, written out directly."""
    x = (np.arange(n) + 0.5) / n * 2 * R - R
    px, pz = (a.ravel() for a in np.meshgrid(x, x))
    keep = px**2 + pz**2 <= R**2
    px, pz = px[keep], pz[keep]
    vx, vz, w = twist
    ux, uz = vx + w * pz, vz - w * px  # DESIGN.md §1: point velocity of a twist
    speed = np.hypot(ux, uz)
    k = -MU * (N / len(px)) / speed
    fx, fz = k * ux, k * uz
    return np.array([fx.sum(), fz.sum(), (pz * fx - px * fz).sum()])


def test_pure_translation_force_limit_is_mu_n():
    s = disc()
    assert s.force_limit == pytest.approx(2 * MU * F)
    w = s.friction_wrench(np.array([0.3, -0.4, 0.0]))
    np.testing.assert_allclose(w, [-0.6 * MU * N, 0.8 * MU * N, 0.0], atol=1e-12)
    assert s.gauge(np.array([0.0, 2 * MU * F, 0.0])) == pytest.approx(1.0, abs=1e-9)
    assert s.gauge(np.array([MU * F, 0.0, 0.0])) == pytest.approx(0.5, abs=1e-9)


def test_pure_rotation_torque_limit_is_two_thirds_mu_n_r_per_finger_pair():
    s = disc()
    per_finger = 2.0 / 3.0 * MU * F * R
    assert s.torque_limit == pytest.approx(2 * per_finger)
    w = s.friction_wrench(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(w, [0.0, 0.0, -2 * per_finger], atol=1e-12)
    for model in ("disc", "ellipsoid"):
        assert disc(model).gauge(np.array([0.0, 0.0, 2 * per_finger])) == pytest.approx(1.0)


def test_rotation_about_the_rim_matches_closed_form():
    s = disc()
    # Rotation wy about the rim point: the centre's speed is |wy| R.
    w = s.friction_wrench(np.array([1.0 * R, 0.0, 1.0]))
    assert -w[0] == pytest.approx(8 / (3 * math.pi) * MU * N, rel=2e-5)
    assert abs(w[1]) < 1e-12
    assert -w[2] == pytest.approx(8 / (9 * math.pi) * MU * N * R, rel=2e-5)
    assert s.gauge(w) == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize(
    "twist", [(1.0, 0.0, 0.0), (0.3, -0.2, 80.0), (0.0, 0.01, 500.0), (-0.004, 0.002, -1.0)]
)
def test_sliding_wrench_matches_brute_force_sum(twist):
    w = disc().friction_wrench(np.asarray(twist))
    ref = brute_force_wrench(twist)
    np.testing.assert_allclose(w[:2], ref[:2], atol=2e-3 * MU * N)
    assert w[2] == pytest.approx(ref[2], abs=2e-3 * MU * N * R)


@pytest.mark.parametrize("model", ["disc", "ellipsoid"])
def test_maximum_dissipation_and_on_surface(model):
    """For every twist the patch's wrench lies on the surface (gauge 1) and dissipates at
    least as much as any other wrench on it (maximum dissipation): its normal is the twist."""
    s = disc(model)
    rng = np.random.default_rng(0)
    twists = rng.normal(size=(200, 3)) * np.array([1.0, 1.0, 1.0 / R])
    wrenches = s.friction_wrench(twists)
    np.testing.assert_allclose(s.gauge(wrenches), 1.0, atol=1e-5)
    others = s.friction_wrench(rng.normal(size=(2000, 3)) * np.array([1.0, 1.0, 1.0 / R]))
    power = -(wrenches * twists).sum(axis=1)
    best_other = (-(others @ twists.T)).max(axis=0)
    assert np.all(power >= best_other - 1e-6 * np.abs(power))


def test_ellipsoid_is_the_howe_cutkosky_form():
    s = disc("ellipsoid")
    a = np.diag([(MU * N) ** 2, (MU * N) ** 2, (2 / 3 * MU * N * R) ** 2])
    t = np.array([0.2, -0.1, 30.0])
    expected = -a @ t / math.sqrt(t @ a @ t)
    np.testing.assert_allclose(s.friction_wrench(t), expected, rtol=1e-12)
    w = np.array([1.0, 2.0, 0.01])
    assert s.gauge(w) == pytest.approx(math.sqrt(w @ np.linalg.inv(a) @ w))


def test_zero_twist_gives_no_wrench_and_gauge_scales_with_friction():
    assert np.all(disc().friction_wrench(np.zeros(3)) == 0.0)
    w = np.array([1.0, 2.0, 0.01])
    low = patch_limit_surface(R, F, MU / 2)
    assert low.gauge(w) == pytest.approx(2 * disc().gauge(w))
