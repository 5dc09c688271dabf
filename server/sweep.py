"""Parameter sweeps: where in friction / grip space does a regrasp work?

A :class:`Sweep` is a grid of override values (``pusher_friction``, ``finger_friction``,
``grip_force``) times a list of goals times ``trials`` seeds over one scenario; each of its
:meth:`Sweep.items` is one plan's overrides. The same items run in ``prepush sweep`` (on an
:class:`~server.engine.Engine` of its own, rows written as they finish, resumable from the
output file) and in ``POST /api/batches`` (as jobs of the server's job manager); both give
one table row per plan, :func:`table_row`, and the same maps, :func:`plot_maps`: success
rate, median switch-overs and median planning time over any two swept axes. A plan that
reaches the goal counts as found whether or not it met the switch-over threshold (the
row's ``threshold_met`` says which); its switch-overs are the second map.

Nothing here imports FastAPI; matplotlib is imported only to draw.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

GRID_AXES = ("pusher_friction", "finger_friction", "grip_force")
"""Overrides a grid can sweep (each a list of values)."""
GOAL_AXIS = "goal"
AXIS_LABELS = {
    "pusher_friction": "pusher friction μ_p",
    "finger_friction": "finger friction μ_f",
    "grip_force": "grip force (N)",
    GOAL_AXIS: "goal",
    "seed": "seed",
}
SUMMARY_COLUMNS = (
    "found",
    "reason",
    "switch_overs",
    "threshold_met",
    "pushes",
    "planning_time_s",
    "iterations",
    "tree_size",
    "cost",
    "final_position_error_m",
    "final_angle_error_rad",
)
TABLE_COLUMNS = (
    "index",
    *GRID_AXES,
    GOAL_AXIS,
    "goal_x",
    "goal_z",
    "goal_theta",
    "seed",
    "status",
    *SUMMARY_COLUMNS,
    "error",
    "overrides",
)
"""The table's columns, in order (a value is empty where a sweep does not set it)."""
RESUMED = ("done", "failed", "refused")
"""Rows of an output file that a resumed sweep keeps (the others run again), and the rows
the maps and the success rate count: a "refused" cell, whose start or goal the grasp
cannot keep, is one where the regrasp does not work."""
MAX_ITEMS = 100_000


@dataclass(frozen=True)
class Sweep:
    """``grid`` axis -> values; ``goals`` (x, z, theta) each, or None for the scenario's;
    ``trials`` seeds ``seed``, ``seed + 1``, ... per point (one trial keeps the seed of
    ``common`` or the scenario); ``common`` overrides for all."""

    grid: dict[str, list[float]] = field(default_factory=dict)
    goals: list[list[float]] | None = None
    trials: int = 1
    seed: int = 0
    common: dict[str, Any] = field(default_factory=dict)

    def size(self) -> int:
        n = self.trials * (len(self.goals) if self.goals else 1)
        for values in self.grid.values():
            n *= len(values)
        return n

    def items(self) -> list[dict[str, Any]]:
        """Per plan, its overrides: goals outermost, then the grid (axes in the order
        given), then trials. The same seeds repeat at every point, so neighbouring cells
        differ by the parameters alone."""
        if self.size() > MAX_ITEMS:
            raise ValueError(f"a sweep of {self.size()} plans exceeds {MAX_ITEMS}")
        goals = self.goals or [None]
        axes = list(self.grid)
        out = []
        for goal in goals:
            for point in itertools.product(*(self.grid[a] for a in axes)):
                for trial in range(self.trials):
                    item = {**self.common, **dict(zip(axes, point, strict=True))}
                    if goal is not None:
                        item["goal"] = [float(v) for v in goal]
                    if self.trials > 1:
                        item["seed"] = int(self.seed) + trial
                    out.append(item)
        return out


def parse_range(text: str) -> tuple[str, list[float]]:
    """``NAME=START:STOP:COUNT`` (COUNT values, ends included) or ``NAME=V1,V2,...``."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or name not in GRID_AXES:
        raise ValueError(
            f"--grid {text!r}: expected NAME=START:STOP:COUNT or NAME=V1,V2 with NAME one of "
            + ", ".join(GRID_AXES)
        )
    try:
        if ":" in spec:
            start, stop, count = spec.split(":")
            n = int(count)
            if n < 1 or n > 1000:
                raise ValueError("COUNT must be 1 to 1000")
            values = [float(v) for v in np.linspace(float(start), float(stop), n)]
        else:
            values = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError as exc:
        raise ValueError(f"--grid {text!r}: {exc}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--grid {text!r}: give finite values")
    return name, [round(v, 12) for v in values]


# ---------------------------------------------------------------------------- the table


def table_row(
    index: int,
    overrides: dict[str, Any],
    status: str,
    summary: dict[str, Any] | None,
    error: str | None,
    goals: Sequence[Sequence[float]] | None = None,
) -> dict[str, Any]:
    """One plan's row (see :data:`TABLE_COLUMNS`); ``goals``: the sweep's, to number the
    goal axis."""
    summary = summary or {}
    goal = overrides.get("goal")
    goal_index = None
    if goal is not None and goals:
        for i, g in enumerate(goals):
            if np.allclose(g, goal, rtol=0, atol=1e-12):
                goal_index = i
                break
    row: dict[str, Any] = {
        "index": index,
        **{a: overrides.get(a) for a in GRID_AXES},
        GOAL_AXIS: goal_index,
        "goal_x": None if goal is None else goal[0],
        "goal_z": None if goal is None else goal[1],
        "goal_theta": None if goal is None else goal[2],
        "seed": overrides.get("seed"),
        "status": status,
        **{c: summary.get(c) for c in SUMMARY_COLUMNS},
        "error": error.strip().splitlines()[-1] if error else None,
        "overrides": json.dumps(overrides, sort_keys=True, separators=(",", ":")),
    }
    if status != "done":
        row["found"] = row["found"] if row["found"] is not None else False
    return row


def batch_table(batch: dict[str, Any]) -> list[dict[str, Any]]:
    """The table of a stored batch (:meth:`server.jobs.JobStore.get_batch`)."""
    request = batch.get("request") or {}
    goals = request.get("goals")
    return [
        table_row(
            job["batch_index"], job["overrides"], job["status"], job["summary"], job["error"], goals
        )
        for job in batch["items"]
    ]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def to_csv(rows: Iterable[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, TABLE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _cell(row.get(k)) for k in TABLE_COLUMNS})
    return buf.getvalue()


_INTS = {"index", GOAL_AXIS, "seed", "switch_overs", "pushes", "iterations", "tree_size"}
_STRS = {"status", "reason", "error", "overrides"}
_BOOLS = {"found", "threshold_met"}


def _parse(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in _STRS:
        return text
    if column in _BOOLS:
        return text == "True"
    if column in _INTS:
        return int(text)
    return float(text)


def read_table(path: Path) -> list[dict[str, Any]]:
    """Rows of a table written by :func:`write_table` (CSV, or Parquet with pyarrow)."""
    if path.suffix == ".parquet":
        pq = _pyarrow_parquet()
        return pq.read_table(path).to_pylist()
    with path.open(newline="") as f:
        return [{k: _parse(k, v or "") for k, v in row.items()} for row in csv.DictReader(f)]


def write_table(path: Path, rows: list[dict[str, Any]]) -> None:
    """The whole table, atomically (a temporary file renamed over ``path``)."""
    rows = sorted(rows, key=lambda r: r["index"])
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".parquet":
        import pyarrow as pa

        pq = _pyarrow_parquet()
        table = pa.Table.from_pylist(
            [{k: r.get(k) for k in TABLE_COLUMNS} for r in rows], schema=_arrow_schema(pa)
        )
        pq.write_table(table, tmp)
    else:
        tmp.write_text(to_csv(rows))
    tmp.replace(path)


def _arrow_schema(pa):
    def kind(c: str):
        if c in _STRS:
            return pa.string()
        if c in _BOOLS:
            return pa.bool_()
        if c in _INTS:
            return pa.int64()
        return pa.float64()

    return pa.schema([(c, kind(c)) for c in TABLE_COLUMNS])


def _pyarrow_parquet():
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError(
            "Parquet output needs pyarrow: pip install 'prepush[parquet]' (or write .csv)"
        ) from None
    return pq


# ---------------------------------------------------------------------------- the maps


def swept_axes(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Axes with more than one value among the rows (grid axes, then goal, then seed)."""
    out = []
    for axis in (*GRID_AXES, GOAL_AXIS, "seed"):
        values = {r.get(axis) for r in rows if r.get(axis) is not None}
        if len(values) > 1:
            out.append(axis)
    return out


@dataclass(frozen=True)
class Maps:
    """Per cell (y index, x index) of two axes: plans, success rate, median switch-overs
    of the plans found, median planning time of the plans run (NaN: nothing yet)."""

    x: str
    y: str | None
    x_values: list[Any]
    y_values: list[Any]
    plans: np.ndarray
    finished: np.ndarray
    success_rate: np.ndarray
    median_switch_overs: np.ndarray
    median_planning_time_s: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        def clean(a: np.ndarray) -> list:
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in a]

        return {
            "x": self.x,
            "y": self.y,
            "x_values": self.x_values,
            "y_values": self.y_values,
            "plans": self.plans.tolist(),
            "finished": self.finished.tolist(),
            "success_rate": clean(self.success_rate),
            "median_switch_overs": clean(self.median_switch_overs),
            "median_planning_time_s": clean(self.median_planning_time_s),
        }


def maps(rows: Sequence[dict[str, Any]], x: str | None = None, y: str | None = None) -> Maps:
    """Aggregate the rows over axes ``x`` and ``y`` (default: the first two swept)."""
    axes = swept_axes(rows)
    x = x or (axes[0] if axes else "seed")
    if y is None and len(axes) > 1:
        y = next(a for a in axes if a != x)
    for name in (x, y):
        if name is not None and name not in (*GRID_AXES, GOAL_AXIS, "seed"):
            raise ValueError(f"no axis {name!r}; the axes are {', '.join(axes) or 'none'}")
    xs = sorted({r.get(x) for r in rows if r.get(x) is not None})
    ys = sorted({r.get(y) for r in rows if r.get(y) is not None}) if y else [None]
    shape = (max(len(ys), 1), max(len(xs), 1))
    cells: dict[tuple[int, int], list[dict[str, Any]]] = {}
    xi = {v: i for i, v in enumerate(xs)}
    yi = {v: i for i, v in enumerate(ys)}
    for r in rows:
        if r.get(x) is None or (y and r.get(y) is None):
            continue
        cells.setdefault((yi[r.get(y)] if y else 0, xi[r[x]]), []).append(r)
    plans = np.zeros(shape, dtype=int)
    finished = np.zeros(shape, dtype=int)
    rate = np.full(shape, np.nan)
    switches = np.full(shape, np.nan)
    times = np.full(shape, np.nan)
    for (i, j), group in cells.items():
        plans[i, j] = len(group)
        ran = [r for r in group if r["status"] in RESUMED]
        finished[i, j] = len(ran)
        if ran:
            rate[i, j] = sum(bool(r["found"]) for r in ran) / len(ran)
            t = [r["planning_time_s"] for r in ran if r.get("planning_time_s") is not None]
            if t:
                times[i, j] = float(np.median(t))
        sw = [r["switch_overs"] for r in ran if r["found"] and r.get("switch_overs") is not None]
        if sw:
            switches[i, j] = float(np.median(sw))
    return Maps(x, y, xs, ys if y else [], plans, finished, rate, switches, times)


def plot_maps(m: Maps, title: str = "") -> bytes:
    """The three heat maps side by side, as PNG bytes (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib import patheffects
    from matplotlib.figure import Figure

    outline = patheffects.withStroke(linewidth=2.5, foreground="white")

    panels = (
        ("success rate", m.success_rate, "viridis", (0.0, 1.0), "{:.0%}"),
        ("median switch-overs", m.median_switch_overs, "magma_r", (0.0, None), "{:.1f}"),
        ("median planning time (s)", m.median_planning_time_s, "cividis", (0.0, None), "{:.2f}"),
    )
    rows, cols = m.success_rate.shape
    fig = Figure(figsize=(4.2 * 3, 0.9 + max(2.6, 0.42 * rows + 1.4)), layout="constrained")
    axs = fig.subplots(1, 3)
    for ax, (name, data, cmap, (lo, hi), fmt) in zip(axs, panels, strict=True):
        finite_data = data[np.isfinite(data)]
        top = hi if hi is not None else (float(finite_data.max()) if finite_data.size else 1.0)
        img = ax.imshow(
            np.ma.masked_invalid(data),
            origin="lower",
            aspect="auto",
            cmap=cmap,
            vmin=lo,
            vmax=top if hi is not None else max(top, lo + 1.0),
            interpolation="nearest",
        )
        fig.colorbar(img, ax=ax, shrink=0.85)
        ax.set_title(name)
        ax.set_xticks(range(cols), [_tick(v) for v in m.x_values] or [""])
        ax.set_xlabel(AXIS_LABELS.get(m.x, m.x))
        ax.set_yticks(range(rows), [_tick(v) for v in m.y_values] or [""])
        if m.y:
            ax.set_ylabel(AXIS_LABELS.get(m.y, m.y))
        if rows * cols <= 144:
            for i in range(rows):
                for j in range(cols):
                    v = data[i, j]
                    if m.plans[i, j] and np.isfinite(v):
                        ax.text(
                            j,
                            i,
                            fmt.format(v),
                            ha="center",
                            va="center",
                            fontsize=8,
                            path_effects=[outline],
                        )
    done = int(m.finished.sum())
    total = int(m.plans.sum())
    fig.suptitle(f"{title}  ({done}/{total} plans finished)".strip())
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _tick(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Totals over the table: plans, by status, found, success rate, median time."""
    by_status: dict[str, int] = {}
    for r in rows:
        by_status[r["status"]] = by_status.get(r["status"], 0) + 1
    ran = [r for r in rows if r["status"] in RESUMED]
    times = [r["planning_time_s"] for r in ran if r.get("planning_time_s") is not None]
    found = sum(bool(r["found"]) for r in ran)
    return {
        "total": len(rows),
        "by_status": by_status,
        "found": found,
        "success_rate": found / len(ran) if ran else None,
        "median_planning_time_s": float(np.median(times)) if times else None,
    }


# ---------------------------------------------------------------------------- running


def item_key(overrides: dict[str, Any]) -> str:
    return json.dumps(overrides, sort_keys=True, separators=(",", ":"))


def run_sweep(
    scenario,
    sweep: Sweep,
    engine,
    *,
    out: Path | None = None,
    on_row=None,
    flush_every: float = 2.0,
) -> list[dict[str, Any]]:
    """Plan every item of ``sweep`` on ``engine``; the table, sorted by index.

    With ``out``, rows already there (done, failed or refused, matched by their
    overrides) are kept, not planned again, and the file is written as rows finish (CSV:
    appended at once; Parquet: rewritten every ``flush_every`` s), then rewritten in order
    at the end. ``on_row(row, finished, total)`` follows progress. A cell whose start or
    goal the grasp cannot keep is a "refused" row, not planned; other overrides the
    scenario refuses raise :class:`server.models.InputError`."""
    import queue
    import secrets
    import time

    from server.jobs import scenario_doc
    from server.models import prepare_rows

    items = sweep.items()
    prepared = prepare_rows(scenario, items, record_refused=True)
    kept: dict[str, dict[str, Any]] = {}
    if out is not None and out.exists():
        kept = {r["overrides"]: r for r in read_table(out) if r["status"] in RESUMED}
    rows: dict[int, dict[str, Any]] = {}
    todo = []
    for i, (item, prep) in enumerate(zip(items, prepared, strict=True)):
        old = kept.get(item_key(item))
        if old is not None:
            rows[i] = {**old, "index": i}
        elif prep.get("status") == "refused":
            rows[i] = table_row(i, item, "refused", None, prep["error"], sweep.goals)
        else:
            todo.append((i, item, prep))
    if out is not None:
        write_table(out, list(rows.values()))
    total = len(items)
    if on_row is not None:
        on_row(None, len(rows), total)
    done: queue.Queue = queue.Queue()
    token = secrets.token_hex(4)
    for i, _item, prep in todo:
        engine.submit(
            f"sweep-{token}-{i}",
            scenario_doc(prep["base"], prep["changes"]),
            {},
            on_event=_ignore,
            on_done=lambda outcome, i=i: done.put((i, outcome)),
        )
    csv_out = out is not None and out.suffix != ".parquet"
    last_flush = time.monotonic()
    try:
        for _ in todo:
            i, outcome = done.get()
            row = _outcome_row(i, items[i], outcome, sweep.goals)
            rows[i] = row
            if csv_out:
                with out.open("a", newline="") as f:
                    f.write(to_csv([row]).split("\n", 1)[1])
            elif out is not None and time.monotonic() - last_flush >= flush_every:
                write_table(out, list(rows.values()))
                last_flush = time.monotonic()
            if on_row is not None:
                on_row(row, len(rows), total)
    finally:
        if out is not None:
            write_table(out, list(rows.values()))
    return [rows[i] for i in sorted(rows)]


def _ignore(_msg) -> None:
    pass


def _outcome_row(i: int, item: dict[str, Any], outcome, goals) -> dict[str, Any]:
    from server.workers import plan_summary

    if outcome.status == "done" and outcome.result is not None:
        summary = plan_summary(json.loads(outcome.result["plan"]))
        return table_row(i, item, "done", summary, None, goals)
    return table_row(i, item, outcome.status, None, outcome.error, goals)


# ---------------------------------------------------------------------------- CLI


def sweep_main(args) -> int:
    """``prepush sweep``: see ``prepush sweep --help``."""
    import os
    import sys
    import time

    from planner.cli import given_options
    from planner.scenario import ScenarioError, load_scenario
    from server.engine import Engine
    from server.models import InputError

    def fail(message: str) -> int:
        print(f"prepush sweep: error: {message}", file=sys.stderr)
        return 2

    try:
        scenario = load_scenario(args.scenario)
    except (FileNotFoundError, ScenarioError) as exc:
        return fail(str(exc))
    try:
        grid = dict(parse_range(g) for g in args.grid or [])
        goals = _read_goals(Path(args.goals)) if args.goals else None
    except (OSError, ValueError) as exc:
        return fail(str(exc))
    if args.trials < 1:
        return fail("--trials must be at least 1")
    common = given_options(args, "time_limit", "max_switch_overs", "max_iterations")
    sweep = Sweep(grid=grid, goals=goals, trials=args.trials, seed=args.seed, common=common)
    out = Path(args.out) if args.out else None
    if out is not None and out.suffix not in (".csv", ".parquet"):
        return fail(f"--out {args.out}: write a .csv or .parquet file")
    if out is not None and out.suffix == ".parquet":
        try:
            _pyarrow_parquet()
        except ValueError as exc:
            return fail(str(exc))
    address = args.cluster or os.environ.get("PREPUSH_CLUSTER") or None
    try:
        sweep.items()
    except ValueError as exc:
        return fail(str(exc))
    started = time.monotonic()
    bar = _Bar(quiet=args.quiet)
    engine = Engine.start(address, workers=args.workers)
    try:
        rows = run_sweep(scenario, sweep, engine, out=out, on_row=bar.show)
    except InputError as exc:
        return fail("; ".join(f"{f}: {r}" for f, r in exc.errors))
    except KeyboardInterrupt:
        print("\nprepush sweep: interrupted; run it again to resume", file=sys.stderr)
        return 130
    finally:
        engine.close()
    elapsed = time.monotonic() - started
    if args.plot:
        try:
            Path(args.plot).write_bytes(plot_maps(maps(rows, args.x, args.y), title=scenario.name))
        except ValueError as exc:
            return fail(str(exc))
    total = summary(rows)
    if args.json:
        print(json.dumps({"summary": total, "rows": rows}, indent=1))
    else:
        rate = total["success_rate"]
        med = total["median_planning_time_s"]
        print(
            f"{total['total']} plans in {elapsed:.1f} s: {total['found']} found"
            + (f" ({rate:.0%})" if rate is not None else "")
            + (f", median planning time {med * 1e3:.1f} ms" if med is not None else "")
        )
        refused = total["by_status"].get("refused", 0)
        if refused:
            print(
                f"{refused} refused without planning: the grasp cannot keep the object at "
                "their start or goal (the table's error column says why)"
            )
        if out is not None:
            print(f"table written to {out}")
        if args.plot:
            print(f"maps written to {args.plot}")
    return 0


def _read_goals(path: Path) -> list[list[float]]:
    """Goals from JSON (a list of [x, z, theta]) or text/CSV (one ``x z theta`` a line)."""
    text = path.read_text()
    try:
        goals = json.loads(text)
    except json.JSONDecodeError:
        goals = [
            [float(v) for v in line.replace(",", " ").split()]
            for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")
        ]
    if (
        not isinstance(goals, list)
        or not goals
        or not all(isinstance(g, list) and len(g) == 3 for g in goals)
    ):
        raise ValueError(f"--goals {path}: give a list of [x, z, theta] goals (m, m, rad)")
    goals = [[float(v) for v in g] for g in goals]
    if not all(math.isfinite(v) for g in goals for v in g):
        raise ValueError(f"--goals {path}: every value must be finite")
    return goals


class _Bar:
    """A progress line on stderr: plans finished, found, plans per second."""

    def __init__(self, quiet: bool = False):
        import time

        self.quiet = quiet
        self.t0 = time.monotonic()
        self.found = 0
        self.base = None

    def show(self, row, finished: int, total: int) -> None:
        import sys
        import time

        from planner.progress_line import progress_line

        if self.base is None:
            self.base = finished
        if row is not None and row.get("found"):
            self.found += 1
        if self.quiet:
            return
        last = finished == total
        if not sys.stderr.isatty() and not last and finished % max(1, total // 20):
            return
        rate = (finished - self.base) / max(time.monotonic() - self.t0, 1e-9)
        text = f"{finished}/{total} plans  {self.found} found  {rate:.1f} plans/s"
        progress_line(finished / total if total else 1.0, text, last=last)
