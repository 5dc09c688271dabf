"""The ``prepush`` command: check, plan, bench, verify, sweep, serve, scenario from-mesh."""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from planner.progress_line import progress_line
from planner.scenario import ScenarioError, load_scenario


class CliError(Exception):
    """A user error: printed as one message, exit status 2."""


def _finite_triple(values: list[float], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise CliError(f"{what}: every value must be a finite number, got {values}")
    return arr


def _load(path: str):
    try:
        return load_scenario(path)
    except FileNotFoundError as exc:
        raise CliError(str(exc)) from None
    except ScenarioError as exc:
        raise CliError(str(exc)) from None


def cmd_check(args: argparse.Namespace) -> int:
    from planner.mechanics.stable_push import StablePushModel

    scenario = _load(args.scenario)
    q = _finite_triple(args.pose, "--pose")
    dq = _finite_triple(args.motion, "--motion")
    result = StablePushModel(scenario).check(q, dq).to_dict()
    print(json.dumps(result, indent=2 if args.pretty else None))
    return 0


def given_options(args: argparse.Namespace, *names: str) -> dict:
    """The options among ``names`` that were given on the command line (not None)."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def _progress_bar(time_limit: float):
    """A progress line driven by planner progress reports."""

    def show(p) -> None:
        if not sys.stderr.isatty() and not p.done:
            return
        frac = 1.0 if p.done else p.elapsed / time_limit
        best = "-" if p.best_switch_overs is None else f"{p.best_switch_overs} switch-overs"
        progress_line(frac, f"{p.elapsed:6.2f}s  {p.nodes:6d} nodes  best: {best}", last=p.done)

    return show


def cmd_plan(args: argparse.Namespace) -> int:
    from planner.planning import plan_regrasp

    scenario = _load(args.scenario)
    changes: dict = {}
    if args.goal is not None:
        changes["goal"] = list(_finite_triple(args.goal, "--goal"))
    planner_changes = given_options(
        args, "seed", "time_limit", "margin", "max_switch_overs", "switch_over_cap"
    )
    if planner_changes:
        changes["planner"] = planner_changes
    if changes:
        try:
            scenario = scenario.with_changes(**changes)
        except ScenarioError as exc:
            raise CliError(str(exc)) from None
    limit = scenario.spec.planner.time_limit
    plan = plan_regrasp(scenario, on_progress=None if args.quiet else _progress_bar(limit))
    # A search that found no plan writes no plan file unless asked: a script that reads
    # PLAN.json after `prepush plan` must not replay a stale or empty one by mistake.
    write = args.out and (plan.found or args.write_failed)
    if write:
        plan.save(args.out)
    if args.html:
        from pathlib import Path

        from server.replay_html import replay_html  # viser: only when asked for

        Path(args.html).write_text(replay_html(plan), encoding="utf-8")
    if args.json:
        print(plan.model_dump_json(indent=1))
    else:
        print(plan.summary())
        if plan.found:
            for k, push in enumerate(plan.pushes):
                a, b = push.poses[0], push.poses[-1]
                print(
                    f"  push {k + 1}: {push.pusher:>14s}  {push.steps:3d} steps  "
                    f"({a[0] * 1e3:6.2f}, {a[1] * 1e3:6.2f} mm, {math.degrees(a[2]):6.1f} deg) -> "
                    f"({b[0] * 1e3:6.2f}, {b[1] * 1e3:6.2f} mm, {math.degrees(b[2]):6.1f} deg)"
                )
        if write:
            print(f"plan written to {args.out}")
        elif args.out:
            print("no plan file written (no plan found; --write-failed writes the record)")
    return 0 if plan.found else 1


def cmd_bench(args: argparse.Namespace) -> int:
    from planner.bench import run_bench

    return run_bench(args)


def cmd_verify(args: argparse.Namespace) -> int:
    from planner.replay import verify_main

    return verify_main(args)


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    """How the replay treats switch-overs, the release and the finger pads."""
    from planner.replay.run import PAD_MODES, SWITCH_MODES, ReplaySettings

    d = ReplaySettings()
    p.add_argument(
        "--switch",
        choices=SWITCH_MODES,
        default=d.switch,
        help="make: the next pusher takes over in the same instant (default); "
        "gap: break before make, the grasp alone holds the object for --gap seconds",
    )
    p.add_argument("--gap", type=float, default=d.gap, metavar="S", help=f"default {d.gap}")
    p.add_argument(
        "--release",
        type=float,
        default=d.release,
        metavar="S",
        help=f"grasp-alone hold after the last push (default {d.release}; 0: none)",
    )
    p.add_argument(
        "--pads",
        choices=PAD_MODES,
        default=d.pads,
        help="finger pads: the scenario's finger points (default) or a dense physical pad",
    )
    p.add_argument(
        "--timestep",
        type=float,
        default=d.timestep,
        metavar="S",
        help=f"MuJoCo's step (default {d.timestep:g}); a sticking pusher's slip is MuJoCo's "
        "friction lag, which scales as 1 ms - S (docs/DESIGN.md §5)",
    )
    p.add_argument(
        "--drift-tolerance",
        nargs=2,
        type=float,
        metavar=("MM", "DEG"),
        default=(d.drift_tolerance * 1e3, math.degrees(d.drift_angle_tolerance)),
        help="largest drift while the grasp alone holds the object (default %(default)s)",
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    try:
        from server.sweep import sweep_main
    except ImportError as exc:  # the engine (Dask) is a server dependency
        raise CliError(f"sweeps need the server's dependencies installed: {exc}") from None
    return sweep_main(args)


def cmd_serve(args: argparse.Namespace) -> int:
    try:
        from server.main import serve
    except ImportError as exc:  # planner works without the server's dependencies
        raise CliError(f"the server needs its dependencies installed: {exc}") from None
    return serve(args)


def cmd_scenario_from_mesh(args: argparse.Namespace) -> int:
    from pathlib import Path

    from planner.mesh import MAX_MESH_BYTES, mesh_options, scenario_from_mesh

    path = Path(args.mesh)
    if not path.is_file():
        raise CliError(f"no such mesh file: {path}")
    if path.stat().st_size > MAX_MESH_BYTES:
        raise CliError(
            f"{path}: the file is {path.stat().st_size} bytes; at most {MAX_MESH_BYTES} "
            "are accepted (decimate it first)"
        )
    values = {
        "units": args.units,
        "density": args.density,
        "mass": args.mass,
        "grasp_axis": args.grasp_axis,
        "offset": args.offset,
        "finger_radius": args.finger_radius,
        "grip_force": args.grip,
        "goal": args.goal,
    }
    try:
        options = mesh_options({k: v for k, v in values.items() if v is not None})
        made = scenario_from_mesh(path.read_bytes(), path.name, options)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    r, spec = made.report, made.scenario.spec
    for warning in r.warnings:
        print(f"prepush scenario from-mesh: warning: {warning}", file=sys.stderr)
    text = made.scenario.to_json()
    summary = (
        f"{spec.name}: {r.faces} triangles in {r.units}, {r.mass * 1e3:.4g} g, "
        f"inertia {r.inertia:.4g} kg m^2, thickness {r.thickness * 1e3:.4g} mm, "
        f"profile {r.profile_vertices} vertices ({'prism' if r.prism else 'not a prism'}), "
        f"pushers {', '.join(p.name for p in spec.pushers)}; "
        f"goal ({spec.goal[0] * 1e3:.3g} mm, {spec.goal[1] * 1e3:.3g} mm, "
        f"{math.degrees(spec.goal[2]):.3g} deg)"
    )
    if args.out:
        Path(args.out).write_text(text + "\n")
        print(summary, file=sys.stderr)
        print(f"scenario written to {args.out}", file=sys.stderr)
    else:
        print(text)
        print(summary, file=sys.stderr)
    return 0


def _add_scenario_commands(sub) -> None:
    group = sub.add_parser("scenario", help="make scenarios").add_subparsers(
        dest="scenario_command", required=True
    )
    p = group.add_parser(
        "from-mesh",
        help="a scenario from an STL, OBJ or PLY mesh of the part",
        description="Section the mesh in the plane of motion through the grasp (the XZ plane "
        "of the object frame, which puts the grasp axis on Y and the origin at the centre of "
        "mass), take mass, centre of mass and inertia from the mesh, propose pushers on the "
        "long straight edges and write a validated scenario. Lengths are SI (m, rad).",
    )
    p.add_argument("mesh", metavar="PART.stl", help="mesh file (.stl, .obj, .ply)")
    p.add_argument("--units", choices=("mm", "m"), default="m", help="the file's length unit")
    mass = p.add_mutually_exclusive_group(required=True)
    mass.add_argument("--density", type=float, metavar="KG_M3")
    mass.add_argument("--mass", type=float, metavar="KG")
    p.add_argument(
        "--grasp-axis", choices=("x", "y", "z"), default="y", help="mesh axis the fingers squeeze"
    )
    p.add_argument("--offset", type=float, metavar="D", help="section plane from the COM, m")
    p.add_argument("--finger-radius", type=float, metavar="M")
    p.add_argument("--grip", type=float, metavar="N", help="grip force per finger")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Z", "THETA"), help="m, m, rad")
    p.add_argument("--out", metavar="scenario.json", help="write here (default: stdout)")
    p.set_defaults(func=cmd_scenario_from_mesh)


def _version() -> str:
    """The installed distribution's version (from its metadata, as pip reports it)."""
    from importlib import metadata

    try:
        return metadata.version("prepush")
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prepush", description="Stable prehensile pushing: check, plan, replay, serve."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("check", help="is one small motion a stable push? (JSON answer)")
    p.add_argument("scenario", help="scenario JSON file or built-in name")
    p.add_argument("--pose", nargs=3, type=float, metavar=("X", "Z", "THETA"), required=True)
    p.add_argument("--motion", nargs=3, type=float, metavar=("DX", "DZ", "DTHETA"), required=True)
    p.add_argument("--pretty", action="store_true", help="indent the JSON")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("plan", help="plan a pushing strategy from start to goal")
    p.add_argument("scenario", help="scenario JSON file or built-in name")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Z", "THETA"))
    p.add_argument("--seed", type=int)
    p.add_argument("--time-limit", type=float, metavar="S")
    p.add_argument("--margin", type=float, help="friction fraction each step must spare")
    p.add_argument(
        "--max-switch-overs",
        type=int,
        metavar="N",
        help="stopping threshold: search on until a plan has at most N (else the best "
        "plan of the budget)",
    )
    p.add_argument(
        "--switch-over-cap",
        type=int,
        metavar="N",
        help="hard cap: never plan more than N switch-overs (default: none)",
    )
    p.add_argument("--out", metavar="PLAN.json", help="write the plan (if one was found)")
    p.add_argument(
        "--write-failed",
        action="store_true",
        help="with --out: write the record of a search that found no plan too",
    )
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument(
        "--html", metavar="FILE", help="write the plan's 3D replay as one HTML file (offline)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("bench", help="plan the paper's Table II regrasps N times each")
    p.add_argument("--trials", type=int, default=10, help="seeds per regrasp, 1 to 1000")
    p.add_argument("--json", metavar="FILE")
    p.add_argument(
        "--verify",
        action="store_true",
        help="replay every plan in MuJoCo, as planned and with break-before-make "
        "switch-overs, each ending with the release",
    )
    p.add_argument(
        "--pads", choices=("scenario", "dense"), default="scenario", help="pads for --verify"
    )
    p.add_argument("--only", nargs="*", help="built-in scenario names to run")
    p.add_argument(
        "--random",
        type=int,
        metavar="N",
        help="instead of Table II: N random in-grasp goals per built-in, 1 to 1000, each "
        "planned as prepush plan plans it (the first plan's time and switch-overs, the "
        "plan at the threshold or the budget)",
    )
    p.add_argument(
        "--budget", type=float, default=5.0, metavar="S", help="--random: s per goal, up to 3600"
    )
    p.add_argument("--goal-seed", type=int, default=0, help="--random: seed of the goals")
    p.add_argument(
        "--steer",
        nargs="+",
        choices=["none", "cones"],
        help="planner steering to run, each in turn on every goal (side by side)",
    )
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("verify", help="replay a plan in MuJoCo and compare")
    p.add_argument("plan", help="PLAN.json written by prepush plan --out")
    p.add_argument("--json", action="store_true")
    add_replay_arguments(p)
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser(
        "sweep",
        help="plan a grid of overrides x goals x trials on Dask; a table and maps",
        description="Plan every combination of the --grid values, the --goals and --trials "
        "seeds on a Dask cluster (embedded, or --cluster); one row per plan in --out, "
        "resumed from it when run again; heat maps with --plot.",
    )
    p.add_argument("scenario", help="scenario JSON file or built-in name")
    p.add_argument(
        "--grid",
        action="append",
        metavar="NAME=START:STOP:COUNT",
        help="pusher_friction, finger_friction or grip_force; or NAME=V1,V2,... (repeatable)",
    )
    p.add_argument("--goals", metavar="FILE", help="JSON list of [x, z, theta], or one a line")
    p.add_argument("--trials", type=int, default=1, help="seeds per point (default 1)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--time-limit", type=float, metavar="S", help="planning budget per plan")
    p.add_argument("--max-switch-overs", type=int)
    p.add_argument("--max-iterations", type=int, help="iteration budget per plan")
    p.add_argument("--cluster", metavar="tcp://HOST:PORT", help="Dask scheduler to use")
    p.add_argument("--workers", type=int, help="embedded cluster size (default: the cores)")
    p.add_argument("--out", metavar="FILE.csv|.parquet", help="the table (resumed if present)")
    p.add_argument("--plot", metavar="FILE.png", help="heat maps over two swept axes")
    p.add_argument("--x", help="the maps' x axis (default: the first swept)")
    p.add_argument("--y", help="the maps' y axis (default: the second swept)")
    p.add_argument("--json", action="store_true", help="print the table and summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("serve", help="REST API and live 3D scene")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--db", help="SQLite job store path")
    p.add_argument("--scenario", help="scenario shown first in the scene")
    p.add_argument("--no-scene", action="store_true", help="API only")
    p.add_argument(
        "--cluster",
        metavar="tcp://HOST:PORT",
        help="plan on this Dask scheduler (default: $PREPUSH_CLUSTER, else an embedded one)",
    )
    p.set_defaults(func=cmd_serve)

    _add_scenario_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        command = " ".join(filter(None, (args.command, getattr(args, "scenario_command", None))))
        print(f"prepush {command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main"]
