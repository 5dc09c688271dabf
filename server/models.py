"""Request and response bodies of the REST API (pydantic; they make the OpenAPI document).

Everything is SI (DESIGN.md §1). A scenario is given either by the name of a built-in or
inline as a full scenario document (:class:`planner.scenario.ScenarioSpec`); plan requests
add overrides (goal, friction, grip force, seed, budget) on top of it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    model_validator,
)

from planner.asset_folders import builtin_path
from planner.mesh import MeshReport
from planner.plan import Blocked, Plan
from planner.scenario import (
    FrictionCoefficient,
    GripForce,
    Margin,
    MaxIterations,
    MaxSwitchOvers,
    Motion,
    Pose,
    Scenario,
    ScenarioError,
    ScenarioSpec,
    Seed,
    TimeLimit,
    builtin_names,
    load_scenario,
)
from server.jobs import FINISHED

JobStatus = Literal["queued", "running", "done", "failed", "cancelled", "interrupted", "refused"]
FINAL_STATUSES: frozenset[str] = frozenset(FINISHED)

# Absolute caps that the schema states; the server's configured limits (lower) are checked
# in the handlers so that they can be set per deployment.
HARD_MAX_BATCH = 10_000


def _known_builtin(name: str) -> str:
    names = builtin_names()
    if name not in names:
        raise ValueError(
            f"no built-in scenario named {name[:64]!r} (built-ins: {', '.join(names)})"
        )
    return name


ScenarioName = Annotated[
    str,
    AfterValidator(_known_builtin),
    Field(
        min_length=1,
        max_length=128,
        description="Name of a built-in scenario (see GET /api/scenarios).",
        examples=["square-prism-offset-high-friction"],
    ),
]


def _scenario_kind(value: Any) -> str:
    if isinstance(value, str):
        return "name"
    return "inline"


ScenarioInput = Annotated[
    Annotated[ScenarioName, Tag("name")] | Annotated[ScenarioSpec, Tag("inline")],
    Discriminator(_scenario_kind),
    Field(description="A built-in scenario's name, or a whole scenario document."),
]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FromMeshResponse(BaseModel):
    """A scenario made from an uploaded mesh (nothing is stored: plan it with POST
    /api/plans and ``{"scenario": <this scenario>}``)."""

    scenario: ScenarioSpec
    report: MeshReport


# ----------------------------------------------------------------------------- errors


class FieldError(BaseModel):
    field: str | None = Field(
        description="Dotted path of the offending input (body fields without a prefix; "
        "'path.' and 'query.' for URL parts), or null when no single field is at fault."
    )
    reason: str


class ErrorResponse(BaseModel):
    error: str = Field(description="Short kind of error, e.g. 'invalid request', 'not found'.")
    detail: list[FieldError]


# ----------------------------------------------------------------------------- scenarios


class ScenarioSummary(BaseModel):
    name: str
    description: str
    pushers: list[str]
    start: Pose
    goal: Pose


class ScenarioList(BaseModel):
    scenarios: list[ScenarioSummary]


# ----------------------------------------------------------------------------- check


class Overrides(_Body):
    """Changes applied to the scenario before checking or planning (all optional)."""

    # The scenario's own field types: the same bounds, with the same reasons, up front.
    start: Pose | None = Field(None, description="Start pose (x, z, theta), m and rad.")
    goal: Pose | None = Field(None, description="Goal pose (x, z, theta), m and rad.")
    pusher_friction: FrictionCoefficient | None = Field(
        None, description="Friction coefficient given to every pusher."
    )
    finger_friction: FrictionCoefficient | None = Field(None, description="Finger-object friction.")
    grip_force: GripForce | None = Field(None, description="Squeeze force per finger, N.")
    seed: Seed | None = Field(None, description="Planner random seed.")
    time_limit: TimeLimit | None = Field(None, description="Planning time budget, s.")
    max_iterations: MaxIterations | None = None
    max_switch_overs: MaxSwitchOvers | None = None
    margin: Margin | None = Field(
        None, description="Friction fraction every planned step must spare."
    )

    def changes(self) -> dict[str, Any]:
        return self.model_dump(exclude_none=True)


OVERRIDE_FIELDS = tuple(Overrides.model_fields)


class CheckRequest(Overrides):
    """One pose and one small motion: is it a stable push? (like ``prepush check``)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "scenario": "square-prism-offset-high-friction",
                    "pose": [0.0, 0.0, 0.0],
                    "motion": [0.001, 0.0, 0.0],
                }
            ]
        }
    )

    scenario: ScenarioInput
    pose: Pose = Field(description="Object pose q = (x, z, theta), m and rad.")
    motion: Motion = Field(description="Small motion dq = (dx, dz, dtheta), m and rad.")


class PusherAnswer(BaseModel):
    name: str
    stable: bool
    margin: float
    wrench: list[float] | None
    approach: float = Field(
        description="How fast the pusher advances into the object at its most advancing "
        "point, per unit of the step; where the grasp alone holds the object at rest a "
        "push needs it positive (a pusher that only leaves or slides along a resting "
        "object does not set it moving)."
    )


class FingerAnswer(BaseModel):
    points: list[list[float]]
    modes: list[Literal["stick", "slide"]]
    sticking: int
    sliding: int


class CheckResponse(BaseModel):
    """The same document as ``prepush check`` prints."""

    stable: bool
    grasp_holds: bool = Field(
        description="Does the grasp alone hold the object at rest at the pose?"
    )
    hold_margin: float = Field(
        description="Friction fraction the grasp alone spares (< 0: it slips)."
    )
    pushers: list[PusherAnswer]
    motion_wrench: list[float]
    fingers: FingerAnswer


# ----------------------------------------------------------------------------- plans


class PlanRequest(Overrides):
    """A planning job: a scenario and optional overrides."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "scenario": "square-prism-offset-high-friction",
                    "goal": [0.02, 0.0, 0.0],
                    "seed": 1,
                    "time_limit": 2.0,
                }
            ]
        }
    )

    scenario: ScenarioInput


class Progress(BaseModel):
    iteration: int = 0
    nodes: int = 0
    elapsed: float = 0.0
    best_cost: float | None = None
    best_switch_overs: int | None = None
    temperature: float | None = None
    fraction: float = Field(0.0, description="elapsed / time budget, 0..1 (1 when finished).")


class JobSubmitted(BaseModel):
    id: str
    status: JobStatus
    url: str
    events: str


class SwitchOverPoint(BaseModel):
    time_s: float | None = None
    switch_overs: int


class PlanSummary(BaseModel):
    found: bool | None = None
    reason: str | None = None
    pushes: int | None = None
    switch_overs: int | None = None
    planning_time_s: float | None = None
    iterations: int | None = None
    tree_size: int | None = None
    cost: float | None = None
    final_position_error_m: float | None = None
    final_angle_error_rad: float | None = None
    blocked: Blocked | None = Field(
        None, description="When no plan was found in the budget: what blocked the search."
    )
    threshold: int | None = Field(None, description="The switch-over threshold searched for.")
    threshold_met: bool | None = Field(
        None,
        description="The plan has at most `threshold` switch-overs (the search stopped "
        "there); false with found: the best plan of the budget, above it.",
    )
    first_plan_time_s: float | None = Field(None, description="When the first plan came, s.")
    history: list[SwitchOverPoint] = Field(
        [], description="Each improvement of the best plan: when, and its switch-overs."
    )


class Job(BaseModel):
    id: str
    status: JobStatus
    scenario: str = Field(description="Name of the scenario planned.")
    overrides: dict[str, Any]
    batch_id: str | None = None
    batch_index: int | None = None
    created_at: float = Field(description="Unix time, s.")
    started_at: float | None = None
    finished_at: float | None = None
    time_limit: float
    progress: Progress
    summary: PlanSummary
    error: str | None = None
    cancel_requested: bool = False
    attempts: int = Field(
        0,
        description="Times its task started: more than 1 when a worker was lost and Dask "
        "ran it again (bounded: see the error of a job that failed so).",
    )
    plan: Plan | None = Field(None, description="The plan, once the job is done.")


class JobList(BaseModel):
    jobs: list[Job]


# ----------------------------------------------------------------------------- batches


class Grid(_Body):
    """The cartesian product of the lists given (at least one)."""

    pusher_friction: list[FrictionCoefficient] | None = Field(
        None, min_length=1, max_length=HARD_MAX_BATCH
    )
    grip_force: list[GripForce] | None = Field(None, min_length=1, max_length=HARD_MAX_BATCH)
    finger_friction: list[FrictionCoefficient] | None = Field(
        None, min_length=1, max_length=HARD_MAX_BATCH
    )

    @model_validator(mode="after")
    def _some(self) -> Grid:
        if all(getattr(self, k) is None for k in Grid.model_fields):
            raise ValueError("give at least one of pusher_friction, grip_force, finger_friction")
        return self

    def size(self) -> int:
        n = 1
        for k in Grid.model_fields:
            values = getattr(self, k)
            if values is not None:
                n *= len(values)
        return n

    def items(self) -> list[dict[str, float]]:
        out: list[dict[str, float]] = [{}]
        for k in Grid.model_fields:
            values = getattr(self, k)
            if values is not None:
                out = [{**o, k: v} for o in out for v in values]
        return out


class BatchRequest(Overrides):
    """Many plans of one scenario. The top-level overrides apply to every item; give
    ``items`` (overrides per plan), or ``goals`` (one plan per goal) and/or a ``grid``
    (a sweep: every goal at every grid point); ``trials`` repeats each with seeds
    ``seed``, ``seed + 1``, ... (``prepush sweep`` runs the same items)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "scenario": "square-prism-offset-high-friction",
                    "grid": {"pusher_friction": [0.3, 0.6], "grip_force": [9.0, 12.0]},
                    "time_limit": 2.0,
                }
            ]
        }
    )

    scenario: ScenarioInput
    items: list[Overrides] | None = Field(None, min_length=1, max_length=HARD_MAX_BATCH)
    goals: list[Pose] | None = Field(None, min_length=1, max_length=HARD_MAX_BATCH)
    grid: Grid | None = None
    trials: int = Field(
        1, ge=1, le=HARD_MAX_BATCH, description="Plans per item, seeds seed, seed + 1, ..."
    )

    @model_validator(mode="after")
    def _one_kind(self) -> BatchRequest:
        if self.items is not None and (self.goals is not None or self.grid is not None):
            raise ValueError("give exactly one kind: 'items', or 'goals' and/or 'grid'")
        if self.items is None and self.goals is None and self.grid is None:
            raise ValueError("give exactly one kind: 'items', or 'goals' and/or 'grid'")
        return self

    def size(self) -> int:
        if self.items is not None:
            return len(self.items) * self.trials
        return self.sweep().size()

    def sweep(self):
        """The sweep of ``goals`` x ``grid`` x ``trials`` (see :mod:`server.sweep`)."""
        from server.sweep import Sweep

        common = self.common_changes()
        grid = {}
        if self.grid is not None:
            grid = {k: v for k in Grid.model_fields if (v := getattr(self.grid, k)) is not None}
        return Sweep(
            grid=grid,
            goals=[list(g) for g in self.goals] if self.goals is not None else None,
            trials=self.trials,
            seed=int(common.get("seed", 0)),
            common=common,
        )

    def common_changes(self) -> dict[str, Any]:
        """The overrides given at the top level (for every item)."""
        return Overrides.model_validate({k: getattr(self, k) for k in OVERRIDE_FIELDS}).changes()

    def item_changes(self) -> list[dict[str, Any]]:
        """Per item, the overrides (common ones first, the item's on top)."""
        if self.items is None:
            return self.sweep().items()
        common = self.common_changes()
        base = int(common.get("seed", 0))
        out = []
        for o in self.items:
            for t in range(self.trials):
                item = {**common, **o.changes()}
                if self.trials > 1:
                    item["seed"] = base + t
                out.append(item)
        return out


class BatchSubmitted(BaseModel):
    id: str
    size: int
    jobs: list[str]
    url: str


class BatchItem(PlanSummary):
    index: int
    job_id: str
    status: JobStatus
    overrides: dict[str, Any]
    error: str | None = None
    attempts: int = Field(0, description="Times its task started (see Job.attempts).")


class BatchSummary(BaseModel):
    total: int
    finished: int
    by_status: dict[str, int]
    found: int
    success_rate: float | None = Field(
        description="found / (done + refused), null before any is done or refused."
    )
    median_planning_time_s: float | None
    mean_planning_time_s: float | None
    all_finished: bool


class Batch(BaseModel):
    id: str
    scenario: str
    created_at: float
    size: int
    items: list[BatchItem]
    summary: BatchSummary


class LoopLagReport(BaseModel):
    tick: int = Field(description="Probe wake-ups so far; pass one back as `lag_since`.")
    tick_ms: float
    worst_ms: float = Field(description="The largest lag since the server started, ms.")
    worst_since_ms: float | None = Field(
        description="With `lag_since`: the largest lag after that tick, ms (null "
        "without it, or when the record no longer reaches back that far)."
    )


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    workers: int
    workers_alive: int
    workers_ready: int = Field(description="Planner processes started and waiting for work.")
    queued: int
    running: int
    db: str
    db_bytes: int = Field(description="Size of the job store on disk (file and WAL), bytes.")
    limits: dict[str, float | int]
    retention: dict[str, float | int | None] = Field(
        description="keep_days (finished jobs older are deleted) and max_jobs (the oldest "
        "finished ones beyond are deleted); null: kept."
    )
    loop: LoopLagReport = Field(
        description="How late the server's event loop has woken (a probe sleeping "
        "`tick_ms`): a request blocking the loop shows here as a lag of its length."
    )


# ----------------------------------------------------------------------------- resolving


class InputError(Exception):
    """Bad input found after schema validation; ``errors`` lists (field, reason)."""

    def __init__(
        self,
        errors: list[tuple[str | None, str]],
        *,
        status: int = 422,
        kind: str = "invalid request",
        rest_pose: list[tuple[str, str]] | None = None,
    ):
        self.errors = errors
        self.status = status
        self.kind = kind
        # Set when every reason is that the object cannot be left at the start or the goal,
        # a physical verdict on well-formed input (ScenarioError.rest_pose): the (pose,
        # reason) pairs, as the scenario's validation gave them.
        self.rest_pose = rest_pose
        super().__init__("; ".join(f"{f}: {r}" for f, r in errors))


_BUILTINS: dict[str, tuple[tuple[Path, float], Scenario]] = {}


def builtin_scenario(name: str) -> Scenario:
    """A built-in scenario, cached (reloaded when its file changes, or another folder's
    file stands in). Scenarios are immutable, so one object may serve concurrent requests."""
    path = builtin_path(name)
    if path is None:
        raise FileNotFoundError(f"no built-in scenario named {name[:64]!r}")
    key = (path, path.stat().st_mtime)
    hit = _BUILTINS.get(name)
    if hit is not None and hit[0] == key:
        return hit[1]
    scenario = load_scenario(path)
    _BUILTINS[name] = (key, scenario)
    return scenario


def resolve_scenario(value: str | ScenarioSpec, field: str = "scenario") -> Scenario:
    """A built-in by name (only built-ins: the API never reads arbitrary paths) or an
    inline document."""
    if isinstance(value, ScenarioSpec):
        return Scenario(value)
    names = builtin_names()
    if value not in names:
        raise InputError(
            [(field, f"no built-in scenario named {value[:64]!r} (built-ins: {', '.join(names)})")]
        )
    try:
        return builtin_scenario(value)
    except ScenarioError as exc:  # a broken asset is the server's fault, but say what
        raise InputError([(f"{field}.{f}", r) for f, r in exc.errors]) from None


# Scenario paths (as pydantic names them) that an override sets.
_OVERRIDE_OF_PATH = {
    "start": "start",
    "goal": "goal",
    "fingers.grip_force": "grip_force",
    "fingers.friction": "finger_friction",
    "planner.seed": "seed",
    "planner.time_limit": "time_limit",
    "planner.max_iterations": "max_iterations",
    "planner.max_switch_overs": "max_switch_overs",
    "planner.margin": "margin",
}


def _override_field(path: str, reason: str, changes: dict[str, Any]) -> str | None:
    if path.startswith("pushers.") and path.endswith(".friction"):
        return "pusher_friction" if "pusher_friction" in changes else None
    name = _OVERRIDE_OF_PATH.get(path)
    if name is not None and name in changes:
        return name
    for pose in ("start", "goal"):
        if f"{pose} pose" in reason and pose in changes:
            return pose
    return None


def _override_fields(path: str, reason: str, changes: dict[str, Any]) -> list[str]:
    """The override fields to blame for a scenario error at ``path``: the one that set it,
    and for a pose the grasp cannot hold, the grip overrides too (either may be the fix)."""
    name = _override_field(path, reason, changes)
    names = [] if name is None else [name]
    if path in ("start", "goal") and "cannot hold" in reason:
        names += [n for n in ("finger_friction", "grip_force") if n in changes]
    return names


def override_changes(scenario: Scenario, changes: dict[str, Any], prefix: str = "") -> dict:
    """The scenario document changes (for :meth:`Scenario.with_changes`) that the
    :class:`Overrides` fields ``changes`` make."""
    unknown = sorted(set(changes) - set(OVERRIDE_FIELDS))
    if unknown:
        raise InputError([(f"{prefix}{k}", "not an override this server knows") for k in unknown])
    top: dict[str, Any] = {}
    if "start" in changes:
        top["start"] = list(changes["start"])
    if "goal" in changes:
        top["goal"] = list(changes["goal"])
    fingers = {}
    if "grip_force" in changes:
        fingers["grip_force"] = changes["grip_force"]
    if "finger_friction" in changes:
        fingers["friction"] = changes["finger_friction"]
    if fingers:
        top["fingers"] = fingers
    if "pusher_friction" in changes:
        top["pushers"] = [
            {**p.model_dump(mode="json"), "friction": changes["pusher_friction"]}
            for p in scenario.spec.pushers
        ]
    planner = {
        k: changes[k]
        for k in ("seed", "time_limit", "max_iterations", "max_switch_overs", "margin")
        if k in changes
    }
    if planner:
        top["planner"] = planner
    return top


def apply_overrides(
    scenario: Scenario,
    changes: dict[str, Any],
    *,
    max_time_limit: float | None = None,
    prefix: str = "",
) -> Scenario:
    """The scenario with :class:`Overrides` fields applied (validated again), and the time
    budget checked against the server's maximum. Errors name the override's field."""
    return overridden(scenario, changes, max_time_limit=max_time_limit, prefix=prefix)[0]


def overridden(
    scenario: Scenario,
    changes: dict[str, Any],
    *,
    max_time_limit: float | None = None,
    prefix: str = "",
) -> tuple[Scenario, dict[str, Any]]:
    """:func:`apply_overrides`, and the document changes it made."""
    changes = {k: v for k, v in changes.items() if v is not None}
    top = override_changes(scenario, changes, prefix)
    if top:
        try:
            scenario = scenario.with_changes(**top)
        except ScenarioError as exc:
            errors = []
            for path, reason in exc.errors:
                names = _override_fields(path, reason, changes)
                if names:
                    errors.extend((f"{prefix}{name}", reason) for name in names)
                else:
                    errors.append(
                        (f"{prefix}scenario", f"with the overrides applied: {path}: {reason}")
                    )
            raise InputError(errors, rest_pose=exc.errors if exc.rest_pose else None) from None
    limit = scenario.spec.planner.time_limit
    if max_time_limit is not None and limit > max_time_limit:
        field = f"{prefix}time_limit" if "time_limit" in changes else "scenario.planner.time_limit"
        raise InputError(
            [
                (
                    field,
                    f"a time budget of {limit:g} s exceeds this server's maximum of "
                    f"{max_time_limit:g} s per plan",
                )
            ]
        )
    return scenario, top


def prepare_rows(
    scenario: Scenario,
    items: list[dict[str, Any]],
    *,
    max_time_limit: float | None = None,
    field_prefix: Callable[[int], str] | None = None,
    check: Callable[[Scenario, str], None] | None = None,
    record_refused: bool = False,
) -> list[dict[str, Any]]:
    """Rows to queue, one per item of overrides: each validated (``check(scenario,
    prefix)`` may refuse more), stored as the shared base document and the item's changes
    (the job store keeps the base once: a batch does not store its scenario per item).

    With ``record_refused``, an item whose start or goal the grasp cannot keep (the object
    off the fingers, the patch past an edge, the grasp alone unable to hold it) is not an
    error but a row with ``status`` ``"refused"`` and the reasons in ``error``: in a sweep
    over grip force or goals such a cell is part of the answer. Malformed or out-of-bounds
    values still refuse the whole request, and so does a request whose every item is
    refused (nothing would be planned): it raises the first item's refusal."""
    base = scenario.spec.model_dump_json()
    rows = []
    first_refusal = None
    for i, changes in enumerate(items):
        prefix = field_prefix(i) if field_prefix else ""
        try:
            sc, top = overridden(scenario, changes, max_time_limit=max_time_limit, prefix=prefix)
        except InputError as exc:
            if not (record_refused and exc.rest_pose):
                raise
            first_refusal = first_refusal or exc
            rows.append(_refused_row(scenario, base, changes, exc))
            continue
        if check is not None:
            check(sc, prefix)
        rows.append(
            {
                "scenario_name": sc.name,
                "base": base,
                "changes": top,
                "overrides": changes,
                "time_limit": float(sc.spec.planner.time_limit),
            }
        )
    if first_refusal is not None and all(row.get("status") == "refused" for row in rows):
        raise first_refusal
    return rows


def _refused_row(
    scenario: Scenario, base: str, changes: dict[str, Any], exc: InputError
) -> dict[str, Any]:
    reason = "; ".join(f"{pose}: {why}" for pose, why in exc.rest_pose)
    return {
        "scenario_name": scenario.name,
        "base": base,
        "changes": override_changes(scenario, changes),
        "overrides": changes,
        "time_limit": float(changes.get("time_limit") or scenario.spec.planner.time_limit),
        "status": "refused",
        "error": f"refused: {reason}",
    }


__all__ = [
    "FINAL_STATUSES",
    "Batch",
    "BatchRequest",
    "CheckRequest",
    "CheckResponse",
    "ErrorResponse",
    "InputError",
    "Job",
    "PlanRequest",
    "apply_overrides",
    "prepare_rows",
    "resolve_scenario",
]
