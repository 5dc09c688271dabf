"""``prepush bench --random N``: N random in-grasp goals per built-in scenario.

The generator, per scenario (seeded by ``--goal-seed`` and the scenario's name, so every
scenario's goals are fixed whatever else runs): draw the goal's offset from the start
uniformly in ``[-20, 20] mm x [-20, 20] mm x [-60, 60] deg``, and keep it only if the
whole finger patch lies inside the profile at the goal, ``planner.grasp_clearance`` clear
of its edges (:func:`planner.scenario.patch_on_profile`), and the grasp alone holds the
object at rest there with ``planner.hold_margin`` (:meth:`StablePushModel.hold_margins`: a
pusher must be able to leave it there); redraw otherwise. Goal k is planned with planner
seed k.

Each goal is planned as ``prepush plan NAME --goal ... --seed k --time-limit BUDGET``
plans it: with the scenario's own planner settings, so until a plan has at most its
``max_switch_overs`` (the threshold that ends the search) or the budget ends
(``--budget``, 5 s). Reported per goal: the time to the first plan (and its
switch-overs), the switch-overs of the plan returned (at the threshold or the budget),
whether the threshold was met. A goal counts as planned when a plan reached the goal
within the budget and every step re-checks as a stable, grasp-keeping push
(:func:`planner.plan.recheck`); ``--verify`` also replays it in MuJoCo. With several
``--steer`` values each goal is planned with each in turn, so a comparison runs side by
side on the same machine load.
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
    """Of the plan returned (at the threshold, or the best at the budget)."""
    tree_size: int
    reason: str
    cpu_s: float
    """Processor time of the whole search (to the threshold or the budget): on a shared
    machine the wall-clock times include waiting for a core, this does not."""
    first_switch_overs: int | None = None
    """Of the first plan."""
    threshold: int | None = None
    threshold_met: bool = False
    planning_time_s: float = 0.0
    """The whole search (to the threshold or the budget)."""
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
    """Goal ``index`` planned as ``prepush plan`` plans it (seed ``index``, the
    scenario's own settings, ``budget`` s)."""
    s = scenario.with_changes(goal=[float(v) for v in goal])
    if steer is not None:
        s = s.with_changes(planner={"steer": steer})
    cpu = time.process_time()
    plan = plan_regrasp(s, model=model, seed=index, time_limit=budget)
    cpu = time.process_time() - cpu
    ok = plan.found and all(st.stable and st.grasp_kept for st in recheck(plan))
    first = plan.first_plan_time_s
    trial = RandomTrial(
        scenario=scenario.name,
        steer=s.spec.planner.steer,
        index=index,
        goal=tuple(float(v) for v in goal),
        planned=ok and first is not None and first <= budget,
        time_s=plan.planning_time_s if first is None else first,
        switch_overs=plan.switch_overs if plan.found else None,
        tree_size=plan.tree_size,
        reason=plan.reason,
        cpu_s=cpu,
        first_switch_overs=plan.history[0].switch_overs if plan.history else None,
        threshold=plan.threshold,
        threshold_met=plan.threshold_met,
        planning_time_s=plan.planning_time_s,
    )
    return trial, plan


def summarise(trials: list[RandomTrial]) -> dict:
    times = sorted(t.time_s for t in trials)
    planned = [t for t in trials if t.planned]

    def median(values: list) -> float | None:
        return statistics.median(values) if values else None

    out = {
        "goals": len(trials),
        "planned": len(planned),
        "median_s": statistics.median(times),
        "p95_s": float(np.percentile(times, 95)),
        "max_s": times[-1],
        "median_cpu_s": statistics.median(t.cpu_s for t in trials),
        "p95_cpu_s": float(np.percentile([t.cpu_s for t in trials], 95)),
        "median_first_switch_overs": median([t.first_switch_overs for t in planned]),
        "max_first_switch_overs": max((t.first_switch_overs for t in planned), default=None),
        "median_switch_overs": median([t.switch_overs for t in planned]),
        "max_switch_overs": max((t.switch_overs for t in planned), default=None),
        "threshold_met": sum(t.threshold_met for t in planned),
        "median_planning_s": statistics.median(t.planning_time_s for t in trials),
        "unplanned": [{"goal": t.goal, "reason": t.reason} for t in trials if not t.planned],
    }
    replays = [t.replay for t in trials if t.replay is not None]
    if replays:
        out["replay_passed"] = sum(r in ("passed", "marginal") for r in replays)
        out["replay_marginal"] = sum(r == "marginal" for r in replays)
    return out


def format_random_table(rows: dict[tuple[str, str], list[RandomTrial]], verify: bool) -> str:
    head = (
        f"{'scenario':34s} {'steer':>6s} {'planned':>9s} {'first med':>9s} {'p95':>9s} "
        f"{'max':>9s} {'sw first':>9s} {'sw end':>7s} {'met':>7s} {'search med':>10s} "
        f"{'cpu med':>9s}"
    )
    if verify:
        head += f"  {'replay passed':>13s}"
    lines = [head, "-" * len(head)]

    def med_max(med, top) -> str:
        return "-" if med is None else f"{med:g}/{top}"

    for (name, steer), trials in rows.items():
        s = summarise(trials)
        line = (
            f"{name:34s} {steer:>6s} {s['planned']:>4d}/{s['goals']:<4d} "
            f"{s['median_s'] * 1e3:7.1f}ms {s['p95_s'] * 1e3:7.0f}ms {s['max_s'] * 1e3:7.0f}ms "
            f"{med_max(s['median_first_switch_overs'], s['max_first_switch_overs']):>9s} "
            f"{med_max(s['median_switch_overs'], s['max_switch_overs']):>7s} "
            f"{s['threshold_met']:>3d}/{s['planned']:<3d} {s['median_planning_s']:9.2f}s "
            f"{s['median_cpu_s'] * 1e3:7.0f}ms"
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
        "the scenarios' own planner settings. first: time to the first plan; sw first / "
        "end: switch-overs of the first plan / of the plan returned (median/max); met: "
        "plans at or under the threshold; search: to the threshold or the budget."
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
