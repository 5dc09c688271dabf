"""The anytime phase of T-RRT*: once a plan reaches the goal, lower its switch-overs.

The first plan often alternates pushers many times (steering takes the closest stable
step, and near the goal the pushers that have it alternate). Plans are ranked by their
switch-overs first, so the phase spends a share of its iterations on the best plan
itself: a **push shortcut** grows one pusher's steered push from where one push of the
plan starts towards where a later push ends (through the pushes between), every step
checked as any extension's (a stable push at both ends, the grasp kept) and added to the
tree with RRT*'s optimEdge and rewire, which re-parent the plan's later nodes onto the
new push wherever that is cheaper: a switch-over costs ten unit steps. Half the time the
push merges three (``A B A``: pusher A's push carried through B's, so the two pushes of
one pusher become one), else it spans a random stretch of the plan; its target is the
goal when the stretch ends there.

Like the planner core, this knows nothing of pushing; it asks the core's steering.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from planner.search.trrt import TRRTStar, _Search


def pushes(labels: list[int]) -> list[tuple[int, int, int]]:
    """The pushes of a path whose edge into node k has label ``labels[k]`` (the root's is
    none): (index of the first node, index of the last node, label) of each run of one
    label."""
    runs: list[tuple[int, int, int]] = []
    for k in range(1, len(labels)):
        if runs and labels[k] == runs[-1][2]:
            runs[-1] = (runs[-1][0], k, labels[k])
        else:
            runs.append((k - 1, k, labels[k]))
    return runs


def pick_stretch(rng, runs: list[tuple[int, int, int]]) -> tuple[int, int, int] | None:
    """(first node index, last node index, label) of a stretch of pushes ``a..b``
    (``b > a``) for one pusher to cover; None when the path is one push."""
    if len(runs) < 2:
        return None
    merges = [a for a in range(len(runs) - 2) if runs[a][2] == runs[a + 2][2]]
    if merges and rng.random() < 0.5:
        a = merges[int(rng.integers(len(merges)))]
        b = a + 2
    else:
        a = int(rng.integers(len(runs) - 1))
        b = int(rng.integers(a + 1, len(runs)))
    label = runs[int(rng.integers(a, b + 1))][2]
    return runs[a][0], runs[b][1], label


def push_shortcut(core: TRRTStar, run: _Search, path: list[int], labels: list[int]) -> list[int]:
    """One push shortcut on the best path (``path`` nodes, ``labels`` into each): the
    nodes it added."""
    stretch = pick_stretch(core.rng, pushes(labels))
    if stretch is None:
        return []
    i, j, label = stretch
    core.stats["push_shortcuts"] += 1
    to_goal = j == len(path) - 1
    target = run.goal if to_goal else run.tree.q[path[j]]
    # Towards a node of the plan, stop within a unit step of it: from there rewiring
    # connects the plan's rest where that is cheaper. The transition test is about the
    # distance to the goal, which a stretch of the plan may rightly climb.
    return core._extend_steered(
        run,
        path[i],
        target,
        only=label,
        arrive=0.0 if to_goal else core.s.step,
        transition=False,
    )
