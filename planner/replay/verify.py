"""``prepush verify PLAN.json [--json] [--switch make|gap] [--gap S] [--release S]
[--pads scenario|dense] [--timestep S] [--drift-tolerance MM DEG]``: replay a plan in
MuJoCo and say whether it holds (:mod:`planner.replay.run` says what each option does).

Exit status: 0 when the replay passes, also when it is "marginal" (the replay holds but the
plan spares less than 10% of some pusher's friction: a warning goes to stderr, and the JSON
says ``"verdict": "marginal"``); 1 when it fails; 2 for bad input (no such file, not JSON,
not a plan, a plan without pushes) or when MuJoCo is not installed.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from pydantic import ValidationError

from planner.plan import Plan


class VerifyInputError(Exception):
    """The plan file cannot be replayed; the message names the problem."""


def load_plan(path: str | Path) -> Plan:
    path = Path(path)
    if not path.exists():
        raise VerifyInputError(f"no such plan file: {path}")
    if path.is_dir():
        raise VerifyInputError(f"{path} is a directory, not a plan file")
    text = path.read_text()
    try:
        json.loads(text)
    except json.JSONDecodeError as exc:
        raise VerifyInputError(f"{path} is not JSON: {exc}") from None
    try:
        plan = Plan.model_validate_json(text)
    except ValidationError as exc:
        fields = "; ".join(
            f"{'.'.join(str(x) for x in e['loc']) or '(document)'}: {e['msg']}"
            for e in exc.errors()[:5]
        )
        raise VerifyInputError(f"{path} is not a plan ({fields})") from None
    if not plan.found or not plan.pushes:
        why = f" (planner: {plan.reason})" if plan.reason else ""
        raise VerifyInputError(f"{path} holds no pushes to replay{why}")
    return plan


def format_report(report) -> str:
    """The human-readable report: one line per push, then the verdict."""
    cfg = report.settings
    lines = [
        f"replay of {report.scenario} in MuJoCo ({report.simulated_s:.2f} s simulated, "
        f"{report.wall_s:.1f} s wall; step {cfg.timestep * 1e3:g} ms, switch-overs: "
        f"{cfg.switch}, pads: {report.pads})"
    ]
    for p in report.pushes:
        e, x = p.end_error, p.max_error
        margin = "-" if p.min_margin is None else f"{p.min_margin:.0%}"
        if p.path_margin is not None:
            margin += f" ({p.path_margin.margin:.0%} between poses)"
        lines.append(
            f"  push {p.index + 1}: {p.pusher:>14s} {p.steps:3d} steps  "
            f"end error {e['position_m'] * 1e3:6.3f} mm {math.degrees(e['angle_rad']):6.3f} deg  "
            f"(max {x['position_m'] * 1e3:.3f} mm {math.degrees(x['angle_rad']):.3f} deg)  "
            f"pusher slip {p.max_slip_m * 1e3:6.3f} mm (landed {p.landing_m * 1e3:.3f} mm along)  "
            f"friction margin {margin}  "
            f"{'ok' if p.passed else 'FAIL: ' + p.reason}"
        )
    for h in [*report.gaps, *([report.release] if report.release else [])]:
        d = h.drift
        then = f", then {h.next_pusher}" if h.next_pusher else ""
        margin = "-" if h.hold_margin is None else f"{h.hold_margin:.0%}"
        lines.append(
            f"  {h.where}: {h.pusher} withdrawn{then}; grasp alone for {h.duration_s:.2f} s: "
            f"drift {d['position_m'] * 1e3:.3f} mm {math.degrees(d['angle_rad']):.3f} deg  "
            f"hold margin {margin}  {'ok' if h.passed else 'FAIL: ' + h.reason}"
        )
    e = report.final_error
    lines.append(
        f"final error {e['position_m'] * 1e3:.3f} mm, {math.degrees(e['angle_rad']):.3f} deg; "
        f"max pusher slip {report.max_pusher_slip_m * 1e3:.3f} mm"
    )
    verdict = report.verdict.upper()
    lines.append(f"{verdict}" + (f": {report.reason}" if report.reason else ""))
    return "\n".join(lines)


def settings_from_args(args):
    """ReplaySettings from ``prepush verify``'s options (absent ones keep the defaults)."""
    from planner.replay.run import ReplaySettings

    names = ("switch", "gap", "release", "pads", "timestep")
    changes = {k: getattr(args, k) for k in names if hasattr(args, k)}
    if getattr(args, "drift_tolerance", None) is not None:
        mm, deg = args.drift_tolerance
        if not (mm > 0 and deg > 0):
            raise ValueError("--drift-tolerance: both tolerances must be positive")
        changes.update(drift_tolerance=mm * 1e-3, drift_angle_tolerance=math.radians(deg))
    return ReplaySettings(**changes)


def verify_main(args) -> int:
    """Entry point of ``prepush verify`` (``args.plan``, ``args.json``)."""
    try:
        plan = load_plan(args.plan)
    except VerifyInputError as exc:
        print(f"prepush verify: error: {exc}", file=sys.stderr)
        return 2
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:
        print(f"prepush verify: error: MuJoCo is not installed ({exc})", file=sys.stderr)
        return 2
    from planner.replay.run import replay_plan

    try:
        report = replay_plan(plan, settings_from_args(args))
    except ValueError as exc:  # bad settings, or a plan naming a pusher its scenario lacks
        print(f"prepush verify: error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "json", False):
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(format_report(report))
    if report.verdict == "marginal":
        print(f"prepush verify: warning: marginal plan: {report.reason}", file=sys.stderr)
    return 0 if report.passed else 1
