"""``prepush bench --random N``: N random in-grasp goals per built-in scenario.

The generator, per scenario (seeded by ``--goal-seed`` and the scenario's name, so every
scenario's goals are fixed whatever else runs): draw the goal's offset from the start
uniformly in ``[-20, 20] mm x [-20, 20] mm x [-60, 60] deg``, and keep it only if the
whole finger patch lies inside the profile at the goal, ``planner.grasp_clearance`` clear
of its edges (:func:`planner.scenario.patch_on_profile`), and the grasp alone holds the
object at rest there with ``planner.hold_margin`` (:meth:`StablePushModel.hold_margins`: a
pusher must be able to leave it there); redraw otherwise. Goal k is planned with planner
seed k.

Each goal is planned until the first plan (any number of switch-overs, as the scene's
"stop at first plan" does) or the budget (``--budget``, 5 s). A goal counts as planned
when a plan is found within the budget and every step re-checks as a stable,
grasp-keeping push (:func:`planner.plan.recheck`); ``--verify`` also replays it in MuJoCo.
With several ``--steer`` values each goal is planned with each in turn, so a comparison
runs side by side on the same machine load.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
import zlib
from dataclasses import asdict, dataclass

import numpy as np
from pydantic import TypeAdapter, ValidationError

from planner.bench import load_models, show_progress
from planner.mechanics.stable_push import StablePushModel
from planner.plan import recheck
from planner.planning import plan_regrasp
from planner.scenario import Scenario, Seed, TimeLimit, builtin_names, patch_on_profile


def random_goals(
    scenario: Scenario,
    count: int,
    seed: int = 0,
    reach: tuple[float, float] = (0.02, math.radians(60.0)),
) -> np.ndarray:
    """(count, 3) goals around the scenario's start, see the module docstring."""
    rng = np.random.default_rng([seed, zlib.crc32(scenario.name.encode())])
    span = np.array([reach[0], reach[0], reach[1]])
    f = scenario.spec.fingers
    centre = np.asarray(f.center, dtype=float)
    model = StablePushModel(scenario)
    # Goals the scenario accepts: the patch clear of the edges, held by the grasp alone.
    radius = f.radius + scenario.spec.planner.grasp_clearance
    least = scenario.spec.planner.hold_margin or 0.0
    out: list[np.ndarray] = []
    for _ in range(1000):
        cand = scenario.start + rng.uniform(-span, span, size=(64, 3))
        cand = cand[patch_on_profile(scenario.polygon, centre, radius, cand)]
        out.extend(cand[model.hold_margins(cand) > least])
        if len(out) >= count:
            return np.asarray(out[:count])
    raise ValueError(f"{scenario.name}: fewer than {count} in-grasp goals within reach")


@dataclass
class RandomTrial:
    scenario: str
    steer: str
    index: int
    goal: tuple[float, float, float]
    planned: bool
    time_s: float
    """Time to the first plan (the planning time when none was found)."""
    switch_overs: int | None
    tree_size: int
    reason: str
    cpu_s: float
    """Processor time of the planning (it stops at the first plan): on a shared machine
    the wall-clock times include waiting for a core, this does not."""
    replay: str | None = None
    replay_reason: str | None = None
    """Why the replay failed (or what makes it marginal); None without --verify."""


def run_random_trial(
    scenario: Scenario,
    model: StablePushModel,
    index: int,
    goal: np.ndarray,
    steer: str | None,
    budget: float,
) -> tuple[RandomTrial, object]:
    s = scenario.with_changes(goal=[float(v) for v in goal])
    if steer is not None:
        s = s.with_changes(planner={"steer": steer})
    cpu = time.process_time()
    plan = plan_regrasp(s, model=model, seed=index, time_limit=budget, max_switch_overs=10**6)
    cpu = time.process_time() - cpu
    ok = plan.found and all(st.stable and st.grasp_kept for st in recheck(plan))
    first = plan.history[0].time_s if plan.found and plan.history else plan.planning_time_s
    trial = RandomTrial(
        scenario=scenario.name,
        steer=s.spec.planner.steer,
        index=index,
        goal=tuple(float(v) for v in goal),
        planned=ok and first <= budget,
        time_s=first,
        switch_overs=plan.switch_overs if plan.found else None,
        tree_size=plan.tree_size,
        reason=plan.reason,
        cpu_s=cpu,
    )
    return trial, plan


def summarise(trials: list[RandomTrial]) -> dict:
    times = sorted(t.time_s for t in trials)
    planned = [t for t in trials if t.planned]
    out = {
        "goals": len(trials),
        "planned": len(planned),
        "median_s": statistics.median(times),
        "p95_s": float(np.percentile(times, 95)),
        "max_s": times[-1],
        "median_cpu_s": statistics.median(t.cpu_s for t in trials),
        "p95_cpu_s": float(np.percentile([t.cpu_s for t in trials], 95)),
        "median_switch_overs": (
            statistics.median(t.switch_overs for t in planned) if planned else None
        ),
        "max_switch_overs": max((t.switch_overs for t in planned), default=None),
        "unplanned": [{"goal": t.goal, "reason": t.reason} for t in trials if not t.planned],
    }
    replays = [t.replay for t in trials if t.replay is not None]
    if replays:
        out["replay_passed"] = sum(r in ("passed", "marginal") for r in replays)
        out["replay_marginal"] = sum(r == "marginal" for r in replays)
    return out


def format_random_table(rows: dict[tuple[str, str], list[RandomTrial]], verify: bool) -> str:
    head = (
        f"{'scenario':34s} {'steer':>6s} {'planned':>9s} {'median':>9s} {'p95':>9s} "
        f"{'max':>9s} {'cpu med':>9s} {'cpu p95':>9s} {'switch med/max':>15s}"
    )
    if verify:
        head += f"  {'replay passed':>13s}"
    lines = [head, "-" * len(head)]
    for (name, steer), trials in rows.items():
        s = summarise(trials)
        sw = (
            "-"
            if s["median_switch_overs"] is None
            else (f"{s['median_switch_overs']:g}/{s['max_switch_overs']}")
        )
        line = (
            f"{name:34s} {steer:>6s} {s['planned']:>4d}/{s['goals']:<4d} "
            f"{s['median_s'] * 1e3:7.1f}ms {s['p95_s'] * 1e3:7.0f}ms {s['max_s'] * 1e3:7.0f}ms "
            f"{s['median_cpu_s'] * 1e3:7.1f}ms {s['p95_cpu_s'] * 1e3:7.0f}ms {sw:>15s}"
        )
        if verify:
            line += f"  {s.get('replay_passed', 0):>7d}/{s['planned']}"
        lines.append(line)
    return "\n".join(lines)


MAX_GOALS = 1000
"""--random: goals per scenario at most."""


def bad_arguments(args: argparse.Namespace) -> str | None:
    """What is wrong with ``--random``, ``--budget`` or ``--goal-seed``, naming the flag
    (the budget and the seed by the scenario's own bounds on a plan's time limit and
    seed), or None."""
    if not 1 <= args.random <= MAX_GOALS:
        return f"--random: must be 1 to {MAX_GOALS} goals per scenario, not {args.random}"
    checks = (("--budget", TimeLimit, args.budget), ("--goal-seed", Seed, args.goal_seed))
    for flag, kind, value in checks:
        try:
            TypeAdapter(kind).validate_python(value)
        except ValidationError as e:
            return f"{flag}: {e.errors()[0]['msg'].removeprefix('Value error, ')}, not {value}"
    return None


def run_random_bench(args: argparse.Namespace) -> int:
    problem = bad_arguments(args)
    if problem is not None:
        print(f"prepush bench: error: {problem}", file=sys.stderr)
        return 2
    names = args.only or builtin_names()
    steers = args.steer or [None]
    replay_summary = None
    if args.verify:
        from planner.replay import ReplaySettings, replay_summary

        replay_settings = ReplaySettings(pads=getattr(args, "pads", "scenario"))
    rows: dict[tuple[str, str], list[RandomTrial]] = {}
    started = time.perf_counter()
    total = len(names) * args.random * len(steers)
    done = 0
    loaded = load_models(names)
    if loaded is None:
        return 2
    try:
        goals = [random_goals(sc, args.random, seed=args.goal_seed) for sc, _ in loaded]
    except ValueError as e:  # a scenario with too little in-grasp room for that many
        print(f"prepush bench: error: --random: {e}", file=sys.stderr)
        return 2
    for name, (scenario, model), todo in zip(names, loaded, goals, strict=True):
        for k, goal in enumerate(todo):
            for steer in steers:
                show_progress(done, total, f"{name} goal {k} {steer or ''}")
                trial, plan = run_random_trial(scenario, model, k, goal, steer, args.budget)
                if replay_summary is not None and trial.planned:
                    summary = replay_summary(plan, replay_settings)
                    trial.replay, trial.replay_reason = summary["verdict"], summary["reason"]
                rows.setdefault((name, trial.steer), []).append(trial)
                done += 1
    show_progress(total, total, "done")
    print(format_random_table(rows, verify=args.verify))
    print(
        f"\n{total} plans in {time.perf_counter() - started:.1f} s; goals within "
        f"+-20 mm, +-60 deg of the start (goal seed {args.goal_seed}), budget {args.budget} s, "
        "time to the first plan."
    )
    if args.json:
        doc = {
            "budget_s": args.budget,
            "goal_seed": args.goal_seed,
            "rows": [
                {"scenario": n, "steer": st, **summarise(t), "per_goal": [asdict(x) for x in t]}
                for (n, st), t in rows.items()
            ],
        }
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)
    return 0 if all(all(t.planned for t in ts) for ts in rows.values()) else 1
