"""Would a second tree from the goal help? The random goals the steered planner finds
hardest, planned forwards and, with the same generic core, backwards from the goal.

    .venv/bin/python benchmarks/bench_backward.py [--goals 40] [--hardest 4] [--budget 3]

Per built-in: ``--goals`` random goals of ``prepush bench --random`` (goal seed 0),
planned forwards with steering (the default planner) until the first plan; then the
``--hardest`` of them by processor time are planned, without steering, forwards from the
start and backwards from the goal: a backward step from q to q + dq is valid when the
forward push from q + dq by -dq is a stable push (``feasible_pushers``), and the same
grasp and rest checks apply. A backward search "reaches" the start region (within the
goal tolerances of the start), which is where a bidirectional planner's trees would meet.

Also printed: for the slowest tenth of all forward plans, the share of their nodes grown
after the tree first came within 3 mm and 3 degrees of the goal (the last mile, which a
tree from the goal would take over).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.bench_random import random_goals
from planner.mechanics.stable_push import StablePushModel
from planner.planning import grasp_validator, hold_validator, trrt_settings
from planner.scenario import builtin_names, load_scenario
from planner.search.trrt import TRRTStar


def core(scenario, model, seed, budget, backward, steer=None) -> TRRTStar:
    settings = trrt_settings(scenario, seed=seed, time_limit=budget, max_switch_overs=10**6)
    low, high = np.asarray(settings.bounds_low), np.asarray(settings.bounds_high)

    def backward_valid(q, dq):
        q, dq = np.atleast_2d(q), np.atleast_2d(dq)
        return model.feasible_pushers(q + dq, -dq)

    return TRRTStar(
        backward_valid if backward else model.feasible_pushers,
        grasp_validator(scenario, low, high),
        len(model.pushers),
        settings,
        rest_valid=hold_validator(model, scenario.spec.planner.hold_margin),
        steer=steer,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--goals", type=int, default=40)
    parser.add_argument("--hardest", type=int, default=4)
    parser.add_argument("--budget", type=float, default=3.0)
    args = parser.parse_args()
    from planner.mechanics.motion_cone import MotionCones

    shares = []
    for name in builtin_names():
        s = load_scenario(name)
        model = StablePushModel(s, margin=s.spec.planner.margin)
        runs = []
        for k, goal in enumerate(random_goals(s, args.goals)):
            sk = s.with_changes(goal=[float(v) for v in goal])
            steer = MotionCones(model, trrt_settings(sk).step).steer
            cpu = time.process_time()
            r = core(sk, model, k, 5.0, backward=False, steer=steer).plan(sk.start, sk.goal)
            cpu = time.process_time() - cpu
            q = r.tree.q[: r.tree.size]
            near = np.flatnonzero(
                (np.hypot(*(q[:, :2] - sk.goal[:2]).T) <= 3e-3)
                & (np.abs(q[:, 2] - sk.goal[2]) <= np.radians(3))
            )
            first_near = int(near[0]) if len(near) else r.tree.size
            runs.append((cpu, k, sk, 1.0 - first_near / r.tree.size))
        runs.sort(key=lambda x: x[0], reverse=True)
        shares += [(x[0], x[3]) for x in runs]
        for cpu, k, sk, _ in runs[: args.hardest]:
            line = f"{name:34s} goal {k:2d} steered {cpu * 1e3:6.0f} ms |"
            for backward in (False, True):
                c = core(sk, model, k, args.budget, backward)
                a, b = (sk.goal, sk.start) if backward else (sk.start, sk.goal)
                t = time.process_time()
                r = c.plan(a, b)
                t = time.process_time() - t
                d = float(c.distance(r.tree.q[: r.tree.size], b).min())
                line += (
                    f" {'backward' if backward else 'forward':8s} "
                    f"{'reached' if r.found else 'no     '} {t * 1e3:6.0f} ms "
                    f"{r.tree.size:5d} nodes, nearest {d * 1e3:5.1f} mm |"
                )
            print(line, flush=True)
    tail = sorted(shares, reverse=True)[: max(1, len(shares) // 10)]
    share = np.median([x[1] for x in tail])
    print(f"last-mile share of the nodes of the slowest tenth of forward plans: median {share:.2f}")


if __name__ == "__main__":
    main()
