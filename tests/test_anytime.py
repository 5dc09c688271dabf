"""The anytime phase's choice of what to shortcut (planner/search/anytime.py)."""

from __future__ import annotations

import numpy as np

from planner.search.anytime import pick_stretch, pushes


def test_pushes_are_the_runs_of_one_label_sharing_their_end_nodes():
    # Root (no label), then edges with labels 0 0 1 1 1 0: three pushes.
    assert pushes([-1, 0, 0, 1, 1, 1, 0]) == [(0, 2, 0), (2, 5, 1), (5, 6, 0)]
    assert pushes([-1, 2, 2]) == [(0, 2, 2)]
    assert pushes([-1]) == []


def test_a_stretch_spans_a_switch_over_from_a_push_start_to_a_later_push_end():
    """Every stretch starts where a push starts and ends where a later one ends (so it
    covers at least one switch-over), with a pusher of its own pushes; about half of
    them merge A B A where the plan has one; a plan of one push has none."""
    runs = pushes([-1, 0, 0, 1, 0, 0, 2, 2, 1])  # pushes 0 | 1 | 0 | 2 | 1
    starts = {r[0]: a for a, r in enumerate(runs)}
    ends = {r[1]: b for b, r in enumerate(runs)}
    rng = np.random.default_rng(0)
    merged = 0
    for _ in range(400):
        i, j, label = pick_stretch(rng, runs)
        a, b = starts[i], ends[j]
        assert b > a and label in {runs[c][2] for c in range(a, b + 1)}
        merged += (a, b) == (0, 2)
    assert 0.4 * 400 < merged < 0.75 * 400  # half the draws, plus random stretches
    assert pick_stretch(rng, pushes([-1, 1, 1])) is None
