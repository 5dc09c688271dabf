"""The anytime curve: switch-overs of the best plan against time, on random goals.

    .venv/bin/python benchmarks/anytime_curve.py [--goals 10] [--budget 5] \
        [--only NAME ...] [--json curve.json] [--plot docs/anytime.png]

Each built-in's first ``--goals`` random goals (``prepush bench --random``'s generator,
goal seed 0) are planned as ``prepush plan NAME --goal ... --seed k --time-limit BUDGET``
plans them: the scenario's own settings, so the search stops at its switch-over
threshold or at the budget. From each plan's history (every improvement of the best
plan) the best plan's switch-overs at a time t are a step function, defined from the
first plan on. Printed per built-in, at a few times: how many goals have a plan, the
median and the largest of their switch-overs, and how many are at or under the
threshold; ``--plot`` draws the median and the 90th percentile per built-in.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from planner.bench import load_models
from planner.bench_random import random_goals
from planner.planning import plan_regrasp
from planner.scenario import builtin_names

TIMES = (0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0)


def curve(history: list[tuple[float, int]], t: float, budget: float) -> float:
    """The best plan's switch-overs at time t (NaN before the first plan). A search that
    met its threshold stopped: its plan stays the answer to the end of the budget."""
    best = np.nan
    for when, sw in history:
        if when <= t + 1e-12:
            best = sw
    return best


def run(names: list[str], goals: int, budget: float) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for (scenario, model), name in zip(load_models(names) or [], names, strict=True):
        rows = []
        for k, goal in enumerate(random_goals(scenario, goals, seed=0)):
            s = scenario.with_changes(goal=[float(v) for v in goal])
            plan = plan_regrasp(s, model=model, seed=k, time_limit=budget)
            rows.append(
                {
                    "goal": k,
                    "threshold": plan.threshold,
                    "history": [(h.time_s, h.switch_overs) for h in plan.history],
                    "planning_time_s": plan.planning_time_s,
                }
            )
            print(
                f"{name:34s} goal {k:2d}: "
                + (" ".join(f"{t:.2f}s:{sw}" for t, sw in rows[-1]["history"]) or "no plan"),
                flush=True,
            )
        out[name] = rows
    return out


def table(results: dict[str, list[dict]], budget: float) -> str:
    times = [t for t in TIMES if t <= budget]
    head = f"{'scenario':34s} " + " ".join(f"{t:>13g}s" for t in times)
    lines = [head, "-" * len(head)]
    for name, rows in results.items():
        cells = []
        for t in times:
            sw = np.array([curve(r["history"], t, budget) for r in rows])
            have = ~np.isnan(sw)
            met = sum(
                1 for r, v in zip(rows, sw, strict=True) if not np.isnan(v) and v <= r["threshold"]
            )
            cell = (
                "-"
                if not have.any()
                else f"{have.sum()}:{np.median(sw[have]):g}/{int(sw[have].max())}/{met}"
            )
            cells.append(f"{cell:>14s}")
        lines.append(f"{name:34s} " + " ".join(cells))
    lines.append(
        "\nper cell: goals with a plan : median / largest switch-overs of the best plan / "
        "plans at or under the threshold"
    )
    return "\n".join(lines)


def plot(results: dict[str, list[dict]], budget: float, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.geomspace(0.005, budget, 200)
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=120)
    for name, rows in results.items():
        sw = np.array([[curve(r["history"], x, budget) for x in t] for r in rows])
        # A goal without a plan yet counts as worse than any plan (it pulls the
        # percentiles up, never down).
        filled = np.where(np.isnan(sw), np.inf, sw)
        # (method "higher": a goal's own count, never a mean of two)
        med = np.percentile(filled, 50, axis=0, method="higher")
        p90 = np.percentile(filled, 90, axis=0, method="higher")
        (line,) = ax.step(t, np.where(np.isinf(med), np.nan, med), where="post", label=name)
        ax.step(
            t, np.where(np.isinf(p90), np.nan, p90), where="post", ls=":", color=line.get_color()
        )
    ax.set_xscale("log")
    ticks = [t for t in TIMES if t <= budget]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel("time since the search started (s)")
    ax.set_ylabel("switch-overs of the best plan")
    ax.set_title(
        f"{len(next(iter(results.values())))} random goals per built-in: "
        "median (solid), 90th percentile (dotted)",
        fontsize=9,
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=int, default=10)
    parser.add_argument("--budget", type=float, default=5.0)
    parser.add_argument("--only", nargs="+", default=None)
    parser.add_argument("--json", metavar="FILE")
    parser.add_argument("--plot", metavar="FILE.png")
    parser.add_argument("--load", metavar="FILE", help="draw from a --json file, no planning")
    args = parser.parse_args()
    started = time.perf_counter()
    if args.load:
        results = json.loads(open(args.load).read())
    else:
        results = run(args.only or builtin_names(), args.goals, args.budget)
    print(table(results, args.budget))
    print(f"\n{time.perf_counter() - started:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f)
    if args.plot:
        plot(results, args.budget, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
