"""How often planning runs to its budget before meeting the switch-over threshold.

    .venv/bin/python benchmarks/bench_tails.py [--seeds 20] [--time-limit 3] [--rate R ...]

For the three regrasps that need switch-overs, plans ``--seeds`` seeds with each
``keep_pusher_rate`` given (the share of random extensions that keep the parent's pusher)
and counts the trials that hit the time limit.
"""

from __future__ import annotations

import argparse
import statistics

from planner.mechanics.stable_push import StablePushModel
from planner.planning import plan_regrasp
from planner.scenario import load_scenario

HARD = ["rectangular-prism-large", "t-shape", "square-prism-offset-low-friction"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--time-limit", type=float, default=3.0)
    parser.add_argument("--rate", type=float, nargs="*", default=[0.0, 0.4])
    args = parser.parse_args()
    for rate in args.rate:
        total = 0
        for name in HARD:
            s = load_scenario(name)
            model = StablePushModel(s, margin=s.spec.planner.margin)
            times = [
                plan_regrasp(
                    s, model=model, seed=seed, time_limit=args.time_limit, keep_pusher_rate=rate
                ).planning_time_s
                for seed in range(args.seeds)
            ]
            tails = sum(t >= 0.97 * args.time_limit for t in times)
            total += tails
            print(
                f"rate {rate:.2f}  {name:34s} budget-bound {tails:2d}/{args.seeds}  "
                f"median {statistics.median(times) * 1e3:7.1f} ms",
                flush=True,
            )
        print(f"rate {rate:.2f}  total budget-bound {total}/{len(HARD) * args.seeds}")


if __name__ == "__main__":
    main()
