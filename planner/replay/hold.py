"""The gravity-hold experiment: the grip force at which the unpushed object starts to slide.

With two fingers of friction ``mu`` squeezing with ``F`` each, Coulomb friction holds the
weight while ``m g <= 2 mu F``; the closed form threshold is ``F = m g / (2 mu)``. The MuJoCo
threshold is found by bisection on the grip force: at each trial force the object is held
at the start pose while the finger forces build up, then released with no pusher, and it
counts as sliding when it drops more than ``drop`` metres within ``window`` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

from planner.replay.model import TIMESTEP, build_model
from planner.scenario import Scenario


@dataclass(frozen=True)
class HoldResult:
    grip_force: float
    """N: MuJoCo's threshold grip force per finger."""
    closed_form: float
    """N: m g / (2 mu)."""
    trials: int

    @property
    def ratio(self) -> float:
        return self.grip_force / self.closed_form


def closed_form_hold_force(scenario: Scenario) -> float:
    spec = scenario.spec
    return scenario.mass * spec.gravity / (2.0 * spec.fingers.friction)


def object_drop(
    scenario: Scenario,
    grip_force: float,
    *,
    window: float = 0.25,
    clamp: float = 0.05,
    model=None,
) -> float:
    """How far (m) the unpushed object drops in ``window`` seconds after release."""
    import mujoco

    rm = model or build_model(scenario, with_pushers=False)
    data = rm.new_data(grip_force=grip_force)
    dt = rm.model.opt.timestep
    start = rm.object_pose(data)
    for n in range(round((clamp + window) / dt)):
        if n < round(clamp / dt):
            data.qpos[rm.object_qpos] = start
            data.qvel[rm.object_qvel] = 0.0
        mujoco.mj_step(rm.model, data)
    return float(start[1] - rm.object_pose(data)[1])


def gravity_hold_threshold(
    scenario: Scenario,
    *,
    rel_tol: float = 0.005,
    drop: float = 2e-4,
    window: float = 0.25,
    timestep: float = TIMESTEP,
) -> HoldResult:
    """Bisect the grip force between a third and three times the closed form for the
    smallest force that holds the object (drop under ``drop`` in ``window`` seconds)."""
    closed = closed_form_hold_force(scenario)
    rm = build_model(scenario, with_pushers=False, timestep=timestep)

    def slides(force: float) -> bool:
        return object_drop(scenario, force, window=window, model=rm) > drop

    lo, hi = closed / 3.0, closed * 3.0
    trials = 2
    if not slides(lo) or slides(hi):
        raise RuntimeError(
            f"no hold threshold between {lo:.3g} N and {hi:.3g} N (closed form {closed:.3g} N)"
        )
    while hi - lo > rel_tol * closed:
        mid = 0.5 * (lo + hi)
        trials += 1
        if slides(mid):
            lo = mid
        else:
            hi = mid
    return HoldResult(grip_force=0.5 * (lo + hi), closed_form=closed, trials=trials)
