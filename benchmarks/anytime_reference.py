"""The fewest switch-overs long searches find, to judge the plan at the budget by.

    .venv/bin/python benchmarks/anytime_reference.py [--goals 10] [--budget 20] \
        [--seeds 1000 2000] [--json ref.json]

For each built-in's first ``--goals`` random goals (``prepush bench --random``'s
generator, goal seed 0), plans with each of ``--seeds`` (plus the goal's index, so no
seed is the one ``bench --random`` plans goal k with) for ``--budget`` s, the scenario's
own settings otherwise; printed per goal: the switch-overs of each run's plan and the
fewest. Compare with the plan ``bench --random --json`` returns at its budget.
"""

from __future__ import annotations

import argparse
import json

from planner.bench import load_models
from planner.bench_random import random_goals
from planner.planning import plan_regrasp
from planner.scenario import builtin_names


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=int, default=10)
    parser.add_argument("--budget", type=float, default=20.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 2000])
    parser.add_argument("--only", nargs="+", default=None)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    names = args.only or builtin_names()
    out: dict[str, list[dict]] = {}
    for (scenario, model), name in zip(load_models(names) or [], names, strict=True):
        rows = []
        for k, goal in enumerate(random_goals(scenario, args.goals, seed=0)):
            s = scenario.with_changes(goal=[float(v) for v in goal])
            runs = []
            for seed in args.seeds:
                plan = plan_regrasp(s, model=model, seed=seed + k, time_limit=args.budget)
                runs.append(plan.switch_overs if plan.found else None)
            found = [r for r in runs if r is not None]
            rows.append({"goal": k, "runs": runs, "fewest": min(found) if found else None})
            print(f"{name:34s} goal {k:2d}: {runs} fewest {rows[-1]['fewest']}", flush=True)
        out[name] = rows
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
