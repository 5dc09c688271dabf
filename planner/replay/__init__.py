"""Independent replay of plans in MuJoCo (``prepush verify``).

MuJoCo is imported lazily inside the functions, so ``planner`` imports without it.
"""

from planner.replay.hold import (
    HoldResult,
    closed_form_hold_force,
    closed_form_hold_torque,
    gravity_hold_threshold,
    torque_hold_threshold,
)
from planner.replay.model import ReplayModel, build_model, model_xml
from planner.replay.run import (
    HoldReport,
    PushReport,
    ReplayReport,
    ReplaySettings,
    replay_plan,
    replay_summary,
)
from planner.replay.verify import format_report, load_plan, verify_main

__all__ = [
    "HoldReport",
    "HoldResult",
    "PushReport",
    "ReplayModel",
    "ReplayReport",
    "ReplaySettings",
    "build_model",
    "closed_form_hold_force",
    "closed_form_hold_torque",
    "format_report",
    "gravity_hold_threshold",
    "load_plan",
    "model_xml",
    "replay_plan",
    "replay_summary",
    "torque_hold_threshold",
    "verify_main",
]
