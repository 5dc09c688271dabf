"""Do stable-push verdicts converge as the finger patch is refined? (issue 9, item 3)

Every verdict (motion, pusher) is computed with the finger patch modelled as

- ``points`` with 1..8 rings (the paper's discretisation: 7, 19, 37, ... 217 points, a
  sticking centre point among them),
- ``ellipsoid`` (Howe & Cutkosky's approximation of the limit surface),
- ``disc`` (the uniform disc's exact limit surface: the reference),

and compared with the reference. Motions are unit steps (1 mm in the planner's metric) in
random directions from random poses that keep the grasp, in two classes:

- ``random``: directions uniform in (dx, dz, rho dtheta);
- ``near pivot``: rotations about a point within 2 patch radii of the patch centre, where
  the discretisation matters most;
- ``centre pivot``: rotations about the patch centre itself (paper Fig. 6/7, the built-in
  pivot), where the points model's centre point sticks;

on each built-in scenario and on random box scenarios (random size, mass, patch radius, grip,
friction, pusher friction). Run::

    .venv/bin/python benchmarks/convergence.py [--motions 2000] [--random-scenarios 20]

It prints one table: per model and class, the verdicts that differ from the disc's as a
share of those where either says stable (random motions are mostly unstable, so plain
agreement would flatter every model), and the counts of "false stable" (the model says
stable, the disc does not: the dangerous kind) and "false unstable".
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from planner.mechanics.stable_push import StablePushModel
from planner.scenario import Scenario, builtin_names, load_scenario, parse_scenario

MODELS = [*(f"points-{k}" for k in range(1, 9)), "ellipsoid", "disc"]


def with_model(scenario: Scenario, model: str) -> Scenario:
    if model.startswith("points-"):
        fingers = {"model": "points", "rings": int(model.split("-")[1])}
    else:
        fingers = {"model": model}
    return scenario.with_changes(fingers=fingers)


def random_box(rng: np.random.Generator, index: int) -> Scenario:
    a, b = rng.uniform(0.02, 0.06), rng.uniform(0.01, 0.025)
    radius = rng.uniform(0.003, min(0.012, 0.8 * b))
    mu_p = rng.uniform(0.2, 0.9)

    def seg(name, p, q):
        return {"name": name, "segment": [p, q], "friction": mu_p}

    return parse_scenario(
        {
            "name": f"random-box-{index}",
            "object": {
                "profile": [[-a, -b], [a, -b], [a, b], [-a, b]],
                "thickness": 0.025,
                "mass": float(rng.uniform(0.05, 0.3)),
            },
            "fingers": {
                "center": [0.0, 0.0],
                "radius": float(radius),
                "grip_force": float(rng.uniform(3.0, 30.0)),
                "friction": float(rng.uniform(0.3, 1.0)),
            },
            "pushers": [
                seg("left", [-a, -b], [-a, b]),
                seg("right", [a, -b], [a, b]),
                seg("bottom", [-0.6 * a, -b], [0.6 * a, -b]),
            ],
            "goal": [0.0, 0.0, 0.0],
            # Pushes only: the grasp need not hold alone at the start.
            "planner": {"hold_margin": None, "grasp_clearance": 0.0},
        },
        source=f"random box {index}",
    )


CLASSES = ("random", "near pivot", "centre pivot")


def motions(
    scenario: Scenario, rng: np.random.Generator, count: int, cls: str
) -> tuple[np.ndarray, np.ndarray]:
    """Poses (count, 3) that keep the grasp and unit steps dq (count, 3) from them."""
    f = scenario.spec.fingers
    centre = np.asarray(f.center, dtype=float)
    reach = float(np.linalg.norm(scenario.profile, axis=1).max())
    qs = []
    while sum(len(x) for x in qs) < count:
        q = np.column_stack(
            [
                rng.uniform(centre[0] - reach, centre[0] + reach, 4 * count),
                rng.uniform(centre[1] - reach, centre[1] + reach, 4 * count),
                rng.uniform(-np.pi, np.pi, 4 * count),
            ]
        )
        qs.append(q[[scenario.grasp_maintained(x) for x in q]])
    q = np.concatenate(qs)[:count]
    rho, step = scenario.rho, scenario.spec.planner.step
    if cls != "random":
        # Rotation about a point c within 2R of the patch centre (or at it): the origin o
        # moves with v = (w (o - c)_z, -w (o - c)_x) (DESIGN.md §1).
        ang = rng.uniform(0, 2 * np.pi, count)
        r = 2 * f.radius * np.sqrt(rng.uniform(0, 1, count)) * (cls == "near pivot")
        c = centre + np.column_stack([r * np.cos(ang), r * np.sin(ang)])
        d = q[:, :2] - c
        w = rng.choice([-1.0, 1.0], count)
        v = np.column_stack([w * d[:, 1], -w * d[:, 0]])
        dq = np.column_stack([v, w])
    else:
        dq = rng.normal(size=(count, 3)) / np.array([1.0, 1.0, rho])
    size = np.linalg.norm(dq * np.array([1.0, 1.0, rho]), axis=1, keepdims=True)
    return q, dq / size * step


def verdicts(scenario: Scenario, q: np.ndarray, dq: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for model in MODELS:
        m = StablePushModel(with_model(scenario, model))
        out[model] = m.feasible_pushers(q, dq)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motions", type=int, default=1000, help="per scenario and class")
    parser.add_argument("--random-scenarios", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    scenarios = [(True, load_scenario(n)) for n in builtin_names()]
    scenarios += [(False, random_box(rng, i)) for i in range(args.random_scenarios)]
    columns = {c: {m: [] for m in MODELS} for c in (*CLASSES, "built-ins")}
    for builtin, sc in scenarios:
        for cls in CLASSES:
            q, dq = motions(sc, rng, args.motions, cls)
            for m, v in verdicts(sc, q, dq).items():
                columns[cls][m].append(v.ravel())
                if builtin:
                    columns["built-ins"][m].append(v.ravel())
    results: dict[str, dict[str, dict[str, float]]] = {}
    for col, acc in columns.items():
        ref = np.concatenate(acc["disc"])
        results[col] = {}
        for m in MODELS:
            v = np.concatenate(acc[m])
            either = max(int((v | ref).sum()), 1)
            results[col][m] = {
                "agree": float((v == ref).mean()),
                "disagree_of_stable": float((v != ref).sum() / either),
                "false_stable": int((v & ~ref).sum()),
                "false_unstable": int((~v & ref).sum()),
                "stable": int(v.sum()),
                "n": len(v),
            }
    elapsed = time.perf_counter() - t0
    print(f"# verdicts against the exact disc: {len(scenarios)} scenarios, {elapsed:.0f} s")
    print("# cell: disagreements / verdicts either model calls stable")
    print("#       (false stable, false unstable)")
    print("| model | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    for m in MODELS:
        cells = []
        for col in columns:
            r = results[col][m]
            cells.append(
                f"{100 * r['disagree_of_stable']:.1f}% ({r['false_stable']}, {r['false_unstable']})"
            )
        print(f"| {m} | " + " | ".join(cells) + " |")
    print(
        "| verdicts: all, stable (disc) | "
        + " | ".join(f"{results[c]['disc']['n']}, {results[c]['disc']['stable']}" for c in columns)
        + " |"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
