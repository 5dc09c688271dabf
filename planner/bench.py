"""``prepush bench``: the paper's Table II regrasps, N seeded trials each, beside the paper.

Every plan is re-checked step by step (:func:`planner.plan.recheck`) and must be at or
under the scenario's switch-over threshold before it counts as a success; ``--verify``
also replays it in MuJoCo.
"""

from __future__ import annotations

import argparse
import functools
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

MAX_TRIALS = 1000
"""--trials: seeds per Table II regrasp at most."""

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
    threshold_met: bool = False
    """The plan has at most the scenario's max_switch_overs (a success needs it)."""
    replay: dict | None = None
    replay_gap: dict | None = None
    """The replay with break-before-make switch-overs (the same as ``replay`` when the
    plan has none)."""


@dataclass
class Row:
    name: str
    goal: tuple[float, float, float]
    paper_time_s: float | None
    trials: list[Trial] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        """Plans at or under the switch-over threshold that re-check (a plan above it,
        the best of the budget, is no Table II success)."""
        ok = sum(t.found and t.rechecked and t.threshold_met for t in self.trials)
        return ok / len(self.trials)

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
        out.update(replay_counts([t.replay for t in self.trials], "replay"))
        out.update(replay_counts([t.replay_gap for t in self.trials], "replay_gap"))
        return out


def replay_counts(replays: list[dict | None], key: str) -> dict:
    """Verdict counts and the largest grasp-alone drifts (mm, deg) over a row's replays."""
    replays = [r for r in replays if r is not None]
    if not replays:
        return {}
    out = {f"{key}_{v}": sum(r.get("verdict") == v for r in replays) for v in VERDICTS}
    for drift in ("release_drift", "gap_drift"):
        seen = [r[drift] for r in replays if r.get(drift) is not None]
        out[f"{key}_max_{drift}"] = (
            [max(d[0] for d in seen), max(d[1] for d in seen)] if seen else None
        )
    return out


VERDICTS = ("passed", "marginal", "failed")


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
        threshold_met=plan.threshold_met,
    )
    return trial, plan


def show_progress(done: int, total: int, label: str) -> None:
    if not sys.stderr.isatty():
        return
    from planner.progress_line import progress_line

    progress_line(done / total, f"{done}/{total} {label:40s}", last=done == total)


def load_models(names: list[str]) -> list[tuple[Scenario, StablePushModel]] | None:
    """Each named scenario and its mechanics with the planner's margin, all loaded before
    any planning; None, after saying why, if one cannot be."""
    out = []
    for name in names:
        try:
            scenario = load_scenario(name)
        except (FileNotFoundError, ValueError) as exc:
            print(f"prepush bench: error: {exc}", file=sys.stderr)
            return None
        out.append((scenario, StablePushModel(scenario, margin=scenario.spec.planner.margin)))
    return out


def run_bench(args: argparse.Namespace) -> int:
    if getattr(args, "random", None) is not None:
        from planner.bench_random import run_random_bench

        return run_random_bench(args)
    names = args.only or [name for name, _ in TABLE_II]
    paper = dict(TABLE_II)
    if not 1 <= args.trials <= MAX_TRIALS:
        print(
            f"prepush bench: error: --trials: must be 1 to {MAX_TRIALS} per regrasp, "
            f"not {args.trials}",
            file=sys.stderr,
        )
        return 2
    verify = None
    if args.verify:
        verify = functools.partial(verify_trial, pads=getattr(args, "pads", "scenario"))
    rows: list[Row] = []
    total = len(names) * args.trials * len(getattr(args, "steer", None) or [None])
    done = 0
    started = time.perf_counter()
    loaded = load_models(names)
    if loaded is None:
        return 2
    for name, (scenario, model) in zip(names, loaded, strict=True):
        # Several --steer values: each seed with each in turn (side by side), a row each.
        steers = getattr(args, "steer", None) or [None]
        label = {st: name if st is None else f"{name} [{st}]" for st in steers}
        by_steer = {st: Row(label[st], tuple(scenario.spec.goal), paper.get(name)) for st in steers}
        for seed in range(args.trials):
            for steer, row in by_steer.items():
                show_progress(done, total, f"{row.name} seed {seed}")
                trial, plan = run_trial(scenario, model, seed, steer)
                if verify is not None:
                    trial.replay, trial.replay_gap = verify(plan)
                row.trials.append(trial)
                done += 1
        rows.extend(by_steer.values())
    show_progress(total, total, "done")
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
    replays_ok = all(
        t.replay is None or (t.replay["passed"] and t.replay_gap["passed"])
        for r in rows
        for t in r.trials
    )
    return 0 if all(r.success_rate == 1.0 for r in rows) and replays_ok else 1


def verify_trial(plan: Plan, pads: str = "scenario") -> tuple[dict, dict]:
    """``--verify``: the replay as planned (hand-overs in one step) and with
    break-before-make switch-overs, both ending with the release."""
    from planner.replay import ReplaySettings, replay_summary

    make = replay_summary(plan, ReplaySettings(pads=pads))
    if not plan.found or plan.switch_overs == 0:
        return make, make
    return make, replay_summary(plan, ReplaySettings(switch="gap", pads=pads))


def format_table(rows: list[Row], verify: bool = False) -> str:
    head = (
        f"{'regrasp':42s} {'goal [mm, mm, deg]':>20s} {'success':>8s} {'median':>9s} "
        f"{'max':>9s} {'paper':>7s} {'speed-up':>8s} {'switch':>6s} {'nodes':>6s}"
    )
    if verify:
        head += (
            f"  {'replay p/m/f':>12s} {'release drift':>15s} {'gap p/m/f':>9s} {'gap drift':>15s}"
        )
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
            line += "  " + verify_cells(s)
        lines.append(line)
    return "\n".join(lines)


def verify_cells(s: dict) -> str:
    """The ``--verify`` columns of one row: verdict counts as planned and with gaps, and
    the largest grasp-alone drift after release and in the gaps (mm/deg)."""

    def counts(key: str) -> str:
        return "/".join(str(s.get(f"{key}_{v}", 0)) for v in VERDICTS)

    def drift(d) -> str:
        return "-" if d is None else f"{d[0]:.3f}/{d[1]:.3f}"

    return (
        f"{counts('replay'):>12s} {drift(s.get('replay_max_release_drift')):>15s} "
        f"{counts('replay_gap'):>9s} {drift(s.get('replay_gap_max_gap_drift')):>15s}"
    )
