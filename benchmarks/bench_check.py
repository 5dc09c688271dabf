"""Latency of the stable-push check (paper §V-A: "less than 100 µs in our MATLAB
implementation").

Cases, all on the square prism with the three 0.6-friction pushers (one segment each on
the left, right and bottom sides, five points per segment, 19 finger points):

- ``single sliding``: one ``feasible_pushers(q, dq)`` call for a horizontal side push
  (every finger point slides);
- ``single sticking``: one call for a pure rotation about the finger centre (with the
  ``points`` patch model the centre point sticks, paper Fig. 6/7; the continuous models
  slide everywhere, so for them this is just another sliding check);
- ``batch sliding``: one call with 1000 random all-sliding motions, time per motion;
- ``check sliding`` / ``check sticking``: the full answer ``check(q, dq)`` with per-pusher
  friction margins, for the two single motions.

Each case is timed in several rounds of many calls with ``time.perf_counter``; the table
gives the median per-check time over rounds (and the best round). Run::

    .venv/bin/python benchmarks/bench_check.py [--rounds 7] [--json FILE] [--model M]

``--model disc|ellipsoid|points`` (and ``--rings K``) override the scenario's patch model.

To compare with another version of the mechanics, put its ``planner`` package first on
``PYTHONPATH``; the table header prints the module actually timed.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from planner.mechanics import stable_push
from planner.mechanics.stable_push import StablePushModel
from planner.scenario import load_scenario

# Issue targets, µs per check (None: no target, reported for information).
TARGETS = {
    "single sliding": 20.0,
    "single sticking": 200.0,
    "batch sliding": 2.0,
    "check sliding": None,
    "check sticking": None,
}


def time_case(fn: Callable[[], object], calls: int, per_call: int, rounds: int) -> list[float]:
    """Per-check times (µs) of ``rounds`` rounds of ``calls`` calls; each call does
    ``per_call`` checks."""
    fn()  # warm caches and lazy imports
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / (calls * per_call) * 1e6)
    return out


def cases(model: StablePushModel, batch: int) -> dict[str, tuple[Callable[[], object], int, int]]:
    """name -> (function, calls per round, checks per call)."""
    q = np.zeros(3)
    slide = np.array([1e-3, 0.0, 0.0])
    pivot = np.array([0.0, 0.0, math.radians(1.0)])
    rng = np.random.default_rng(0)
    qs = np.column_stack(
        [
            rng.uniform(-5e-3, 5e-3, batch),
            rng.uniform(-5e-3, 5e-3, batch),
            rng.uniform(-1, 1, batch),
        ]
    )
    dqs = rng.normal(size=(batch, 3)) * np.array([1e-3, 1e-3, 2e-2])
    n_stick = int(model.motion_wrench(qs, dqs).sticking.any(axis=1).sum())
    if n_stick:
        raise RuntimeError(f"the batch should be all sliding, {n_stick} motions stick")
    if not getattr(model, "continuous", False) and not model.motion_wrench(q, pivot).sticking.any():
        raise RuntimeError("the pivot should make the centre point stick")
    return {
        "single sliding": (lambda: model.feasible_pushers(q, slide), 5000, 1),
        "single sticking": (lambda: model.feasible_pushers(q, pivot), 1000, 1),
        "batch sliding": (lambda: model.feasible_pushers(qs, dqs), 50, batch),
        "check sliding": (lambda: model.check(q, slide), 100, 1),
        "check sticking": (lambda: model.check(q, pivot), 20, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="square-prism-offset-high-friction")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--scale", type=float, default=1.0, help="multiply calls per round")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--model", choices=["disc", "ellipsoid", "points"])
    parser.add_argument("--rings", type=int)
    args = parser.parse_args(argv)

    scenario = load_scenario(args.scenario)
    fingers = {k: v for k, v in (("model", args.model), ("rings", args.rings)) if v is not None}
    if fingers:
        scenario = scenario.with_changes(fingers=fingers)
    model = StablePushModel(scenario)
    results = {}
    patch = getattr(scenario.spec.fingers, "model", "points")
    print(
        f"# {stable_push.__file__}  scenario {args.scenario}  patch {patch}, "
        f"{len(model.fingers.points)} points"
    )
    print(f"{'case':<18}{'median µs':>12}{'best µs':>10}{'target µs':>11}  ok")
    for name, (fn, calls, per_call) in cases(model, args.batch).items():
        times = time_case(fn, max(1, int(calls * args.scale)), per_call, args.rounds)
        median, best = statistics.median(times), min(times)
        target = TARGETS[name]
        ok = "-" if target is None else ("yes" if median < target else "NO")
        tgt = "-" if target is None else f"{target:.0f}"
        print(f"{name:<18}{median:12.2f}{best:10.2f}{tgt:>11}  {ok}")
        results[name] = {"median_us": median, "best_us": best, "target_us": target}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"module": stable_push.__file__, "results": results}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
