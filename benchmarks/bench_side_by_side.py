"""Two (or more) source trees side by side on the random goals, goal by goal.

    git archive <commit> | tar -x -C /tmp/before        # a snapshot of each tree
    .venv/bin/python benchmarks/bench_side_by_side.py /tmp/before /tmp/after \
        [--goals 50] [--only NAME ...]

One long-lived worker process per tree (``PYTHONPATH`` and the working directory set to
the tree, so it plans with that tree's code), one plan at a time: goal k of each scenario
is planned by every tree in turn (the order alternating from goal to goal), so every tree
sees the same machine load, which on a shared machine varies more from minute to minute
than the trees differ. Each goal is planned as ``prepush bench --random`` plans it
(:func:`planner.bench_random.run_random_trial`: seed k, 5 s budget, until the first plan,
re-checked step by step). Printed per scenario and tree: goals planned, first-plan time
median and 95th percentile, processor time median and p95, switch-overs and tree size
medians; then, last tree against the first, the median of the per-goal processor-time
ratios and the ratio of the medians.

``--table2 ROUNDS`` plans the paper's Table II instead: seeds 0-9 of each scenario (as
``prepush bench --trials 10`` plans them, until the scenario's switch-over threshold),
every tree in turn, ROUNDS times; printed per tree, the median over the seeds of each
seed's median time (the row's median, with the machine's minute-to-minute noise averaged
per seed) and of its tree size. Its worker uses only ``load_scenario``,
``StablePushModel`` and ``plan_regrasp``, so it runs trees from before issue 9 (5d6bb92).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

WORKER = """
import sys
from planner.bench import load_models
from planner.bench_random import random_goals, run_random_trial
cache = {}
for line in sys.stdin:
    name, k, count = line.split()
    if name not in cache:
        (sc, model), = load_models([name])
        cache[name] = (sc, model, random_goals(sc, int(count), seed=0))
    sc, model, goals = cache[name]
    t, _ = run_random_trial(sc, model, int(k), goals[int(k)], None, 5.0)
    sw = -1 if t.switch_overs is None else t.switch_overs
    print(t.cpu_s, t.time_s, int(t.planned), sw, t.tree_size, flush=True)
"""

TABLE2_WORKER = """
import sys, time
from planner.mechanics.stable_push import StablePushModel
from planner.planning import plan_regrasp
from planner.scenario import load_scenario
cache = {}
for line in sys.stdin:
    name, seed = line.split()
    if name not in cache:
        sc = load_scenario(name)
        cache[name] = (sc, StablePushModel(sc, margin=sc.spec.planner.margin))
    sc, model = cache[name]
    cpu = time.process_time()
    plan = plan_regrasp(sc, model=model, seed=int(seed))
    print(time.process_time() - cpu, plan.planning_time_s, plan.tree_size, flush=True)
"""


def start_workers(trees: list[str], worker: str) -> list[subprocess.Popen]:
    """One long-lived worker per tree, planning with that tree's code."""
    return [
        subprocess.Popen(
            [sys.executable, "-c", worker],
            cwd=t,
            env={**os.environ, "PYTHONPATH": t},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for t in trees
    ]


def stop_workers(workers: list[subprocess.Popen]) -> None:
    for w in workers:
        w.stdin.close()  # type: ignore[union-attr]
        w.wait()


def ask(worker: subprocess.Popen, line: str) -> list[float]:
    worker.stdin.write(line + "\n")  # type: ignore[union-attr]
    worker.stdin.flush()  # type: ignore[union-attr]
    return [float(x) for x in worker.stdout.readline().split()]  # type: ignore[union-attr]


def table2(trees: list[str], names: list[str], rounds: int) -> None:
    workers = start_workers(trees, TABLE2_WORKER)
    for name in names:
        # rows[tree][seed] = [(cpu, time, nodes), ...] over the rounds
        rows: list[list[list[list[float]]]] = [[[] for _ in range(10)] for _ in trees]
        for r in range(rounds):
            for seed in range(10):
                order = range(len(trees)) if (r + seed) % 2 == 0 else reversed(range(len(trees)))
                for i in order:
                    rows[i][seed].append(ask(workers[i], f"{name} {seed}"))
        medians = []
        for tree, per_seed in zip(trees, rows, strict=True):
            wall = statistics.median(statistics.median(x[1] for x in s) for s in per_seed)
            cpu = statistics.median(statistics.median(x[0] for x in s) for s in per_seed)
            nodes = statistics.median(s[0][2] for s in per_seed)
            medians.append(wall)
            print(
                f"{name:34s} {Path(tree).name:14s} Table II median {wall * 1e3:7.1f} ms"
                f"  cpu {cpu * 1e3:7.1f} ms  nodes {nodes:g}"
            )
        print(f"{'':34s} last / first: {medians[-1] / medians[0]:.3f}", flush=True)
    stop_workers(workers)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trees", nargs="+", help="source trees (each with planner/ inside)")
    parser.add_argument("--goals", type=int, default=50)
    parser.add_argument("--only", nargs="+", default=None, help="built-in scenario names")
    parser.add_argument(
        "--table2", type=int, default=0, metavar="ROUNDS", help="Table II's seeds instead"
    )
    args = parser.parse_args()
    if args.table2 < 0 or not 1 <= args.goals <= 1000:
        parser.error("--table2 ROUNDS must be 0 (off) or more, --goals 1 to 1000")
    trees = [str(Path(t).resolve()) for t in args.trees]
    if args.only is None:
        sys.path.insert(0, trees[-1])
        from planner.scenario import builtin_names

        args.only = builtin_names()
    if args.table2:
        table2(trees, args.only, args.table2)
        return 0
    workers = start_workers(trees, WORKER)
    for name in args.only:
        rows: list[list[list[float]]] = [[] for _ in trees]
        for k in range(args.goals):
            order = range(len(trees)) if k % 2 == 0 else reversed(range(len(trees)))
            for i in order:
                rows[i].append(ask(workers[i], f"{name} {k} {args.goals}"))
        for tree, r in zip(trees, rows, strict=True):
            a = np.array(r)
            cpu, first = a[:, 0] * 1e3, a[:, 1] * 1e3
            print(
                f"{name:34s} {Path(tree).name:14s} planned {int(a[:, 2].sum())}/{len(a)}"
                f"  first med {statistics.median(first):6.1f}"
                f" p95 {np.percentile(first, 95):6.0f} ms"
                f"  cpu med {statistics.median(cpu):6.1f} p95 {np.percentile(cpu, 95):6.0f} ms"
                f"  switch-overs med {statistics.median(a[:, 3]):g}"
                f"  nodes med {statistics.median(a[:, 4]):g}"
            )
        a, b = np.array(rows[0]), np.array(rows[-1])
        print(
            f"{'':34s} last / first: per-goal cpu ratio median "
            f"{statistics.median(b[:, 0] / a[:, 0]):.3f}, cpu medians "
            f"{statistics.median(b[:, 0]) / statistics.median(a[:, 0]):.3f}, first-plan medians "
            f"{statistics.median(b[:, 1]) / statistics.median(a[:, 1]):.3f}",
            flush=True,
        )
    stop_workers(workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
