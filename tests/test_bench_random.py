"""``prepush bench --random``: the goal generator and the report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import run_prepush

from planner.bench_random import random_goals
from planner.mechanics.stable_push import StablePushModel
from planner.scenario import builtin_names, load_scenario


def test_random_goals_are_seeded_in_reach_and_keep_the_grasp():
    for name in builtin_names():
        s = load_scenario(name)
        goals = random_goals(s, 40, seed=3)
        assert np.array_equal(goals, random_goals(s, 40, seed=3))
        assert not np.array_equal(goals, random_goals(s, 40, seed=4))
        off = goals - s.start
        assert np.all(np.abs(off[:, :2]) <= 0.02) and np.all(np.abs(off[:, 2]) <= math.radians(60))
        assert all(s.grasp_maintained(g) for g in goals)
        assert (StablePushModel(s).hold_margins(goals) > 0).all()
        # Spread over the box, not bunched: both signs of every coordinate occur.
        assert np.all((off > 0).any(axis=0)) and np.all((off < 0).any(axis=0))


def test_bench_random_reports_every_goal(tmp_path):
    out = tmp_path / "r.json"
    run = run_prepush(
        "bench", "--random", "2", "--only", "square-prism-offset-high-friction",
        "--budget", "2", "--json", str(out),
    )  # fmt: skip
    assert run.returncode in (0, 1), run.stderr
    assert "p95" in run.stdout and "square-prism-offset-high-friction" in run.stdout
    (row,) = json.loads(out.read_text())["rows"]
    assert row["goals"] == 2 and len(row["per_goal"]) == 2
    assert row["median_s"] <= row["p95_s"] <= row["max_s"]
    for trial in row["per_goal"]:
        assert trial["planned"] == (trial["switch_overs"] is not None)
        # The scenario's own threshold (0), not an override; the search stops there.
        assert trial["threshold"] == 0
        if trial["threshold_met"]:
            assert trial["switch_overs"] == 0 and trial["reason"] == "goal reached"
        elif trial["planned"]:
            assert trial["planning_time_s"] >= 2 and trial["reason"] == "time limit"
            assert trial["first_switch_overs"] >= trial["switch_overs"] > 0


@pytest.mark.parametrize(
    ("flags", "named", "why"),
    [
        (["--random", "0"], "--random", "1 to 1000"),
        (["--random", "1001"], "--random", "1 to 1000"),
        (["--random", "2", "--budget", "0"], "--budget", "> 0 s"),
        (["--random", "2", "--budget", "nan"], "--budget", "finite"),
        (["--random", "2", "--budget", "1e9"], "--budget", "<= 3600 s"),
        (["--random", "2", "--goal-seed", "-5"], "--goal-seed", ">= 0"),
        (["--trials", "5000"], "--trials", "1 to 1000"),
    ],
)
def test_bench_refuses_bad_flags_naming_them(flags, named, why):
    """Out-of-bounds counts, budgets and seeds get a message naming the flag and the
    bound, exit 2, and no traceback (a negative seed reached numpy's seeding, a huge
    budget was taken)."""
    run = run_prepush("bench", *flags)
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    assert f"error: {named}:" in run.stderr and why in run.stderr, run.stderr
    assert "Traceback" not in run.stderr


def test_bench_random_refuses_more_goals_than_a_scenario_has_room_for(tmp_path):
    """A scenario whose finger patch barely fits has few in-grasp goals: asking for more
    is an error naming --random, not a traceback."""
    doc = load_scenario("square-prism-offset-high-friction").spec.model_dump(mode="json")
    # The 25 mm tall prism and an 11.4 mm patch with 1 mm clearance: 0.1 mm of play in z.
    doc["fingers"]["radius"] = 0.0114
    path = tmp_path / "tight.json"
    path.write_text(json.dumps(doc))
    run = run_prepush("bench", "--random", "1000", "--only", str(path))
    assert run.returncode == 2, (run.returncode, run.stderr)
    assert "error: --random:" in run.stderr and "in-grasp goals" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr
