"""The physical side of the live scene: object, fingers, pushers, start and goal, forces.

The grasp plane (gripper-frame X, Z) is viser's XZ plane (y = 0); the fingers squeeze along
Y, so a camera looking along +Y sees the paper's side view. A pose ``q = (x, z, theta)`` is
a rotation about +Y, which in viser is the quaternion ``(cos t/2, 0, sin t/2, 0)``.
Everything is in metres; only labels speak mm and degrees.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

import numpy as np
import trimesh
import viser

from planner.mechanics import geometry
from planner.scenario import Scenario, ScenarioSpec
from server.scene_nodes import NodeSet

# One colour per pusher index (RGB 0-255), cycled.
PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
OBJECT_COLOR = (176, 184, 196)
GOAL_COLOR = (60, 200, 90)
GOAL_UNREACHED_COLOR = (240, 150, 30)
GOAL_REFUSED_COLOR = (220, 30, 30)
FINGER_COLOR = (150, 155, 170)
PAD_COLOR = (200, 160, 60)
FRICTION_COLOR = (230, 60, 60)
NET_FRICTION_COLOR = (160, 0, 0)
STICK_COLOR = (255, 200, 0)
GRAVITY_COLOR = (25, 25, 25)
"""Near-black: the object is grey."""


def pusher_color(i: int) -> tuple[int, int, int]:
    r, g, b = PALETTE[i % len(PALETTE)]
    return int(r), int(g), int(b)


def wxyz(theta: float) -> tuple[float, float, float, float]:
    """Quaternion of a rotation by theta about +Y (DESIGN.md §1)."""
    return (math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0)


def theta_of(quat) -> float:
    """The rotation about +Y closest to a quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in quat)
    # Rotate the x axis and read its angle in XZ: R e_x = (c, ., -s) for a Y rotation.
    rx = 1 - 2 * (y * y + z * z)
    rz = 2 * (x * z - w * y)
    return math.atan2(-rz, rx)


VIEWS_LEFT = 0.055
"""m, world x: a goal's reason label ends left of this, clear of the C-space and wrench
views on the right (scene_views: centred at x = 0.13 m, each at most 0.09 m across)."""
REASON_LINE = 40
"""Characters a line of a goal's reason label: wrapped, it stays a narrow block."""


def reason_label(goal, profile: np.ndarray, text: str) -> tuple[np.ndarray, str]:
    """Where a goal's reason label goes in the goal's frame (viser xyz), and its wrapped
    text: its bottom-right corner 4 mm above the ghost's top, at most ``VIEWS_LEFT`` in
    world x, so the text runs left and up, away from the views (anchor 'bottom-right')."""
    q = np.asarray(goal, dtype=float)
    top = float(geometry.to_gripper(q, profile)[:, 1].max()) + 4e-3
    corner = np.array([[min(float(q[0]), VIEWS_LEFT), top]])
    local = geometry.to_object(q, corner)
    return xyz(local)[0], textwrap.fill(text, REASON_LINE, break_long_words=False)


def xyz(p2: np.ndarray, y: float = 0.0) -> np.ndarray:
    """(N, 2) grasp-plane points (x, z) to (N, 3) viser points (x, y, z)."""
    p2 = np.atleast_2d(p2)
    return np.stack([p2[:, 0], np.full(len(p2), y), p2[:, 1]], axis=1)


# ---------------------------------------------------------------- meshes


def triangulate(polygon: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation (T, 3) of a simple CCW polygon (N, 2)."""
    idx = list(range(len(polygon)))
    tris: list[tuple[int, int, int]] = []
    guard = 0
    while len(idx) > 3 and guard < 10 * len(polygon) ** 2:
        guard += 1
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = polygon[i0], polygon[i1], polygon[i2]
            if geometry.cross2(b - a, c - b) * -1 <= 1e-15:  # reflex or flat (CCW: convex > 0)
                continue
            others = [j for j in idx if j not in (i0, i1, i2)]
            if others and _any_in_triangle(polygon[others], a, b, c):
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
        else:  # numerically stuck: fan the rest
            break
    for k in range(1, len(idx) - 1):
        tris.append((idx[0], idx[k], idx[k + 1]))
    return np.asarray(tris, dtype=np.int64)


def _any_in_triangle(p: np.ndarray, a, b, c) -> bool:
    def side(u, v):
        return (v[0] - u[0]) * (p[:, 1] - u[1]) - (v[1] - u[1]) * (p[:, 0] - u[0])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    return bool(np.any((s1 >= 0) & (s2 >= 0) & (s3 >= 0)))


def prism_mesh(profile: np.ndarray, thickness: float) -> trimesh.Trimesh:
    """The profile (N, 2) in XZ extruded along Y over [-thickness/2, thickness/2]."""
    profile = geometry.counter_clockwise(np.asarray(profile, dtype=float))
    n = len(profile)
    # geometry's CCW is in (x, z) with z up; cross2 uses rz*fx - rx*fz, so a CCW polygon
    # gives cross2(b - a, c - b) < 0 at convex corners, which triangulate() expects.
    tris = triangulate(profile)
    h = thickness / 2
    verts = np.concatenate([xyz(profile, -h), xyz(profile, h)])
    front = tris[:, ::-1]  # the y = -h cap faces -Y
    back = tris + n
    sides = []
    for i in range(n):
        j = (i + 1) % n
        sides += [(i, j, j + n), (i, j + n, i + n)]
    faces = np.concatenate([front, back, np.asarray(sides)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    trimesh.repair.fix_normals(mesh)
    return mesh


def display_mesh(spec: ScenarioSpec, profile: np.ndarray) -> trimesh.Trimesh:
    """The scenario's display mesh (``object.mesh`` in an assets folder, object frame, metres,
    Y along the thickness) if it loads, else the profile extruded to the thickness."""
    if spec.object.mesh:
        from planner.asset_folders import asset_file

        path = asset_file(spec.object.mesh)
        if path is not None:
            try:
                mesh = trimesh.load(path, force="mesh")
                if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
                    return mesh
            except Exception:  # a broken file: fall back to the extrusion
                pass
    return prism_mesh(profile, spec.object.thickness)


def outline_segments(profile: np.ndarray, y: float) -> np.ndarray:
    """(N, 2, 3) segments of a closed polygon (N, 2), at depth y."""
    p = xyz(profile, y)
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


# ---------------------------------------------------------------- pusher geometry


@dataclass(frozen=True)
class PusherShape:
    """A pusher in the object frame: contact points, inward normal, tangent."""

    name: str
    points: np.ndarray  # (k, 2)
    normal: np.ndarray  # (2,)
    tangent: np.ndarray  # (2,)
    friction: float

    @property
    def center(self) -> np.ndarray:
        return self.points.mean(axis=0)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.points[-1] - self.points[0]))


def pusher_shapes(scenario: Scenario) -> list[PusherShape]:
    from planner.mechanics.contacts import pusher_contacts

    out = []
    for spec in scenario.spec.pushers:
        c = pusher_contacts(spec, scenario.profile)
        out.append(PusherShape(c.name, c.points, c.normals[0], c.tangents[0], c.friction))
    return out


def perimeter(profile: np.ndarray) -> float:
    return float(np.linalg.norm(np.roll(profile, -1, axis=0) - profile, axis=1).sum())


def arc_position(profile: np.ndarray, point: np.ndarray) -> float:
    """Arc length from vertex 0 (CCW) to the boundary point nearest ``point``."""
    best, best_s, s = math.inf, 0.0, 0.0
    for i in range(len(profile)):
        a, b = profile[i], profile[(i + 1) % len(profile)]
        ab = b - a
        length = float(np.linalg.norm(ab))
        u = float(np.clip(np.dot(point - a, ab) / max(length**2, 1e-18), 0.0, 1.0))
        d = float(np.linalg.norm(a + u * ab - point))
        if d < best:
            best, best_s = d, s + u * length
        s += length
    return best_s


def free_edge_position(profile: np.ndarray, shapes: list) -> float:
    """Arc length of the edge midpoint farthest along the boundary from every pusher."""
    total = perimeter(profile)
    taken = [arc_position(profile, sh.center) for sh in shapes]
    best, best_s, s = -1.0, 0.0, 0.0
    for i in range(len(profile)):
        edge = float(np.linalg.norm(profile[(i + 1) % len(profile)] - profile[i]))
        mid = s + edge / 2
        gap = min((min(abs(mid - t), total - abs(mid - t)) for t in taken), default=total)
        if gap > best:
            best, best_s = gap, mid
        s += edge
    return best_s


def place_on_boundary(profile: np.ndarray, s: float, length: float) -> dict:
    """A pusher geometry (``segment`` or ``point``) centred at arc length ``s`` along the
    CCW boundary, kept on one edge (shortened to fit the edge when it is too long)."""
    total = perimeter(profile)
    s = float(s) % total
    n = len(profile)
    for i in range(n):
        a, b = profile[i], profile[(i + 1) % n]
        edge = float(np.linalg.norm(b - a))
        if s <= edge or i == n - 1:
            t = (b - a) / edge
            if length <= 1e-6:
                p = a + min(max(s, 0.0), edge) * t
                return {"point": [float(p[0]), float(p[1])]}
            half = min(length, edge) / 2
            mid = min(max(s, half), edge - half)
            p0, p1 = a + (mid - half) * t, a + (mid + half) * t
            return {"segment": [[float(p0[0]), float(p0[1])], [float(p1[0]), float(p1[1])]]}
        s -= edge
    raise AssertionError("unreachable")


# ---------------------------------------------------------------- the scene


class PhysicalScene:
    """Scene nodes for the gripper, the object and its pushers, start, goal and forces.

    Every node goes through one :class:`~server.scene_nodes.NodeSet`: a rebuild adds over
    the same names (viser then re-sends each full pose to open pages) and hides what the
    new scenario does not use, so pages open during the edit and pages opened after it
    draw the same thing."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.nodes = NodeSet(server)
        self.object_frame = None
        self.pusher_nodes: list[list] = []
        self.goal_controls = None
        self.force_scale = 3e-3
        self.meshes: dict[str, trimesh.Trimesh] = {}
        """Display meshes of scenarios made from a mesh, by scenario name (object frame)."""
        self.drawn = {"from": "profile", "faces": 0}

    # -- building

    def build(self, scenario: Scenario) -> None:
        """(Re)create every node for a scenario; keeps the goal gizmo."""
        self.nodes.touched = set()
        self.pusher_nodes = []
        spec = scenario.spec
        t = spec.object.thickness
        profile = scenario.profile
        self._add_fingers(spec)
        mesh = self.meshes.get(spec.name)
        self.drawn = {"from": "profile" if mesh is None else "mesh"}
        if mesh is None:
            mesh = display_mesh(spec, profile)
        self.drawn["faces"] = len(mesh.faces)
        # Start pose outline and the object itself.
        self.nodes.add(
            "line_segments",
            "/start",
            outline_segments(profile, -t / 2 - 1e-3),
            (110, 110, 110),
            thickness=1.5,
            thickness_units="screen",
            position=xyz(scenario.start[:2])[0],
            wxyz=wxyz(scenario.start[2]),
        )
        self.object_frame = self.nodes.add(
            "frame",
            "/object",
            show_axes=False,
            position=xyz(scenario.start[:2])[0],
            wxyz=wxyz(scenario.start[2]),
        )
        self.nodes.add(
            "mesh_simple",
            "/object/body",
            mesh.vertices,
            mesh.faces,
            color=OBJECT_COLOR,
            flat_shading=True,
        )
        self.nodes.add(
            "line_segments",
            "/object/edges",
            np.concatenate(
                [
                    outline_segments(profile, -t / 2 - 2e-4),
                    outline_segments(profile, t / 2),
                ]
            ),
            (40, 40, 50),
            thickness=2.0,
            thickness_units="screen",
        )
        self.nodes.add(
            "icosphere",
            "/object/com",
            radius=1.2e-3,
            color=(20, 20, 20),
            position=xyz(scenario.com, -t / 2 - 1.5e-3)[0],
        )
        self._add_pushers(scenario)
        self._add_goal(scenario, mesh, profile, t)
        weight = scenario.mass * spec.gravity
        ref = weight + 2 * spec.fingers.friction * spec.fingers.grip_force
        self.force_scale = 0.035 / max(ref, 1e-6)
        # what the previous scenario had and this one has not (pushers, a trace, forces)
        self.nodes.retire_all(keep=self.nodes.touched)

    def _add_fingers(self, spec: ScenarioSpec) -> None:
        f = spec.fingers
        t = spec.object.thickness
        pad = 3e-3
        body_w = 2 * f.radius + 8e-3
        body_h = 0.07
        for side, sign in (("near", -1.0), ("far", 1.0)):
            y_pad = sign * (t / 2 + pad / 2)
            self.nodes.add(
                "cylinder",
                f"/gripper/{side}/pad",
                radius=f.radius,
                height=pad,
                color=PAD_COLOR,
                opacity=0.55 if side == "near" else 1.0,
                # viser cylinders run along their local Z; turn Z onto Y.
                wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
                position=(f.center[0], y_pad, f.center[1]),
            )
            self.nodes.add(
                "box",
                f"/gripper/{side}/finger",
                color=FINGER_COLOR,
                dimensions=(body_w, 6e-3, body_h),
                opacity=0.2 if side == "near" else 0.6,
                position=(
                    f.center[0],
                    sign * (t / 2 + pad + 3e-3),
                    f.center[1] + body_h / 2 - 8e-3,
                ),
            )

    def _add_pushers(self, scenario: Scenario) -> None:
        t = scenario.spec.object.thickness
        for i, p in enumerate(pusher_shapes(scenario)):
            color = pusher_color(i)
            depth = 6e-3
            width = max(p.length, 3e-3)
            centre = p.center - p.normal * (depth / 2 + 2e-4)
            phi = math.atan2(-p.tangent[1], p.tangent[0])
            body = self.nodes.add(
                "box",
                f"/object/pushers/{i}/body",
                color=color,
                dimensions=(width, 0.8 * t, depth),
                opacity=0.85,
                position=xyz(centre)[0],
                # the box's local z must point along the normal: rotate z onto n
                wxyz=wxyz(phi),
            )
            # Normals: short arrows from outside into the object at each contact point.
            start = p.points - p.normal * 7e-3
            arrows = np.stack([xyz(start, -t / 2 - 1e-3), xyz(p.points, -t / 2 - 1e-3)], axis=1)
            normals = self.nodes.add(
                "arrows",
                f"/object/pushers/{i}/normals",
                arrows,
                color,
                shaft_radius=3e-4,
                head_radius=9e-4,
                head_length=1.8e-3,
            )
            contact = self.nodes.add(
                "line_segments",
                f"/object/pushers/{i}/contact",
                np.stack(
                    [
                        xyz(p.points[:1], -t / 2 - 1e-3),
                        xyz(p.points[-1:], -t / 2 - 1e-3),
                    ],
                    axis=1,
                )
                if len(p.points) > 1
                else np.stack([xyz(p.points, -t / 2 - 1e-3), xyz(p.points, t / 2 + 1e-3)], 1),
                color,
                thickness=4.0,
                thickness_units="screen",
            )
            label = self.nodes.add(
                "label",
                f"/object/pushers/{i}/label",
                p.name,
                position=xyz(p.center - p.normal * 1.2e-2, -t / 2)[0],
                font_screen_scale=1.0,
            )
            self.pusher_nodes.append([body, normals, contact, label])

    def _add_goal(self, scenario: Scenario, mesh, profile, t) -> None:
        goal = scenario.goal
        if self.goal_controls is None:
            self.goal_controls = self.nodes.add(
                "transform_controls",
                "/goal",
                scale=0.03,
                line_width=2.5,
                active_axes=(
                    True,
                    False,
                    True,
                ),  # X, Z arrows, XZ plane, rotation about Y
                depth_test=False,
                position=xyz(goal[:2])[0],
                wxyz=wxyz(goal[2]),
            )
        else:
            self.nodes.touched.add("/goal")
            self.set_goal(goal)
        self._ghost = (mesh.vertices, mesh.faces, profile, t)
        self._add_ghost("/goal", GOAL_COLOR, 0.25)

    def _add_ghost(self, frame: str, color, opacity: float) -> None:
        """The object's ghost (translucent body and outline) under ``frame``."""
        vertices, faces, profile, t = self._ghost
        self.nodes.add(
            "mesh_simple",
            f"{frame}/ghost",
            vertices,
            faces,
            color=color,
            opacity=opacity,
            cast_shadow=False,
            receive_shadow=False,
        )
        self.nodes.add(
            "line_segments",
            f"{frame}/edges",
            outline_segments(profile, -t / 2 - 1e-3),
            color,
            thickness=2.0,
            thickness_units="screen",
        )

    # -- updating

    def goal_verdict(self, verdict: str | None, reason: str = "") -> None:
        """Colour the goal ghost: None (green), 'unreached' (orange, no plan within the
        budget) or 'refused' (red: the planner refused the goal), the reason beside it."""
        color = {None: GOAL_COLOR, "unreached": GOAL_UNREACHED_COLOR}.get(
            verdict, GOAL_REFUSED_COLOR
        )
        ghost = self.nodes.get("/goal/ghost")
        if ghost is not None:
            ghost.color = color
            ghost.opacity = 0.25 if verdict is None else 0.45
        if verdict is None or self.goal_controls is None:
            self.nodes.retire("/goal/reason")
        else:
            c = self.goal_controls
            goal = (float(c.position[0]), float(c.position[2]), theta_of(c.wxyz))
            head = "goal refused: " if verdict == "refused" else "not reached: "
            position, text = reason_label(goal, self._ghost[2], head + reason)
            self.nodes.add(
                "label",
                "/goal/reason",
                text,
                position=position,
                font_screen_scale=0.9,
                anchor="bottom-right",
            )

    def refused_goal(self, goal, reason: str | None) -> None:
        """A red ghost where a refused goal was asked for, the reason beside it, while the
        green ghost and its gizmo go back to the goal in use (``reason`` None: gone)."""
        if reason is None:
            self.nodes.retire_all("/goal_refused")
            return
        self.nodes.add(
            "frame",
            "/goal_refused",
            show_axes=False,
            position=xyz(np.asarray(goal[:2], dtype=float))[0],
            wxyz=wxyz(float(goal[2])),
        )
        self._add_ghost("/goal_refused", GOAL_REFUSED_COLOR, 0.45)
        position, text = reason_label(goal, self._ghost[2], "goal refused: " + reason)
        self.nodes.add(
            "label",
            "/goal_refused/reason",
            text,
            position=position,
            font_screen_scale=0.9,
            anchor="bottom-right",
        )

    def set_goal(self, goal) -> None:
        if self.goal_controls is not None:
            self.goal_controls.position = xyz(np.asarray(goal[:2]))[0]
            self.goal_controls.wxyz = wxyz(float(goal[2]))

    def set_pose(self, q) -> None:
        if self.object_frame is not None:
            self.object_frame.position = xyz(np.asarray(q[:2]))[0]
            self.object_frame.wxyz = wxyz(float(q[2]))

    def highlight(self, active: int | None) -> None:
        """Dim every pusher but the active one (None: all normal)."""
        for i, (body, normals, contact, label) in enumerate(self.pusher_nodes):
            on = active is None or i == active
            body.opacity = 0.95 if on else 0.2
            contact.visible = on
            normals.visible = on
            label.visible = on

    def show_trace(self, scenario: Scenario, poses: np.ndarray, labels: np.ndarray) -> None:
        """The path of the centre of mass along the plan, coloured by pusher."""
        if len(poses) < 2:
            self.nodes.retire("/trace")
            return
        com = geometry.to_gripper_along(poses, scenario.com[None])[:, 0]
        y = -scenario.spec.object.thickness / 2 - 3e-3
        pts = np.stack([xyz(com[:-1], y), xyz(com[1:], y)], axis=1)
        colors = np.repeat(PALETTE[labels % len(PALETTE)][:, None, :], 2, axis=1)
        self.nodes.add(
            "line_segments",
            "/trace",
            pts,
            colors,
            thickness=3.0,
            thickness_units="screen",
        )

    def show_forces(self, scenario: Scenario, forces: np.ndarray, colors, sticking) -> None:
        """Arrows (F, 2, 3) in the gripper frame; sticking finger points (S, 2)."""
        if not len(forces):
            self.nodes.retire("/forces/arrows")
        else:
            self.nodes.add(
                "arrows",
                "/forces/arrows",
                forces,
                np.asarray(colors, dtype=np.uint8),
                shaft_radius=6e-4,
                head_radius=1.8e-3,
                head_length=3.5e-3,
            )
        if not len(sticking):
            self.nodes.retire("/forces/sticking")
        else:
            y = -scenario.spec.object.thickness / 2 - 4e-3
            self.nodes.add(
                "point_cloud",
                "/forces/sticking",
                xyz(np.asarray(sticking), y),
                STICK_COLOR,
                point_size=1.6e-3,
                point_shape="circle",
            )
