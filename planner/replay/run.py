"""Replay a plan in MuJoCo and compare the object's motion with the plan.

Timing (the planner's steps are quasi-dynamic and carry no clock): at cruise each unit step
of a push (``poses[j] -> poses[j+1]``) takes ``step_duration`` seconds (the scenario's
``time_step``, 0.1 s by default, i.e. 10 mm/s for 1 mm steps), moving linearly in
``(x, z, theta)``; each push starts and ends at rest with half-cosine speed ramps of
``ramp`` seconds, so no step sees an impulsive acceleration. Before the first push the grip
settles for ``settle`` seconds (the object held at the start pose for the first half while
the finger forces build up, then free); after each push the pusher dwells at the end pose
for ``dwell`` seconds before the pose error is measured, then it is parked and the next
pusher engages at the next push's first pose. The pushers follow the plan open loop (the
plan's gripper-frame path), exactly as a robot executing the plan would.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from planner.mechanics import geometry
from planner.mechanics.geometry import Array
from planner.plan import Plan, pose_error
from planner.replay.model import TIMESTEP, ReplayModel, build_model
from planner.scenario import Scenario


@dataclass(frozen=True)
class ReplaySettings:
    step_duration: float | None = None
    """Seconds per planner step at cruise speed; the scenario's ``time_step`` if None."""
    ramp: float | None = None
    """Seconds of each half-cosine speed ramp; one step duration if None."""
    settle: float = 0.2
    dwell: float = 0.05
    timestep: float = TIMESTEP
    position_tolerance: float = 5e-4
    """m: largest object position error against the plan that passes."""
    angle_tolerance: float = math.radians(0.5)
    slip_tolerance: float = 5e-5
    """m: largest tangential slip of the pusher on the object, per push, that passes."""
    kink: float = math.radians(3.0)
    """rad: a push comes to rest at every pose where its direction turns more than this."""
    marginal_margin: float = 0.1
    """A passing plan whose steps spare less than this friction fraction is 'marginal'."""
    sample_every: int = 4
    """Simulation steps between samples of slip, pose error and contact forces."""
    model_options: dict = field(default_factory=dict)
    """Extra keyword arguments for :func:`planner.replay.model.model_xml`."""


@dataclass
class PushReport:
    index: int
    pusher: str
    steps: int
    duration_s: float
    end_error: dict[str, float]
    """Object pose against the plan at the end of the push (after the dwell)."""
    max_error: dict[str, float]
    """Largest pose error against the plan during the push."""
    max_slip_m: float
    """Largest tangential slip of any pusher point on the object since the push began."""
    min_margin: float | None
    """Smallest friction fraction the plan's steps spare with this pusher (mechanics)."""
    mean_wrench: tuple[float, float, float]
    """Time-averaged pusher wrench on the object, object frame, about the COM (N, N m)."""
    friction_ratio: float | None
    """|mean tangential force| / mean normal force of the pusher (time averages)."""
    grasp_kept: bool
    passed: bool
    reason: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mean_wrench"] = list(self.mean_wrench)
        return d


@dataclass
class ReplayReport:
    scenario: str
    passed: bool
    verdict: str
    """"passed", "marginal" (passed, but the plan is within ``marginal_margin`` of a
    friction boundary) or "failed"."""
    reason: str
    final_error: dict[str, float]
    max_pusher_slip_m: float
    pushes: list[PushReport]
    final_pose: tuple[float, float, float]
    planned_final_pose: tuple[float, float, float]
    min_margin: float | None
    simulated_s: float
    wall_s: float
    settings: ReplaySettings = field(default_factory=ReplaySettings)

    def to_dict(self) -> dict:
        return {
            "passed": self.passed,
            "verdict": self.verdict,
            "reason": self.reason,
            "scenario": self.scenario,
            "final_error": dict(self.final_error),
            "max_pusher_slip_m": self.max_pusher_slip_m,
            "min_margin": self.min_margin,
            "final_pose": list(self.final_pose),
            "planned_final_pose": list(self.planned_final_pose),
            "simulated_s": self.simulated_s,
            "wall_s": self.wall_s,
            "pushes": [p.to_dict() for p in self.pushes],
            "settings": asdict(self.settings),
        }

    def short(self) -> str:
        """One table cell: verdict, final error and worst slip."""
        e = self.final_error
        word = {"passed": "pass", "marginal": "marginal", "failed": "FAIL"}[self.verdict]
        return (
            f"{word} {e['position_m'] * 1e3:.2f}mm/{math.degrees(e['angle_rad']):.2f}deg "
            f"slip {self.max_pusher_slip_m * 1e3:.3f}mm"
        )


def _ramped(t: float, n: int, speed: float, ramp: float) -> tuple[float, float]:
    """(u, du/dt) for n steps covered from rest to rest at ``speed`` steps/s, with
    half-cosine speed ramps of ``ramp`` seconds at both ends."""
    total = n / speed + ramp

    def up(s: float) -> tuple[float, float]:
        if ramp <= 0:
            return speed * s, speed
        w = math.pi * s / ramp
        return speed * (0.5 * s - math.sin(w) * ramp / (2 * math.pi)), 0.5 * speed * (
            1 - math.cos(w)
        )

    if t <= 0:
        return 0.0, 0.0
    if t >= total:
        return float(n), 0.0
    if t < ramp:
        return up(t)
    if t > total - ramp:
        u, du = up(total - t)
        return n - u, du
    return speed * (t - 0.5 * ramp), speed


class PushProfile:
    """The planned object pose and velocity along one push as a function of time.

    Between poses the object moves linearly in (x, z, theta). The push is cut into runs at
    the poses where the step direction turns by more than ``kink`` radians (in the metric
    (x, z, rho*theta)); each run starts and ends at rest, so a turn never asks for an
    impulsive change of velocity."""

    def __init__(
        self, poses: Array, step_duration: float, ramp: float, rho: float = 1.0, kink: float = 0.05
    ):
        self.poses = np.asarray(poses, dtype=float)
        self.n = len(self.poses) - 1
        self.speed = 1.0 / step_duration  # steps per second at cruise
        steps = np.diff(self.poses, axis=0) * [1.0, 1.0, rho]
        unit = steps / np.maximum(np.linalg.norm(steps, axis=1, keepdims=True), 1e-15)
        turns = np.arccos(np.clip((unit[1:] * unit[:-1]).sum(axis=1), -1.0, 1.0))
        cuts = [0, *(np.flatnonzero(turns > kink) + 1).tolist(), self.n]
        self.runs: list[tuple[int, int, float, float]] = []  # (first step, steps, t0, ramp)
        t0 = 0.0
        for a, b in itertools.pairwise(cuts):
            r = min(ramp, (b - a) * step_duration)
            self.runs.append((a, b - a, t0, r))
            t0 += (b - a) * step_duration + r
        self.duration = t0

    def _progress(self, t: float) -> tuple[float, float]:
        """(u, du/dt): the path parameter in steps and its rate."""
        for first, n, t0, r in reversed(self.runs):
            if t >= t0:
                u, du = _ramped(t - t0, n, self.speed, r)
                return first + u, du
        return 0.0, 0.0

    def at(self, t: float) -> tuple[Array, Array]:
        """The planned pose and velocity at time t."""
        u, du = self._progress(t)
        j = min(int(u), self.n - 1)
        seg = self.poses[j + 1] - self.poses[j]
        return self.poses[j] + (u - j) * seg, seg * du

    def step(self, t: float, dt: float) -> tuple[Array, Array]:
        """The planned pose at t and the secant velocity that reaches the planned pose at
        t + dt in one integration step: the pusher is then exactly where the plan puts it
        after every step, with no teleport the contact solver would not see."""
        q0 = self.at(t)[0]
        return q0, (self.at(t + dt)[0] - q0) / dt


def _pusher_offsets(rm: ReplayModel, data, i: int, q_obj: Array) -> Array:
    """(k, 2) displacement of pusher i's contact points from their nominal places on the
    object, in the object frame (what the pusher slipped plus how far it pressed in)."""
    p = rm.pushers[i]
    qp = np.array(data.qpos[rm.pusher_qpos[i]])
    world = geometry.to_gripper(qp, p.points)
    return geometry.to_object(q_obj, world) - p.points


def _pusher_wrench(rm: ReplayModel, data, i: int, q_obj: Array) -> tuple[Array, float, float]:
    """Pusher i's contact wrench on the object (object frame, about the COM), and its
    normal and tangential force components along the pusher's edge frame."""
    import mujoco

    geoms = rm.pusher_geoms[i]
    p = rm.pushers[i]
    rot = geometry.rotation(q_obj[2])
    com_world = geometry.to_gripper(q_obj, rm.scenario.com[None])[0]
    total = np.zeros(3)
    f6 = np.zeros(6)
    for c in range(data.ncon):
        con = data.contact[c]
        g1, g2 = int(con.geom[0]), int(con.geom[1])
        if g1 not in geoms and g2 not in geoms:
            continue
        mujoco.mj_contactForce(rm.model, data, c, f6)
        f = con.frame.reshape(3, 3).T @ f6[:3]  # force on geom2, world frame
        if g2 in geoms:  # the object is geom1: it feels the opposite
            f = -f
        fxz = np.array([f[0], f[2]])
        r = np.array([con.pos[0], con.pos[2]]) - com_world
        total += [fxz[0], fxz[1], geometry.cross2(r, fxz)]
    f_obj = rot.T @ total[:2]
    return (
        np.array([f_obj[0], f_obj[1], total[2]]),
        float(f_obj @ p.normal),
        float(f_obj @ p.tangent),
    )


def step_margins(scenario: Scenario, poses: Array, pusher: str) -> float | None:
    """Smallest friction fraction to spare over a push's steps (the mechanics' margin)."""
    from planner.mechanics.stable_push import StablePushModel

    model = StablePushModel(scenario)
    i = model.names.index(pusher)
    poses = np.asarray(poses, dtype=float)
    margins = [
        model.check(poses[j], poses[j + 1] - poses[j]).pushers[i].margin
        for j in range(len(poses) - 1)
    ]
    return float(min(margins)) if margins else None


def replay_plan(
    plan: Plan, settings: ReplaySettings | None = None, margins: bool = True
) -> ReplayReport:
    """Replay every push of ``plan`` in MuJoCo (see the module docstring) and report."""
    import mujoco

    t_wall = time.perf_counter()
    cfg = settings or ReplaySettings()
    if not plan.pushes:
        raise ValueError("the plan has no pushes to replay")
    scenario = Scenario(plan.scenario)
    rm = build_model(scenario, timestep=cfg.timestep, **cfg.model_options)
    model = rm.model
    dt = model.opt.timestep
    step_duration = cfg.step_duration or scenario.spec.time_step
    ramp = step_duration if cfg.ramp is None else cfg.ramp
    names = [p.name for p in rm.pushers]
    unknown = sorted({p.pusher for p in plan.pushes} - set(names))
    if unknown:
        raise ValueError(f"the plan uses pushers its scenario does not have: {unknown}")

    q0 = np.asarray(plan.pushes[0].poses[0], dtype=float)
    data = rm.new_data(start=q0)
    first = names.index(plan.pushes[0].pusher)
    rm.place(data, first, q0, np.zeros(3))
    n_settle = round(cfg.settle / dt)
    for n in range(n_settle):
        if n < n_settle // 2:  # hold the object while the finger forces build up
            data.qpos[rm.object_qpos] = q0
            data.qvel[rm.object_qvel] = 0.0
        rm.place(data, first, q0, np.zeros(3))
        mujoco.mj_step(model, data)

    reports: list[PushReport] = []
    unstable = ""
    for k, push in enumerate(plan.pushes):
        i = names.index(push.pusher)
        for j in range(len(names)):
            if j != i:
                rm.park(data, j)
        profile = PushProfile(push.poses, step_duration, ramp, scenario.rho, cfg.kink)
        n_move = math.ceil(profile.duration / dt)
        n_total = n_move + round(cfg.dwell / dt)
        q_act = rm.object_pose(data)
        rm.place(data, i, *profile.at(0.0))
        ref = _pusher_offsets(rm, data, i, q_act) @ rm.pushers[i].tangent
        max_slip = 0.0
        max_err = {"position_m": 0.0, "angle_rad": 0.0}
        grasp_kept = True
        wrench_sum, fn_sum, ft_sum, n_samples = np.zeros(3), 0.0, 0.0, 0
        for n in range(n_total):
            rm.place(data, i, *profile.step(n * dt, dt))
            mujoco.mj_step(model, data)
            if n % cfg.sample_every and n != n_total - 1:
                continue
            q_act = rm.object_pose(data)
            if not np.all(np.isfinite(q_act)):
                unstable = f"push {k + 1}: the simulation diverged"
                break
            err = pose_error(q_act, profile.at((n + 1) * dt)[0])
            for key in max_err:
                max_err[key] = max(max_err[key], err[key])
            tang = _pusher_offsets(rm, data, i, q_act) @ rm.pushers[i].tangent
            max_slip = max(max_slip, float(np.abs(tang - ref).max()))
            if n % (10 * cfg.sample_every) == 0:
                grasp_kept &= scenario.grasp_maintained(q_act)
            w, fn, ft = _pusher_wrench(rm, data, i, q_act)
            wrench_sum += w
            fn_sum += fn
            ft_sum += ft
            n_samples += 1
        q_act = rm.object_pose(data)
        end_err = pose_error(q_act, push.poses[-1])
        grasp_kept &= bool(np.all(np.isfinite(q_act))) and scenario.grasp_maintained(q_act)
        mean_w = wrench_sum / max(n_samples, 1)
        ratio = abs(ft_sum) / fn_sum if fn_sum > 0 else None
        margin = step_margins(scenario, push.poses, push.pusher) if margins else None
        problems = []
        if unstable:
            problems.append("the simulation diverged")
        if max_slip > cfg.slip_tolerance:
            problems.append(
                f"pusher slipped {max_slip * 1e3:.3f} mm (limit {cfg.slip_tolerance * 1e3:.3f})"
            )
        if (
            end_err["position_m"] > cfg.position_tolerance
            or end_err["angle_rad"] > cfg.angle_tolerance
        ):
            problems.append(
                f"object ended {end_err['position_m'] * 1e3:.3f} mm / "
                f"{math.degrees(end_err['angle_rad']):.3f} deg off the plan"
            )
        if not grasp_kept:
            problems.append("the finger patch left the object's profile")
        reports.append(
            PushReport(
                index=k,
                pusher=push.pusher,
                steps=push.steps,
                duration_s=profile.duration,
                end_error=end_err,
                max_error=max_err,
                max_slip_m=max_slip,
                min_margin=margin,
                mean_wrench=tuple(float(v) for v in mean_w),
                friction_ratio=ratio,
                grasp_kept=grasp_kept,
                passed=not problems,
                reason="; ".join(problems),
            )
        )
        if unstable:
            break

    final = rm.object_pose(data)
    planned_final = np.asarray(plan.pushes[-1].poses[-1], dtype=float)
    final_err = pose_error(final, planned_final)
    failed = [r for r in reports if not r.passed]
    passed = not failed and len(reports) == len(plan.pushes)
    push_margins = [r.min_margin for r in reports if r.min_margin is not None]
    min_margin = min(push_margins) if push_margins else None
    if not passed:
        verdict = "failed"
        reason = "; ".join(f"push {r.index + 1} ({r.pusher}): {r.reason}" for r in failed)
        if min_margin is not None and min_margin < cfg.marginal_margin:
            reason += f" (the plan spares only {min_margin:.1%} of the pusher friction)"
    elif min_margin is not None and min_margin < cfg.marginal_margin:
        verdict = "marginal"
        worst = min(reports, key=lambda r: r.min_margin if r.min_margin is not None else 1)
        reason = (
            f"replay holds, but push {worst.index + 1} ({worst.pusher}) spares only "
            f"{min_margin:.1%} of its friction (< {cfg.marginal_margin:.0%})"
        )
    else:
        verdict = "passed"
        reason = ""
    return ReplayReport(
        scenario=scenario.name,
        passed=passed,
        verdict=verdict,
        reason=reason,
        final_error=final_err,
        max_pusher_slip_m=max((r.max_slip_m for r in reports), default=0.0),
        pushes=reports,
        final_pose=tuple(float(v) for v in final),
        planned_final_pose=tuple(float(v) for v in planned_final),
        min_margin=min_margin,
        simulated_s=float(data.time),
        wall_s=time.perf_counter() - t_wall,
        settings=cfg,
    )


def replay_summary(plan: Plan, settings: ReplaySettings | None = None) -> dict:
    """What ``prepush bench --verify`` shows for one plan: the verdict, the final error in
    mm and degrees, the worst pusher slip in mm, the reason, and ``cell`` (one short table
    cell). A plan without pushes gives verdict "none"."""
    if not plan.found or not plan.pushes:
        return {"verdict": "none", "passed": False, "cell": "-", "reason": "no plan"}
    r = replay_plan(plan, settings)
    return {
        "verdict": r.verdict,
        "passed": r.passed,
        "final_error_mm": r.final_error["position_m"] * 1e3,
        "final_error_deg": math.degrees(r.final_error["angle_rad"]),
        "max_slip_mm": r.max_pusher_slip_m * 1e3,
        "reason": r.reason,
        "cell": r.short(),
    }
