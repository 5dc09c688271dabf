"""prepush's planner: the mechanics of stable prehensile pushing and a T-RRT* planner.

Usable without the server::

    from planner import load_scenario, plan_regrasp, recheck

    scenario = load_scenario("square-prism-offset-low-friction")
    plan = plan_regrasp(scenario, seed=0)
    print(plan.summary())
    assert all(step.stable and step.grasp_kept for step in recheck(plan))
"""

from planner.mechanics.stable_push import PushCheck, StablePushModel, check_push
from planner.plan import Plan, Push, recheck
from planner.planning import plan_regrasp
from planner.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from planner.search.trrt import Progress, TRRTSettings, TRRTStar

__all__ = [
    "Plan",
    "Progress",
    "Push",
    "PushCheck",
    "Scenario",
    "ScenarioError",
    "StablePushModel",
    "TRRTSettings",
    "TRRTStar",
    "check_push",
    "load_scenario",
    "parse_scenario",
    "plan_regrasp",
    "recheck",
]
