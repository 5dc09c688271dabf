"""Scenarios: one JSON document per grasp-and-pushers setup (DESIGN.md §4).

The pydantic models here validate a document and name the offending field in every error;
:class:`Scenario` adds the derived quantities (centre of mass, inertia, length scale) the
mechanics and the planner need.
"""

from __future__ import annotations

import json
import math
import os
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from planner.mechanics import geometry

GRAVITY = 9.81

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point2 = tuple[Finite, Finite]
Pose = tuple[Finite, Finite, Finite]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ObjectSpec(_Model):
    """The grasped object: a prism whose profile lies in the XZ plane of its own frame."""

    profile: list[Point2] = Field(
        min_length=3, description="Simple polygon (x, z) in the object frame, metres."
    )
    thickness: Finite = Field(gt=0, description="Extent along Y between the fingers, m.")
    mass: Finite = Field(gt=0, description="kg")
    com: Point2 | None = Field(None, description="Centre of mass; the profile centroid if unset.")
    inertia: Finite | None = Field(
        None, gt=0, description="Moment of inertia about Y through the COM, kg m^2."
    )
    mesh: str | None = Field(None, description="Optional display mesh (path under assets/).")
    material: str | None = None

    @field_validator("profile")
    @classmethod
    def _simple(cls, profile: list[Point2]) -> list[Point2]:
        if not geometry.is_simple(np.asarray(profile, dtype=float)):
            raise ValueError("profile must be a simple (non-self-intersecting) polygon")
        return profile


class FingerSpec(_Model):
    """Both finger pads: one circular patch, seen in XZ, fixed in the gripper frame."""

    center: Point2 = (0.0, 0.0)
    radius: Finite = Field(gt=0, description="Patch radius, m.")
    grip_force: Finite = Field(gt=0, description="Squeeze force of each finger, N.")
    friction: Finite = Field(ge=0, description="Finger-object friction coefficient.")
    rings: int = Field(2, ge=0, le=8, description="Rings of points around the centre point.")


class PusherSpec(_Model):
    """An external pusher: a segment or a point on the object's boundary (object frame)."""

    name: str = Field(min_length=1, max_length=64)
    segment: tuple[Point2, Point2] | None = None
    point: Point2 | None = None
    friction: Finite = Field(ge=0, description="Pusher-object friction coefficient.")
    points: int = Field(5, ge=2, le=64, description="Point contacts along a segment.")

    @model_validator(mode="after")
    def _one_geometry(self) -> PusherSpec:
        if (self.segment is None) == (self.point is None):
            raise ValueError("a pusher has exactly one of 'segment' or 'point'")
        if self.segment is not None and math.dist(*self.segment) < 1e-6:
            raise ValueError("segment endpoints must differ")
        return self


class GoalTolerance(_Model):
    position: Finite = Field(1e-3, gt=0, description="m")
    angle: Finite = Field(math.radians(1.0), gt=0, description="rad")


class PlannerSettings(_Model):
    """T-RRT* settings (DESIGN.md §3); every field has a default."""

    step: Finite = Field(1e-3, gt=0, description="Unit step length in the C-space metric, m.")
    goal_tolerance: GoalTolerance = GoalTolerance()
    goal_bias: Finite = Field(0.1, ge=0, le=1)
    max_switch_overs: int = Field(0, ge=0, description="Stop once a plan has at most this many.")
    time_limit: Finite = Field(5.0, gt=0, description="s")
    max_iterations: int = Field(200_000, ge=1)
    max_nodes: int = Field(200_000, ge=10, description="Memory bound on the tree.")
    seed: int = Field(0, ge=0)
    rho: Finite | None = Field(None, gt=0, description="Length scale of theta in the metric.")
    switch_cost: Finite = Field(1.0, ge=0)
    keep_cost: Finite = Field(0.1, ge=0, description="Path cost per unit step.")
    margin: Finite = Field(0.0, ge=0, lt=1, description="Friction fraction a step must spare.")
    near_radius: Finite = Field(5e-3, gt=0, description="RRT* neighbourhood, m.")
    keep_pusher_rate: Finite = Field(
        0.4, ge=0, le=1, description="Random extensions that keep the parent's pusher."
    )
    temperature: Finite = Field(
        0.05, gt=0, description="Initial T-RRT temperature (per unit of normalised cost)."
    )
    temperature_rate: Finite = Field(2.0, gt=1)
    max_fails: int = Field(20, ge=1, description="Transition fails before heating.")
    theta_margin: Finite = Field(
        math.pi / 4, ge=0, le=math.pi, description="Sampled theta beyond start and goal, rad."
    )
    workspace: tuple[Point2, Point2] | None = Field(
        None, description="((xmin, zmin), (xmax, zmax)) bounds of the object origin, m."
    )
    steer: Literal["none", "cones"] = Field(
        "cones",
        description="How an extension picks its direction: 'none' steps straight at the "
        "sample and stops at the first step no pusher can make stably; 'cones' takes the "
        "closest stable step in the pushers' motion cones and stops only where no pusher "
        "can move towards the sample.",
    )


class ScenarioSpec(_Model):
    """The JSON document of a scenario."""

    name: str = Field(min_length=1, max_length=128)
    description: str = ""
    object: ObjectSpec
    fingers: FingerSpec
    pushers: list[PusherSpec] = Field(min_length=1, max_length=32)
    start: Pose = (0.0, 0.0, 0.0)
    goal: Pose
    facets: int = Field(16, ge=3, le=256, description="Facets of sticking friction polygons.")
    time_step: Finite = Field(0.1, gt=0, description="Quasi-dynamic step length h, s.")
    stick_tolerance: Finite = Field(
        1e-3, gt=0, lt=1, description="Relative speed below which a finger point sticks."
    )
    gravity: Finite = Field(GRAVITY, ge=0)
    planner: PlannerSettings = PlannerSettings()
    notes: dict[str, str] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> ScenarioSpec:
        profile = geometry.counter_clockwise(np.asarray(self.object.profile, dtype=float))
        names = [p.name for p in self.pushers]
        if len(set(names)) != len(names):
            raise ValueError("pushers: names must be unique")
        for i, pusher in enumerate(self.pushers):
            ends = pusher.segment if pusher.segment is not None else (pusher.point, None)
            a = np.asarray(ends[0], dtype=float)
            b = None if ends[1] is None else np.asarray(ends[1], dtype=float)
            if geometry.edge_of(profile, a, b, tol=1e-6) is None:
                what = "segment" if pusher.segment is not None else "point"
                raise ValueError(
                    f"pushers.{i}.{what}: pusher {pusher.name!r} does not lie on one edge of "
                    "the object's profile"
                )
            if b is None and np.min(np.linalg.norm(profile - a, axis=1)) < 1e-6:
                raise ValueError(
                    f"pushers.{i}.point: pusher {pusher.name!r} is on a corner of the profile, "
                    "where its normal is not defined; move it onto an edge"
                )
        if self.object.com is not None:
            # A real part's centre of mass may lie off its material (a ring, an L-bracket,
            # the piece of a mesh's section the fingers hold), but not far from it.
            com, polygon = np.asarray([self.object.com]), geometry.Polygon(profile)
            size = float(np.ptp(profile, axis=0).max())
            if not polygon.contains(com)[0] and polygon.clearance(com)[0] > size:
                raise ValueError(
                    "object.com: centre of mass must lie within the profile's own size of it "
                    f"(it is {polygon.clearance(com)[0] * 1e3:.4g} mm off a profile "
                    f"{size * 1e3:.4g} mm across)"
                )
        if not grasp_on_profile(self, np.asarray(self.start, dtype=float), profile):
            raise ValueError(
                "fingers: the finger patch is not on the object at the start pose "
                "(every point of the patch must lie inside the profile)"
            )
        return self


def patch_on_profile(
    polygon: geometry.Polygon, center: np.ndarray, radius: float, q: np.ndarray
) -> np.ndarray:
    """(B,) bool: does the whole finger disc (``center`` (2,) in the gripper frame) lie
    inside the object's profile at each pose of q (B, 3)?"""
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    dx, dz = center[0] - q[:, 0], center[1] - q[:, 1]
    centre = np.stack([c * dx - s * dz, s * dx + c * dz], axis=1)  # R(theta)^T (f - o)
    return polygon.contains(centre) & (polygon.clearance(centre) >= radius)


def grasp_on_profile(spec: ScenarioSpec, q: np.ndarray, profile_ccw: np.ndarray) -> bool:
    """True when the whole finger disc lies inside the object's profile at pose q (3,)."""
    f = spec.fingers
    polygon = geometry.Polygon(profile_ccw)
    return bool(patch_on_profile(polygon, np.asarray(f.center, float), f.radius, q[None])[0])


class Scenario:
    """A validated scenario with its derived quantities.

    Attributes are numpy arrays in SI units: ``profile`` (N, 2) CCW in the object frame,
    ``com`` (2,) object frame, ``inertia`` about Y through the COM, ``rho`` the metric's
    length scale (radius of gyration unless the planner settings give one).
    """

    def __init__(self, spec: ScenarioSpec):
        self.spec = spec
        self.profile = geometry.counter_clockwise(np.asarray(spec.object.profile, dtype=float))
        self.polygon = geometry.Polygon(self.profile)
        self.mass = spec.object.mass
        self.com = (
            np.asarray(spec.object.com, dtype=float)
            if spec.object.com is not None
            else geometry.centroid(self.profile)
        )
        if spec.object.inertia is not None:
            self.inertia = spec.object.inertia
        else:
            area = abs(geometry.signed_area(self.profile))
            self.inertia = self.mass / area * geometry.polar_moment(self.profile, self.com)
        self.radius_of_gyration = math.sqrt(self.inertia / self.mass)
        self.rho = spec.planner.rho or self.radius_of_gyration
        self.start = np.asarray(spec.start, dtype=float)
        self.goal = np.asarray(spec.goal, dtype=float)

    @property
    def name(self) -> str:
        return self.spec.name

    @cached_property
    def pusher_names(self) -> list[str]:
        return [p.name for p in self.spec.pushers]

    def grasp_maintained(self, q: np.ndarray) -> bool:
        f = self.spec.fingers
        q = np.asarray(q, dtype=float).reshape(1, 3)
        return bool(patch_on_profile(self.polygon, np.asarray(f.center, float), f.radius, q)[0])

    def with_changes(self, **changes: object) -> Scenario:
        """A new validated scenario with top-level fields replaced (nested dicts merge);
        raises :class:`ScenarioError` naming the fields the changes broke."""
        data = self.spec.model_dump(mode="json")
        _merge(data, changes)
        return parse_scenario(data, source=f"{self.name!r} with changes")

    def to_json(self) -> str:
        return self.spec.model_dump_json(indent=2)


def _merge(base: dict, changes: dict) -> None:
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = value


class ScenarioError(ValueError):
    """A scenario was refused; ``errors`` lists (field, reason) pairs."""

    def __init__(self, source: str, errors: list[tuple[str, str]]):
        self.source = source
        self.errors = errors
        lines = "\n".join(f"  {field}: {reason}" for field, reason in errors)
        super().__init__(f"invalid scenario {source}:\n{lines}")


def describe_validation_error(exc: ValidationError) -> list[tuple[str, str]]:
    """(field path, reason) pairs from a pydantic error, paths joined with dots."""
    out = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "(document)"
        msg = err["msg"].removeprefix("Value error, ")
        out.append((loc, msg))
    return out


def parse_scenario(data: dict | str, source: str = "<document>") -> Scenario:
    """Validate a scenario document (dict or JSON text); raises :class:`ScenarioError`."""
    try:
        if isinstance(data, str):
            spec = ScenarioSpec.model_validate_json(data)
        else:
            spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(source, describe_validation_error(exc)) from None
    return Scenario(spec)


def assets_dir() -> Path:
    """The ``assets/`` folder (override with ``PREPUSH_ASSETS``)."""
    env = os.environ.get("PREPUSH_ASSETS")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "assets"


def builtin_names() -> list[str]:
    return sorted(p.stem for p in (assets_dir() / "scenarios").glob("*.json"))


def load_scenario(name_or_path: str | os.PathLike) -> Scenario:
    """Load a scenario from a file path, or a built-in by name (``assets/scenarios``)."""
    path = Path(name_or_path)
    if not path.exists():
        candidate = assets_dir() / "scenarios" / f"{name_or_path}.json"
        if not candidate.exists():
            raise FileNotFoundError(
                f"no scenario file or built-in named {str(name_or_path)!r} "
                f"(built-ins: {', '.join(builtin_names())})"
            )
        path = candidate
    text = path.read_text()
    try:
        json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(str(path), [("(document)", f"not JSON: {exc}")]) from None
    return parse_scenario(text, source=str(path))
