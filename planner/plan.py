"""A plan is data: the pushes, their poses, and how the planner got there.

A :class:`Plan` writes and reads as JSON and carries its scenario, so a plan file alone is
enough to replay (``prepush verify``) or re-check (:func:`recheck`) it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from planner.mechanics.stable_push import StablePushModel
from planner.scenario import Pose, Scenario, ScenarioSpec

PLAN_VERSION = 1


class Push(BaseModel):
    """One stable push: a single pusher sticks while the object follows ``poses``."""

    model_config = ConfigDict(frozen=True)

    pusher: str
    poses: list[Pose] = Field(description="Object poses (x, z, theta) from start to end.")
    pusher_path: list[list[tuple[float, float]]] = Field(
        description="Per pose, the pusher's contact points in the gripper frame, m."
    )
    sticking_points: list[int] = Field(
        description="Per step (len(poses) - 1), how many finger points stick."
    )

    @property
    def steps(self) -> int:
        return len(self.poses) - 1


class HistoryPoint(BaseModel):
    model_config = ConfigDict(frozen=True)

    time_s: float
    iteration: int
    cost: float
    switch_overs: int
    nodes: int


class Blocked(BaseModel):
    """What kept the search from the goal when the budget ended without a plan."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["no stable push", "grasp lost", "stalled"] = Field(
        description="no stable push from the start for any pusher; every stable push from "
        "the start loses the grasp; or the tree stalled short of the goal"
    )
    message: str
    nearest_pose: Pose = Field(description="The tree's pose nearest the goal.")
    position_m: float = Field(description="Its position error to the goal, m.")
    angle_rad: float = Field(description="Its angle error to the goal, rad.")
    pushers_moving: list[str] = Field(
        description="Pushers with a stable, grasp-keeping step from the start."
    )


class Plan(BaseModel):
    """A pushing strategy for a scenario, or the record that none was found."""

    model_config = ConfigDict(frozen=True)

    version: int = PLAN_VERSION
    scenario: ScenarioSpec
    start: Pose
    goal: Pose
    found: bool
    reason: str = Field("", description="Why planning stopped (goal reached, budget, ...).")
    pushes: list[Push] = []
    switch_overs: int = 0
    cost: float | None = None
    planning_time_s: float = 0.0
    iterations: int = 0
    tree_size: int = 0
    seed: int = 0
    margin: float = 0.0
    final_pose: Pose | None = None
    final_error: dict[str, float] | None = None
    history: list[HistoryPoint] = Field(
        [], description="Each time the best plan improved: when, and its switch-overs and cost."
    )
    threshold: int | None = Field(
        None, description="The switch-over threshold the search ran with (max_switch_overs)."
    )
    threshold_met: bool = Field(
        False,
        description="A plan with at most ``threshold`` switch-overs was found (the search "
        "stops there); a plan above it is still a plan, the best of its budget.",
    )
    blocked: Blocked | None = None

    def poses(self) -> np.ndarray:
        """(N, 3) all object poses of the plan in order, without repeats at switch-overs."""
        out: list[Pose] = []
        for push in self.pushes:
            out.extend(push.poses if not out else push.poses[1:])
        return np.asarray(out if out else [self.start], dtype=float)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.model_dump_json(indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        return cls.model_validate_json(Path(path).read_text())

    def summary(self) -> str:
        if not self.found:
            return (
                f"no plan found ({self.reason}) after {self.planning_time_s:.3f} s, "
                f"{self.iterations} iterations, {self.tree_size} nodes"
            )
        err = self.final_error or {}
        return (
            f"{len(self.pushes)} pushes, {self.switch_overs} switch-overs "
            f"({' -> '.join(p.pusher for p in self.pushes)}), {self.threshold_words()}; "
            f"{self.planning_time_s * 1e3:.1f} ms, {self.iterations} iterations, "
            f"{self.tree_size} nodes; final error {err.get('position_m', 0) * 1e3:.3f} mm, "
            f"{math.degrees(err.get('angle_rad', 0)):.3f} deg"
        )

    @property
    def first_plan_time_s(self) -> float | None:
        """When the search first reached the goal (None: it never did)."""
        return self.history[0].time_s if self.found and self.history else None

    def threshold_words(self) -> str:
        """The switch-overs against the scenario's threshold, in a phrase."""
        limit = self.scenario.planner.max_switch_overs if self.threshold is None else self.threshold
        if self.threshold_met:
            return f"at or under the threshold of {limit}"
        first = self.first_plan_time_s
        since = "" if first is None else f" (first plan after {first * 1e3:.0f} ms)"
        return f"above the threshold of {limit} after {self.planning_time_s:.1f} s{since}"


def pose_error(a, b) -> dict[str, float]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    dtheta = (a[2] - b[2] + math.pi) % (2 * math.pi) - math.pi
    return {"position_m": float(np.hypot(*(a[:2] - b[:2]))), "angle_rad": float(abs(dtheta))}


@dataclass(frozen=True)
class StepCheck:
    push: int
    step: int
    pusher: str
    stable: bool
    grasp_kept: bool
    margin: float
    """Friction fraction to spare at the scenario's friction (NaN unless asked for)."""


def recheck(plan: Plan, margin: float | None = None, with_margins: bool = False) -> list[StepCheck]:
    """Re-check every step of a plan with the mechanics, independently of the planner:
    is each step a stable push by its pusher (with the robustness ``margin``, by default
    the one the plan was made with), and does it keep the grasp? ``with_margins`` also
    reports each step's friction margin at the scenario's friction (slower)."""
    scenario = Scenario(plan.scenario)
    model = StablePushModel(scenario, margin=plan.margin if margin is None else margin)
    index = {name: i for i, name in enumerate(model.names)}
    out = []
    for k, push in enumerate(plan.pushes):
        poses = np.asarray(push.poses, dtype=float)
        for j in range(len(poses) - 1):
            q, dq = poses[j], poses[j + 1] - poses[j]
            i = index[push.pusher]
            stable = bool(model.feasible_steps(q, dq)[0, i])
            out.append(
                StepCheck(
                    push=k,
                    step=j,
                    pusher=push.pusher,
                    stable=stable,
                    grasp_kept=scenario.grasp_maintained(poses[j + 1]),
                    margin=model.check(q, dq).pushers[i].margin if with_margins else math.nan,
                )
            )
    return out


@dataclass(frozen=True)
class RestCheck:
    """A pose where a pusher may leave the object (a switch-over, or the end of the plan):
    the grasp alone must hold it there (``hold_margin``, a friction fraction) ."""

    where: str
    """"switch-over k" or "end"."""
    pose: tuple[float, float, float]
    hold_margin: float


def rest_checks(plan: Plan) -> list[RestCheck]:
    """The grasp-alone hold at every switch-over and at the end of the plan, re-checked with
    the mechanics (independently of the planner)."""
    model = StablePushModel(Scenario(plan.scenario))
    rests = [(f"switch-over {k + 1}", push.poses[-1]) for k, push in enumerate(plan.pushes[:-1])]
    if plan.pushes:
        rests.append(("end", plan.pushes[-1].poses[-1]))
    if not rests:
        return []
    margins = model.hold_margins(np.asarray([q for _, q in rests], dtype=float))
    return [
        RestCheck(where, tuple(float(v) for v in q), float(m))
        for (where, q), m in zip(rests, margins, strict=True)
    ]


def patch_clearance(plan: Plan) -> float:
    """Least distance, m, between the finger patch and the profile's boundary over every
    pose of the plan (negative: the patch overhangs the edge)."""
    scenario = Scenario(plan.scenario)
    f = plan.scenario.fingers
    q = plan.poses()
    if not len(q):
        return math.inf
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    dx, dz = f.center[0] - q[:, 0], f.center[1] - q[:, 1]
    centre = np.stack([c * dx - s * dz, s * dx + c * dz], axis=1)  # R(theta)^T (f - o)
    gap = scenario.polygon.clearance(centre) - f.radius
    return float(np.where(scenario.polygon.contains(centre), gap, -np.inf).min())
