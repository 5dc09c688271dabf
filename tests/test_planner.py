"""T-RRT* planning: the Table II regrasps, the strategies the paper describes, determinism,
budgets, unreachable goals, plan files, and the generic planner core."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
from conftest import run_prepush, wait_for_job

from planner.bench import TABLE_II
from planner.mechanics.geometry import Polygon
from planner.mechanics.stable_push import StablePushModel
from planner.plan import Plan, patch_clearance, recheck, rest_checks
from planner.planning import default_bounds, grasp_validator, plan_regrasp
from planner.scenario import PatchFit, ScenarioError, load_scenario
from planner.search.trrt import TRRTSettings, TRRTStar

REGRASPS = [name for name, _ in TABLE_II]
SEEDS = range(4)


def in_goal_region(plan: Plan) -> bool:
    q, g = np.asarray(plan.final_pose), np.asarray(plan.goal)
    return math.hypot(*(q[:2] - g[:2])) <= 1e-3 + 1e-12 and abs(q[2] - g[2]) <= math.radians(1)


@pytest.fixture(scope="module")
def first_plans():
    """First plan found (any number of switch-overs) for every regrasp and seed."""
    out = {}
    for name in REGRASPS:
        s = load_scenario(name)
        model = StablePushModel(s, margin=s.spec.planner.margin)
        for seed in SEEDS:
            out[name, seed] = plan_regrasp(s, model=model, seed=seed, max_switch_overs=99)
    return out


@pytest.mark.parametrize("name", REGRASPS)
def test_every_trial_reaches_the_goal_with_stable_grasp_keeping_steps(first_plans, name):
    for seed in SEEDS:
        plan = first_plans[name, seed]
        assert plan.found, (name, seed, plan.reason)
        assert in_goal_region(plan), (name, seed, plan.final_error)
        steps = recheck(plan)
        assert steps and all(st.stable for st in steps), (name, seed)
        assert all(st.grasp_kept for st in steps), (name, seed)
        # Consecutive pushes meet: a switch-over changes the pusher, not the pose.
        for a, b in zip(plan.pushes, plan.pushes[1:], strict=False):
            assert a.poses[-1] == b.poses[0]
            assert a.pusher != b.pusher
        # Wherever a pusher may leave, the grasp alone holds with the margin; the patch
        # keeps its clearance from the edges all along.
        rests = rest_checks(plan)
        assert len(rests) == len(plan.pushes)
        hold = plan.scenario.planner.hold_margin
        assert all(r.hold_margin >= hold for r in rests), (name, seed, rests)
        assert patch_clearance(plan) >= plan.scenario.planner.grasp_clearance - 1e-12


def test_pusher_paths_are_the_pushers_points_at_every_pose(first_plans):
    """A plan's ``pusher_path`` is its pusher's contact points placed at each pose, one
    pose at a time with ``geometry.to_gripper``."""
    from planner.mechanics import geometry
    from planner.mechanics.contacts import pusher_contacts

    plan = first_plans[REGRASPS[0], SEEDS[0]]
    scenario = load_scenario(REGRASPS[0])
    specs = {p.name: p for p in scenario.spec.pushers}
    for push in plan.pushes:
        points = pusher_contacts(specs[push.pusher], scenario.profile).points
        for q, path in zip(push.poses, push.pusher_path, strict=True):
            assert np.allclose(path, geometry.to_gripper(np.asarray(q), points), atol=1e-15)


def test_recheck_rejects_a_plan_with_a_tampered_step(first_plans):
    plan = first_plans["square-prism-offset-high-friction", 0]
    data = plan.model_dump(mode="json")
    # Make one step a pure upward jump: no side pusher can do that.
    poses = data["pushes"][0]["poses"]
    x, z, t = poses[5]
    poses[5] = [x, z + 0.002, t]
    tampered = Plan.model_validate(data)
    assert not all(st.stable for st in recheck(tampered))


def test_low_friction_offset_needs_the_bottom_pusher():
    s = load_scenario("square-prism-offset-low-friction")
    model = StablePushModel(s, margin=s.spec.planner.margin)
    # The straight horizontal push is not stable with any pusher (0.2 friction is too low
    # to carry the weight: it needs m g / (2 mu_f F) = 1.98 / 9.6 = 0.206).
    straight = np.array([1e-3, 0.0, 0.0])
    assert not model.feasible_pushers(s.start, straight).any()
    for seed in SEEDS:
        plan = plan_regrasp(s, model=model, seed=seed)
        assert plan.found and plan.switch_overs >= 1
        names = [p.pusher for p in plan.pushes]
        assert "bottom" in names and ("left" in names)
        # The side push cannot stay level: the object sinks or turns on the way (the
        # paper's "the object will also slide downwards"), and the bottom pusher puts
        # it back.
        side = [p for p in plan.pushes if p.pusher == "left"]
        drift = max(
            max(abs(q[1]) for q in p.poses) + 0.03 * max(abs(q[2]) for q in p.poses) for p in side
        )
        assert drift > 5e-4


def test_high_friction_offset_is_one_side_push():
    s = load_scenario("square-prism-offset-high-friction")
    for seed in SEEDS:
        plan = plan_regrasp(s, seed=seed)
        assert plan.found and plan.switch_overs == 0
        assert [p.pusher for p in plan.pushes] == ["left"]


def test_pivot_about_the_finger_centre_needs_a_pusher_that_carries_the_weight():
    """A rotation about the centre of the continuous patch gives no patch force, so the
    pusher must give (0, m g) exactly, with the torque the patch resists. At 10 deg the
    bottom face (normal 10 deg off vertical, inside the 0.85 x 0.6 cone of 27 deg) can,
    pushing up at the lever (2/3) mu_f N R / (m g) = 0.0267 / 1.982 = 13.5 mm left of
    the COM; at 45 deg its normal is outside that cone, the right face pushes up only
    right of the COM (the wrong torque) and the left face cannot push up: no pusher can."""
    s = load_scenario("square-prism-pivot")
    model = StablePushModel(s, margin=s.spec.planner.margin)
    turn = np.array([0.0, 0.0, math.radians(1.0) / 2])
    at = {
        deg: model.feasible_pushers(np.array([0, 0, math.radians(deg)]), turn)[0]
        for deg in (10, 45)
    }
    assert at[10][model.names.index("bottom")]
    assert not at[45].any()


def test_pivot_is_one_bottom_push_with_no_point_sticking():
    s = load_scenario("square-prism-pivot")
    for seed in SEEDS:
        # A generous budget: the single push is rare in the straight-line steering, and
        # the verdict should not hang on the machine's load.
        plan = plan_regrasp(s, seed=seed, time_limit=30.0)
        assert plan.found and plan.switch_overs == 0, plan.summary()
        assert plan.pushes[0].pusher == "bottom"
        assert all(n == 0 for n in plan.pushes[0].sticking_points)


def test_large_manipulation_converges_to_at_most_one_switch_over():
    s = load_scenario("rectangular-prism-large")
    for seed in SEEDS:
        plan = plan_regrasp(s, seed=seed)
        assert plan.found and plan.switch_overs <= 1, plan.summary()


def test_t_shape_needs_a_detour():
    s = load_scenario("t-shape")
    low, high = default_bounds(s)
    valid = grasp_validator(s, low, high)
    # Straight to the goal the finger patch crosses the inner corner: grasp lost.
    line = s.start + np.linspace(0, 1, 200)[:, None] * (s.goal - s.start)
    assert not valid(line).all()
    plan = plan_regrasp(s, seed=0, max_switch_overs=99)
    assert plan.found and len(plan.pushes) >= 2
    assert valid(plan.poses()).all()


def test_same_seed_same_plan_and_other_seed_other_tree():
    s = load_scenario("t-shape")
    a = plan_regrasp(s, seed=3, max_switch_overs=99)
    b = plan_regrasp(s, seed=3, max_switch_overs=99)
    c = plan_regrasp(s, seed=4, max_switch_overs=99)
    assert a.found and b.found
    assert a.pushes == b.pushes and a.iterations == b.iterations and a.tree_size == b.tree_size
    assert (c.iterations, c.tree_size, c.pushes) != (a.iterations, a.tree_size, a.pushes)


def test_iteration_and_node_budgets_are_respected():
    s = load_scenario("t-shape")
    plan = plan_regrasp(s, seed=1, max_switch_overs=0, max_iterations=25)
    assert plan.iterations <= 25
    assert plan.reason == "goal reached" or plan.reason.startswith("iteration limit")
    plan = plan_regrasp(s, seed=1, max_switch_overs=0, max_nodes=40)
    # An extension in progress may finish its current step: at most one node over.
    assert plan.tree_size <= 41 and plan.reason.split(":")[0] == "node limit"


def test_time_budget_ends_the_search():
    s = load_scenario("t-shape")
    plan = plan_regrasp(s, seed=2, max_switch_overs=0, time_limit=0.2)
    assert plan.reason.split(":")[0] == "time limit"
    assert plan.planning_time_s >= 0.2


def test_cancel_stops_the_search_and_progress_is_reported():
    s = load_scenario("t-shape")
    reports = []

    def stop() -> bool:
        return len(reports) >= 2

    plan = plan_regrasp(
        s, on_progress=reports.append, should_stop=stop, max_switch_overs=0, progress_every=0.0
    )
    assert plan.reason == "cancelled"
    assert reports[-1].done and reports[-1].nodes == plan.tree_size
    edges = sum(len(r.new_edges) for r in reports)
    assert edges == plan.tree_size - 1  # every node but the root reported once
    assert all(r.new_edges.shape[1:] == (2, 3) for r in reports if len(r.new_edges))


def test_goal_off_the_object_is_refused_up_front():
    s = load_scenario("square-prism-offset-high-friction")
    with pytest.raises(ScenarioError) as exc:
        s.with_changes(goal=[0.2, 0.0, 0.0])
    assert [f for f, _ in exc.value.errors] == ["goal"]
    assert "off the object" in exc.value.errors[0][1]


def test_goal_the_grasp_cannot_hold_is_refused_with_how_much():
    """Finger 25 mm from the COM of the 0.202 kg prism: gravity's torque 0.0495 N m; the
    8 mm patch at 2 x 9.6 N, mu 0.5 resists at most (2/3) 0.5 (19.2) 0.008 = 0.0512 N m in
    pure rotation, and less while it carries the 1.98 N weight too: with the 15% margin
    (0.85 x 0.0512 = 0.0435 N m < 0.0495) it is refused, naming the goal."""
    s = load_scenario("square-prism-offset-high-friction")
    with pytest.raises(ScenarioError) as exc:
        s.with_changes(goal=[0.025, 0.0, 0.0])
    (field, reason), *_ = exc.value.errors
    assert field == "goal" and "cannot hold" in reason
    assert "hold margin -" in reason or "hold margin 0.0" in reason
    assert "0.0495 N m" in reason and "0.0512 N m" in reason
    run = run_prepush("plan", "square-prism-offset-high-friction", "--goal", "0.025", "0", "0")
    assert run.returncode == 2
    assert "goal: the grasp alone cannot hold" in run.stderr and "Traceback" not in run.stderr
    # The built-in goal, 20 mm from the COM, spares 19%: accepted.
    s.with_changes(goal=[0.02, 0.0, 0.0])


def test_start_or_goal_too_near_the_edge_is_refused_with_how_much():
    s = load_scenario("square-prism-offset-high-friction")
    # The 8 mm patch at z = 3.9 mm is 12.5 - 3.9 - 8 = 0.6 mm from the top edge.
    with pytest.raises(ScenarioError) as exc:
        s.with_changes(goal=[0.0, -0.0039, 0.0])
    (field, reason), *_ = exc.value.errors
    assert field == "goal" and "0.60 mm" in reason and "1.00 mm" in reason
    with pytest.raises(ScenarioError) as exc:
        s.with_changes(start=[0.0, 0.0039, 0.0], goal=[0.0, 0.0039, 0.0])
    assert {f for f, _ in exc.value.errors} == {"start", "goal"}
    # A smaller clearance setting accepts it.
    s.with_changes(goal=[0.0, -0.0039, 0.0], planner={"grasp_clearance": 5e-4})


def test_clearance_is_kept_along_the_plan():
    s = load_scenario("t-shape")
    tight = s.with_changes(planner={"grasp_clearance": 0.0})
    low, high = default_bounds(s)
    # The clearance shrinks the valid set: a pose 0.5 mm from the edge is valid only
    # without it (flange top at z = 17.5 mm, patch radius 5 mm, centre at 12 mm).
    q = np.array([[0.0, -0.002, 0.0]])
    assert grasp_validator(tight, low, high)(q)[0] and not grasp_validator(s, low, high)(q)[0]
    plan = plan_regrasp(s, seed=0, max_switch_overs=99)
    assert plan.found and patch_clearance(plan) >= 1e-3 - 1e-12


@pytest.mark.parametrize("name", [*REGRASPS, "straight-angle"])
def test_grasp_validator_is_the_patch_inside_the_profile_and_the_bounds(name):
    """The planner's grasp test (convex profiles by their edges' half-planes, others by
    membership and distance to the edges, one pose on floats) against shapely's distance
    from the finger centre to the profile's boundary."""
    import shapely

    s = load_scenario("square-prism-offset-high-friction" if name == "straight-angle" else name)
    low, high = default_bounds(s)
    valid = grasp_validator(s, low, high)
    f = s.spec.fingers
    radius = f.radius + s.spec.planner.grasp_clearance
    profile = s.profile
    if name == "straight-angle":
        # A convex profile with a vertex on a straight edge takes the general test.
        profile = np.insert(profile, 1, (profile[0] + profile[1]) / 2, axis=0)
        valid = PatchFit(Polygon(profile), np.asarray(f.center), radius, low, high)
        assert not valid.convex
    else:
        assert valid.convex == (name != "t-shape")
    rng = np.random.default_rng(7)
    q = s.start + rng.uniform(-1, 1, (3000, 3)) * [0.03, 0.03, 1.2]
    c, si = np.cos(q[:, 2]), np.sin(q[:, 2])
    dx, dz = f.center[0] - q[:, 0], f.center[1] - q[:, 1]
    centre = np.stack([c * dx - si * dz, si * dx + c * dz], axis=1)
    poly = shapely.Polygon(profile)
    points = shapely.points(centre)
    gap = shapely.distance(poly.exterior, points) - radius
    expect = shapely.contains(poly, points) & (gap >= 0)
    expect &= np.all((q[:, :2] >= low[:2]) & (q[:, :2] <= high[:2]), axis=1)
    clear = np.abs(gap) > 1e-12  # not on the boundary, where rounding decides
    assert 0.05 < expect.mean() < 0.95
    np.testing.assert_array_equal(valid(q)[clear], expect[clear])
    one = np.array([valid(x[None])[0] for x in q[:500]])
    np.testing.assert_array_equal(one[clear[:500]], expect[:500][clear[:500]])


def test_unreachable_goal_ends_at_the_budget_with_no_plan():
    # Only a bottom pusher: it can lift the object but never carry it sideways 20 mm.
    s = load_scenario("square-prism-offset-high-friction")
    spec = s.spec.model_dump(mode="json")
    spec["pushers"] = [p for p in spec["pushers"] if p["name"] == "bottom"]
    s = s.with_changes(pushers=spec["pushers"])
    plan = plan_regrasp(s, max_iterations=300)
    assert not plan.found and plan.reason.startswith("iteration limit: tree stalled")
    assert plan.pushes == []
    # The bottom pusher (friction 0.6 * 0.85) can carry the object sideways only by
    # |fx| <= 0.51 fz while lifting it, and the patch (radius 6 mm) leaves the 25 mm face
    # after 6.5 mm of lift: a few mm sideways at most, so the tree stalls far from 20 mm.
    assert plan.blocked is not None and plan.blocked.kind == "stalled"
    assert plan.blocked.position_m > 0.01 and plan.blocked.pushers_moving == ["bottom"]
    assert f"{plan.blocked.position_m * 1e3:.1f} mm" in plan.reason


def test_no_stable_push_from_the_start_is_named(tmp_path):
    # A frictionless side pusher cannot carry any of the weight (1.98 N): the sliding
    # patch would have to carry exactly all of it, 9 N * u_z = -1.98 N, a set of motions
    # of measure zero that neither the search nor the probes can hit.
    s = load_scenario("square-prism-offset-low-friction")
    spec = s.spec.model_dump(mode="json")
    s = s.with_changes(
        pushers=[dict(p, friction=0.0) for p in spec["pushers"] if p["name"] == "left"]
    )
    plan = plan_regrasp(s, max_iterations=50)
    assert not plan.found and plan.tree_size == 1
    assert plan.blocked.kind == "no stable push" and plan.blocked.pushers_moving == []
    assert "no stable push from the start for any pusher" in plan.summary()
    path = tmp_path / "frictionless.json"
    path.write_text(s.with_changes(planner={"max_iterations": 50}).to_json())
    run = run_prepush("plan", str(path), "--quiet")
    assert run.returncode == 1 and "no stable push from the start" in run.stdout


def patch_filling_the_height():
    """The low-friction prism with its side pushers only and an 11.5 mm patch: with the
    1 mm clearance it spans the 25 mm height exactly, so any motion that moves the finger
    centre up or down on the object loses the grasp. The motions that keep it move the
    centre along the object's x axis (and turn about it), where the sliding patch's force
    is horizontal and at most mu_f N = 0.5 x 19.2 = 9.6 N: a side pusher would have to carry
    the 1.98 N weight with |f_z| / f_x >= 1.98 / 9.6 = 0.206 > 0.85 x 0.2, so none of those
    is a stable push; and the stable ones (the side push sinking, slope >= 0.036) all
    move the centre down."""
    s = load_scenario("square-prism-offset-low-friction")
    spec = s.spec.model_dump(mode="json")
    return s.with_changes(
        fingers=dict(spec["fingers"], radius=0.0115),
        pushers=[p for p in spec["pushers"] if p["name"] != "bottom"],
        planner={"max_iterations": 50},
    )


def test_grasp_lost_in_every_direction_is_named(tmp_path, api):
    s = patch_filling_the_height()
    plan = plan_regrasp(s)
    assert not plan.found and plan.tree_size == 1
    assert plan.blocked.kind == "grasp lost" and plan.blocked.pushers_moving == []
    said = "every stable push from the start loses the grasp"
    assert said in plan.summary()
    path = tmp_path / "patch-filling-the-height.json"
    path.write_text(s.to_json())
    run = run_prepush("plan", str(path), "--quiet")
    assert run.returncode == 1 and said in run.stdout
    # The API's plan summary says the same.
    r = api.post("/api/plans", json={"scenario": json.loads(s.to_json())})
    assert r.status_code == 202, r.text
    job = wait_for_job(api, r.json()["id"])
    assert job["status"] == "done", job
    summary = job["summary"]
    assert summary["found"] is False and summary["blocked"]["kind"] == "grasp lost"
    assert summary["blocked"]["message"] == said and said in summary["reason"]


def test_plan_file_round_trip_and_recheck(tmp_path, first_plans):
    plan = first_plans["rectangular-prism-large", 1]
    path = tmp_path / "plan.json"
    plan.save(path)
    loaded = Plan.load(path)
    assert loaded == plan
    assert all(st.stable and st.grasp_kept for st in recheck(loaded))
    doc = json.loads(path.read_text())
    assert {"scenario", "pushes", "switch_overs", "planning_time_s", "history"} <= doc.keys()
    push = doc["pushes"][0]
    assert len(push["pusher_path"]) == len(push["poses"])
    assert len(push["sticking_points"]) == len(push["poses"]) - 1


def test_margin_setting_is_stricter():
    s = load_scenario("square-prism-offset-low-friction")
    # A push sinking 3 in 100: it needs 1.982 sqrt(1 + k^2) <= 9.6 (k + mu), k = 0.03:
    # stable with mu = 0.2 (k >= 0.007), not with 0.85 x 0.2 = 0.17 (k >= 0.036).
    q, dq = s.start, np.array([1e-3, -3e-5, 0.0])
    loose = StablePushModel(s, margin=0.0).feasible_pushers(q, dq)[0]
    strict = StablePushModel(s, margin=0.15).feasible_pushers(q, dq)[0]
    assert loose.any() and not strict.any()


def double_motion_valid(q, dq):
    """Test double: label 0 steps within 15 degrees of +x, label 1 within 15 of +z."""
    dq = np.atleast_2d(dq)
    cone = math.tan(math.radians(15))
    along_x = (dq[:, 0] > 0) & (np.abs(dq[:, 1]) <= cone * dq[:, 0])
    along_z = (dq[:, 1] > 0) & (np.abs(dq[:, 0]) <= cone * dq[:, 1])
    return np.stack([along_x, along_z], axis=1)


def double_state_valid(q):
    return np.all((q >= -0.001) & (q <= 0.011), axis=1)


def test_core_names_a_start_where_every_feasible_step_is_invalid():
    """Any step is feasible for label 0, but only the start itself is a valid state."""
    settings = TRRTSettings(max_iterations=50, bounds_low=(-0.01,) * 3, bounds_high=(0.01,) * 3)
    far = TRRTStar(
        lambda q, dq: np.ones((len(np.atleast_2d(q)), 1), dtype=bool),
        lambda q: np.all(np.abs(q - [0, 0, 0]) < 1e-9, axis=1) | (np.abs(q[:, 0] - 0.01) < 1e-9),
        1,
        settings,
    ).plan(np.zeros(3), np.array([0.01, 0.0, 0.0]))
    assert not far.found and far.blocked.kind == "no valid motion"
    assert far.blocked.moving.tolist() == [False] and far.blocked.distance == pytest.approx(0.01)


def test_transition_test_heats_after_max_fails_rejections_and_cools_on_a_climb():
    """T-RRT's transition test (Jaillet et al. 2010), on the normalised distance to the
    goal: a step downhill always passes; uphill, a climb of 1 at T = 0.05 passes with
    probability exp(-20) (never, here), and after ``max_fails`` rejections in a row the
    temperature doubles. A climb of 0.05 that passes cools T by 2^(0.05 / 0.1)."""
    settings = TRRTSettings(temperature=0.05, temperature_rate=2.0, max_fails=5)
    core = TRRTStar(double_motion_valid, double_state_valid, 2, settings)
    assert core._transition_test(-0.3) and core.temperature == 0.05
    outcomes = [core._transition_test(1.0) for _ in range(5)]
    assert not any(outcomes) and core.temperature == 0.05
    assert not core._transition_test(1.0)  # the sixth in a row: heated
    assert core.temperature == pytest.approx(0.1)
    core.temperature = 1e9  # every climb passes
    assert core._transition_test(0.05)
    assert core.temperature == pytest.approx(1e9 / 2**0.5)


def test_generic_core_with_a_test_double():
    """The planner knows nothing of mechanics: label 0 may only step within 15 degrees of
    +x, label 1 within 15 degrees of +z. The diagonal to the goal is neither: the path
    needs exactly one switch-over."""

    settings = TRRTSettings(
        step=1e-3,
        rho=0.01,
        max_switch_overs=1,
        bounds_low=(0.0, 0.0, 0.0),
        bounds_high=(0.01, 0.01, 0.0),
        time_limit=10.0,
        max_iterations=5000,
        goal_region_bias=0.0,
    )
    result = TRRTStar(double_motion_valid, double_state_valid, 2, settings).plan(
        np.zeros(3), np.array([0.01, 0.01, 0.0])
    )
    assert result.found
    labels = result.labels[1:]
    switches = sum(a != b for a, b in itertools.pairwise(labels))
    assert switches == 1 and set(labels) == {0, 1}


def test_core_switches_labels_only_where_rest_is_valid():
    """The same double as above, with ``rest_valid`` true only for x < 2 mm and in the goal
    region: the only plans go up along z first and switch near x = 0; with rest_valid
    true only at the goal no plan may switch at all, so none is found."""

    goal = np.array([0.01, 0.01, 0.0])

    def near_goal(q):
        return np.hypot(q[:, 0] - goal[0], q[:, 1] - goal[1]) <= 1e-3

    settings = TRRTSettings(
        step=1e-3,
        rho=0.01,
        max_switch_overs=1,
        bounds_low=(0.0, 0.0, 0.0),
        bounds_high=(0.01, 0.01, 0.0),
        time_limit=10.0,
        max_iterations=3000,
        goal_region_bias=0.0,
    )
    for seed in range(3):
        core = TRRTStar(
            double_motion_valid,
            double_state_valid,
            2,
            dataclasses.replace(settings, seed=seed),
            rest_valid=lambda q: (q[:, 0] < 0.002) | near_goal(q),
        )
        result = core.plan(np.zeros(3), goal)
        assert result.found
        labels = result.labels[1:]
        switch = [k for k in range(1, len(labels)) if labels[k] != labels[k - 1]]
        assert len(switch) == 1 and labels[0] == 1
        assert result.tree.q[result.path[switch[0]], 0] < 0.002
    nowhere = TRRTStar(double_motion_valid, double_state_valid, 2, settings, rest_valid=near_goal)
    assert not nowhere.plan(np.zeros(3), goal).found


WEDGE = math.tan(math.radians(15))


def wedge_motion_valid(q, dq):
    """Label 0 steps within 15 degrees of +x, label 1 within 15 degrees of +z."""
    dq = np.atleast_2d(dq)
    along_x = (dq[:, 0] > 0) & (np.abs(dq[:, 1]) <= WEDGE * dq[:, 0] + 1e-15)
    along_z = (dq[:, 1] > 0) & (np.abs(dq[:, 0]) <= WEDGE * dq[:, 1] + 1e-15)
    return np.stack([along_x, along_z], axis=1)


def wedge_steer(q, direction, preference):
    """Rotates the direction into each label's wedge; the best cosine plus preference."""
    a = math.atan2(direction[1], direction[0])
    best, score = None, -np.inf
    for label, axis in enumerate((0.0, math.pi / 2)):
        off = (a - axis + math.pi) % (2 * math.pi) - math.pi
        if abs(off) < math.pi / 2 and np.isfinite(preference[label]):
            b = axis + max(-math.radians(15), min(math.radians(15), off))
            if math.cos(a - b) + preference[label] > score:
                best = (label, np.array([1e-3 * math.cos(b), 1e-3 * math.sin(b), 0.0]))
                score = math.cos(a - b) + preference[label]
    return best


def wedge_valid(q):
    return np.all((q >= -0.001) & (q <= 0.011), axis=1)


WEDGE_SETTINGS = TRRTSettings(
    rho=0.01,
    max_switch_overs=99,
    bounds_low=(0.0, 0.0, 0.0),
    bounds_high=(0.01, 0.01, 0.0),
    max_iterations=200,
    time_limit=10.0,
    goal_bias=1.0,
)


def test_generic_core_steers_into_what_the_labels_can_do():
    """Labels that move only within 15-degree wedges, with a ``steer`` that rotates a
    direction into each label's wedge. Extending only towards the goal (goal_bias 1),
    straight steps at 45 degrees never start; steered ones reach it, and every edge of
    the path is still one that motion_valid accepts."""
    goal = np.array([0.01, 0.01, 0.0])
    straight = TRRTStar(wedge_motion_valid, wedge_valid, 2, WEDGE_SETTINGS).plan(np.zeros(3), goal)
    assert not straight.found and straight.tree.size == 1
    core = TRRTStar(wedge_motion_valid, wedge_valid, 2, WEDGE_SETTINGS, steer=wedge_steer)
    result = core.plan(np.zeros(3), goal)
    assert result.found and result.stats["steered"] > 0
    q = result.tree.q[result.path]
    for a, b, label in zip(q[:-1], q[1:], result.labels[1:], strict=True):
        n = max(1, math.ceil(np.linalg.norm(b - a) / 1e-3 - 1e-9))
        steps = wedge_motion_valid(np.repeat(a[None], n, 0), np.repeat(((b - a) / n)[None], n, 0))
        assert steps[:, label].all()


def test_a_steered_branch_stops_where_it_arrives_in_the_goal_region():
    """Near its target a steered step is at most the remaining distance, at an angle to
    it, so a branch that went on would creep closer for many tiny steps. With the wedge
    labels the goal at 45 degrees is reached by steps 30 degrees off: the first goal
    extension reaches the goal region and ends on the node that arrived: the last node
    of the tree, the plan's end, and the only node in the region."""
    goal = np.array([0.01, 0.01, 0.0])
    core = TRRTStar(wedge_motion_valid, wedge_valid, 2, WEDGE_SETTINGS, steer=wedge_steer)
    result = core.plan(np.zeros(3), goal)
    assert result.found and result.iterations == 1
    assert result.stats["steered_arrived"] == 1
    inside = [core.in_goal(q, goal) for q in result.tree.q[: result.tree.size]]
    assert inside[-1] and not any(inside[:-1])
    assert result.path[-1] == result.tree.size - 1


def test_a_steered_extension_stops_when_the_time_budget_ends():
    """A clock that advances 10 ms per mechanics call and a 0.1 s budget: after the budget
    ends, at most the rest of one unit step (straight check, steer, re-check) runs,
    although a steered extension may take up to 60 steps."""
    clock = [0.0]
    late: list[float] = []

    def slow(f):
        def call(*args):
            if clock[0] >= 0.1:
                late.append(clock[0])
            clock[0] += 0.01
            return f(*args)

        return call

    settings = dataclasses.replace(WEDGE_SETTINGS, time_limit=0.1, max_iterations=10**6)
    core = TRRTStar(
        slow(wedge_motion_valid),
        wedge_valid,
        2,
        settings,
        steer=slow(wedge_steer),
        clock=lambda: clock[0],
    )
    result = core.plan(np.zeros(3), np.array([0.01, 0.01, 0.0]))
    assert result.reason == "time limit" and result.stats["steered"] > 0
    assert len(late) <= 3 and result.elapsed <= 0.1 + 0.03 + 1e-9


def switch_overs(labels: list[int]) -> int:
    return sum(a != b for a, b in itertools.pairwise(labels[1:]))


def wedge_core(seed: int, **changes) -> TRRTStar:
    """Steered extensions only (straight ones never start at 35 degrees), no shortcuts."""
    settings = dataclasses.replace(
        WEDGE_SETTINGS, shortcut_rate=0.0, steer_improve_rate=1.0, seed=seed, **changes
    )
    return TRRTStar(wedge_motion_valid, wedge_valid, 2, settings, steer=wedge_steer)


WEDGE_GOAL = np.array([0.01, 0.007, 0.0])
"""At 35 degrees: from the start label 0 steers along the edge of its wedge, 15 degrees,
until the step to the goal turns steep enough for label 1 (straight once it is 75
degrees or more). Each label alone stays within its own wedge, so every path to the
goal switches over at least once."""


def test_the_threshold_ends_the_search_and_never_prunes_a_branch():
    """With max_switch_overs 0 the only paths (one switch-over) are above the threshold:
    the search still finds one, keeps it at once (its history starts there), and searches
    on for a better one until its budget ends, then returns it: a plan above the
    threshold is a plan. With max_switch_overs 1 the first plan ends the search."""
    for seed in range(3):
        result = wedge_core(seed, max_switch_overs=0).plan(np.zeros(3), WEDGE_GOAL)
        assert result.found and switch_overs(result.labels) == 1
        assert result.reason == "iteration limit" and result.iterations == 200
        assert result.history and result.history[0][3] == 1 and result.history[0][1] < 200
        met = wedge_core(seed, max_switch_overs=1).plan(np.zeros(3), WEDGE_GOAL)
        assert met.found and met.reason == "goal reached"
        assert met.iterations == met.history[0][1] < 200


def test_the_plan_returned_at_the_budget_is_the_best_the_tree_holds():
    """The x/z double with a threshold no path meets (every path switches once): at the
    budget the search returns, of every goal node where labels may change and every label
    it was reached with, the one with the fewest switch-overs and then the least cost,
    found here by scanning the whole tree; its history only ever improves and ends
    with it."""
    goal = np.array([0.01, 0.01, 0.0])
    improved = 0
    for seed in range(4):
        settings = TRRTSettings(
            rho=0.01,
            max_switch_overs=0,
            bounds_low=(0.0, 0.0, 0.0),
            bounds_high=(0.01, 0.01, 0.0),
            max_iterations=600,
            goal_region_bias=0.0,
            seed=seed,
        )
        core = TRRTStar(double_motion_valid, double_state_valid, 2, settings)
        result = core.plan(np.zeros(3), goal)
        assert result.found and result.reason == "iteration limit"
        tree = result.tree
        keys = [
            (int(tree.switches[i, lab]), float(tree.cost[i, lab]))
            for i in range(tree.size)
            if core.in_goal(tree.q[i], goal) and tree.rest[i]
            for lab in range(2)
            if np.isfinite(tree.cost[i, lab])
        ]
        end, lab = result.path[-1], result.labels[-1]
        got = (int(tree.switches[end, lab]), float(tree.cost[end, lab]))
        assert got == min(keys) and got[0] == switch_overs(result.labels)
        history = [(sw, cost) for _, _, cost, sw, _ in result.history]
        assert all(b < a for a, b in itertools.pairwise(history)) and history[-1] == got
        improved += len(history) > 1
    assert improved >= 2


@pytest.mark.parametrize("cap", [0, 1])
def test_a_hard_cap_prunes_every_branch_past_it(cap):
    """``switch_over_cap`` is the cap the threshold is not: with 0 no branch may switch,
    by a steered step or a straight one, so no plan is found; with 1 the one switch-over
    is allowed and the plan found."""
    for seed in range(3):
        result = wedge_core(seed, max_switch_overs=0, switch_over_cap=cap).plan(
            np.zeros(3), WEDGE_GOAL
        )
        assert result.stats["steered"] > 0
        if cap == 0:
            assert not result.found and result.blocked.kind == "stalled"
            assert (result.tree.switches[: result.tree.size] == 0).all()
        else:
            assert result.found and switch_overs(result.labels) == 1


def banded_motion_valid(q, dq):
    """Label 0 steps with dx > 0 anywhere; label 1 steps with dz >= 0 too, but not from a
    start with x in an odd 1.5 mm band: along a line in +x their verdicts differ."""
    q, dq = np.atleast_2d(q), np.atleast_2d(dq)
    odd = np.floor(q[:, 0] / 1.5e-3).astype(int) % 2 == 1
    return np.stack([dq[:, 0] > 0, (dq[:, 0] > 0) & (dq[:, 1] >= 0) & ~odd], axis=1)


def test_line_behind_gives_the_edge_checks_verdicts():
    """optimEdge does not re-check an edge from a node behind the parent on the line the
    new step continues: split into unit steps it is that line's steps, whose verdicts
    the tree keeps. For every node, and every node behind its step on its line, those
    and-ed verdicts are what checking the edge gives, label by label; with label 1
    refused in alternate bands, some edges are feasible with label 0 only."""
    settings = dataclasses.replace(
        WEDGE_SETTINGS, bounds_high=(0.01, 0.004, 0.0), max_iterations=300, goal_bias=0.3
    )
    core = TRRTStar(banded_motion_valid, wedge_valid, 2, settings)
    tree = core.plan(np.zeros(3), np.array([0.01, 0.002, 0.0])).tree
    compared, refused = 0, 0
    for i in range(1, tree.size):
        if tree.grown_from[i] < 0:
            continue
        behind = core._line_behind(tree, int(tree.grown_from[i]), tree.q[i], tree.step_ok[i])
        for n, labels in behind.items():
            assert labels == core._edge_labels(tree.q[n][None], tree.q[i][None])[0].tolist()
            compared += 1
            refused += labels == [True, False]
    assert compared > 20 and refused > 0


def test_the_line_behinds_verdicts_change_no_tree():
    """The T-shape's Table II search grows the same tree, node for node and arrival for
    arrival, whether optimEdge checks the edges from behind the parent's line or takes
    the line's verdicts, with fewer unit steps checked."""
    s = load_scenario("t-shape")
    model = StablePushModel(s, margin=s.spec.planner.margin)
    asked = [0]
    check = model.feasible_steps

    def counted(q, dq):
        asked[0] += len(np.atleast_2d(q))
        return check(q, dq)

    trees, steps = [], []
    search = TRRTStar.plan

    def kept(core, *args):
        result = search(core, *args)
        trees.append(result.tree)
        return result

    for reuse in (True, False):
        asked[0] = 0
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(model, "feasible_steps", counted)
            mp.setattr(TRRTStar, "plan", kept)
            if not reuse:
                mp.setattr(TRRTStar, "_line_behind", lambda *a: {})
            assert plan_regrasp(s, model=model, seed=0, time_limit=60.0).found
        steps.append(asked[0])
    (a, b) = trees
    assert a.size == b.size > 40
    n = a.size
    assert np.array_equal(a.q[:n], b.q[:n]) and np.array_equal(a.parent[:n], b.parent[:n])
    assert np.array_equal(a.cost[:n], b.cost[:n])
    assert steps[0] < 0.8 * steps[1]


def test_cli_plan_writes_a_plan_and_reports(tmp_path):
    out = tmp_path / "p.json"
    run = run_prepush(
        "plan", "square-prism-offset-high-friction", "--seed", "2", "--out", str(out), "--quiet"
    )
    assert run.returncode == 0, run.stderr
    assert "switch-overs" in run.stdout and "final error" in run.stdout
    assert Plan.load(out).found


PIVOT_HARD_GOAL = ["--goal", "0.0066", "0.0006", "-1.0158", "--seed", "1"]
"""A random pivot goal whose every plan switches pushers (threshold 0)."""


def test_cli_a_plan_above_the_threshold_is_a_plan(tmp_path):
    """Exit status 0 and a plan file for a plan that reaches the goal with more
    switch-overs than the threshold, and the summary says so; with a hard cap of 0 the
    same goal has no plan: exit status 1, and no plan file unless --write-failed."""
    out = tmp_path / "p.json"
    run = run_prepush(
        "plan", "square-prism-pivot", *PIVOT_HARD_GOAL, "--time-limit", "3", "--out", str(out)
    )
    assert run.returncode == 0, run.stderr
    plan = Plan.load(out)
    assert f"above the threshold of 0 after {plan.planning_time_s:.1f} s" in run.stdout
    assert plan.found and plan.switch_overs > 0 and not plan.threshold_met
    assert plan.threshold == 0 and plan.history[-1].switch_overs == plan.switch_overs
    assert plan.first_plan_time_s < plan.planning_time_s
    capped = [*PIVOT_HARD_GOAL, "--time-limit", "0.5", "--switch-over-cap", "0", "--quiet"]
    failed = tmp_path / "none.json"
    run = run_prepush("plan", "square-prism-pivot", *capped, "--out", str(failed))
    assert run.returncode == 1 and "no plan found" in run.stdout
    assert not failed.exists() and "no plan file written" in run.stdout
    run = run_prepush("plan", "square-prism-pivot", *capped, "--out", str(failed), "--write-failed")
    assert run.returncode == 1 and not Plan.load(failed).found


def test_cli_a_plan_at_the_threshold_says_so():
    run = run_prepush("plan", "square-prism-offset-high-friction", "--seed", "2", "--quiet")
    assert run.returncode == 0 and "at or under the threshold of 0" in run.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--goal", "nan", "0", "0"], "--goal"),
        (["--time-limit", "-1"], "time_limit"),
    ],
)
def test_cli_plan_refuses_bad_input(args, needle):
    run = run_prepush("plan", "square-prism-offset-high-friction", "--quiet", *args)
    assert run.returncode == 2
    assert needle in run.stderr and "Traceback" not in run.stderr
