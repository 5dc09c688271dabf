"""Replay a plan in MuJoCo and compare the object's motion with the plan.

Timing (the planner's steps are quasi-dynamic and carry no clock): at cruise each unit step
of a push (``poses[j] -> poses[j+1]``) takes ``step_duration`` seconds (the scenario's
``time_step``, 0.1 s by default, i.e. 10 mm/s for 1 mm steps), moving linearly in
``(x, z, theta)``; each push starts and ends at rest with half-cosine speed ramps of
``ramp`` seconds, so no step sees an impulsive acceleration. Before the first push the grip
settles for ``settle`` seconds (the object held at the start pose for the first half while
the finger forces build up, then free); after each push the pusher dwells at the end pose
for ``dwell`` seconds before the pose error is measured. The pushers follow the plan open
loop (the plan's gripper-frame path), exactly as a robot executing the plan would.

What happens between pushes, and after the last one, is what a robot does too:

- **switch-over**, ``switch="make"`` (the default): the next pusher takes over at the next
  push's first pose in the same control step as the previous one leaves (a hand-over with
  no instant where the grasp holds alone: the schedule the plan is written for).
  ``switch="gap"``: break before make. The previous pusher backs off ``clearance`` along
  its outward normal in ``withdraw`` seconds and leaves; the grasp alone holds the object
  for ``gap`` seconds (counted from the start of the withdrawal); the next pusher then
  arrives from ``clearance`` outside the next push's first pose in ``withdraw`` seconds.
  The drift of the object while the grasp held it alone is reported, and a drift beyond
  ``drift_tolerance`` / ``drift_angle_tolerance`` fails the plan (the replay stops there:
  the rest of the plan starts from a pose it was not planned for).
- **release**: after the last push the pusher withdraws the same way and the grasp alone
  holds the object for ``release`` seconds; the drift is reported and judged by the same
  tolerances (``release=0`` skips it).

The drift is the largest pose change, from the moment the pusher starts to withdraw, over
the grasp-alone window. The default tolerances, 0.2 mm and 0.2 deg, sit far from both
sides: a grasp that holds drifts by a few micrometres and thousandths of a degree in this
model (the contacts' softness and their withdrawal transient), one that cannot hold swings
by millimetres and degrees within a tenth of a second.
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
from planner.replay.model import TIMESTEP, ReplayModel, build_model, resolved_pads
from planner.scenario import Scenario

MIN_TIMESTEP, MAX_TIMESTEP = 2e-5, 1e-3
"""s: the replay's MuJoCo steps (25x the default's work at the finest)."""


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
    switch: str = "make"
    """"make": hand-over in one control step; "gap": break before make (module docstring)."""
    gap: float = 0.5
    """s: how long the grasp alone holds the object at each switch-over with "gap"."""
    release: float = 1.0
    """s: how long the grasp alone holds the object after the last push; 0 skips it."""
    withdraw: float = 0.05
    """s: time a pusher takes to back off (or arrive over) ``clearance``."""
    clearance: float = 1e-3
    """m: how far a pusher backs off along its outward normal before it is parked."""
    drift_tolerance: float = 2e-4
    """m: largest drift of the object while the grasp alone holds it that passes."""
    drift_angle_tolerance: float = math.radians(0.2)
    pads: str = "scenario"
    """Finger pads: "scenario" (its finger points) or "dense" (the physical pad, see
    :func:`planner.replay.model.pad_layout`)."""
    model_options: dict = field(default_factory=dict)
    """Extra keyword arguments for :func:`planner.replay.model.model_xml`."""

    def __post_init__(self):
        if self.switch not in SWITCH_MODES:
            raise ValueError(f"switch must be one of {SWITCH_MODES}, not {self.switch!r}")
        if self.pads not in PAD_MODES:
            raise ValueError(f"pads must be one of {PAD_MODES}, not {self.pads!r}")
        if not MIN_TIMESTEP <= self.timestep <= MAX_TIMESTEP:
            raise ValueError(
                f"timestep must be {MIN_TIMESTEP:g} to {MAX_TIMESTEP:g} s (the contacts' "
                f"2 ms time constant needs steps up to half of it), not {self.timestep:g}"
            )
        for name in ("gap", "release", "withdraw", "clearance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be at least 0")
        if self.switch == "gap" and self.gap < self.withdraw:
            raise ValueError("gap must be at least the withdrawal time")


SWITCH_MODES = ("make", "gap")
PAD_MODES = ("scenario", "dense")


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
    """Largest tangential slip of any pusher point on the object since the pusher first
    pressed on it in this push (it then carries load; see ``landing_m``)."""
    min_margin: float | None
    """Smallest friction fraction the plan's steps spare with this pusher (mechanics)."""
    mean_wrench: tuple[float, float, float]
    """Time-averaged pusher wrench on the object, object frame, about the COM (N, N m)."""
    friction_ratio: float | None
    """|mean tangential force| / mean normal force of the pusher (time averages)."""
    grasp_kept: bool
    passed: bool
    reason: str = ""
    landing_m: float = 0.0
    """How far the pusher's points moved along the object's face before the pusher first
    pressed on it (open loop, the pusher starts at the planned pose: where the object
    rests a little off the plan, it closes the gap while moving along the face). Not slip:
    no load, no friction; its effect on the object is the pose error."""
    path_margin: PathMargin | None = None
    """The mechanics' smallest margin between the planned poses, on the path the replay
    follows (:func:`push_margins`); ``min_margin`` is the same at the planned poses only.
    Reported, and named in the reason of a failing push, not judged: where the mechanics
    put the pusher outside its cone between the poses the object leaves the planned
    motion, and the replay measures by how much."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mean_wrench"] = list(self.mean_wrench)
        return d


@dataclass
class HoldReport:
    """A spell where the grasp alone holds the object: a gap or the release."""

    where: str
    """"release" or "switch-over k" (k from 1)."""
    pusher: str
    """The pusher that withdrew."""
    next_pusher: str | None
    duration_s: float
    drift: dict[str, float]
    """Largest pose change (``position_m``, ``angle_rad``) since the withdrawal began."""
    grasp_kept: bool
    passed: bool
    reason: str = ""
    hold_margin: float | None = None
    """The mechanics' friction fraction to spare holding the object alone at the planned
    pose (:meth:`StablePushModel.grasp_hold`), for comparison; None if not computed."""

    def cell(self) -> str:
        return (
            f"{self.drift['position_m'] * 1e3:.3f}mm/{math.degrees(self.drift['angle_rad']):.3f}deg"
        )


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
    release: HoldReport | None = None
    gaps: list[HoldReport] = field(default_factory=list)
    pads: str = "points"
    """The finger pads replayed: "points" (the scenario's) or "dense" (the physical pad)."""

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
            "pads": self.pads,
            "release": None if self.release is None else asdict(self.release),
            "gaps": [asdict(g) for g in self.gaps],
            "settings": asdict(self.settings),
        }

    def short(self) -> str:
        """One table cell: verdict, final error and worst slip."""
        e = self.final_error
        word = {"passed": "pass", "marginal": "marginal", "failed": "FAIL"}[self.verdict]
        text = (
            f"{word} {e['position_m'] * 1e3:.2f}mm/{math.degrees(e['angle_rad']):.2f}deg "
            f"slip {self.max_pusher_slip_m * 1e3:.3f}mm"
        )
        if self.release is not None:
            text += f" release {self.release.cell()}"
        if self.gaps:
            text += f" gaps {worst_drift(self.gaps, self.settings).cell()}"
        return text


def worst_drift(holds: list[HoldReport], cfg: ReplaySettings) -> HoldReport:
    """The hold whose drift is the largest, each part measured against its tolerance."""
    return max(
        holds,
        key=lambda h: max(
            h.drift["position_m"] / cfg.drift_tolerance,
            h.drift["angle_rad"] / cfg.drift_angle_tolerance,
        ),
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


def hold_margin(scenario: Scenario, q: Array) -> float:
    """The mechanics' friction fraction to spare when the grasp alone holds the object at q."""
    from planner.mechanics.stable_push import StablePushModel

    return float(StablePushModel(scenario).grasp_hold(np.asarray(q, dtype=float)).margin)


PATH_SAMPLES = 10
"""Poses per step at which :func:`push_margins` asks the mechanics (and the step's end)."""


@dataclass(frozen=True)
class PathMargin:
    """The mechanics' margin along the path the replay moves the object on."""

    margin: float
    """Smallest friction fraction to spare (negative: the pusher needs more than it has)."""
    step: int
    """The step (from 0) where it is smallest."""
    fraction: float
    """How far through that step (0 = its planned start pose, 1 = its end)."""


def push_margins(
    scenario: Scenario, poses: Array, pusher: str, samples: int = PATH_SAMPLES
) -> tuple[float | None, PathMargin | None]:
    """The mechanics' smallest friction fraction to spare over a push: at its planned
    poses (each step's motion at its start), and along the path between them (None, None
    for a push without steps).

    The replay (and a robot following the plan) moves the object linearly in (x, z,
    theta) from ``poses[j]`` to ``poses[j+1]``, so every pose ``poses[j] + s (poses[j+1] -
    poses[j])``, s in [0, 1], is pushed with the step's motion. A step that turns the
    object turns the pusher's face against the finger friction (fixed in the gripper
    frame), and the friction it needs changes along the step: by 0.07 of the normal force
    over one 1.8 deg step of the low-friction square (pusher friction 0.2). The planner
    checks s = 0 and s = 1 (:meth:`StablePushModel.feasible_steps`); this samples
    ``samples + 1`` poses a step."""
    from planner.mechanics.stable_push import StablePushModel

    model = StablePushModel(scenario)
    i = model.names.index(pusher)
    poses = np.asarray(poses, dtype=float)
    at_poses: float | None = None
    best: PathMargin | None = None
    for j in range(len(poses) - 1):
        dq = poses[j + 1] - poses[j]
        for s in np.linspace(0.0, 1.0, samples + 1):
            m = float(model.check(poses[j] + s * dq, dq).pushers[i].margin)
            if s == 0.0 and (at_poses is None or m < at_poses):
                at_poses = m
            if best is None or m < best.margin:
                best = PathMargin(m, j, float(s))
    return at_poses, best


def _smooth(u: float) -> float:
    """Half-cosine from 0 to 1 over u in [0, 1]: starts and ends at rest."""
    u = min(max(u, 0.0), 1.0)
    return 0.5 * (1.0 - math.cos(math.pi * u))


def _outward(rm: ReplayModel, i: int, q: Array) -> Array:
    """(3,) unit shift of pusher i's pose (x, z; theta kept) along its outward normal in
    the gripper frame, with the object at q."""
    n = geometry.rotation(q[2]) @ rm.pushers[i].normal
    return np.array([-n[0], -n[1], 0.0])


def _move_pusher(rm: ReplayModel, data, i: int, q_from: Array, q_to: Array, n: int, k: int):
    """Place pusher i for integration step k of n on a half-cosine path from q_from to
    q_to, with the secant velocity that lands on the path's next point."""
    dt = rm.model.opt.timestep
    s0, s1 = _smooth(k / n), _smooth((k + 1) / n)
    rm.place(data, i, q_from + s0 * (q_to - q_from), (s1 - s0) * (q_to - q_from) / dt)


def _grasp_alone(
    rm: ReplayModel,
    data,
    cfg: ReplaySettings,
    leaving: int,
    duration: float,
    where: str,
    next_pusher: str | None = None,
    margin: float | None = None,
) -> HoldReport:
    """Pusher ``leaving`` backs off and is parked; the grasp alone holds the object until
    ``duration`` seconds after the withdrawal began. Measures the drift."""
    import mujoco

    dt = rm.model.opt.timestep
    q_rel = rm.object_pose(data)
    q_p = np.array(data.qpos[rm.pusher_qpos[leaving]])
    q_away = q_p + cfg.clearance * _outward(rm, leaving, q_rel)
    n_withdraw = max(round(cfg.withdraw / dt), 1)
    n_total = max(round(duration / dt), n_withdraw + 1)
    drift = {"position_m": 0.0, "angle_rad": 0.0}
    kept = True
    for n in range(n_total):
        if n < n_withdraw:
            _move_pusher(rm, data, leaving, q_p, q_away, n_withdraw, n)
        else:
            rm.park(data, leaving)
        mujoco.mj_step(rm.model, data)
        if n % cfg.sample_every and n != n_total - 1:
            continue
        q = rm.object_pose(data)
        if not np.all(np.isfinite(q)):
            kept = False
            drift = {"position_m": math.inf, "angle_rad": math.inf}
            break
        err = pose_error(q, q_rel)
        for key in drift:
            drift[key] = max(drift[key], err[key])
        if n % (10 * cfg.sample_every) == 0 or n == n_total - 1:
            kept &= rm.scenario.grasp_maintained(q)
    problems = []
    if drift["position_m"] > cfg.drift_tolerance or drift["angle_rad"] > cfg.drift_angle_tolerance:
        problems.append(
            f"the grasp alone let the object drift {drift['position_m'] * 1e3:.3f} mm / "
            f"{math.degrees(drift['angle_rad']):.3f} deg in {n_total * dt:.2f} s (tolerance "
            f"{cfg.drift_tolerance * 1e3:.3g} mm / {math.degrees(cfg.drift_angle_tolerance):.3g} "
            "deg)"
        )
    if not kept:
        problems.append("the finger patch left the object's profile")
    return HoldReport(
        where=where,
        pusher=rm.pushers[leaving].name,
        next_pusher=next_pusher,
        duration_s=n_total * dt,
        drift=drift,
        grasp_kept=kept,
        passed=not problems,
        reason="; ".join(problems),
        hold_margin=margin,
    )


def _arrive(rm: ReplayModel, data, cfg: ReplaySettings, i: int, q: Array) -> None:
    """Pusher i comes in from ``clearance`` outside the object pose q to touch it there."""
    import mujoco

    n = max(round(cfg.withdraw / rm.model.opt.timestep), 1)
    q = np.asarray(q, dtype=float)
    q_away = q + cfg.clearance * _outward(rm, i, q)
    for k in range(n):
        _move_pusher(rm, data, i, q_away, q, n, k)
        mujoco.mj_step(rm.model, data)


def _settle(rm: ReplayModel, data, cfg: ReplaySettings, i: int, q0: Array) -> None:
    """The grip builds up with the object held at q0 (first half), then lets it go, with
    pusher i already touching it there."""
    import mujoco

    n_settle = round(cfg.settle / rm.model.opt.timestep)
    rm.place(data, i, q0, np.zeros(3))
    for n in range(n_settle):
        if n < n_settle // 2:
            data.qpos[rm.object_qpos] = q0
            data.qvel[rm.object_qvel] = 0.0
        rm.place(data, i, q0, np.zeros(3))
        mujoco.mj_step(rm.model, data)


def _replay_push(
    rm: ReplayModel,
    data,
    cfg: ReplaySettings,
    k: int,
    push,
    i: int,
    step_duration: float,
    ramp: float,
    margins: bool,
) -> PushReport:
    """Pusher i follows one push of the plan open loop, then dwells; the report compares
    the object with the plan and watches the pusher's slip and the grasp."""
    import mujoco

    scenario = rm.scenario
    dt = rm.model.opt.timestep
    profile = PushProfile(push.poses, step_duration, ramp, scenario.rho, cfg.kink)
    n_move = math.ceil(profile.duration / dt)
    n_total = n_move + round(cfg.dwell / dt)
    q_act = rm.object_pose(data)
    rm.place(data, i, *profile.at(0.0))
    start = _pusher_offsets(rm, data, i, q_act) @ rm.pushers[i].tangent
    # Slip is measured from the first sample where the pusher presses on the object.
    touch = 1e-3 * scenario.mass * scenario.spec.gravity
    ref: Array | None = None
    landing = 0.0
    max_slip = 0.0
    max_err = {"position_m": 0.0, "angle_rad": 0.0}
    grasp_kept = True
    diverged = False
    wrench_sum, fn_sum, ft_sum, n_samples = np.zeros(3), 0.0, 0.0, 0
    for n in range(n_total):
        rm.place(data, i, *profile.step(n * dt, dt))
        mujoco.mj_step(rm.model, data)
        if n % cfg.sample_every and n != n_total - 1:
            continue
        q_act = rm.object_pose(data)
        if not np.all(np.isfinite(q_act)):
            diverged = True
            break
        err = pose_error(q_act, profile.at((n + 1) * dt)[0])
        for key in max_err:
            max_err[key] = max(max_err[key], err[key])
        tang = _pusher_offsets(rm, data, i, q_act) @ rm.pushers[i].tangent
        w, fn, ft = _pusher_wrench(rm, data, i, q_act)
        if ref is None and fn > touch:
            ref = tang
            landing = float(np.abs(tang - start).max())
        if ref is not None:
            max_slip = max(max_slip, float(np.abs(tang - ref).max()))
        if n % (10 * cfg.sample_every) == 0:
            grasp_kept &= scenario.grasp_maintained(q_act)
        wrench_sum += w
        fn_sum += fn
        ft_sum += ft
        n_samples += 1
    q_act = rm.object_pose(data)
    end_err = pose_error(q_act, push.poses[-1])
    grasp_kept &= bool(np.all(np.isfinite(q_act))) and scenario.grasp_maintained(q_act)
    problems = []
    if diverged:
        problems.append("the simulation diverged")
    if ref is None:
        problems.append("the pusher never pressed on the object")
    if max_slip > cfg.slip_tolerance:
        problems.append(
            f"pusher slipped {max_slip * 1e3:.3f} mm (limit {cfg.slip_tolerance * 1e3:.3f})"
        )
    if end_err["position_m"] > cfg.position_tolerance or end_err["angle_rad"] > cfg.angle_tolerance:
        problems.append(
            f"object ended {end_err['position_m'] * 1e3:.3f} mm / "
            f"{math.degrees(end_err['angle_rad']):.3f} deg off the plan"
        )
    if not grasp_kept:
        problems.append("the finger patch left the object's profile")
    min_margin, between = (
        push_margins(scenario, push.poses, push.pusher) if margins else (None, None)
    )
    return PushReport(
        index=k,
        pusher=push.pusher,
        steps=push.steps,
        duration_s=profile.duration,
        end_error=end_err,
        max_error=max_err,
        max_slip_m=max_slip,
        min_margin=min_margin,
        path_margin=between,
        mean_wrench=tuple(float(v) for v in wrench_sum / max(n_samples, 1)),
        friction_ratio=abs(ft_sum) / fn_sum if fn_sum > 0 else None,
        grasp_kept=grasp_kept,
        passed=not problems,
        reason="; ".join(problems),
        landing_m=landing,
    )


def _between_poses(pm: PathMargin) -> str:
    """What the mechanics say of a push between its planned poses, in words."""
    where = (
        f"at the end of step {pm.step + 1}"
        if pm.fraction >= 1.0
        else f"{pm.fraction:.0%} through step {pm.step + 1}"
    )
    if pm.margin < 0:
        # -1: the wrench needed is outside the cone whatever the friction (its line of
        # action passes beyond the pusher's ends).
        detail = "no friction would do" if pm.margin <= -1 + 1e-9 else f"margin {pm.margin:.1%}"
        return (
            "leaves its (generalized) friction cone between the planned poses in the plan's "
            f"own mechanics ({detail} {where})"
        )
    return f"spares {pm.margin:.1%} of its friction between the planned poses ({where})"


def _verdict(
    cfg: ReplaySettings, plan: Plan, reports: list[PushReport], holds: list[HoldReport]
) -> tuple[bool, str, str, float | None]:
    """(passed, verdict, reason, smallest friction margin) of a replay."""
    failed = [
        f"push {r.index + 1} ({r.pusher}): {r.reason}"
        + (
            f" (the pusher {_between_poses(r.path_margin)})"
            if r.path_margin is not None
            and r.path_margin.margin < 0
            and (r.min_margin is None or r.min_margin >= 0)
            else ""
        )
        for r in reports
        if not r.passed
    ]
    failed += [f"{h.where} ({h.pusher} withdrawn): {h.reason}" for h in holds if not h.passed]
    if len(reports) < len(plan.pushes) and not failed:
        failed.append(f"only {len(reports)} of {len(plan.pushes)} pushes replayed")
    push_margins = [r.min_margin for r in reports if r.min_margin is not None]
    min_margin = min(push_margins) if push_margins else None
    thin = min_margin is not None and min_margin < cfg.marginal_margin
    if failed:
        reason = "; ".join(failed)
        if thin:
            reason += f" (the plan spares only {min_margin:.1%} of the pusher friction)"
        return False, "failed", reason, min_margin
    warnings = []
    if thin:
        worst = min(reports, key=lambda r: r.min_margin if r.min_margin is not None else 1)
        warnings.append(
            f"push {worst.index + 1} ({worst.pusher}) spares only "
            f"{min_margin:.1%} of its friction (< {cfg.marginal_margin:.0%})"
        )
    warnings += [
        f"the grasp at {h.where} spares only {h.hold_margin:.1%} of its friction "
        f"(< {cfg.marginal_margin:.0%})"
        for h in holds
        if h.hold_margin is not None and h.hold_margin < cfg.marginal_margin
    ]
    if warnings:
        return True, "marginal", "replay holds, but " + "; ".join(warnings), min_margin
    return True, "passed", "", min_margin


def replay_plan(
    plan: Plan, settings: ReplaySettings | None = None, margins: bool = True
) -> ReplayReport:
    """Replay every push of ``plan`` in MuJoCo, the switch-overs and the release as
    ``settings`` say (see the module docstring), and report."""
    t_wall = time.perf_counter()
    cfg = settings or ReplaySettings()
    if not plan.pushes:
        raise ValueError("the plan has no pushes to replay")
    scenario = Scenario(plan.scenario)
    rm = build_model(scenario, timestep=cfg.timestep, pads=cfg.pads, **cfg.model_options)
    step_duration = cfg.step_duration or scenario.spec.time_step
    ramp = step_duration if cfg.ramp is None else cfg.ramp
    names = [p.name for p in rm.pushers]
    unknown = sorted({p.pusher for p in plan.pushes} - set(names))
    if unknown:
        raise ValueError(f"the plan uses pushers its scenario does not have: {unknown}")

    q0 = np.asarray(plan.pushes[0].poses[0], dtype=float)
    data = rm.new_data(start=q0)
    _settle(rm, data, cfg, names.index(plan.pushes[0].pusher), q0)
    reports: list[PushReport] = []
    gaps: list[HoldReport] = []
    for k, push in enumerate(plan.pushes):
        i = names.index(push.pusher)
        if k > 0 and cfg.switch == "gap" and push.pusher != plan.pushes[k - 1].pusher:
            where = f"switch-over {len(gaps) + 1}"
            prev = names.index(plan.pushes[k - 1].pusher)
            margin = hold_margin(scenario, push.poses[0]) if margins else None
            gaps.append(_grasp_alone(rm, data, cfg, prev, cfg.gap, where, push.pusher, margin))
            if not gaps[-1].passed:
                break
            _arrive(rm, data, cfg, i, push.poses[0])
        for j in range(len(names)):
            if j != i:
                rm.park(data, j)
        reports.append(_replay_push(rm, data, cfg, k, push, i, step_duration, ramp, margins))
        if not np.all(np.isfinite(rm.object_pose(data))):
            break
    final = rm.object_pose(data)
    release = None
    if cfg.release > 0 and len(reports) == len(plan.pushes) and reports[-1].grasp_kept:
        last = names.index(plan.pushes[-1].pusher)
        margin = hold_margin(scenario, plan.pushes[-1].poses[-1]) if margins else None
        release = _grasp_alone(rm, data, cfg, last, cfg.release, "release", margin=margin)
    holds = gaps + ([release] if release else [])
    passed, verdict, reason, min_margin = _verdict(cfg, plan, reports, holds)
    planned_final = np.asarray(plan.pushes[-1].poses[-1], dtype=float)
    return ReplayReport(
        scenario=scenario.name,
        passed=passed,
        verdict=verdict,
        reason=reason,
        final_error=pose_error(final, planned_final),
        max_pusher_slip_m=max((r.max_slip_m for r in reports), default=0.0),
        pushes=reports,
        final_pose=tuple(float(v) for v in final),
        planned_final_pose=tuple(float(v) for v in planned_final),
        min_margin=min_margin,
        simulated_s=float(data.time),
        wall_s=time.perf_counter() - t_wall,
        settings=cfg,
        release=release,
        gaps=gaps,
        pads=resolved_pads(scenario.spec.fingers, cfg.pads),
    )


def replay_summary(plan: Plan, settings: ReplaySettings | None = None) -> dict:
    """What ``prepush bench --verify`` shows for one plan: the verdict, the final error in
    mm and degrees, the worst pusher slip in mm, the release drift and the worst gap drift
    (mm, deg; None when there was none), the reason, and ``cell`` (one short table cell).
    A plan without pushes gives verdict "none"."""
    if not plan.found or not plan.pushes:
        return {"verdict": "none", "passed": False, "cell": "-", "reason": "no plan"}
    r = replay_plan(plan, settings)

    def drift(h: HoldReport | None) -> tuple[float, float] | None:
        return (
            None if h is None else (h.drift["position_m"] * 1e3, math.degrees(h.drift["angle_rad"]))
        )

    return {
        "verdict": r.verdict,
        "passed": r.passed,
        "switch": r.settings.switch,
        "pads": r.pads,
        "final_error_mm": r.final_error["position_m"] * 1e3,
        "final_error_deg": math.degrees(r.final_error["angle_rad"]),
        "max_slip_mm": r.max_pusher_slip_m * 1e3,
        "release_drift": drift(r.release),
        "gap_drift": drift(worst_drift(r.gaps, r.settings) if r.gaps else None),
        "gaps": len(r.gaps),
        "reason": r.reason,
        "cell": r.short(),
    }
