"""Properties of the stable-push check that any correct mechanics has (hypothesis).

- more pusher friction never turns a stable push unstable (DESIGN.md §2);
- more sticking finger points never do either (each friction polygon holds the origin);
- the fast sticking test agrees with the plain LP, one motion agrees with a batch;
- symmetries that a wrong sign or frame would break: mirroring the whole scenario in X,
  rotating or translating the object frame (with the pose and motion that describe the
  same physical placement and motion) give the same verdicts and the same wrench.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from mechanics_support import box_doc, map_points, point, rot, segment

from planner.mechanics.friction_cone import (
    friction_polygon,
    meets_sticking_set,
    sticking_lp,
    sticking_wrench_vertices,
)
from planner.mechanics.stable_push import StablePushModel
from planner.scenario import load_scenario, parse_scenario

SETTINGS = settings(
    max_examples=int(os.environ.get("PREPUSH_HYPOTHESIS_EXAMPLES", "120")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
# Margins closer to zero than this are boundary cases where rounding may flip a verdict.
BAND = 1e-5

unit = st.floats(0.0, 1.0)


@st.composite
def scenarios(draw) -> dict:
    """A random box with an off-centre COM and four pushers of random friction."""
    a = draw(st.floats(0.02, 0.06))
    b = draw(st.floats(0.01, 0.03))
    z0, z1 = sorted((draw(st.floats(-b, b)), draw(st.floats(-b, b))))
    assume(z1 - z0 > 2e-3)
    x0, x1 = sorted((draw(st.floats(-a, a)), draw(st.floats(-a, a))))
    assume(x1 - x0 > 2e-3)
    mus = [draw(st.floats(0.0, 1.5)) for _ in range(4)]
    pushers = [
        segment("left", (-a, z0), (-a, z1), mus[0], points=draw(st.integers(2, 6))),
        # Strictly inside the edge: on a corner a point pusher has no unique normal.
        point("right", (a, draw(st.floats(-0.9 * b, 0.9 * b))), mus[1]),
        segment("bottom", (x0, -b), (x1, -b), mus[2], points=draw(st.integers(2, 6))),
        segment("top", (a, b), (-a, b), mus[3], points=3),
    ]
    doc = box_doc(
        a=a,
        b=b,
        mass=draw(st.floats(0.05, 0.5)),
        grip=draw(st.floats(1.0, 20.0)),
        mu_f=draw(st.floats(0.1, 1.0)),
        radius=draw(st.floats(0.1, 0.8)) * min(a, b),
        rings=draw(st.integers(0, 2)),
        model=draw(st.sampled_from(["disc", "ellipsoid", "points"])),
        pushers=pushers,
        time_step=draw(st.floats(0.02, 0.2)),
    )
    doc["object"]["com"] = [draw(st.floats(-0.3, 0.3)) * a, draw(st.floats(-0.3, 0.3)) * b]
    return doc


@st.composite
def motions(draw, scenario) -> tuple[np.ndarray, np.ndarray]:
    """A pose near the start and a small motion; a third of them rotate about a finger
    point (which then sticks), a third about the finger centre, a third are generic."""
    q = np.array(
        [draw(st.floats(-3e-3, 3e-3)), draw(st.floats(-3e-3, 3e-3)), draw(st.floats(-0.5, 0.5))]
    )
    kind = draw(st.sampled_from(["generic", "about-point", "about-centre"]))
    if kind == "generic":
        dq = np.array(
            [
                draw(st.floats(-2e-3, 2e-3)),
                draw(st.floats(-2e-3, 2e-3)),
                draw(st.floats(-0.05, 0.05)),
            ]
        )
    else:
        pts = StablePushModel(scenario).fingers.points
        p = pts[0] if kind == "about-centre" else pts[draw(st.integers(0, len(pts) - 1))]
        w = draw(st.floats(-0.05, 0.05).filter(lambda v: abs(v) > 1e-3))
        # The twist about the origin that leaves the gripper point p at rest.
        dq = np.array([-w * (p[1] - q[1]), w * (p[0] - q[0]), w])
    assume(np.abs(dq).max() > 1e-6)
    return q, dq


def margins(model: StablePushModel, q, dq) -> np.ndarray:
    return np.array([v.margin for v in model.check(q, dq).pushers])


def verdicts(model: StablePushModel, q, dq) -> np.ndarray:
    check = model.check(q, dq)
    fast = model.feasible_pushers(q, dq)[0]
    slow = np.array([v.stable for v in check.pushers])
    np.testing.assert_array_equal(fast, slow)
    return fast


# ------------------------------------------------------------------ monotonicity


@SETTINGS
@given(data=st.data(), doc=scenarios(), raise_by=st.floats(1.01, 3.0))
def test_more_pusher_friction_never_destabilises(data, doc, raise_by):
    low = StablePushModel(parse_scenario(doc))
    higher = {
        **doc,
        "pushers": [{**p, "friction": p["friction"] * raise_by} for p in doc["pushers"]],
    }
    high = StablePushModel(parse_scenario(higher))
    q, dq = data.draw(motions(low.scenario))
    low_ok = low.feasible_pushers(q, dq)[0]
    high_ok = high.feasible_pushers(q, dq)[0]
    assert not np.any(low_ok & ~high_ok)
    # The friction a push needs does not depend on the friction it has.
    m_low, m_high = margins(low, q, dq), margins(high, q, dq)
    mus = np.array([p["friction"] for p in doc["pushers"]])
    for i in range(len(mus)):
        if m_low[i] == -1.0 or mus[i] == 0.0:
            continue
        needed = mus[i] * (1 - m_low[i]) if m_low[i] >= 0 else mus[i] / (1 + m_low[i])
        expect = 1 - needed / (mus[i] * raise_by)
        if expect < 0:
            expect = -(1 - mus[i] * raise_by / needed)
        assert abs(m_high[i] - expect) < 1e-4


@SETTINGS
@given(data=st.data(), doc=scenarios(), margin=st.floats(0.05, 0.9))
def test_robust_cones_are_stricter(data, doc, margin):
    scenario = parse_scenario(doc)
    # The friction verdicts (eq. 8 and 9): the margin measures friction, not the approach.
    plain = StablePushModel(scenario, must_push=False)
    robust = StablePushModel(scenario, margin=margin, must_push=False)
    q, dq = data.draw(motions(scenario))
    ok, ok_robust = plain.feasible_pushers(q, dq)[0], robust.feasible_pushers(q, dq)[0]
    assert not np.any(ok_robust & ~ok)
    # A robust verdict is the verdict "margin >= the robustness margin".
    m = margins(plain, q, dq)
    decided = np.abs(m - margin) > BAND
    np.testing.assert_array_equal(ok_robust[decided], (m >= margin)[decided])


@st.composite
def sticking_cases(draw):
    """A pusher cone, a required wrench and two nested sets of sticking points."""
    doc = draw(scenarios())
    model = StablePushModel(parse_scenario(doc))
    cone = model.cones[draw(st.integers(0, len(model.cones) - 1))]
    limit = model.fingers.friction * model.fingers.normal_force
    k = draw(st.integers(1, 5))
    extra = draw(st.integers(1, 4))
    r = min(doc["object"]["profile"][1][0], doc["object"]["profile"][2][1])
    offsets = np.array([[draw(st.floats(-r, r)), draw(st.floats(-r, r))] for _ in range(k + extra)])
    verts = sticking_wrench_vertices(
        offsets, np.full(len(offsets), limit), friction_polygon(16), model.rho
    )
    # Required wrenches of the size the sticking points can reach.
    size = limit * (k + extra) * draw(st.floats(0.2, 3.0))
    direction = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    assume(np.linalg.norm(direction) > 0.1)
    required = size * direction / np.linalg.norm(direction)
    return cone, required, verts[:k], verts


@SETTINGS
@given(case=sticking_cases())
def test_more_sticking_points_never_destabilise(case):
    cone, required, fewer, more = case
    ok_fewer = meets_sticking_set(required, cone, fewer)[0]
    ok_more = meets_sticking_set(required, cone, more)[0]
    assert ok_more or not ok_fewer


@SETTINGS
@given(case=sticking_cases())
def test_separating_plane_test_agrees_with_lp(case):
    """The exact separating-plane test against an LP (HiGHS) over the same sets."""
    cone, required, _, verts = case
    fast = meets_sticking_set(required, cone, verts)[0]
    ok_lp, witness = sticking_lp(required, cone.rays, verts)
    assume(witness is not None)
    # The LP's residual measures how far from the boundary the case is.
    residual = np.linalg.norm(required - witness - _closest_in_set(required - witness, verts))
    if residual > 1e-6 * (1 + np.linalg.norm(required)) or ok_lp:
        assert fast == ok_lp
    if ok_lp:
        # The witness is in the cone (to rounding).
        assert cone.depth(witness) > -1e-7 * (1 + np.linalg.norm(witness))


def _closest_in_set(w, verts):
    """Least-squares point of the Minkowski sum of conv(verts[j]) near w (via LP norm-1 is
    enough here: we only need a size)."""
    from scipy.optimize import linprog

    n_s, n_f, _ = verts.shape
    a_eq = np.concatenate([verts.reshape(-1, 3).T, np.eye(3), -np.eye(3)], axis=1)
    a_ub = np.zeros((n_s, n_s * n_f + 6))
    for j in range(n_s):
        a_ub[j, j * n_f : (j + 1) * n_f] = 1
    res = linprog(
        np.r_[np.zeros(n_s * n_f), np.ones(6)], A_ub=a_ub, b_ub=np.ones(n_s), A_eq=a_eq, b_eq=w
    )
    return verts.reshape(-1, 3).T @ res.x[: n_s * n_f]


@SETTINGS
@given(data=st.data(), doc=scenarios())
def test_single_and_batch_agree(data, doc):
    model = StablePushModel(parse_scenario(doc))
    # More than the 8 motions that are checked one by one: the batch's own arithmetic.
    pairs = [data.draw(motions(model.scenario)) for _ in range(12)]
    qs = np.array([p[0] for p in pairs])
    dqs = np.array([p[1] for p in pairs])
    batch = model.feasible_pushers(qs, dqs)
    single = np.array([model.feasible_pushers(q, dq)[0] for q, dq in pairs])
    np.testing.assert_array_equal(batch, single)
    assert batch.shape == (12, 4)


# ------------------------------------------------------------------ symmetries


def compare(model_a, qa, dqa, model_b, qb, dqb, wrench_map) -> None:
    """Same verdicts (away from the boundary), same margins, and the motion wrench of b is
    ``wrench_map`` of a's. (The sticking points' friction polygons are fixed in the gripper
    frame, so a frame the profile is written in does not turn them.)"""
    ca, cb = model_a.check(qa, dqa), model_b.check(qb, dqb)
    # Mirroring permutes the finger points: compare how many stick.
    assert ca.sticking.sum() == cb.sticking.sum()
    scale = 1.0 + np.linalg.norm(ca.motion_wrench)
    np.testing.assert_allclose(
        cb.motion_wrench, wrench_map(np.asarray(ca.motion_wrench)), atol=1e-9 * scale
    )
    ma = np.array([v.margin for v in ca.pushers])
    mb = np.array([v.margin for v in cb.pushers])
    np.testing.assert_allclose(mb, ma, atol=1e-4)
    decided = np.abs(ma) > BAND
    va = model_a.feasible_pushers(qa, dqa)[0]
    vb = model_b.feasible_pushers(qb, dqb)[0]
    np.testing.assert_array_equal(va[decided], vb[decided])


@SETTINGS
@given(data=st.data(), doc=scenarios())
def test_mirror_in_x(data, doc):
    model = StablePushModel(parse_scenario(doc))
    mirrored = map_points(doc, lambda p: np.array([-p[0], p[1]]))
    model_m = StablePushModel(parse_scenario(mirrored))
    q, dq = data.draw(motions(model.scenario))
    flip = np.array([-1.0, 1.0, -1.0])
    # A mirror image: fx and the torque about Y change sign.
    compare(model, q, dq, model_m, q * flip, dq * flip, lambda w: w * flip)


@SETTINGS
@given(data=st.data(), doc=scenarios(), phi=st.floats(-math.pi, math.pi))
def test_rotating_the_object_frame(data, doc, phi):
    """Profile written in a frame rotated by phi: p' = R(phi) p. The same placement is
    q' = (x, z, theta - phi) because R(theta - phi) R(phi) = R(theta)."""
    model = StablePushModel(parse_scenario(doc))
    r = rot(phi)
    rotated = map_points(doc, lambda p: r @ p)
    rotated["start"] = rotated["goal"] = [0.0, 0.0, -phi]
    model_r = StablePushModel(parse_scenario(rotated))
    q, dq = data.draw(motions(model.scenario))
    q_r = q - np.array([0.0, 0.0, phi])

    def wrench_map(w):
        return np.array([*(r @ w[:2]), w[2]])

    compare(model, q, dq, model_r, q_r, dq, wrench_map)


@SETTINGS
@given(
    data=st.data(),
    doc=scenarios(),
    ex=st.floats(-0.05, 0.05),
    ez=st.floats(-0.05, 0.05),
)
def test_translating_the_object_frame(data, doc, ex, ez):
    """Profile written in a frame whose origin is at -e: p' = p + e. The same placement
    has its origin at q - R(theta) e, and the same motion is the twist carried there."""
    e = np.array([ex, ez])
    model = StablePushModel(parse_scenario(doc))
    moved = map_points(doc, lambda p: p + e)
    moved["start"] = moved["goal"] = [-ex, -ez, 0.0]
    model_t = StablePushModel(parse_scenario(moved))
    q, dq = data.draw(motions(model.scenario))
    delta = -rot(q[2]) @ e  # new origin relative to the old one, gripper frame
    q_t = np.array([q[0] + delta[0], q[1] + delta[1], q[2]])
    dq_t = np.array([dq[0] + dq[2] * delta[1], dq[1] - dq[2] * delta[0], dq[2]])
    compare(model, q, dq, model_t, q_t, dq_t, lambda w: w)


@pytest.mark.parametrize("patch", ["disc", "ellipsoid"])
def test_one_pose_hold_margin_is_the_batch_one(patch):
    """The planner asks the grasp-alone hold one pose at a time (on floats): the same
    margins as the batch (numpy) path, so the same verdicts at any hold margin."""
    s = load_scenario("square-prism-offset-low-friction").with_changes(fingers={"model": patch})
    model = StablePushModel(s)
    rng = np.random.default_rng(3)
    q = s.start + rng.uniform(-1, 1, (500, 3)) * [0.1, 0.02, 1.5]
    batch = model.hold_margins(q)
    assert (batch > 0.15).any() and (batch < 0).any()
    one = np.array([model.hold_margins(p[None])[0] for p in q])
    np.testing.assert_allclose(one, batch, rtol=0, atol=1e-12)
