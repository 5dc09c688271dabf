"""An independent cross-check of the cone test: an LP over contact forces (scipy linprog).

For random poses and motions of the built-in scenarios, the motion wrench is recomputed by
hand (tests/mechanics_support.py) and the LP asks for forces ``(a_i, b_i)`` at each pusher
point (normal a_i >= 0, tangential |b_i| <= mu a_i) and sticking finger forces in the
16-gon (convex weights of its vertices) that satisfy Newton–Euler with the motion wrench.
The LP maximises a slack ``t`` in every inequality, so ``t`` > 0 means robustly feasible,
``t`` < 0 robustly infeasible; cases within a small band of zero are skipped.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mechanics_support import motion_wrench_by_hand
from scipy.optimize import linprog

from planner.mechanics.stable_push import StablePushModel
from planner.scenario import load_scenario

BAND = 1e-6


def pusher_points(spec, profile_ccw):
    """Points, inward normal and tangent of a pusher, from its spec (by hand)."""
    if spec.segment is not None:
        a, b = (np.asarray(p, float) for p in spec.segment)
        pts = a + np.linspace(0, 1, spec.points)[:, None] * (b - a)
    else:
        pts = np.asarray([spec.point], float)
    # The edge that holds the points: inward normal = left of the CCW edge direction.
    for i in range(len(profile_ccw)):
        e0, e1 = profile_ccw[i], profile_ccw[(i + 1) % len(profile_ccw)]
        t = (e1 - e0) / np.linalg.norm(e1 - e0)
        off = (pts - e0) @ np.array([-t[1], t[0]])
        if np.all(np.abs(off) < 1e-6):
            return pts, np.array([-t[1], t[0]]), t
    raise AssertionError("pusher not on an edge")


def lp_slack(scenario, pusher_spec, mu, q, dq, points) -> float:
    """max t s.t. Newton–Euler holds with a_i >= t s, mu a_i -+ b_i >= t s, and
    sticking weights sum(alpha_j) <= 1 - t; s = size of the motion wrench. -inf if even
    t = -1 is infeasible."""
    w, _, offsets = motion_wrench_by_hand(scenario, points, q, dq)
    pts, n, t = pusher_points(pusher_spec, scenario.profile)
    r = pts - scenario.com
    k = len(pts)
    limit = scenario.spec.fingers.friction * 2 * scenario.spec.fingers.grip_force / len(points)
    ang = 2 * np.pi * np.arange(16) / 16
    poly = limit * np.stack([np.cos(ang), np.sin(ang)], 1)
    n_s = len(offsets)
    # Variables: a (k), b (k), alpha (n_s*16), t.
    nv = 2 * k + 16 * n_s + 1
    a_eq = np.zeros((3, nv))
    for i in range(k):
        for col, direction in ((i, n), (k + i, t)):
            a_eq[0, col] = direction[0]
            a_eq[1, col] = direction[1]
            a_eq[2, col] = r[i, 1] * direction[0] - r[i, 0] * direction[1]
    for j in range(n_s):
        for v in range(16):
            col = 2 * k + 16 * j + v
            f = poly[v]
            a_eq[:, col] = [f[0], f[1], offsets[j, 1] * f[0] - offsets[j, 0] * f[1]]
    size = 1.0 + np.linalg.norm(w)
    rows, rhs = [], []
    for i in range(k):
        for sign in (1, -1):  # t s - (mu a -+ b) <= 0
            row = np.zeros(nv)
            row[i], row[k + i], row[-1] = -mu, sign, size
            rows.append(row)
            rhs.append(0.0)
        row = np.zeros(nv)  # t s - a <= 0
        row[i], row[-1] = -1.0, size * 1e-3
        rows.append(row)
        rhs.append(0.0)
    for j in range(n_s):
        row = np.zeros(nv)
        row[2 * k + 16 * j : 2 * k + 16 * (j + 1)] = 1.0
        row[-1] = 1.0
        rows.append(row)
        rhs.append(1.0)
    cost = np.zeros(nv)
    cost[-1] = -1.0
    bounds = [(None, None)] * (2 * k) + [(0, None)] * (16 * n_s) + [(-1.0, 1.0)]
    bounds[:k] = [(0, None)] * k
    res = linprog(
        cost,
        A_ub=np.array(rows),
        b_ub=np.array(rhs),
        A_eq=a_eq,
        b_eq=-w,
        bounds=bounds,
        method="highs",
    )
    if res.status == 2:
        return -math.inf
    assert res.status == 0, res.message
    return float(res.x[-1])


def random_motions(model, rng, count):
    pts = model.fingers.points
    for i in range(count):
        q = np.array([rng.uniform(-3e-3, 3e-3), rng.uniform(-3e-3, 3e-3), rng.uniform(-0.6, 0.6)])
        if i % 2 == 0:
            dq = rng.normal(size=3) * np.array([1e-3, 1e-3, 3e-2])
        else:
            p = pts[rng.integers(len(pts))] if i % 4 == 1 else pts[0]
            w = rng.normal() * 0.03
            dq = np.array([-w * (p[1] - q[1]), w * (p[0] - q[0]), w])
        yield q, dq


@pytest.mark.parametrize(
    "name",
    [
        "square-prism-offset-low-friction",
        "square-prism-pivot",
        "rectangular-prism-large",
        "t-shape",
    ],
)
@pytest.mark.parametrize("margin", [0.0, 0.25])
def test_cone_test_matches_force_lp(name, margin):
    # The LP is written over point contacts: the paper's discretisation of the patch.
    scenario = load_scenario(name).with_changes(fingers={"model": "points"})
    # The LP is the friction balance (eq. 8 and 9) alone, without the approach condition.
    model = StablePushModel(scenario, margin=margin, must_push=False)
    rng = np.random.default_rng(7)
    decided = stable_count = sticking_count = 0
    for q, dq in random_motions(model, rng, 40):
        verdicts = model.feasible_pushers(q, dq)[0]
        full = model.check(q, dq)
        for i, spec in enumerate(scenario.spec.pushers):
            slack = lp_slack(
                scenario, spec, spec.friction * (1 - margin), q, dq, model.fingers.points
            )
            if abs(slack) < BAND:
                continue
            decided += 1
            stable_count += slack > 0
            sticking_count += bool(full.sticking.any())
            assert bool(verdicts[i]) == (slack > 0), (name, q, dq, spec.name, slack)
            if margin == 0.0:
                assert full.pushers[i].stable == (slack > 0)
    # The sample exercises both answers and the sticking case.
    assert decided > 100 and stable_count > 5 and sticking_count > 20
