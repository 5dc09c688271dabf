"""``prepush bench --random``: the goal generator and the report."""

from __future__ import annotations

import json
import math

import numpy as np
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
