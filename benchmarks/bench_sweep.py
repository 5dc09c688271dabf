"""Sweep throughput (plans per second) on the Dask engine: 1 and 2 workers, embedded
(``LocalCluster``) and external (``dask scheduler`` + ``dask worker`` processes on
loopback), side by side in one run.

    .venv/bin/python benchmarks/bench_sweep.py [--plans 60] [--rounds 2] [--json FILE]

Each configuration plans the same ``--plans`` quick plans (a 5 mm slide of the
high-friction square over a grid of pusher frictions, fixed seeds, an iteration budget),
``--rounds`` times, alternating configurations; the figure is plans / wall time from
the first submit to the last result (cluster start-up excluded), and the median planning
time per plan beside it (how much the machine let the planner run). The embedded workers
run at niceness ``PREPUSH_WORKER_NICE``, 0 here unless set (``prepush serve`` uses 5), so
that both kinds of cluster compete for the CPU alike.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_engine_cluster import dask_cluster

from planner.scenario import load_scenario
from server.engine import Engine
from server.sweep import Sweep, run_sweep

QUICK = "square-prism-offset-high-friction"


def _sweep(plans: int) -> Sweep:
    trials = max(1, plans // 5)
    return Sweep(
        grid={"pusher_friction": [0.5, 0.6, 0.7, 0.8, 0.9]},
        goals=[[0.005, 0.0, 0.0]],
        trials=trials,
        seed=11,
        common={"time_limit": 30.0, "max_iterations": 400},
    )


@contextlib.contextmanager
def external(workers: int, log_dir: Path):
    """``dask scheduler`` and ``workers`` ``dask worker`` processes (the test's cluster)."""
    with (
        dask_cluster(log_dir, workers=workers) as cluster,
        contextlib.closing(Engine.start(cluster.address)) as engine,
    ):
        yield engine


def run_once(engine: Engine, sweep: Sweep) -> tuple[float, float]:
    scenario = load_scenario(QUICK)
    t0 = time.perf_counter()
    rows = run_sweep(scenario, sweep, engine)
    wall = time.perf_counter() - t0
    assert all(r["status"] == "done" for r in rows), [r["status"] for r in rows]
    return len(rows) / wall, statistics.median(r["planning_time_s"] for r in rows)


def main() -> int:
    os.environ.setdefault("PREPUSH_WORKER_NICE", "0")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    sweep = _sweep(args.plans)
    results: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        engines = {}
        for n in (1, 2):
            engines[f"embedded, {n} worker(s)"] = stack.enter_context(
                contextlib.closing(Engine.start(workers=n))
            )
            log_dir = Path(tmp) / f"ext{n}"
            log_dir.mkdir()
            engines[f"external, {n} worker(s)"] = stack.enter_context(external(n, log_dir))
        for engine in engines.values():  # warm every worker once
            run_once(engine, _sweep(5 * max(engine.workers, 1)))
        for _ in range(args.rounds):
            for name, engine in engines.items():
                results.setdefault(name, []).append(run_once(engine, sweep))
    load = os.getloadavg()[0]
    print(f"{sweep.size()} plans per run, {args.rounds} runs each, load average {load:.2f}")
    out = {}
    for name, runs in results.items():
        rate = statistics.median(r for r, _ in runs)
        plan = statistics.median(p for _, p in runs)
        out[name] = {"plans_per_s": rate, "median_planning_ms": 1e3 * plan}
        print(f"{name:24s} {rate:6.2f} plans/s   median planning {1e3 * plan:6.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps({"load": load, "results": out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
