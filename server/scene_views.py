"""The two abstract views beside the object: the planner's tree in configuration space and
the active pusher's generalized friction cone in wrench space.

C-space point ``(x, z, rho*theta)`` is drawn at viser ``(x, rho*theta, z)`` (scaled): the
grasp-plane axes keep their directions and the rotation runs into the depth. Wrench
``(fx, fz, ty/rho)`` is drawn at ``(fx, ty/rho, fz)`` for the same reason.
"""

from __future__ import annotations

import numpy as np
import viser
from scipy.spatial import ConvexHull, QhullError

from server.scene_nodes import NodeSet
from server.scene_objects import GOAL_COLOR, PALETTE, pusher_color

CHUNK = 2000
"""Tree segments per scene node: only the open chunk is ever resent."""

# The object at the origin, the two abstract views stacked on its right: one framed block.
CSPACE_ORIGIN = np.array([0.13, 0.0, 0.055])
WRENCH_ORIGIN = np.array([0.13, 0.0, -0.075])
WRENCH_SIZE = 0.05
"""Length of the drawn cone rays and of the largest wrench arrow, m."""


def _box_edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    corners = lo + corners * (hi - lo)
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.stack([[corners[a], corners[b]] for a, b in pairs])


def nice_ticks(lo: float, hi: float, count: int = 4) -> np.ndarray:
    """Round values inside [lo, hi], about ``count`` of them (1, 2 or 5 times a power of 10)."""
    span = max(hi - lo, 1e-12)
    raw = span / max(count, 1)
    power = 10 ** np.floor(np.log10(raw))
    step = min((m * power for m in (1, 2, 5, 10)), key=lambda v: abs(v - raw))
    first = np.ceil(lo / step) * step
    return np.arange(first, hi + 1e-9 * span, step)


def _about_z(angle: float) -> tuple[float, float, float, float]:
    return (float(np.cos(angle / 2)), 0.0, 0.0, float(np.sin(angle / 2)))


class TreeView:
    """The T-RRT* tree growing in configuration space, streamed in chunks."""

    def __init__(self, server: viser.ViserServer, origin: np.ndarray = CSPACE_ORIGIN):
        self.scene = server.scene
        self.nodes = NodeSet(server)
        self.origin = origin
        self.rho = 0.03
        self.center = np.zeros(3)
        self.scale = 1.0
        self.closed: list = []
        self.open_line = None
        self.open_points = None
        self.seg = np.zeros((0, 2, 3), dtype=np.float32)
        self.col = np.zeros((0, 2, 3), dtype=np.uint8)
        self.count = 0
        # Turned about Z so that the rho*theta axis recedes to the right, not straight away.
        self.frame = self.nodes.add(
            "frame", "/cspace", show_axes=False, position=origin, wxyz=_about_z(-0.6)
        )
        self.title = self.nodes.add(
            "label", "/cspace/title", "C-space (x, z, ρθ)", position=(0.0, 0.0, 0.065)
        )

    def to_view(self, q: np.ndarray) -> np.ndarray:
        """(..., 3) configurations to viser points relative to the view's origin."""
        q = np.asarray(q, dtype=float)
        p = np.stack([q[..., 0], self.rho * q[..., 2], q[..., 1]], axis=-1)
        return (p - self.center) * self.scale

    def setup(self, rho: float, start, goal, low, high, labels: list[str]) -> None:
        """Axes box, start and goal for a scenario; clears the tree.

        The box frames the start-goal region (padded, within the workspace ``low``/``high``)
        rather than the whole workspace: that is where the tree grows."""
        self.clear()
        self.nodes.touched = set()
        self.rho = rho

        def metric(q) -> np.ndarray:
            return np.array([q[0], rho * q[2], q[1]], dtype=float)

        s_m, g_m = metric(start), metric(goal)
        pad = max(0.5 * float(np.linalg.norm(g_m - s_m)), 0.01)
        lo = np.maximum(np.minimum(s_m, g_m) - pad, metric(low))
        hi = np.minimum(np.maximum(s_m, g_m) + pad, metric(high))
        self.center = 0.5 * (lo + hi)
        self.scale = 0.09 / float(np.max(hi - lo))
        box_lo, box_hi = (
            (lo - self.center) * self.scale,
            (hi - self.center) * self.scale,
        )
        add = self.nodes.add
        add(
            "line_segments",
            "/cspace/bounds",
            _box_edges(box_lo, box_hi),
            (170, 170, 180),
            thickness=1.0,
            thickness_units="screen",
        )
        s, g = self.to_view(np.asarray(start)), self.to_view(np.asarray(goal))
        add("icosphere", "/cspace/start", radius=2e-3, color=(40, 40, 40), position=s)
        add("icosphere", "/cspace/goal", radius=2.5e-3, color=GOAL_COLOR, position=g)
        add("label", "/cspace/goal_label", "goal", position=g + np.array([0, 0, 6e-3]))
        for name, pos in (
            ("x (mm)", (box_hi[0] + 8e-3, box_lo[1], box_lo[2])),
            ("θ (°)", (box_lo[0], box_hi[1] + 8e-3, box_lo[2])),
            ("z (mm)", (box_lo[0], box_lo[1], box_hi[2] + 6e-3)),
        ):
            add(
                "label",
                f"/cspace/axis_{name}",
                name,
                position=pos,
                font_screen_scale=0.9,
            )
        # Ticks along the three front edges, in mm and degrees.
        ticks, k = [], 0
        for axis, scale_to_unit in ((0, 1e3), (1, 180 / np.pi / rho), (2, 1e3)):
            # theta recedes into the depth: two ticks, or their labels overlap
            for v in nice_ticks(lo[axis], hi[axis], 2 if axis == 1 else 3):
                p = box_lo.copy()
                p[axis] = (v - self.center[axis]) * self.scale
                off = np.zeros(3)
                off[2 if axis != 2 else 0] = -3e-3
                ticks.append([p, p + off])
                add(
                    "label",
                    f"/cspace/tick_{k}",
                    f"{v * scale_to_unit:.3g}",
                    position=p + 2.5 * off,
                    font_screen_scale=0.7,
                )
                k += 1
        add(
            "line_segments",
            "/cspace/ticks",
            np.asarray(ticks, dtype=float).reshape(-1, 2, 3),
            (120, 120, 130),
            thickness=1.0,
            thickness_units="screen",
        )
        self.title.position = (0.0, 0.0, float(box_hi[2]) + 0.015)
        for i, name in enumerate(labels):
            add(
                "icosphere",
                f"/cspace/legend_{i}",
                radius=1.5e-3,
                color=pusher_color(i),
                position=(
                    float(box_lo[0]) + i * 0.02,
                    float(box_lo[1]),
                    float(box_lo[2]) - 0.02,
                ),
            )
            add(
                "label",
                f"/cspace/legend_{i}_name",
                name,
                position=(
                    float(box_lo[0]) + i * 0.02 + 3e-3,
                    float(box_lo[1]),
                    float(box_lo[2]) - 0.02,
                ),
                font_screen_scale=0.9,
            )
        self.nodes.retire_all("/cspace/", keep=self.nodes.touched | {"/cspace/title"})

    def clear(self) -> None:
        # Tree chunks stay at the identity pose under /cspace: removing them is safe
        # (see scene_nodes), and keeps their data out of what late joiners replay.
        for h in [*self.closed, self.open_line, self.open_points]:
            if h is not None:
                h.remove()
        self.nodes.retire("/cspace/path")
        self.nodes.retire("/cspace/current")
        self.closed = []
        self.open_line = self.open_points = None
        self.seg = np.zeros((0, 2, 3), dtype=np.float32)
        self.col = np.zeros((0, 2, 3), dtype=np.uint8)
        self.count = 0

    def add_edges(self, edges: np.ndarray, labels: np.ndarray) -> None:
        """Append (E, 2, 3) configuration edges with their (E,) pusher labels."""
        if len(edges) == 0:
            return
        seg = self.to_view(edges).astype(np.float32)
        col = np.repeat(PALETTE[np.asarray(labels) % len(PALETTE)][:, None, :], 2, axis=1)
        while len(seg):
            room = CHUNK - len(self.seg)
            self.seg = np.concatenate([self.seg, seg[:room]])
            self.col = np.concatenate([self.col, col[:room]])
            seg, col = seg[room:], col[room:]
            self._render_open()
            if len(self.seg) >= CHUNK:
                self.closed += [self.open_line, self.open_points]
                self.open_line = self.open_points = None
                self.seg = self.seg[:0]
                self.col = self.col[:0]

    def _render_open(self) -> None:
        k = len(self.closed) // 2
        self.count = k * CHUNK + len(self.seg)
        if self.open_line is None:
            self.open_line = self.scene.add_line_segments(
                f"/cspace/tree/{k}/edges",
                self.seg,
                self.col,
                thickness=1.5,
                thickness_units="screen",
            )
            self.open_points = self.scene.add_point_cloud(
                f"/cspace/tree/{k}/nodes",
                self.seg[:, 1],
                self.col[:, 1],
                point_size=1.2e-3,
                point_shape="circle",
            )
        else:
            self.open_line.points = self.seg
            self.open_line.colors = self.col
            self.open_points.points = self.seg[:, 1]
            self.open_points.colors = self.col[:, 1]

    def show_path(self, poses: np.ndarray, labels: np.ndarray) -> None:
        if len(poses) < 2:
            self.nodes.retire("/cspace/path")
            return
        p = self.to_view(poses)
        colors = np.repeat(PALETTE[labels % len(PALETTE)][:, None, :], 2, axis=1)
        self.nodes.add(
            "line_segments",
            "/cspace/path",
            np.stack([p[:-1], p[1:]], axis=1),
            colors,
            thickness=6.0,
            thickness_units="screen",
        )

    def show_marker(self, q) -> None:
        pos = self.to_view(np.asarray(q))
        marker = self.nodes.get("/cspace/current")
        if marker is None:
            self.nodes.add(
                "icosphere",
                "/cspace/current",
                radius=2.2e-3,
                color=(250, 20, 160),
                position=pos,
            )
        else:
            marker.position = pos


class WrenchView:
    """The active pusher's generalized friction cone and the wrenches of one push step."""

    def __init__(self, server: viser.ViserServer, origin: np.ndarray = WRENCH_ORIGIN):
        self.scene = server.scene
        self.nodes = NodeSet(server)
        self.origin = origin
        self.frame = self.nodes.add("frame", "/wrench", show_axes=False, position=origin)
        self.scale = 1.0
        axes = np.array(
            [
                [[-0.06, 0, 0], [0.06, 0, 0]],
                [[0, -0.04, 0], [0, 0.04, 0]],
                [[0, 0, -0.03], [0, 0, 0.06]],
            ]
        )
        self.nodes.add(
            "line_segments",
            "/wrench/axes",
            axes,
            (150, 150, 160),
            thickness=1.0,
            thickness_units="screen",
        )
        self.title = self.nodes.add(
            "label",
            "/wrench/title",
            "wrench space (fx, fz, τy/ρ)",
            position=(0.0, 0.0, 0.085),
        )
        # Names past the cone's reach (its rays are WRENCH_SIZE long).
        for name, pos in (
            ("fx", (0.065, 0, 0)),
            ("τy/ρ", (0, 0.045, 0)),
            ("fz", (0.004, 0, 0.065)),
        ):
            self.nodes.add(
                "label",
                f"/wrench/axis_{name}",
                name,
                position=pos,
                font_screen_scale=0.8,
            )
        self.fixed = set(self.nodes.handles)

    def clear(self) -> None:
        self.nodes.retire_all("/wrench/", keep=self.fixed)

    def set_scale(self, scale: float) -> None:
        """Tick the fx and fz axes in newtons for arrows drawn at ``scale`` m per N."""
        ticks = []
        for k, d in enumerate((-0.04, -0.02, 0.02, 0.04)):
            ticks += [[[d, 0, -2e-3], [d, 0, 2e-3]], [[-2e-3, 0, d], [2e-3, 0, d]]]
            self.nodes.add(
                "label",
                f"/wrench/tick_x{k}",
                f"{d / scale:.2g} N",
                position=(d, 0, -6e-3),
                font_screen_scale=0.7,
            )
            if d > -0.03:
                self.nodes.add(
                    "label",
                    f"/wrench/tick_z{k}",
                    f"{d / scale:.2g}",
                    position=(-9e-3, 0, d),
                    font_screen_scale=0.7,
                )
        self.nodes.add(
            "line_segments",
            "/wrench/ticks",
            np.asarray(ticks, dtype=float),
            (120, 120, 130),
            thickness=1.0,
            thickness_units="screen",
        )
        self.fixed = self.fixed | {n for n in self.nodes.handles if "/tick" in n}

    @staticmethod
    def _v(w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        return np.stack([w[..., 0], w[..., 2], w[..., 1]], axis=-1)

    def show(
        self,
        index: int,
        rays: np.ndarray,
        required: np.ndarray,
        witness: np.ndarray | None,
        stable: bool,
        scale: float,
    ) -> None:
        """Draw cone ``rays`` (r, 3) of pusher ``index``, the ``required`` pusher wrench
        (-motion wrench, scaled) and the ``witness`` the pusher can give (None: unstable).
        ``scale`` is m per N for the arrows."""
        color = pusher_color(index)
        tips = self._v(rays) * WRENCH_SIZE
        verts = np.concatenate([np.zeros((1, 3)), tips])
        try:
            faces = ConvexHull(verts).simplices
        except (QhullError, ValueError):  # a point pusher's cone is a flat wedge
            faces = np.array([[0, i, i + 1] for i in range(1, len(verts) - 1)])
        self.nodes.add(
            "mesh_simple",
            "/wrench/cone",
            verts.astype(np.float32),
            faces.astype(np.uint32),
            color=color,
            opacity=0.35,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
        )
        self.nodes.add(
            "line_segments",
            "/wrench/rays",
            np.stack([np.zeros_like(tips), tips], axis=1),
            color,
            thickness=1.5,
            thickness_units="screen",
        )
        req = self._v(required) * scale
        arrows = [[np.zeros(3), req]]
        colors = [(230, 30, 30) if not stable else (20, 20, 20)]
        if witness is not None:
            wit = self._v(witness) * scale
            if np.linalg.norm(wit - req) > 1e-3 * max(np.linalg.norm(req), 1e-9):
                # required = pusher wrench + what the sticking finger points give
                arrows += [[np.zeros(3), wit], [wit, req]]
                colors += [color, (255, 200, 0)]
        self.nodes.add(
            "arrows",
            "/wrench/arrows",
            np.asarray(arrows, dtype=np.float32),
            np.asarray(colors, dtype=np.uint8),
            shaft_radius=6e-4,
            head_radius=1.8e-3,
            head_length=4e-3,
        )
        self.nodes.add(
            "label",
            "/wrench/verdict",
            "stable ✓" if stable else "not stable ✗",
            position=req + np.array([0, 0, 5e-3]),
            font_screen_scale=0.8,
        )
