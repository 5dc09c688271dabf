"""``plan_regrasp``: the mechanics and the T-RRT* core composed into a :class:`Plan`."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable

import numpy as np

from planner.mechanics import geometry
from planner.mechanics.geometry import Array
from planner.mechanics.motion_cone import MotionCones
from planner.mechanics.stable_push import StablePushModel
from planner.plan import Blocked, HistoryPoint, Plan, Push, pose_error
from planner.scenario import PatchFit, Scenario
from planner.search import trrt
from planner.search.trrt import Progress, TRRTResult, TRRTSettings, TRRTStar


def default_bounds(scenario: Scenario) -> tuple[Array, Array]:
    """Where the object origin may go: the finger centre never farther from it than the
    profile reaches; theta within ``planner.theta_margin`` beyond the start-goal interval."""
    spec = scenario.spec
    f = np.asarray(spec.fingers.center, dtype=float)
    reach = float(np.linalg.norm(scenario.profile, axis=1).max())
    if spec.planner.workspace is not None:
        (x0, z0), (x1, z1) = spec.planner.workspace
        lo_xz, hi_xz = np.array([x0, z0]), np.array([x1, z1])
    else:
        lo_xz, hi_xz = f - reach, f + reach
    t0, t1 = sorted((scenario.start[2], scenario.goal[2]))
    m = spec.planner.theta_margin
    return (np.array([*lo_xz, t0 - m]), np.array([*hi_xz, t1 + m]))


def grasp_validator(scenario: Scenario, low: Array, high: Array) -> Callable[[Array], Array]:
    """(B, 3) poses -> (B,) bool: the whole finger disc on the profile with
    ``planner.grasp_clearance`` to spare, origin in bounds."""
    f = np.asarray(scenario.spec.fingers.center, dtype=float)
    radius = scenario.spec.fingers.radius + scenario.spec.planner.grasp_clearance
    return PatchFit(scenario.polygon, f, radius, low[:2], high[:2])


def hold_validator(model: StablePushModel, margin: float) -> Callable[[Array], Array]:
    """(B, 3) poses -> (B,) bool: the grasp alone holds the object at rest there, sparing
    ``margin`` of the finger friction (where pushers may switch over, and at the goal)."""

    def holds(q: Array) -> Array:
        return model.hold_margins(q) >= margin

    return holds


def trrt_settings(scenario: Scenario, **overrides) -> TRRTSettings:
    """The planner core's settings from the scenario's ``planner`` block (fields of the same
    name), its length scale and bounds; ``overrides`` win."""
    p = scenario.spec.planner
    low, high = default_bounds(scenario)
    same_name = {f.name for f in dataclasses.fields(TRRTSettings)} & set(type(p).model_fields)
    values = {name: getattr(p, name) for name in same_name}
    values.update(
        rho=scenario.rho,
        goal_position_tolerance=p.goal_tolerance.position,
        goal_angle_tolerance=p.goal_tolerance.angle,
        bounds_low=tuple(low),
        bounds_high=tuple(high),
    )
    values.update(overrides)
    return TRRTSettings(**values)


def plan_regrasp(
    scenario: Scenario,
    on_progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    model: StablePushModel | None = None,
    **overrides,
) -> Plan:
    """Plan stable pushes from the scenario's start to its goal.

    ``overrides`` replace :class:`TRRTSettings` fields (``seed``, ``time_limit``, ...);
    ``on_progress`` receives :class:`Progress` reports; ``should_stop`` cancels.
    """
    t0 = time.perf_counter()
    margin = scenario.spec.planner.margin
    if model is None or model.margin != margin:
        model = StablePushModel(scenario, margin=margin)
    settings = trrt_settings(scenario, **overrides)
    low, high = np.asarray(settings.bounds_low), np.asarray(settings.bounds_high)
    steer = None
    if scenario.spec.planner.steer == "cones":
        steer = MotionCones(model, settings.step).steer
    planner = TRRTStar(
        motion_valid=model.feasible_steps,
        state_valid=grasp_validator(scenario, low, high),
        labels=len(model.pushers),
        settings=settings,
        rest_valid=(
            None
            if scenario.spec.planner.hold_margin is None
            else hold_validator(model, scenario.spec.planner.hold_margin)
        ),
        steer=steer,
    )
    report = on_progress
    if on_progress is not None:

        def report(p: Progress) -> None:
            # The best plan so far, as a plan, for whoever shows it while the search goes on.
            if p.best_path is not None:
                p.best_plan = best_so_far(scenario, model, p, settings)
            on_progress(p)

    result = planner.plan(scenario.start, scenario.goal, report, should_stop)
    return to_plan(scenario, model, result, settings, time.perf_counter() - t0)


def best_so_far(
    scenario: Scenario, model: StablePushModel, p: Progress, settings: TRRTSettings
) -> Plan:
    """The search's best plan at the progress report ``p`` (which carries its path)."""
    poses, labels = p.best_path  # type: ignore[misc]
    pushes = split_pushes(model, poses, labels.tolist(), settings.step)
    final = poses[-1]
    return Plan(
        scenario=scenario.spec,
        start=tuple(scenario.start),
        goal=tuple(scenario.goal),
        found=True,
        reason="searching",
        pushes=pushes,
        switch_overs=max(0, len(pushes) - 1),
        cost=p.best_cost,
        planning_time_s=p.elapsed,
        iterations=p.iteration,
        tree_size=p.nodes,
        seed=settings.seed,
        margin=model.margin,
        final_pose=tuple(float(v) for v in final),
        final_error=pose_error(final, scenario.goal),
        threshold=settings.max_switch_overs,
        threshold_met=max(0, len(pushes) - 1) <= settings.max_switch_overs,
    )


# The planner core's reasons, in the words of this problem.
_REASONS = {
    "invalid goal": "the goal pose does not keep the grasp (finger patch off the object or "
    "too near its edge) or the grasp alone cannot hold the object there"
}
_BLOCKED = {"no motion": "no stable push", "no valid motion": "grasp lost", "stalled": "stalled"}


def blocked(model: StablePushModel, result: TRRTResult, goal: Array) -> Blocked | None:
    """The planner core's :class:`trrt.Blocked` in the words of this problem."""
    b: trrt.Blocked | None = result.blocked
    if b is None:
        return None
    err = pose_error(b.nearest, goal)
    kind = _BLOCKED[b.kind]
    if kind == "no stable push":
        message = "no stable push from the start for any pusher"
    elif kind == "grasp lost":
        message = "every stable push from the start loses the grasp"
    elif result.tree.size == 1:
        message = (
            "the tree never left the start ("
            + ", ".join(n for n, m in zip(model.names, b.moving, strict=True) if m)
            + " can push from there)"
        )
    else:
        message = (
            f"tree stalled {err['position_m'] * 1e3:.1f} mm and "
            f"{math.degrees(err['angle_rad']):.1f} deg from the goal "
            f"(nearest of {result.tree.size} nodes)"
        )
    return Blocked(
        kind=kind,
        message=message,
        nearest_pose=tuple(float(v) for v in b.nearest),
        position_m=err["position_m"],
        angle_rad=err["angle_rad"],
        pushers_moving=[n for n, m in zip(model.names, b.moving, strict=True) if m],
    )


def to_plan(
    scenario: Scenario,
    model: StablePushModel,
    result: TRRTResult,
    settings: TRRTSettings,
    elapsed: float,
) -> Plan:
    history = [
        HistoryPoint(time_s=t, iteration=i, cost=c, switch_overs=sw, nodes=n)
        for t, i, c, sw, n in result.history
    ]
    why = blocked(model, result, scenario.goal)
    reason = _REASONS.get(result.reason, result.reason)
    common = dict(
        scenario=scenario.spec,
        start=tuple(scenario.start),
        goal=tuple(scenario.goal),
        reason=reason if why is None else f"{reason}: {why.message}",
        blocked=why,
        planning_time_s=elapsed,
        iterations=result.iterations,
        tree_size=result.tree.size,
        seed=settings.seed,
        margin=model.margin,
        history=history,
        threshold=settings.max_switch_overs,
    )
    if not result.found:
        return Plan(found=False, **common)
    tree = result.tree
    path, labels = result.path, result.labels
    pushes = split_pushes(model, tree.q[path], labels, settings.step)
    final = tree.q[path[-1]]
    switch_overs = max(0, len(pushes) - 1)
    return Plan(
        found=True,
        pushes=pushes,
        switch_overs=switch_overs,
        threshold_met=switch_overs <= settings.max_switch_overs,
        cost=float(tree.cost[path[-1], labels[-1]]),
        final_pose=tuple(float(v) for v in final),
        final_error=pose_error(final, scenario.goal),
        **common,
    )


def split_pushes(
    model: StablePushModel, poses: Array, labels: list[int], step: float
) -> list[Push]:
    """A path's poses (N, 3), split where the label of the edge into a pose (``labels``,
    N) changes: each run is one push by one pusher."""
    pushes: list[Push] = []
    run: list[int] = [0]
    label = labels[1] if len(labels) > 1 else -1
    for k in range(1, len(poses)):
        lab = labels[k]
        if len(run) > 1 and lab != label:
            pushes.append(_push(model, poses[run], label, step))
            run = [run[-1]]
        label = lab
        run.append(k)
    if len(run) > 1:
        pushes.append(_push(model, poses[run], label, step))
    return pushes


def unit_steps(poses: Array, step: float, rho: float) -> Array:
    """The poses (N, 3) with every edge longer than ``step`` (in the metric) cut into equal
    unit steps: plan files then have the planner's step everywhere, so a replay at one
    step per ``time_step`` moves at the speed the mechanics assumed."""
    out = [poses[0]]
    scale = np.array([1.0, 1.0, rho])
    for a, b in itertools.pairwise(poses):
        n = max(1, math.ceil(float(np.linalg.norm((b - a) * scale)) / step - 1e-9))
        out.extend(a + (k / n) * (b - a) for k in range(1, n))
        out.append(b)  # exactly: the next push starts from this very pose
    return np.asarray(out)


def _push(model: StablePushModel, poses: Array, label: int, step: float) -> Push:
    pusher = model.pushers[label]
    poses = unit_steps(poses, step, model.rho)
    mw = model.motion_wrench(poses[:-1], np.diff(poses, axis=0))
    path = geometry.to_gripper_along(poses, pusher.points)  # (N, k, 2)
    return Push(
        pusher=pusher.name,
        poses=[tuple(q) for q in poses.tolist()],
        pusher_path=[[tuple(p) for p in at] for at in path.tolist()],
        sticking_points=mw.sticking.sum(axis=1).tolist(),
    )
