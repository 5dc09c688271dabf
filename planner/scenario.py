"""Scenarios: one JSON document per grasp-and-pushers setup (DESIGN.md §4).

The pydantic models here validate a document and name the offending field in every error;
:class:`Scenario` adds the derived quantities (centre of mass, inertia, length scale) the
mechanics and the planner need.
"""

from __future__ import annotations

import json
import math
import os
import re
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from planner.asset_folders import builtin_names, builtin_path
from planner.mechanics import geometry
from planner.mechanics.grasp_hold import GraspHold, grasp_hold
from planner.mechanics.limit_surface import patch_limit_surface

GRAVITY = 9.81


def _a_number(value: object) -> object:
    # JSON users expect a number to be a number: no "7" for 7, no true for 1.
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"must be a JSON number, not {type(value).__name__}")
    return value


Finite = Annotated[float, BeforeValidator(_a_number), Field(allow_inf_nan=False)]
Int = Annotated[int, BeforeValidator(_a_number)]


def bounded(
    lo: float,
    hi: float,
    unit: str,
    why: str,
    *,
    open_lo: bool = False,
    open_hi: bool = False,
    kind: type = float,
) -> object:
    """A number type with physical bounds [lo, hi] (``open_lo``/``open_hi``: excluded) and
    the reason for them, stated in the JSON schema and in the error (DESIGN.md §6)."""
    u = f" {unit}" if unit else ""
    text = f"must be {'>' if open_lo else '>='} {lo:g}{u} and {'<' if open_hi else '<='} {hi:g}{u}"

    def check(value: float) -> float:
        low = value <= lo if open_lo else value < lo
        high = value >= hi if open_hi else value > hi
        if low or high:
            raise ValueError(f"{text} ({why})")
        return value

    limits = {
        "exclusiveMinimum" if open_lo else "minimum": lo,
        "exclusiveMaximum" if open_hi else "maximum": hi,
    }
    base = Finite if kind is float else Int
    return Annotated[base, AfterValidator(check), Field(json_schema_extra=limits)]


# Physical bounds (DESIGN.md §6). Everything is SI; the reason goes into the error.
MAX_EXTENT = 1.0
"""m: coordinates in the object and gripper frames (a hand-held part fits in 1 m)."""
MAX_PROFILE_VERTICES = 1000
"""Vertices of a profile: work per validated request and per planner step is linear in it."""
MIN_EDGE = 1e-6
"""m: shorter profile edges have no usable normal."""
Coordinate = bounded(
    -MAX_EXTENT, MAX_EXTENT, "m", "positions within 1 m of the origin; a gripper is smaller"
)
Angle = bounded(-4 * math.pi, 4 * math.pi, "rad", "two turns either way")
Length = bounded(1e-4, MAX_EXTENT, "m", "sizes from 0.1 mm to 1 m")
Fraction = bounded(0.0, 1.0, "", "a fraction")
Cost = bounded(0.0, 1e6, "", "a cost weight")
FrictionCoefficient = bounded(
    0.0, 5.0, "", "a dry friction coefficient; rubber on metal is about 1, sticky pads 2 to 3"
)
GripForce = bounded(1e-3, 5e3, "N", "from 1 mN to the 5 kN of an industrial gripper")
Mass = bounded(1e-4, 100.0, "kg", "from 0.1 g to 100 kg in a hand")
Inertia = bounded(1e-15, 100.0, "kg m^2", "a part of at most 100 kg and 1 m")
Seed = bounded(0, 2**63 - 1, "", "a 64-bit random seed", kind=int)
TimeLimit = bounded(0.0, 3600.0, "s", "at most an hour per plan", open_lo=True)
MaxIterations = bounded(1, 10**9, "", "iterations of one plan", kind=int)
MaxSwitchOvers = bounded(0, 1000, "", "switch-overs in one plan", kind=int)
Margin = bounded(0.0, 1.0, "", "a friction fraction", open_hi=True)
Point2 = tuple[Coordinate, Coordinate]
Pose = tuple[Coordinate, Coordinate, Angle]
Motion = tuple[
    bounded(-0.1, 0.1, "m", "one quasi-static push step is small"),
    bounded(-0.1, 0.1, "m", "one quasi-static push step is small"),
    bounded(-math.pi, math.pi, "rad", "one push step turns less than half a turn"),
]
ShortText = Annotated[str, Field(max_length=256)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ObjectSpec(_Model):
    """The grasped object: a prism whose profile lies in the XZ plane of its own frame."""

    profile: list[Point2] = Field(
        min_length=3,
        max_length=MAX_PROFILE_VERTICES,
        description="Simple polygon (x, z) in the object frame, metres.",
    )
    thickness: Length = Field(description="Extent along Y between the fingers, m.")
    mass: Mass = Field(description="kg")
    com: Point2 | None = Field(None, description="Centre of mass; the profile centroid if unset.")
    inertia: Inertia | None = Field(
        None, description="Moment of inertia about Y through the COM, kg m^2."
    )
    mesh: ShortText | None = Field(
        None, description="Optional display mesh (path in an assets folder)."
    )
    material: Annotated[str, Field(max_length=64)] | None = None

    @field_validator("profile")
    @classmethod
    def _simple(cls, profile: list[Point2]) -> list[Point2]:
        points = np.asarray(profile, dtype=float)
        edges = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
        if edges.min() < MIN_EDGE:
            i = int(edges.argmin())
            raise ValueError(
                f"edge {i} is shorter than {MIN_EDGE:g} m (repeated vertex?): "
                "an edge needs a length to have a normal"
            )
        if not geometry.is_simple(points):
            raise ValueError("profile must be a simple (non-self-intersecting) polygon")
        size = points.max(axis=0) - points.min(axis=0)
        if size.min() < 1e-4:
            raise ValueError("the profile must be at least 0.1 mm across in x and in z")
        return profile


class FingerSpec(_Model):
    """Both finger pads: one circular patch, seen in XZ, fixed in the gripper frame."""

    center: Point2 = (0.0, 0.0)
    radius: Length = Field(description="Patch radius, m.")
    grip_force: GripForce = Field(description="Squeeze force of each finger, N.")
    friction: FrictionCoefficient = Field(description="Finger-object friction coefficient.")
    rings: bounded(0, 8, "", "ring k adds 6k points: 217 points at 8", kind=int) = Field(
        2,
        description="Rings of points around the centre point (the 'points' model; the "
        "others use them only to show slip in the scene).",
    )
    model: Literal["disc", "ellipsoid", "points"] = Field(
        "disc",
        description="Patch friction model: 'disc' (the uniform disc's exact limit surface), "
        "'ellipsoid' (its ellipsoidal approximation), 'points' (the paper's point contacts: "
        "a centre point and rings, DESIGN.md §2).",
    )


class PusherSpec(_Model):
    """An external pusher: a segment or a point on the object's boundary (object frame)."""

    name: str = Field(min_length=1, max_length=64)
    segment: tuple[Point2, Point2] | None = None
    point: Point2 | None = None
    friction: FrictionCoefficient = Field(description="Pusher-object friction coefficient.")
    points: bounded(2, 64, "", "a segment's cone is spanned by its end points", kind=int) = Field(
        5, description="Point contacts along a segment."
    )

    @model_validator(mode="after")
    def _one_geometry(self) -> PusherSpec:
        if (self.segment is None) == (self.point is None):
            raise ValueError("a pusher has exactly one of 'segment' or 'point'")
        if self.segment is not None and math.dist(*self.segment) < 1e-6:
            raise ValueError("segment endpoints must differ")
        return self


class GoalTolerance(_Model):
    position: bounded(1e-6, 0.1, "m", "from 1 um to 10 cm") = Field(1e-3, description="m")
    angle: bounded(1e-6, math.pi, "rad", "up to half a turn") = Field(
        math.radians(1.0), description="rad"
    )


class PlannerSettings(_Model):
    """T-RRT* settings (DESIGN.md §3); every field has a default."""

    step: bounded(1e-5, 0.1, "m", "from 10 um to 10 cm per unit step") = Field(
        1e-3, description="Unit step length in the C-space metric, m."
    )
    goal_tolerance: GoalTolerance = GoalTolerance()
    goal_bias: Fraction = Field(0.1, description="Share of samples drawn at the goal.")
    max_switch_overs: MaxSwitchOvers = Field(
        0,
        description="Stopping threshold: the search goes on improving its best plan until "
        "one has at most this many switch-overs, or its budget ends (then the best plan "
        "found is the answer). It prunes no branch.",
    )
    switch_over_cap: MaxSwitchOvers | None = Field(
        None,
        description="Hard cap: no branch switches pushers more often than this, so a goal "
        "that needs more gets no plan. null (the default): no cap.",
    )
    time_limit: TimeLimit = Field(5.0, description="s")
    max_iterations: MaxIterations = 200_000
    max_nodes: bounded(10, 10**7, "", "about 1 kB of memory per node", kind=int) = Field(
        200_000, description="Memory bound on the tree."
    )
    seed: Seed = 0
    rho: bounded(1e-4, MAX_EXTENT, "m", "a length scale of the object") | None = Field(
        None, description="Length scale of theta in the metric."
    )
    switch_cost: Cost = 1.0
    keep_cost: Cost = Field(0.1, description="Path cost per unit step.")
    margin: Margin = Field(0.0, description="Friction fraction a step must spare.")
    hold_margin: Margin | None = Field(
        0.15,
        description="Friction fraction the grasp alone must spare holding the object at rest "
        "at the start, the goal and every switch-over (no pusher). null: no such demand "
        "(the paper's planner, which assumes a pusher is always there).",
    )
    grasp_clearance: bounded(0.0, 0.05, "m", "up to 5 cm") = Field(
        1e-3,
        description="Least distance, m, between the finger patch and the profile's boundary "
        "along the whole plan.",
    )
    near_radius: bounded(1e-5, MAX_EXTENT, "m", "a neighbourhood in the C-space metric") = Field(
        5e-3, description="RRT* neighbourhood, m."
    )
    keep_pusher_rate: Fraction = Field(
        0.4, description="Random extensions that keep the parent's pusher."
    )
    temperature: bounded(0.0, 1e6, "", "a T-RRT temperature", open_lo=True) = Field(
        0.05, description="Initial T-RRT temperature (per unit of normalised cost)."
    )
    temperature_rate: bounded(1.0, 100.0, "", "a heating factor", open_lo=True) = 2.0
    max_fails: bounded(1, 10**6, "", "fails before heating", kind=int) = Field(
        5, description="Transition fails before heating."
    )
    theta_margin: bounded(0.0, math.pi, "rad", "up to half a turn") = Field(
        math.pi / 4, description="Sampled theta beyond start and goal, rad."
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

    @field_validator("workspace")
    @classmethod
    def _ordered(cls, box: tuple[Point2, Point2] | None) -> tuple[Point2, Point2] | None:
        if box is not None and not (box[0][0] < box[1][0] and box[0][1] < box[1][1]):
            raise ValueError("workspace: (xmin, zmin) must be below (xmax, zmax)")
        return box


class ScenarioSpec(_Model):
    """The JSON document of a scenario."""

    name: str = Field(min_length=1, max_length=128)
    description: str = Field("", max_length=10_000)
    object: ObjectSpec
    fingers: FingerSpec
    pushers: list[PusherSpec] = Field(min_length=1, max_length=32)
    start: Pose = (0.0, 0.0, 0.0)
    goal: Pose
    facets: bounded(3, 256, "", "facets of a friction polygon", kind=int) = Field(
        16, description="Facets of sticking friction polygons."
    )
    time_step: bounded(1e-4, 10.0, "s", "a quasi-dynamic step from 0.1 ms to 10 s") = Field(
        0.1, description="Quasi-dynamic step length h, s."
    )
    stick_tolerance: bounded(1e-12, 1.0, "", "a relative speed", open_hi=True) = Field(
        1e-3, description="Relative speed below which a finger point sticks."
    )
    gravity: bounded(0.0, 100.0, "m/s^2", "up to 10 g") = GRAVITY
    planner: PlannerSettings = PlannerSettings()
    notes: dict[Annotated[str, Field(max_length=64)], Annotated[str, Field(max_length=4000)]] = (
        Field(default_factory=dict, max_length=64)
    )

    @model_validator(mode="after")
    def _consistent(self) -> ScenarioSpec:
        profile = geometry.counter_clockwise(np.asarray(self.object.profile, dtype=float))
        names = [p.name for p in self.pushers]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(
                    f"pushers.{i}.name: {name[:64]!r} is also the name of pushers."
                    f"{names.index(name)}; names must be unique"
                )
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
        problems = []
        for pose in ("start", "goal"):
            q = np.asarray(getattr(self, pose), dtype=float)
            for kind, reason in rest_pose_problems(self, q, profile):
                # Blame the pose, unless the patch does not fit where the start puts it.
                field = "fingers.radius" if pose == "start" and kind == "overhang" else pose
                problems.append(f"{field}: {reason}")
        if problems:
            # Its own error type: the document is well formed, the poses are refused on
            # physical grounds (a sweep records such a cell instead of refusing the sweep).
            problems = "\n".join(problems)
            raise PydanticCustomError(REST_POSE_ERROR, "{problems}", {"problems": problems})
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


class PatchFit:
    """:func:`patch_on_profile` for one profile, patch centre and radius, with everything
    that does not depend on the pose computed once: the planner asks it at every pose it
    visits, mostly one to eight at a time, where the cost is the number of numpy calls.

    On a convex profile (every built-in but the T-shape) the profile is the intersection
    of its edges' inner half-planes, so the disc fits iff its centre lies at least
    ``radius`` inside every edge's line: one product per batch. Other profiles take
    :func:`patch_on_profile`'s test (even-odd membership and the distance to the nearest
    edge). A single pose is tested on Python floats. ``low``/``high`` (2,), if given,
    also bound the pose's origin (x, z). The verdicts are patch_on_profile's up to float
    round-off (a test compares them)."""

    def __init__(
        self,
        polygon: geometry.Polygon,
        center: np.ndarray,
        radius: float,
        low: np.ndarray | None = None,
        high: np.ndarray | None = None,
    ):
        self.polygon = polygon
        self.center = np.asarray(center, dtype=float)
        self.radius = float(radius)
        self.low = None if low is None else np.asarray(low, dtype=float)[:2]
        self.high = None if high is None else np.asarray(high, dtype=float)[:2]
        a, e = polygon.a, polygon.e
        turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        # Strictly: a straight angle's round-off may go either way, so it takes the
        # general test.
        self.convex = geometry.signed_area(a) > 0 and bool(np.all(turn > 0.0))
        length = np.sqrt(polygon.e_len2)
        self.normals = np.stack([-e[:, 1], e[:, 0]], axis=1) / length[:, None]  # inward (CCW)
        self.offsets = (self.normals * a).sum(axis=1)
        self._lines = list(
            zip(
                self.normals[:, 0].tolist(),
                self.normals[:, 1].tolist(),
                self.offsets.tolist(),
                strict=True,
            )
        )
        self._edges = list(
            zip(
                a[:, 0].tolist(),
                a[:, 1].tolist(),
                polygon.b[:, 1].tolist(),
                e[:, 0].tolist(),
                e[:, 1].tolist(),
                polygon.e_len2.tolist(),
                polygon._slope.tolist(),
                strict=True,
            )
        )
        self._bounds = (
            None
            if self.low is None or self.high is None
            else (*self.low.tolist(), *self.high.tolist())
        )

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool for poses q (B, 3)."""
        q = np.asarray(q, dtype=float)
        if len(q) == 1:
            return np.array([self._one(*q[0].tolist())])
        if self.convex:
            c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
            dx, dz = self.center[0] - q[:, 0], self.center[1] - q[:, 1]
            px, pz = c * dx - s * dz, s * dx + c * dz  # R(theta)^T (f - o)
            inside = px[:, None] * self.normals[:, 0] + pz[:, None] * self.normals[:, 1]
            ok = (inside - self.offsets).min(axis=1) >= self.radius
        else:
            ok = patch_on_profile(self.polygon, self.center, self.radius, q)
        if self.low is not None and self.high is not None:
            xz = q[:, :2]
            ok &= ((xz >= self.low) & (xz <= self.high)).all(axis=1)
        return ok

    def _one(self, x: float, z: float, theta: float) -> bool:
        if self._bounds is not None:
            x0, z0, x1, z1 = self._bounds
            if not (x0 <= x <= x1 and z0 <= z <= z1):
                return False
        c, s = math.cos(theta), math.sin(theta)
        dx, dz = float(self.center[0]) - x, float(self.center[1]) - z
        px, pz = c * dx - s * dz, s * dx + c * dz
        r = self.radius
        if self.convex:
            return all(nx * px + nz * pz - off >= r for nx, nz, off in self._lines)
        # patch_on_profile's arithmetic, edge by edge.
        crossings = 0
        least = math.inf
        for ax, az, bz, ex, ez, len2, slope in self._edges:
            if (az > pz) != (bz > pz) and px < ax + (pz - az) * slope:
                crossings += 1
            ux, uz = px - ax, pz - az
            t = min(max((ux * ex + uz * ez) / len2, 0.0), 1.0)
            gx, gz = ux - t * ex, uz - t * ez
            least = min(least, gx * gx + gz * gz)
        return crossings % 2 == 1 and math.sqrt(least) >= r


def rest_hold(spec: ScenarioSpec, q: np.ndarray, profile_ccw: np.ndarray) -> GraspHold:
    """The grasp-alone hold at pose q (3,): the finger patch's limit surface (the exact disc
    unless the ellipsoid is chosen) against the weight. The scenario's validation and the
    scene's hold verdict both ask this; ``StablePushModel.grasp_hold`` (``prepush check``, the
    planner's rest test) builds the same surface (a test holds them equal)."""
    f = spec.fingers
    com = (
        np.asarray(spec.object.com, dtype=float)
        if spec.object.com is not None
        else geometry.centroid(profile_ccw)
    )
    model = "ellipsoid" if f.model == "ellipsoid" else "disc"
    surface = patch_limit_surface(f.radius, f.grip_force, f.friction, model)
    weight = spec.object.mass * spec.gravity
    return grasp_hold(surface, q, com, np.asarray(f.center, dtype=float), weight)


def rest_pose_problems(
    spec: ScenarioSpec, q: np.ndarray, profile_ccw: np.ndarray
) -> list[tuple[str, str]]:
    """Why the object cannot be left at pose q (3,) with no pusher, as (kind, reason) pairs:
    ``"off"`` the finger centre off the object, ``"overhang"`` the patch past an edge,
    ``"clearance"`` nearer an edge than ``planner.grasp_clearance``, ``"hold"`` the grasp
    alone unable to hold it with ``planner.hold_margin`` (DESIGN.md §2, grasp-alone hold).
    Empty if none."""
    f, p = spec.fingers, spec.planner
    polygon = geometry.Polygon(profile_ccw)
    centre = geometry.to_object(q, np.asarray([f.center], dtype=float))
    if not polygon.contains(centre)[0]:
        return [("off", "the finger centre is off the object (the fingers must hold the object)")]
    clear = float(polygon.clearance(centre)[0])
    gap = clear - f.radius
    out = []
    if gap < 0:
        out.append(
            (
                "overhang",
                f"the finger patch (radius {f.radius * 1e3:.3g} mm) reaches past the profile: "
                f"its centre is {clear * 1e3:.3g} mm from an edge",
            )
        )
    elif gap < p.grasp_clearance:
        out.append(
            (
                "clearance",
                f"the finger patch comes within {gap * 1e3:.2f} mm of the profile's edge; "
                f"planner.grasp_clearance asks for {p.grasp_clearance * 1e3:.2f} mm",
            )
        )
    hold = rest_hold(spec, q, profile_ccw)
    if p.hold_margin is not None and hold.margin < p.hold_margin:
        # The gauge is linear in 1 / mu: with unit friction it is the friction needed (also
        # when the fingers have none, where the margin is -1).
        model = "ellipsoid" if f.model == "ellipsoid" else "disc"
        surface = patch_limit_surface(f.radius, f.grip_force, f.friction, model)
        needed = float(patch_limit_surface(f.radius, f.grip_force, 1.0, model).gauge(hold.wrench))
        _, fz, ty = hold.wrench
        out.append(
            (
                "hold",
                f"the grasp alone cannot hold the object at rest here with the "
                f"{p.hold_margin:.0%} hold margin (planner.hold_margin): it needs finger friction "
                f"{needed:.3g} and must hold with {(1 - p.hold_margin) * f.friction:.3g} "
                f"(fingers.friction {f.friction:g}); hold margin {hold.margin:.3f}. The patch "
                f"must carry {fz:.3g} N and {abs(ty):.3g} N m about its centre; alone it can "
                f"carry {surface.force_limit:.3g} N or {surface.torque_limit:.3g} N m",
            )
        )
    return out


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
        merge_changes(data, changes)
        return parse_scenario(data, source=f"{self.name!r} with changes")

    def to_json(self) -> str:
        return self.spec.model_dump_json(indent=2)


def merge_changes(base: dict, changes: dict) -> None:
    """Apply ``changes`` to the document ``base`` in place: nested dicts merge, anything
    else replaces."""
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merge_changes(base[key], value)
        else:
            base[key] = value


REST_POSE_ERROR = "rest_pose"
"""The pydantic error type of :func:`rest_pose_problems` at the start or the goal."""


class ScenarioError(ValueError):
    """A scenario was refused; ``errors`` lists (field, reason) pairs. ``rest_pose``: every
    reason is that the object cannot be left at the start or the goal
    (:func:`rest_pose_problems`), i.e. the document is well formed and the refusal physical."""

    def __init__(self, source: str, errors: list[tuple[str, str]], *, rest_pose: bool = False):
        self.source = source
        self.errors = errors
        self.rest_pose = rest_pose
        lines = "\n".join(f"  {field}: {reason}" for field, reason in errors)
        super().__init__(f"invalid scenario {source}:\n{lines}")


def describe_validation_error(exc: ValidationError) -> list[tuple[str, str]]:
    """(field path, reason) pairs from a pydantic error, paths joined with dots."""
    out = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        # A model-level check names the field it means, one reason a line: "goal: ...".
        model_level = err["type"] in ("value_error", REST_POSE_ERROR)
        lines = msg.split("\n") if model_level else [msg]
        for line in lines:
            named = _NAMED.match(line) if model_level else None
            if named:
                out.append((f"{loc}.{named.group(1)}" if loc else named.group(1), named.group(2)))
            else:
                out.append((loc or "(document)", line))
    return out


_NAMED = re.compile(r"^([A-Za-z_]\w*(?:\.\w+)*): (.+)$", re.S)


def parse_scenario(data: dict | str, source: str = "<document>") -> Scenario:
    """Validate a scenario document (dict or JSON text); raises :class:`ScenarioError`."""
    try:
        if isinstance(data, str):
            spec = ScenarioSpec.model_validate_json(data)
        else:
            spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        rest_pose = all(err["type"] == REST_POSE_ERROR for err in exc.errors())
        raise ScenarioError(source, describe_validation_error(exc), rest_pose=rest_pose) from None
    return Scenario(spec)


def load_scenario(name_or_path: str | os.PathLike) -> Scenario:
    """Load a scenario from a file path, or a built-in by name (:mod:`planner.asset_folders`)."""
    path = Path(name_or_path)
    if not path.exists():
        candidate = builtin_path(str(name_or_path))
        if candidate is None:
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
