"""Motion cones (planner.mechanics.motion_cone): closed-form edges, both sides of the
boundary against the stable-push check, and steering that only returns checked steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.mechanics.geometry import sphere_points
from planner.mechanics.motion_cone import MotionCones
from planner.mechanics.stable_push import StablePushModel
from planner.scenario import builtin_names, load_scenario

STEP = 1e-3


def cones_for(name: str, shrink: float | None = None) -> tuple[MotionCones, StablePushModel]:
    """The planner's cones (its shrink unless given) and model for a built-in."""
    s = load_scenario(name)
    model = StablePushModel(s, margin=s.spec.planner.margin)
    cones = MotionCones(model, STEP) if shrink is None else MotionCones(model, STEP, shrink)
    return cones, model


def in_grasp_poses(name: str, count: int, seed: int) -> np.ndarray:
    s = load_scenario(name)
    rng = np.random.default_rng(seed)
    cand = s.start + rng.uniform([-0.004, -0.004, -0.5], [0.004, 0.004, 0.5], size=(8 * count, 3))
    return np.asarray([q for q in cand if s.grasp_maintained(q)][:count])


def translation(phi: float) -> np.ndarray:
    return np.array([math.cos(phi), math.sin(phi), 0.0])


@pytest.mark.parametrize(
    "name, ratio",
    [
        # The left pusher's line spans z = +-12.5 mm at x = -50 mm: the centre of pressure
        # of a wrench (fx, fz) with no torque about the COM is z = -0.05 fz / fx, so
        # |fz| <= 0.25 fx, tighter than its friction 0.6 * (1 - 0.15) = 0.51.
        ("square-prism-offset-high-friction", 0.25),
        # With 0.2 pushers friction binds first: 0.2 * 0.85 = 0.17.
        ("square-prism-offset-low-friction", 0.17),
    ],
)
def test_edges_of_the_translation_cone_match_the_closed_form(name, ratio):
    """A sideways translation at angle phi slides every patch point alike: friction
    mu_f N (cos phi, sin phi) with N = 2 x grip, gravity m g = 1.98 N, inertia
    m step / h^2 = 0.0202 N, so the required wrench is (k cos phi, k sin phi + m g),
    k = mu_f N + 0.0202, and the left pusher can give it iff
    |k sin phi + m g| <= ratio * k cos phi: phi between
    asin(-m g / (k sqrt(1 + ratio^2))) -+ atan(ratio)."""
    mc, model = cones_for(name)
    left = model.names.index("left")
    fingers = load_scenario(name).spec.fingers
    k = fingers.friction * 2 * fingers.grip_force + 0.202 * STEP / 0.1**2
    weight = 0.202 * 9.81
    base = math.asin(-weight / (k * math.hypot(1.0, ratio)))
    edges = (base - math.atan(ratio), base + math.atan(ratio))
    cone = mc.at(np.zeros(3))
    off = math.radians(0.2)
    for phi, inside in [
        (edges[0] - off, False),
        (edges[0] + off, True),
        (0.5 * (edges[0] + edges[1]), True),
        (edges[1] - off, True),
        (edges[1] + off, False),
    ]:
        u = translation(phi)
        assert cone.contains(u)[left] == inside, math.degrees(phi)
        assert model.feasible_pushers(np.zeros(3), STEP * u)[0, left] == inside
    # Horizontal: stable with the 0.6 pushers, not with the 0.2 ones (DESIGN section 2).
    assert cone.contains(translation(0.0))[left] == (ratio > 0.2)


@pytest.mark.parametrize("name", builtin_names())
def test_motions_inside_pass_the_check_and_motions_outside_fail(name):
    """Random poses in the grasp, directions all over the sphere. The cone's limit
    surface is an ellipsoid fitted to the patch (within a few per cent of its friction
    wrench), so motions deeper than 5% of mu N inside must pass the stable-push check and
    motions farther than that outside must fail it; both except turns about a point inside
    the patch: there the discretised patch's friction depends on which of its points the
    centre falls near (and a point at the centre sticks: the check then adds its friction
    polygon), facets of its limit surface the ellipsoid rounds off. Those are counted."""
    mc, model = cones_for(name)
    band = 0.05 * mc.patch.force
    u = sphere_points(600)
    dq = STEP * u / mc.metric
    s = load_scenario(name)
    centre, radius = np.asarray(s.spec.fingers.center), s.spec.fingers.radius
    counts = {"inside": 0, "outside": 0, "sticking": 0}
    for q in in_grasp_poses(name, 12, seed=1):
        depth = mc.at(q).depth(u)  # (600, P)
        qs = np.repeat(q[None], len(u), axis=0)
        stable = model.feasible_pushers(qs, dq)
        # Where the material is still: q + (dz, -dx) / dtheta (DESIGN section 1).
        with np.errstate(divide="ignore", invalid="ignore"):
            still = q[:2] + np.stack([dq[:, 1], -dq[:, 0]], axis=1) / dq[:, 2:]
        sticking = np.linalg.norm(still - centre, axis=1) < radius
        deep_in = (depth > band) & ~sticking[:, None]
        far_out = (depth < -band) & ~sticking[:, None]
        assert stable[deep_in].all(), (q, np.argwhere(deep_in & ~stable)[:3])
        assert not stable[far_out].any(), (q, np.argwhere(far_out & stable)[:3])
        counts["inside"] += int(deep_in.sum())
        counts["outside"] += int(far_out.sum())
        counts["sticking"] += int((sticking[:, None] & (np.abs(depth) > band)).sum())
    # Both sides are tested, and the band holds few of the samples.
    assert counts["inside"] > 100 and counts["outside"] > 1000, counts
    total = 12 * len(u) * len(model.names)
    assert counts["inside"] + counts["outside"] + counts["sticking"] > 0.85 * total


def test_the_polyhedral_description_is_the_cone_without_the_inertia_term():
    """In the chart y the stable set is {a_j . y <= b_j}: exact, up to the inertia term."""
    mc, _ = cones_for("rectangular-prism-large", shrink=0.0)
    u = sphere_points(800)
    for q in in_grasp_poses("rectangular-prism-large", 5, seed=2):
        cone = mc.at(q)
        slack = cone.slack(cone.chart(u))
        poly = np.stack([slack[:, cone.owner == p].min(axis=1) for p in range(cone.labels)], axis=1)
        exact = cone.depth(u)
        # The inertia term moves the required wrench by at most |inertia| (0.0202 N for
        # this 130 g prism at 1 mm per 0.1 s step, plus the turning part): outside that
        # margin both descriptions agree.
        shift = np.abs(np.linalg.eigvals(cone.inertia)).max() * 3
        clear = np.abs(exact) > shift
        assert np.array_equal((poly >= 0)[clear], (exact >= 0)[clear])


@pytest.mark.parametrize("name", builtin_names())
def test_steering_never_returns_a_step_the_check_rejects(name):
    mc, model = cones_for(name)
    rng = np.random.default_rng(5)
    found = 0
    for q in in_grasp_poses(name, 10, seed=3):
        for d in rng.normal(size=(20, 3)):
            steps = mc.steps(q, d / mc.metric)
            for p in np.flatnonzero(~np.isnan(steps[:, 0])):
                found += 1
                # The planner's check: a stable push at both ends of the step.
                assert model.feasible_steps(q, steps[p])[0, p], (q, d, p)
                assert np.linalg.norm(steps[p] * mc.metric) == pytest.approx(STEP)
    assert found > 100


def test_steering_finds_nearly_the_closest_stable_motion():
    """Against brute force: of 4000 directions, those the planner's check (a stable push at
    both ends of the step) accepts for the pusher; the steered motion is mostly within a
    few degrees of the closest of them. Where that set is a sliver (under 3% of the
    directions), the shrunk polyhedral set may hold nothing the check accepts and steering
    finds no step: 9 of 160 pusher-directions here, sets of 42-101 directions. Steering
    that pulled in only against the start pose's faces (with the sets shrunk by 0.06)
    missed 15 and gave up 1.6 degrees at the median, 7.6 at the 75th percentile."""
    mc, model = cones_for("t-shape")
    u = sphere_points(4000)
    dq = STEP * u / mc.metric
    rng = np.random.default_rng(7)
    excess, missed, tried = [], [], 0
    for q in in_grasp_poses("t-shape", 4, seed=4):
        stable = model.feasible_steps(np.repeat(q[None], len(u), axis=0), dq)
        for d in rng.normal(size=(10, 3)):
            d /= np.linalg.norm(d)
            steps = mc.steps(q, d / mc.metric)
            for p in range(len(model.names)):
                if not stable[:, p].any():
                    continue
                tried += 1
                if np.isnan(steps[p, 0]):
                    missed.append(int(stable[:, p].sum()))
                    continue
                best = math.degrees(math.acos(min(1.0, float((u[stable[:, p]] @ d).max()))))
                got = steps[p] * mc.metric / STEP
                angle = math.degrees(math.acos(min(1.0, float(got @ d))))
                excess.append(angle - best)
    assert len(missed) <= 0.08 * tried and max(missed, default=0) < 0.03 * len(u), missed
    # The brute-force grid is 3.2 degrees apart. Where the ellipsoid's boundary point is
    # one the check rejects (turns about a point inside the patch, see above, or a step
    # whose end leaves the cone), steering pulls in towards the set's interior and gives
    # up more (median 0.4 degrees, 75th percentile 3.1, 90th 8.3).
    assert np.median(excess) < 1.0 and np.percentile(excess, 75) < 5.0


@pytest.mark.parametrize("name", ["t-shape", "square-prism-pivot"])
def test_steer_takes_the_best_pusher_by_cosine_plus_preference(name):
    """``steer`` (what the planner calls) against every pusher's own step (``steps``): its
    step passes the check for the pusher it names, scores (cosine to the direction plus
    that pusher's preference) within 0.02 of the best of them, and never names a pusher
    the preference excludes."""
    mc, model = cones_for(name)
    rng = np.random.default_rng(11)
    labels = len(model.names)
    compared = 0
    for q in in_grasp_poses(name, 6, seed=8):
        for d in rng.normal(size=(10, 3)):
            d /= np.linalg.norm(d)
            preference = rng.choice([0.0, 0.3, -np.inf], size=labels, p=[0.6, 0.2, 0.2])
            got = mc.steer(q, d / mc.metric, preference)
            each = mc.steps(q, d / mc.metric)
            cos = (each * mc.metric / STEP) @ d + preference
            cos = np.where(np.isnan(cos), -np.inf, cos)
            if got is None:
                assert not np.isfinite(cos).any()
                continue
            p, dq = got
            assert np.isfinite(preference[p]) and model.feasible_steps(q, dq)[0, p]
            assert float(dq * mc.metric / STEP @ d) + preference[p] >= cos.max() - 0.02
            compared += 1
    assert compared > 50
