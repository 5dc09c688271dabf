"""The scene's outcome in words, and the key to its colours.

The reasons are the planner's (``Plan.reason``; the goal and grasp checks live in the
planner and its mechanics); this module only says them in a sentence with the numbers the
status holds. It never decides feasibility itself.
"""

from __future__ import annotations

from typing import Any

from planner.scenario import Scenario
from server.scene_objects import (
    FRICTION_COLOR,
    GOAL_COLOR,
    GOAL_REFUSED_COLOR,
    GOAL_UNREACHED_COLOR,
    GRAVITY_COLOR,
    NET_FRICTION_COLOR,
    STICK_COLOR,
    pusher_color,
)

BUDGETS = {
    "time limit": "time budget",
    "iteration limit": "iteration budget",
    "node limit": "tree-size budget",
}


def reason_words(status: dict[str, Any], scenario: Scenario) -> str:
    """Why the shown plan ended as it did, as a sentence ('' while planning)."""
    reason = str(status.get("reason") or "")
    state = status.get("state")
    if state in ("planning", "idle", "stopping") or not reason:
        return ""
    if state == "error":
        return reason
    if state == "stopped" and not status.get("found"):
        return "stopped before any plan reached the goal"
    if state == "stopped":
        return stopped_words(status)
    budget, _, blocked = reason.partition(": ")  # the planner's "budget: what blocked it"
    if budget in BUDGETS:
        nodes = status.get("nodes") or 0
        spent = (
            f"{BUDGETS[budget]} spent ({status.get('planning_time_s', 0.0):.2f} s, {nodes} nodes)"
        )
        if not status.get("found"):
            return f"{spent}: {blocked or 'no stable path from the start to the goal'}"
        threshold = status.get("threshold")
        sw = status.get("switch_overs")
        if threshold is not None and sw is not None and sw > threshold:
            return f"{spent} before a plan with ≤ {threshold} switch-overs: the best found has {sw}"
        return spent
    if reason.startswith("first plan"):
        return "the first plan that reached the goal ('Stop at first plan' is on)"
    if reason == "goal reached":
        threshold = status.get("threshold")
        return (
            "reached the goal"
            if threshold is None
            else f"reached the goal with ≤ {threshold} switch-overs"
        )
    return reason  # the planner's own words (goal refused, search blocked, ...)


def stopped_words(status: dict[str, Any]) -> str:
    """Stopped with a plan: it is the best found so far, against the threshold."""
    threshold, sw = status.get("threshold"), status.get("switch_overs")
    if threshold is None or sw is None or sw <= threshold:
        return "stopped: the best plan found so far"
    return f"stopped: the best plan found so far, above the threshold of ≤ {threshold}"


def _switch_overs(n) -> str:
    return f"{n} switch-over" + ("" if n == 1 else "s")


def planning_words(status: dict[str, Any], t: float) -> str:
    """The status while the search runs: before a plan, its size; once it has one, that
    it is shown and what the search goes on for (the switch-over threshold)."""
    nodes = status.get("nodes", 0)
    if status.get("best_cost") is None:
        return f"**planning…** {t:.2f} s, {nodes} nodes"
    sw = status.get("switch_overs")
    threshold = status.get("threshold")
    head = f"**plan found** ({_switch_overs(sw)})"
    if threshold is None or sw is None or sw <= threshold:
        return f"{head}, finishing… {t:.1f} s, {nodes} nodes"
    return f"{head}, still searching for ≤ {threshold} … {t:.1f} s, {nodes} nodes"


def status_line(status: dict[str, Any]) -> str:
    """One markdown line: planning / plan found / no plan and why / stale."""
    state = status.get("state", "idle")
    job = status.get("job", 0)
    why = status.get("reason_text") or ""
    t = status.get("planning_time_s") or 0.0
    if state in ("planning", "stopping"):
        head = planning_words(status, t)
    elif state == "error":
        head = f"⚠ **error**: {why}"
    elif status.get("found"):
        pushes = status.get("pushes") or []
        head = (
            f"✓ **plan found**: {len(pushes)} push{'' if len(pushes) == 1 else 'es'} "
            f"({' → '.join(pushes)}), "
            f"{_switch_overs(status.get('switch_overs'))}, {t * 1e3:.0f} ms"
        )
        if why:
            head += f" — {why}"
    elif state in ("finished", "stopped"):
        head = f"✗ **no plan**: {why or status.get('reason', '')}"
    else:
        head = "**idle**"
    if status.get("stale") and state != "planning":
        todo = "re-planning…" if status.get("replan") else "press Plan to re-plan"
        head = f"**stale**: the settings changed since this outcome ({todo})\n\n" + head
    if status.get("goal_refused"):
        head += (
            f"\n\n⚠ **goal refused** (red ghost): {status['goal_refused']}; "
            "the outcome is for the goal in use (green)"
        )
    hold = status.get("hold") or {}
    weak = [w for w, m in hold.items() if m is not None and m < 0]
    if weak:
        head += f"\n\n⚠ the grasp alone cannot hold the object at the {' and the '.join(weak)}"
    return f"{head} · job {job}"


def _swatch(rgb, label: str, shape: str = "square") -> str:
    r, g, b = rgb
    style = {
        "square": "width:12px;height:12px",
        "line": "width:18px;height:4px",
        "dot": "width:10px;height:10px;border-radius:50%",
    }[shape]
    return (
        f'<div style="display:flex;align-items:center;gap:6px;margin:2px 0">'
        f'<span style="display:inline-block;{style};background:rgb({r},{g},{b})"></span>'
        f"<span>{label}</span></div>"
    )


def key_html(scenario: Scenario) -> str:
    """A key to every colour and arrow kind of the scene, for this scenario's pushers."""
    rows = ['<div style="font-size:0.85em;line-height:1.35">', "<b>pushers</b>"]
    rows += [_swatch(pusher_color(i), n) for i, n in enumerate(scenario.pusher_names)]
    rows += [
        "<b>object</b>",
        _swatch((110, 110, 110), "start pose (outline)", "line"),
        _swatch(GOAL_COLOR, "goal ghost (drag its gizmo)"),
        _swatch(GOAL_UNREACHED_COLOR, "goal not reached in the budget"),
        _swatch(GOAL_REFUSED_COLOR, "goal refused (reason beside it)"),
        _swatch((60, 60, 60), "path of the centre of mass, coloured by pusher", "line"),
        "<b>force arrows (N, to one scale)</b>",
        _swatch((31, 119, 180), "the active pusher's force, its colour", "line"),
        _swatch(FRICTION_COLOR, "finger friction at each sliding point (×4)", "line"),
        _swatch(NET_FRICTION_COLOR, "their sum, at the finger centre", "line"),
        _swatch(GRAVITY_COLOR, "weight m·g at the centre of mass", "line"),
        _swatch(STICK_COLOR, "finger points that stick", "dot"),
        "<b>C-space view (x, z, ρθ)</b>",
        _swatch((31, 119, 180), "tree edges, coloured by pusher; thick: the plan", "line"),
        _swatch((250, 20, 160), "the pose now in the playback", "dot"),
        "<b>wrench view (fx, fz, τy/ρ, N)</b>",
        _swatch((31, 119, 180), "the active pusher's friction cone", "square"),
        _swatch((20, 20, 20), "wrench the push needs (red: outside the cone)", "line"),
        _swatch(STICK_COLOR, "share of the sticking finger points", "line"),
        "</div>",
    ]
    return "".join(rows)
