"""Scenarios from mesh files (STL, OBJ, PLY): the profile, mass and inertia of a real part.

Frames (DESIGN.md §1). The file's own axes (X, Y, Z, in its units) are turned onto the
object frame by a proper rotation that puts the **grasp axis** on +Y:

- ``grasp_axis="y"``: object (x, y, z) = mesh (X, Y, Z);
- ``grasp_axis="z"``: object (x, y, z) = mesh (X, Z, -Y) (a -90 degree turn about X);
- ``grasp_axis="x"``: object (x, y, z) = mesh (-Y, X, Z) (a +90 degree turn about Z).

The mesh is scaled to metres (``units``) and the object frame's origin is put at the centre
of mass (the built-ins' convention). The profile is the cross-section in the plane of
motion through the grasp: the object-frame plane ``y = offset`` (``offset = 0`` is the plane
through the centre of mass, where the fingers' squeeze line passes). Mass, centre of mass
and the inertia about Y come from the mesh itself (a uniform density), not from the
profile, so a part that is not a prism keeps its true mass properties; the planar model is
then an approximation and the report says so.

Sections with several pieces or with holes: the profile is the piece the fingers hold (the
one around the centre of mass, else the largest), and a piece with holes is cut through
each hole into hole-free parts, of which the profile is the one the fingers hold. Cut
edges are inside the material: no pusher is proposed on them, and keeping the finger patch
inside the smaller piece is conservative.

Every error is a :class:`~planner.scenario.ScenarioError` with (field, reason) pairs, and
the scenario is validated by :func:`~planner.scenario.parse_scenario` like any other.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import shapely
import trimesh
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from shapely import geometry as sg
from shapely import ops

from planner.mechanics import geometry
from planner.mechanics.grasp_hold import hold_wrench
from planner.mechanics.limit_surface import patch_limit_surface
from planner.scenario import (
    GRAVITY,
    Scenario,
    ScenarioError,
    describe_validation_error,
    parse_scenario,
    patch_on_profile,
)

UNITS = {"m": 1.0, "mm": 1e-3}
FILE_TYPES = ("stl", "obj", "ply")
MAX_MESH_BYTES = 32 << 20
"""Largest mesh file accepted (a binary STL of about 670 000 triangles)."""
MAX_FACES = 1_000_000
MAX_PROFILE_VERTICES = 128
"""Profiles are simplified (Douglas-Peucker, growing tolerance) down to this many vertices:
the planner tests the finger patch against every edge at every step."""
STRAIGHT_TOLERANCE = 1e-7
"""m: a vertex this close to the line through its neighbours is not a corner."""
PRISM_TOLERANCE = 1e-4
"""Relative area by which sections across the thickness may differ for a prism."""
LARGE_PART = 1.0
"""m: a part larger than this across is almost certainly in other units (and beyond the
scenario's bounds)."""
SMALL_PART = 1e-3

DEFAULT_FINGER_RADIUS = 6e-3
MIN_FINGER_RADIUS = 1e-3
GRASP_MARGIN = 1e-3
"""m: the finger patch starts at least this far inside the profile's edges."""
HOLD_FACTOR = 4.5
"""Finger friction capacity over the load of gravity at the start grasp (the square-prism
built-ins: 2 * 0.5 * 9 N = 9 N against 1.98 N)."""
MAX_GRIP = 50.0
MAX_PUSHERS = 4
PUSHER_FILL = 0.8
"""A proposed pusher covers this share of its edge, centred (off the corners)."""
GOAL_SLIDE = 10e-3

GraspAxis = Literal["x", "y", "z"]

# object = R @ mesh, a proper rotation per grasp axis (see the module docstring).
AXES = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
}


class MeshOptions(BaseModel):
    """How to read a mesh and what to choose for the grasp (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    units: Literal["m", "mm"] = Field("m", description="Length unit of the file's coordinates.")
    density: float | None = Field(
        None, gt=0, le=25_000, allow_inf_nan=False, description="kg/m^3 (give this or mass)."
    )
    mass: float | None = Field(
        None, gt=0, le=1_000, allow_inf_nan=False, description="kg (give this or density)."
    )
    grasp_axis: GraspAxis = Field("y", description="The mesh axis the fingers squeeze along.")
    offset: float = Field(
        0.0, allow_inf_nan=False, description="Section plane's distance from the COM along Y, m."
    )
    finger_radius: float | None = Field(None, gt=0, le=0.1, allow_inf_nan=False)
    finger_friction: float = Field(0.5, ge=0, le=5, allow_inf_nan=False)
    grip_force: float | None = Field(None, gt=0, le=1_000, allow_inf_nan=False)
    pusher_friction: float = Field(0.6, ge=0, le=5, allow_inf_nan=False)
    goal: tuple[float, float, float] | None = Field(
        None, description="Goal pose (x, z, theta) in m and rad; default: a short slide."
    )
    name: str | None = Field(None, min_length=1, max_length=128)


class MeshReport(BaseModel):
    """What was read and what was chosen, in SI units unless a field says otherwise."""

    source: str
    file_type: str
    faces: int
    units: str
    scale_to_m: float
    grasp_axis: str
    frame: str
    com_in_file: tuple[float, float, float] = Field(
        description="The object frame's origin in the file's own coordinates and units."
    )
    extent: tuple[float, float, float] = Field(description="Object-frame bounding box, m.")
    volume: float = Field(description="m^3")
    density: float = Field(description="kg/m^3")
    mass: float = Field(description="kg")
    inertia: float = Field(description="About Y through the COM, kg m^2.")
    thickness: float = Field(description="Extent along Y, m.")
    section_offset: float = Field(description="m from the COM along Y.")
    bodies: int
    section_pieces: int
    section_holes: int
    profile_vertices: int
    prism: bool
    prism_deviation: float = Field(
        description="Largest relative area difference between sections across the thickness."
    )
    warnings: list[str]


@dataclass(frozen=True)
class MeshScenario:
    """A scenario made from a mesh: the validated scenario, the report, and the mesh itself
    in the object frame (metres, origin at the COM) for display."""

    scenario: Scenario
    report: MeshReport
    mesh: trimesh.Trimesh


def _refuse(source: str, field: str, reason: str) -> ScenarioError:
    return ScenarioError(f"from mesh {source}", [(field, reason)])


# ---------------------------------------------------------------- reading


def file_type_of(filename: str) -> str:
    suffix = Path(filename).suffix.lower().lstrip(".")
    if suffix not in FILE_TYPES:
        raise _refuse(
            filename,
            "file",
            f"unsupported file type {('.' + suffix) if suffix else '(no extension)'}: "
            f"give a mesh file ending in {', '.join('.' + t for t in FILE_TYPES)}",
        )
    return suffix


def load_mesh(data: bytes, filename: str, max_bytes: int = MAX_MESH_BYTES) -> trimesh.Trimesh:
    """The triangles of an STL, OBJ or PLY file (bytes; nothing else is read)."""
    kind = file_type_of(filename)
    if len(data) == 0:
        raise _refuse(filename, "file", "the file is empty")
    if len(data) > max_bytes:
        raise _refuse(
            filename, "file", f"the file is {len(data)} bytes; at most {max_bytes} are accepted"
        )
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type=kind, force="mesh", process=True)
    except Exception as exc:  # every loader has its own errors for a file that is not a mesh
        raise _refuse(
            filename, "file", f"not a readable {kind.upper()} mesh ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise _refuse(filename, "file", f"no triangles found: not a {kind.upper()} mesh")
    if len(mesh.faces) > MAX_FACES:
        raise _refuse(
            filename,
            "file",
            f"the mesh has {len(mesh.faces)} triangles; at most {MAX_FACES} are accepted "
            "(decimate it first)",
        )
    if not np.all(np.isfinite(mesh.vertices)):
        raise _refuse(filename, "file", "the mesh has non-finite vertex coordinates")
    return mesh


def watertight_problems(mesh: trimesh.Trimesh) -> list[str]:
    """What keeps the surface from enclosing a volume (empty when it is watertight)."""
    if mesh.is_watertight:
        return []
    edges = mesh.edges_sorted
    keys = edges[:, 0].astype(np.int64) * len(mesh.vertices) + edges[:, 1]
    _, first, uses = np.unique(keys, return_index=True, return_counts=True)
    problems = []
    if np.any(uses == 1):
        where = mesh.vertices[edges[first[uses == 1][0]]].mean(axis=0)
        problems.append(
            f"{int(np.sum(uses == 1))} open edge(s) used by one triangle only (a gap in the "
            f"surface, e.g. near ({where[0]:.4g}, {where[1]:.4g}, {where[2]:.4g}) in file units)"
        )
    if np.any(uses > 2):
        problems.append(f"{int(np.sum(uses > 2))} edge(s) shared by more than two triangles")
    return problems or ["the surface is not closed"]


# ---------------------------------------------------------------- frames and masses


def to_object_axes(mesh: trimesh.Trimesh, scale: float, grasp_axis: str) -> trimesh.Trimesh:
    """The mesh in metres with the grasp axis on +Y (not yet centred)."""
    transform = np.eye(4)
    transform[:3, :3] = scale * AXES[grasp_axis]
    out = mesh.copy()
    out.apply_transform(transform)
    return out


def held_body(mesh: trimesh.Trimesh, warnings: list[str]) -> tuple[trimesh.Trimesh, int]:
    """The largest separate body (the fingers hold one); a body with inner cavity shells
    stays whole."""
    if mesh.body_count <= 1:  # connected vertices: cheaper than splitting
        return mesh, 1
    bodies = mesh.split(only_watertight=False)
    if len(bodies) <= 1 or any(b.volume < 0 for b in bodies):
        return mesh, max(len(bodies), 1)
    volumes = np.array([b.volume for b in bodies])
    k = int(np.argmax(volumes))
    warnings.append(
        f"the mesh holds {len(bodies)} separate bodies: the fingers hold the largest "
        f"({volumes[k] * 1e6:.4g} cm^3); the others are ignored"
    )
    return bodies[k], len(bodies)


@dataclass(frozen=True)
class MassProperties:
    volume: float
    density: float
    mass: float
    com: np.ndarray  # (3,) object axes, m, before centring
    inertia_y: float  # about Y through the COM, kg m^2


def mass_properties(body: trimesh.Trimesh, options: MeshOptions) -> MassProperties:
    props = body.mass_properties  # unit density: mass = volume, inertia per kg/m^3
    volume = float(props.volume)
    density = options.density if options.density is not None else options.mass / volume
    return MassProperties(
        volume=volume,
        density=float(density),
        mass=float(density * volume),
        com=np.asarray(props.center_mass, dtype=float),
        inertia_y=float(density * props.inertia[1, 1]),
    )


# ---------------------------------------------------------------- sections


def section(body: trimesh.Trimesh, y: float) -> list[sg.Polygon]:
    """Polygons (x, z) of the body's cross-section by the plane at object-frame Y = y."""
    path = body.section(plane_origin=[0.0, y, 0.0], plane_normal=[0.0, 1.0, 0.0])
    if path is None:
        return []
    # Object (x, y, z) -> plane (x, z, y0 - y): a -90 degree turn about X, then onto z = 0.
    to_2d = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, y], [0, 0, 0, 1]])
    planar, _ = path.to_2D(to_2D=to_2d, check=False)
    return [p for p in planar.polygons_full if p is not None and p.area > 0]


def prism_deviation(body: trimesh.Trimesh, reference: sg.MultiPolygon, area: float) -> float:
    """Largest relative area of the difference between the reference section and sections
    at five depths across the thickness (0 for a prism along Y)."""
    y0, y1 = body.bounds[:, 1]
    worst = 0.0
    for y in np.linspace(y0, y1, 7)[1:-1]:
        other = sg.MultiPolygon(section(body, float(y)))
        worst = max(worst, reference.symmetric_difference(other).area / area)
    return worst


def _origin_inside(polygon: sg.Polygon) -> bool:
    return polygon.contains(sg.Point(0.0, 0.0))


def held_piece(pieces: list[sg.Polygon], warnings: list[str]) -> sg.Polygon:
    """The piece around the centre of mass, else the largest."""
    around = [p for p in pieces if _origin_inside(p)]
    piece = around[0] if around else max(pieces, key=lambda p: p.area)
    if len(pieces) > 1:
        where = "the one around the centre of mass" if around else "the largest"
        total = sum(p.area for p in pieces)
        warnings.append(
            f"the section has {len(pieces)} separate pieces: the profile is {where} "
            f"({piece.area * 1e6:.4g} mm^2 of {total * 1e6:.4g} mm^2)"
        )
    return piece


def cut_holes(piece: sg.Polygon, warnings: list[str]) -> sg.Polygon:
    """A hole-free part of ``piece``: cut by a line through every hole (all horizontal or
    all vertical, whichever leaves the larger part for the fingers), keeping the part around
    the centre of mass, else the largest."""
    if not piece.interiors:
        return piece
    (x0, z0, x1, z1), pad = piece.bounds, 1.0
    candidates = []
    for horizontal in (True, False):
        parts = [piece]
        for ring in piece.interiors:
            p = sg.Polygon(ring).representative_point()
            line = (
                sg.LineString([(x0 - pad, p.y), (x1 + pad, p.y)])
                if horizontal
                else sg.LineString([(p.x, z0 - pad), (p.x, z1 + pad)])
            )
            parts = [g for part in parts for g in ops.split(part, line).geoms]
        parts = [g for g in parts if isinstance(g, sg.Polygon) and g.area > 0]
        around = [g for g in parts if _origin_inside(g)]
        candidates.append(around[0] if around else max(parts, key=lambda g: g.area))
    part = max(candidates, key=lambda g: g.area)
    warnings.append(
        f"the section has {len(piece.interiors)} hole(s): the profile is the hole-free part "
        f"the fingers hold ({part.area * 1e6:.4g} mm^2 of {piece.area * 1e6:.4g} mm^2), cut "
        "through the holes; no pusher is placed on the cut edges, which lie inside the part"
    )
    return part


def drop_straight_vertices(ring: np.ndarray, tol: float = STRAIGHT_TOLERANCE) -> np.ndarray:
    """(N, 2) closed ring without vertices lying on the segment between their neighbours
    (a finely tessellated flat face leaves many in a section)."""
    pts = np.asarray(ring, dtype=float)
    while len(pts) > 3:
        a, c = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
        ac, ab = c - a, pts - a
        length = np.hypot(ac[:, 0], ac[:, 1])
        off = np.abs(geometry.cross2(ac, ab)) / np.where(length > 0, length, 1.0)
        along = np.einsum("ij,ij->i", ab, ac)
        straight = (length == 0) | ((off < tol) & (along >= 0) & (along <= length**2))
        # Drop no two neighbours at once (each test assumed its neighbours stay).
        even = np.arange(len(pts)) % 2 == 0
        even[-1] &= len(pts) % 2 == 0
        drop = straight & even if np.any(straight & even) else straight & ~even
        if not drop.any() or len(pts) - drop.sum() < 3:
            break
        pts = pts[~drop]
    return pts


def profile_of(part: sg.Polygon, warnings: list[str]) -> tuple[np.ndarray, float]:
    """(N, 2) CCW profile of a hole-free part, simplified to at most MAX_PROFILE_VERTICES,
    and the tolerance used (m)."""
    ring = drop_straight_vertices(np.asarray(part.exterior.coords)[:-1])
    tol = STRAIGHT_TOLERANCE
    simplified = part
    while len(ring) > MAX_PROFILE_VERTICES:
        tol = max(tol * 4, 1e-5)
        simplified = part.simplify(tol, preserve_topology=True)
        ring = drop_straight_vertices(np.asarray(simplified.exterior.coords)[:-1])
    if tol > STRAIGHT_TOLERANCE:
        warnings.append(
            f"the profile was simplified to {len(ring)} vertices (within "
            f"{tol * 1e3:.3g} mm of the section)"
        )
    return geometry.counter_clockwise(ring), tol


def pushable_edges(profile: np.ndarray, boundary, tol: float) -> list[int]:
    """Indices of profile edges lying on the true boundary of the section (not cut edges)."""
    out = []
    for i in range(len(profile)):
        a, b = profile[i], profile[(i + 1) % len(profile)]
        samples = [a + s * (b - a) for s in (0.25, 0.5, 0.75)]
        if all(boundary.distance(sg.Point(*p)) <= max(tol, 1e-9) for p in samples):
            out.append(i)
    return out


# ---------------------------------------------------------------- the grasp and pushers


def grasp_spot(
    profile: np.ndarray, options: MeshOptions, warnings: list[str]
) -> tuple[np.ndarray, float, str]:
    """Finger patch centre (2,) in the object frame and its radius: the centroid if the
    patch fits there, else the centre of the largest inscribed circle."""
    polygon = sg.Polygon(profile)
    centroid = geometry.centroid(profile)
    clearance = polygon.exterior.distance(sg.Point(*centroid))
    inside = polygon.contains(sg.Point(*centroid))
    want = options.finger_radius
    radius = want if want is not None else min(DEFAULT_FINGER_RADIUS, clearance / 2)
    if inside and radius >= MIN_FINGER_RADIUS and clearance >= radius + GRASP_MARGIN:
        return centroid, radius, "at the profile's centroid"
    line = shapely.maximum_inscribed_circle(polygon, 1e-6)
    centre = np.asarray(line.coords[0])
    inscribed = float(line.length)
    if want is None:
        radius = min(DEFAULT_FINGER_RADIUS, inscribed / 2)
    if inscribed < radius + GRASP_MARGIN or radius < MIN_FINGER_RADIUS:
        raise _refuse(
            options.name or "mesh",
            "fingers.radius",
            f"a finger patch of radius {radius * 1e3:.3g} mm does not fit on the profile: its "
            f"largest inscribed circle has radius {inscribed * 1e3:.3g} mm, and the patch "
            f"must stay {GRASP_MARGIN * 1e3:.3g} mm inside the edges",
        )
    why = "the patch does not fit at the centroid" if inside else "the centroid is off the part"
    warnings.append(f"start grasp at the largest inscribed spot: {why}")
    return centre, radius, "at the centre of the profile's largest inscribed circle"


def hold_grip(
    mass: float, gravity: float, mu: float, center: np.ndarray, radius: float, poses: list
) -> float:
    """Grip force (N per finger) whose finger patch holds the object at rest HOLD_FACTOR
    times over at each of ``poses`` (the start and the goal): weight and its torque about
    the patch centre ``center`` (2,) on the patch's limit surface (planner/mechanics), whose
    gauge is inversely proportional to the grip."""
    if mu <= 0:
        return MAX_GRIP
    per_newton = patch_limit_surface(radius, 1.0, mu)
    wrench = hold_wrench(np.asarray(poses, float), np.zeros(2), center, mass * gravity)
    need = float(np.max(per_newton.gauge(wrench)))  # the grip at which the hold is just met
    return float(min(max(round(HOLD_FACTOR * need, 1), 0.1), MAX_GRIP))


def _facing(normal_out: np.ndarray) -> str:
    x, z = normal_out
    if abs(x) >= abs(z):
        return "right" if x > 0 else "left"
    return "top" if z > 0 else "bottom"


def propose_pushers(profile: np.ndarray, edges: list[int], friction: float) -> list[dict]:
    """Line pushers on the longest straight edges: the longest facing each way (left,
    right, bottom, top) first, then the next longest, at most MAX_PUSHERS; each covers the
    middle PUSHER_FILL of its edge."""
    n = len(profile)
    info = []
    for i in edges:
        a, b = profile[i], profile[(i + 1) % n]
        _, inward = geometry.inward_normal(profile, i)
        info.append((float(np.hypot(*(b - a))), i, _facing(-inward)))
    if not info:
        return []
    info.sort(reverse=True)
    longest = info[0][0]
    chosen, seen = [], set()
    for length, i, facing in info:
        if facing not in seen and length >= 0.2 * longest:
            chosen.append((length, i, facing))
            seen.add(facing)
    for item in info:
        if len(chosen) >= MAX_PUSHERS:
            break
        if item not in chosen and item[0] >= 0.5 * longest:
            chosen.append(item)
    chosen = sorted(chosen, reverse=True)[:MAX_PUSHERS]
    pushers, names = [], {}
    for _, i, facing in chosen:
        a, b = profile[i], profile[(i + 1) % n]
        mid, half = (a + b) / 2, (b - a) * PUSHER_FILL / 2
        names[facing] = names.get(facing, 0) + 1
        name = facing if names[facing] == 1 else f"{facing}-{names[facing]}"
        pushers.append(
            {
                "name": name,
                "segment": [(mid - half).tolist(), (mid + half).tolist()],
                "friction": friction,
            }
        )
    return pushers


def slide_goal(profile: np.ndarray, center: np.ndarray, radius: float) -> tuple[float, float]:
    """A short regrasp: the object slid along x so that the fingers move up to GOAL_SLIDE
    along the profile (half the room the patch has that way). Returns (dx, room)."""
    polygon = geometry.Polygon(profile)

    def room(sign: float) -> float:
        lo, hi = 0.0, float(np.ptp(profile[:, 0]))
        for _ in range(40):  # bisection on "the patch still fits after moving the object"
            mid = (lo + hi) / 2
            q = np.array([[sign * mid, 0.0, 0.0]])
            if patch_on_profile(polygon, center, radius + GRASP_MARGIN, q)[0]:
                lo = mid
            else:
                hi = mid
        return lo

    plus, minus = room(1.0), room(-1.0)
    sign, free = (1.0, plus) if plus >= minus else (-1.0, minus)
    return sign * min(GOAL_SLIDE, free / 2), free


# ---------------------------------------------------------------- the whole


@dataclass(frozen=True)
class Part:
    """The held body in the object frame (m, origin at the centre of mass)."""

    raw: trimesh.Trimesh  # as read, file units
    body: trimesh.Trimesh
    bodies: int
    props: MassProperties


def read_part(
    data: bytes, source: str, options: MeshOptions, max_bytes: int, warnings: list[str]
) -> Part:
    """Load, check watertightness, turn onto the object axes in metres, keep the held body
    and centre it on its centre of mass."""
    raw = load_mesh(data, source, max_bytes)
    problems = watertight_problems(raw)
    if problems:
        reason = "the mesh is not watertight, so it encloses no volume: "
        raise ScenarioError(f"from mesh {source}", [("file", reason + p) for p in problems])
    if not raw.is_winding_consistent:
        raw.fix_normals()
        warnings.append("the triangles' winding was inconsistent and has been repaired")
    if raw.volume < 0:
        raw.invert()
        warnings.append("the mesh was inside out (its normals point inwards) and was inverted")
    mesh = to_object_axes(raw, UNITS[options.units], options.grasp_axis)
    size = float(np.max(mesh.extents))
    if size > LARGE_PART:  # the scenario's bounds would refuse every coordinate: say why
        raise _refuse(
            source,
            "units",
            f"the part is {size:.4g} m across read in {options.units}: a part a gripper holds "
            f"is at most {LARGE_PART:g} m, so the file is almost certainly in mm (use units mm)",
        )
    if size < SMALL_PART:
        warnings.append(
            f"the part is {size * 1e3:.4g} mm across read in {options.units}: is the file in "
            "metres (use units m)?"
        )
    body, bodies = held_body(mesh, warnings)
    props = mass_properties(body, options)
    centring = np.eye(4)
    centring[:3, 3] = -props.com
    body.apply_transform(centring)
    return Part(raw, body, bodies, props)


@dataclass(frozen=True)
class Section:
    """The profile taken from the section in the plane of motion."""

    pieces: int
    holes: int
    profile: np.ndarray  # (N, 2) CCW, object frame, m
    pushable: list[int]  # edges on the part's true boundary
    thickness: float
    deviation: float  # from a prism along Y

    @property
    def prism(self) -> bool:
        return self.deviation <= PRISM_TOLERANCE


def profile_section(part: Part, offset: float, source: str, warnings: list[str]) -> Section:
    body, volume = part.body, part.props.volume
    y_lo, y_hi = body.bounds[:, 1]
    if not y_lo < offset < y_hi:
        raise _refuse(
            source,
            "offset",
            f"the section plane at {offset * 1e3:.4g} mm from the centre of mass misses the "
            f"part, which spans {y_lo * 1e3:.4g} to {y_hi * 1e3:.4g} mm along the grasp axis",
        )
    pieces = section(body, offset)
    if not pieces:
        raise _refuse(source, "offset", "the section plane cuts no closed profile")
    whole = sg.MultiPolygon(pieces)
    thickness = float(y_hi - y_lo)
    deviation = max(
        prism_deviation(body, whole, whole.area), abs(volume - whole.area * thickness) / volume
    )
    if deviation > PRISM_TOLERANCE:
        warnings.append(
            f"the part is not a prism along the grasp axis (its sections differ by up to "
            f"{deviation:.1%} of the area): the planar model, with this section as the "
            "profile and the mesh's own mass and inertia, is an approximation"
        )
    piece = held_piece(pieces, warnings)
    profile, tol = profile_of(cut_holes(piece, warnings), warnings)
    return Section(
        pieces=len(pieces),
        holes=len(piece.interiors),
        profile=profile,
        pushable=pushable_edges(profile, piece.boundary, tol),
        thickness=thickness,
        deviation=deviation,
    )


def scenario_document(
    source: str, options: MeshOptions, part: Part, sec: Section, warnings: list[str]
) -> dict:
    """The scenario: grasp, grip, pushers and goal chosen on the section's profile."""
    props, profile = part.props, sec.profile
    center, radius, where = grasp_spot(profile, options, warnings)
    pushers = propose_pushers(profile, sec.pushable, options.pusher_friction)
    if not pushers:
        raise _refuse(source, "pushers", "the profile has no straight edge to push on")
    if options.goal is not None:
        goal = list(options.goal)
    else:
        dx, free = slide_goal(profile, center, radius)
        goal = [dx, 0.0, 0.0]
        if abs(dx) < 1e-3:
            warnings.append(
                f"the patch has only {free * 1e3:.3g} mm of room along x: the goal is the start"
            )
            goal = [0.0, 0.0, 0.0]
    mu = options.finger_friction
    grip = options.grip_force or hold_grip(
        props.mass, GRAVITY, mu, center, radius, [[0.0, 0.0, 0.0], goal]
    )
    grip_rule = (
        "(given)"
        if options.grip_force
        else f"so that the patch holds {HOLD_FACTOR:g} times the load of gravity (weight and its "
        "torque about the patch, on the patch's limit surface) at rest at the start and the goal"
    )
    notes = {
        "source": f"{source}, {len(part.raw.faces)} triangles, units {options.units}",
        "frame": frame_text(options),
        "mass": f"{props.mass * 1e3:.4g} g from the mesh's volume {props.volume * 1e6:.4g} "
        f"cm^3 at {props.density:.4g} kg/m^3; centre of mass and inertia about Y from the mesh",
        "profile": f"section at y = {options.offset * 1e3:.4g} mm from the centre of mass"
        + ("" if sec.prism else f" (not a prism: sections differ by {sec.deviation:.1%})"),
        "grasp": f"finger patch radius {radius * 1e3:.3g} mm {where}; grip {grip:g} N " + grip_rule,
        "pushers": f"friction {options.pusher_friction:g} on the middle {PUSHER_FILL:.0%} of "
        "the longest straight edges, the longest facing each way first",
    }
    if warnings:
        notes["warnings"] = " | ".join(warnings)
    return {
        "name": (options.name or f"{Path(source).stem} (mesh)")[:128],
        "description": f"From the mesh {source} ({options.units}), grasped along its "
        f"{options.grasp_axis.upper()} axis.",
        "object": {
            "profile": profile.tolist(),
            "thickness": sec.thickness,
            "mass": props.mass,
            "com": [0.0, 0.0],
            "inertia": props.inertia_y,
        },
        "fingers": {
            "center": center.tolist(),
            "radius": radius,
            "grip_force": grip,
            "friction": mu,
        },
        "pushers": pushers,
        "start": [0.0, 0.0, 0.0],
        "goal": goal,
        "planner": {"margin": 0.15, "max_switch_overs": 1},
        "notes": notes,
    }


def frame_text(options: MeshOptions) -> str:
    axes = {"y": "(X, Y, Z)", "z": "(X, Z, -Y)", "x": "(-Y, X, Z)"}[options.grasp_axis]
    return (
        f"object (x, y, z) = mesh {axes} x {UNITS[options.units]:g} m per file unit, "
        "origin at the centre of mass"
    )


def scenario_from_mesh(
    data: bytes, filename: str, options: MeshOptions, max_bytes: int = MAX_MESH_BYTES
) -> MeshScenario:
    """A validated scenario from the bytes of a mesh file; raises ScenarioError."""
    source = Path(filename).name or "mesh"
    if (options.density is None) == (options.mass is None):
        raise _refuse(source, "density", "give exactly one of density (kg/m^3) or mass (kg)")
    warnings: list[str] = []
    part = read_part(data, source, options, max_bytes, warnings)
    sec = profile_section(part, options.offset, source, warnings)
    hints = [("units", w) for w in warnings if "use units" in w]
    try:
        document = scenario_document(source, options, part, sec, warnings)
    except ScenarioError as exc:
        raise ScenarioError(exc.source, exc.errors + hints) from None
    try:
        scenario = parse_scenario(document, source=f"from mesh {source}")
    except ScenarioError as exc:  # fields of the document made: "scenario.<path>"
        made = [(f"scenario.{f}" if f != "(document)" else "scenario", r) for f, r in exc.errors]
        raise ScenarioError(exc.source, made + hints) from None
    props, scale = part.props, UNITS[options.units]
    report = MeshReport(
        source=source,
        file_type=file_type_of(source),
        faces=len(part.raw.faces),
        units=options.units,
        scale_to_m=scale,
        grasp_axis=options.grasp_axis,
        frame=frame_text(options),
        com_in_file=tuple(float(v) for v in AXES[options.grasp_axis].T @ props.com / scale),
        extent=tuple(float(v) for v in part.body.extents),
        volume=props.volume,
        density=props.density,
        mass=props.mass,
        inertia=props.inertia_y,
        thickness=sec.thickness,
        section_offset=options.offset,
        bodies=part.bodies,
        section_pieces=sec.pieces,
        section_holes=sec.holes,
        profile_vertices=len(sec.profile),
        prism=sec.prism,
        prism_deviation=sec.deviation,
        warnings=warnings,
    )
    return MeshScenario(scenario=scenario, report=report, mesh=part.body)


def mesh_options(values: dict) -> MeshOptions:
    """Validated options from a dict (CLI arguments, form fields); raises ScenarioError."""
    try:
        return MeshOptions.model_validate(values)
    except ValidationError as exc:
        raise ScenarioError("mesh options", describe_validation_error(exc)) from None


__all__ = [
    "MAX_MESH_BYTES",
    "MeshOptions",
    "MeshReport",
    "MeshScenario",
    "mesh_options",
    "scenario_from_mesh",
]
