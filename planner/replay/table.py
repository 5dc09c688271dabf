"""Replay plans of built-in scenarios and print a Markdown table.

``python -m planner.replay.table [--seeds 0 1 2] [--only NAME ...] [--plans FILE ...]``
plans every built-in scenario with ``plan_regrasp`` at each seed (or reads plan files) and
replays each plan in MuJoCo: final error (mm, deg), max pusher slip per push, verdict.
"""

from __future__ import annotations

import argparse
import math

from planner.plan import Plan
from planner.planning import plan_regrasp
from planner.replay.run import replay_plan
from planner.scenario import builtin_names, load_scenario

HEADER = (
    "| plan | pushes | final error | max slip per push (mm) | min margin | verdict | reason |\n"
    "|---|---|---|---|---|---|---|"
)


def row(label: str, plan: Plan) -> str:
    if not plan.found:
        return f"| {label} | no plan ({plan.reason}) | | | | | |"
    r = replay_plan(plan)
    e = r.final_error
    slips = ", ".join(f"{p.pusher} {p.max_slip_m * 1e3:.3f}" for p in r.pushes)
    margin = "-" if r.min_margin is None else f"{r.min_margin:.1%}"
    return (
        f"| {label} | {len(plan.pushes)} | {e['position_m'] * 1e3:.3f} mm / "
        f"{math.degrees(e['angle_rad']):.3f} deg | {slips} | {margin} | {r.verdict} | "
        f"{r.reason} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--only", nargs="*", help="built-in scenario names")
    parser.add_argument("--plans", nargs="*", help="plan files instead of planning")
    args = parser.parse_args(argv)
    print(HEADER, flush=True)
    if args.plans:
        for path in args.plans:
            print(row(path, Plan.load(path)), flush=True)
        return 0
    for name in args.only or builtin_names():
        for seed in args.seeds:
            scenario = load_scenario(name)
            plan = plan_regrasp(scenario, seed=seed)
            print(row(f"{name} seed {seed}", plan), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
