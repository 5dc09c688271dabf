"""How planning time, tree size and memory grow with the goal's distance and with the number
of pushers.

    .venv/bin/python benchmarks/bench_growth.py [--trials 10] [--json FILE]

Distance: the square prism with 0.6-friction side and bottom pushers, goals (d, 0, 0) and
(d, 0, 5 deg), time to the first plan (from 45 mm on, the finger patch leaves the
100 x 25 mm face). Pushers: the low-friction offset regrasp with 2 to 10 pushers (the
left, bottom and right pushers, then extra bottom and top segments that rarely help).
Memory: the peak traced by tracemalloc over one plan, and the tree's own arrays.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tracemalloc

from planner.planning import plan_regrasp
from planner.scenario import load_scenario


def run(scenario, trials: int) -> dict:
    """Time to the first plan (any number of switch-overs), so that goals compare."""
    times, nodes, found = [], [], 0
    for seed in range(trials):
        plan = plan_regrasp(scenario, seed=seed, max_switch_overs=99)
        times.append(plan.planning_time_s)
        nodes.append(plan.tree_size)
        found += plan.found
    tracemalloc.start()
    plan_regrasp(scenario, seed=0, max_switch_overs=99)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "success_rate": found / trials,
        "median_time_s": statistics.median(times),
        "max_time_s": max(times),
        "median_nodes": statistics.median(nodes),
        "peak_traced_mb": peak / 2**20,
    }


def extra_pushers(count: int) -> list[dict]:
    """Short segments on the bottom and top faces of the 100 x 25 mm prism."""
    out = []
    for k in range(count):
        x0 = -0.045 + 0.012 * (k // 2)
        z = -0.0125 if k % 2 == 0 else 0.0125
        seg = [[x0, z], [x0 + 0.008, z]] if z < 0 else [[x0 + 0.008, z], [x0, z]]
        out.append({"name": f"extra-{k}", "segment": seg, "friction": 0.2})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--json")
    args = parser.parse_args()
    report: dict = {"distance": [], "pushers": []}

    base = load_scenario("square-prism-offset-high-friction")
    print(f"{'goal':>24s} {'success':>8s} {'median':>9s} {'max':>9s} {'nodes':>6s} {'peak':>8s}")
    for d_mm in (5, 10, 20, 30, 40):
        for turn in (False, True):
            theta = math.radians(5) if turn else 0.0
            goal = [d_mm * 1e-3, 0.0, theta]
            r = run(base.with_changes(goal=goal), args.trials)
            r["goal"] = goal
            report["distance"].append(r)
            label = f"({d_mm} mm, 0, {math.degrees(theta):.0f} deg)"
            print(
                f"{label:>24s} {r['success_rate'] * 100:7.0f}% {r['median_time_s'] * 1e3:7.1f}ms"
                f" {r['max_time_s'] * 1e3:7.0f}ms {r['median_nodes']:6.0f}"
                f" {r['peak_traced_mb']:6.1f}MB"
            )

    low = load_scenario("square-prism-offset-low-friction")
    pushers = low.spec.model_dump(mode="json")["pushers"]
    print(
        f"\n{'pushers':>24s} {'success':>8s} {'median':>9s} {'max':>9s} {'nodes':>6s} {'peak':>8s}"
    )
    for n in (2, 3, 5, 7, 10):
        chosen = (pushers[:1] + pushers[2:3]) if n == 2 else pushers + extra_pushers(n - 3)
        r = run(low.with_changes(pushers=chosen), args.trials)
        r["pushers"] = n
        report["pushers"].append(r)
        print(
            f"{n:>24d} {r['success_rate'] * 100:7.0f}% {r['median_time_s'] * 1e3:7.1f}ms"
            f" {r['max_time_s'] * 1e3:7.0f}ms {r['median_nodes']:6.0f}"
            f" {r['peak_traced_mb']:6.1f}MB"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
