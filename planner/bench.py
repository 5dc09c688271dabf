"""``prepush bench``: the paper's Table II regrasps, N seeded trials each, beside the paper.

Every plan is re-checked step by step (:func:`planner.plan.recheck`) before it counts as a
success; ``--verify`` also replays it in MuJoCo.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field

from planner.mechanics.stable_push import StablePushModel
from planner.plan import Plan, patch_clearance, recheck, rest_checks
from planner.planning import plan_regrasp
from planner.scenario import Scenario, load_scenario

# (built-in scenario, paper's median planning time in s; None: not in Table II)
TABLE_II: list[tuple[str, float | None]] = [
    ("square-prism-offset-low-friction", 2.83),
    ("square-prism-pivot", 1.6),
    ("rectangular-prism-large", 2.54),
    ("t-shape", 0.82),
    ("square-prism-offset-high-friction", None),
]


@dataclass
class Trial:
    seed: int
    found: bool
    rechecked: bool
    time_s: float
    switch_overs: int | None
    tree_size: int
    iterations: int
    pushers: str
    replay: dict | None = None


@dataclass
class Row:
    name: str
    goal: tuple[float, float, float]
    paper_time_s: float | None
    trials: list[Trial] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return sum(t.found and t.rechecked for t in self.trials) / len(self.trials)

    def summary(self) -> dict:
        times = [t.time_s for t in self.trials]
        found = [t for t in self.trials if t.found]
        out = {
            "name": self.name,
            "goal": list(self.goal),
            "trials": len(self.trials),
            "success_rate": self.success_rate,
            "median_time_s": statistics.median(times),
            "max_time_s": max(times),
            "median_switch_overs": (
                statistics.median(t.switch_overs for t in found) if found else None
            ),
            "median_tree_size": statistics.median(t.tree_size for t in self.trials),
            "paper_time_s": self.paper_time_s,
            "strategies": sorted({t.pushers for t in found}),
            "per_trial": [asdict(t) for t in self.trials],
        }
        replays = [t.replay for t in self.trials if t.replay is not None]
        if replays:
            out["replay_passed"] = sum(r.get("verdict") == "passed" for r in replays)
            out["replay_marginal"] = sum(r.get("verdict") == "marginal" for r in replays)
            out["replay_failed"] = sum(r.get("verdict") == "failed" for r in replays)
        return out


def run_trial(
    scenario: Scenario, model: StablePushModel, seed: int, steer: str | None = None
) -> tuple[Trial, Plan]:
    if steer is not None:
        scenario = scenario.with_changes(planner={"steer": steer})
    plan = plan_regrasp(scenario, model=model, seed=seed)
    steps = recheck(plan) if plan.found else []
    ok = plan.found and all(s.stable and s.grasp_kept for s in steps)
    # Where a pusher may leave, the grasp alone holds; the patch keeps its clearance.
    p = scenario.spec.planner
    if ok and p.hold_margin is not None:
        ok = all(r.hold_margin >= p.hold_margin for r in rest_checks(plan))
    ok = ok and patch_clearance(plan) >= p.grasp_clearance - 1e-12
    trial = Trial(
        seed=seed,
        found=plan.found,
        rechecked=ok,
        time_s=plan.planning_time_s,
        switch_overs=plan.switch_overs if plan.found else None,
        tree_size=plan.tree_size,
        iterations=plan.iterations,
        pushers=" > ".join(p.pusher for p in plan.pushes),
    )
    return trial, plan


def _progress(done: int, total: int, label: str) -> None:
    if not sys.stderr.isatty():
        return
    width = 30
    filled = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * filled}{'-' * (width - filled)}] {done}/{total} {label:40s}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run_bench(args: argparse.Namespace) -> int:
    if getattr(args, "random", None) is not None:
        from planner.bench_random import run_random_bench

        return run_random_bench(args)
    names = args.only or [name for name, _ in TABLE_II]
    paper = dict(TABLE_II)
    if args.trials < 1:
        print("prepush bench: error: --trials must be at least 1", file=sys.stderr)
        return 2
    replay_summary = None
    if args.verify:
        from planner.replay import replay_summary
    rows: list[Row] = []
    total = len(names) * args.trials * len(getattr(args, "steer", None) or [None])
    done = 0
    started = time.perf_counter()
    for name in names:
        try:
            scenario = load_scenario(name)
        except (FileNotFoundError, ValueError) as exc:
            print(f"prepush bench: error: {exc}", file=sys.stderr)
            return 2
        model = StablePushModel(scenario, margin=scenario.spec.planner.margin)
        # Several --steer values: each seed with each in turn (side by side), a row each.
        steers = getattr(args, "steer", None) or [None]
        label = {st: name if st is None else f"{name} [{st}]" for st in steers}
        by_steer = {st: Row(label[st], tuple(scenario.spec.goal), paper.get(name)) for st in steers}
        for seed in range(args.trials):
            for steer, row in by_steer.items():
                _progress(done, total, f"{row.name} seed {seed}")
                trial, plan = run_trial(scenario, model, seed, steer)
                if replay_summary is not None:
                    trial.replay = replay_summary(plan)
                row.trials.append(trial)
                done += 1
        rows.extend(by_steer.values())
    _progress(total, total, "done")
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(format_table(rows, verify=args.verify))
    print(
        f"\n{total} plans in {time.perf_counter() - started:.1f} s; peak memory (RSS) "
        f"{peak_rss_mb:.0f} MB. Paper: medians of 10 trials, MATLAB on an i7 at 2.8 GHz."
    )
    if args.json:
        doc = {"regrasps": [r.summary() for r in rows], "peak_rss_mb": peak_rss_mb}
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)
    return 0 if all(r.success_rate == 1.0 for r in rows) else 1


def format_table(rows: list[Row], verify: bool = False) -> str:
    head = (
        f"{'regrasp':42s} {'goal [mm, mm, deg]':>20s} {'success':>8s} {'median':>9s} "
        f"{'max':>9s} {'paper':>7s} {'speed-up':>8s} {'switch':>6s} {'nodes':>6s}"
    )
    if verify:
        head += f"  {'replay (pass/marginal/fail)':>28s}"
    lines = [head, "-" * len(head)]
    for row in rows:
        s = row.summary()
        g = row.goal
        goal = f"{g[0] * 1e3:.0f}, {g[1] * 1e3:.1f}, {math.degrees(g[2]):.0f}"
        paper = f"{row.paper_time_s:.2f}s" if row.paper_time_s else "-"
        ratio = f"{row.paper_time_s / s['median_time_s']:.0f}x" if row.paper_time_s else "-"
        sw = "-" if s["median_switch_overs"] is None else f"{s['median_switch_overs']:g}"
        line = (
            f"{row.name:42s} {goal:>20s} {s['success_rate'] * 100:7.0f}% "
            f"{s['median_time_s'] * 1e3:7.1f}ms {s['max_time_s'] * 1e3:7.0f}ms {paper:>7s} "
            f"{ratio:>8s} {sw:>6s} {s['median_tree_size']:6.0f}"
        )
        if verify:
            line += f"  {s['replay_passed']:>12d}/{s['replay_marginal']}/{s['replay_failed']}"
        lines.append(line)
    return "\n".join(lines)
