"""Independent replay of plans in MuJoCo (``prepush verify``).

MuJoCo is imported lazily inside the functions, so ``planner`` imports without it.
"""

from planner.replay.hold import HoldResult, closed_form_hold_force, gravity_hold_threshold
from planner.replay.model import ReplayModel, build_model, model_xml
from planner.replay.run import (
    PushReport,
    ReplayReport,
    ReplaySettings,
    replay_plan,
    replay_summary,
)
from planner.replay.verify import format_report, load_plan, verify_main

__all__ = [
    "HoldResult",
    "PushReport",
    "ReplayModel",
    "ReplayReport",
    "ReplaySettings",
    "build_model",
    "closed_form_hold_force",
    "format_report",
    "gravity_hold_threshold",
    "load_plan",
    "model_xml",
    "replay_plan",
    "replay_summary",
    "verify_main",
]
