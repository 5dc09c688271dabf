"""Grasp-alone hold experiments: the load at which the unpushed object starts to slide.

Two fingers of friction ``mu``, each pressing a uniform-pressure disc of radius ``R`` with
force ``F``, transmit at most a force ``2 mu F`` (pure force) and at most a torque
``2 (2/3) mu F R`` about the patch centre (pure torque: every point of the disc slides
tangentially to its circle, and the mean radius of a uniform disc is ``2R/3``).

- :func:`gravity_hold_threshold`: the object's weight is the load, the patch centre is at
  the centre of mass; bisect the grip force for the smallest that holds. Closed form:
  ``F = m g / (2 mu)``.
- :func:`torque_hold_threshold`: no gravity, a pure torque about +Y applied at the
  centre of mass, which is the patch centre; bisect the torque for the largest that
  holds. Closed form: ``tau = (4/3) mu F R``.

At each trial the object is held at the start pose while the finger forces build up
(``clamp`` seconds), then released with no pusher; it counts as sliding when it moves more
than ``drop`` metres (or ``turn`` radians) within ``window`` seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.replay.model import TIMESTEP, ReplayModel, build_model
from planner.scenario import Scenario


@dataclass(frozen=True)
class HoldResult:
    threshold: float
    """MuJoCo's threshold: grip force per finger (N) or torque (N m)."""
    closed_form: float
    trials: int

    @property
    def ratio(self) -> float:
        return self.threshold / self.closed_form


def closed_form_hold_force(scenario: Scenario) -> float:
    spec = scenario.spec
    return scenario.mass * spec.gravity / (2.0 * spec.fingers.friction)


def closed_form_hold_torque(scenario: Scenario) -> float:
    f = scenario.spec.fingers
    return 2.0 * (2.0 / 3.0) * f.friction * f.grip_force * f.radius


def object_motion(
    rm: ReplayModel,
    *,
    grip_force: float | None = None,
    torque: float = 0.0,
    window: float = 0.25,
    clamp: float = 0.05,
) -> tuple[float, float]:
    """How far (m) and how much (rad) the unpushed object moves in ``window`` seconds
    after release, under gravity (the model's) and a torque about +Y at its COM."""
    import mujoco

    data = rm.new_data(grip_force=grip_force)
    body = mujoco.mj_name2id(rm.model, mujoco.mjtObj.mjOBJ_BODY, "object")
    start = rm.object_pose(data)
    n_clamp = round(clamp / rm.model.opt.timestep)
    for n in range(n_clamp + round(window / rm.model.opt.timestep)):
        if n < n_clamp:
            data.qpos[rm.object_qpos] = start
            data.qvel[rm.object_qvel] = 0.0
        else:
            data.xfrc_applied[body, 4] = torque
        mujoco.mj_step(rm.model, data)
    q = rm.object_pose(data)
    return float(np.hypot(*(q - start)[:2])), float(abs(q[2] - start[2]))


def _bisect(slides: Callable[[float], bool], lo: float, hi: float, tol: float) -> tuple[float, int]:
    """The boundary between ``slides(lo)`` and not ``slides(hi)``, to ``tol``."""
    trials = 2
    lo_slides = slides(lo)
    if slides(hi) == lo_slides:
        raise RuntimeError(f"no hold threshold between {lo:.4g} and {hi:.4g}")
    while abs(hi - lo) > tol:
        mid = 0.5 * (lo + hi)
        trials += 1
        if slides(mid) == lo_slides:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi), trials


def gravity_hold_threshold(
    scenario: Scenario,
    *,
    pads: str = "scenario",
    rel_tol: float = 0.005,
    drop: float = 2e-4,
    window: float = 0.25,
    timestep: float = TIMESTEP,
) -> HoldResult:
    """Bisect the grip force between a third and three times the closed form for the
    smallest force that holds the object (drop under ``drop`` in ``window`` seconds)."""
    closed = closed_form_hold_force(scenario)
    rm = build_model(scenario, with_pushers=False, timestep=timestep, pads=pads)

    def slides(force: float) -> bool:
        return object_motion(rm, grip_force=force, window=window)[0] > drop

    value, trials = _bisect(slides, closed / 3.0, closed * 3.0, rel_tol * closed)
    return HoldResult(threshold=value, closed_form=closed, trials=trials)


def torque_hold_threshold(
    scenario: Scenario,
    *,
    pads: str = "dense",
    rel_tol: float = 0.005,
    turn: float = math.radians(0.2),
    window: float = 0.25,
    timestep: float = TIMESTEP,
) -> HoldResult:
    """Bisect a pure torque about the centre of mass (no gravity) between a third and
    three times the closed form for the largest that the grasp holds (turn under
    ``turn`` in ``window`` seconds). The scenario's start must put the patch centre at
    the centre of mass, else the torque is not pure about the patch."""
    com = np.asarray(scenario.com) + np.asarray(scenario.start[:2])
    if np.hypot(*(com - np.asarray(scenario.spec.fingers.center))) > 1e-9 or scenario.start[2]:
        raise ValueError("torque_hold_threshold needs the patch centre at the centre of mass")
    closed = closed_form_hold_torque(scenario)
    rm = build_model(scenario, with_pushers=False, timestep=timestep, pads=pads)
    rm.model.opt.gravity[:] = 0.0

    def slides(torque: float) -> bool:
        return object_motion(rm, torque=torque, window=window)[1] > turn

    value, trials = _bisect(slides, closed / 3.0, closed * 3.0, rel_tol * closed)
    return HoldResult(threshold=value, closed_form=closed, trials=trials)
