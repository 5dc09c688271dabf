"""The scene's GUI panel: inputs post events to the scene's writer thread, which owns every
handle. Values set by the server (loading a scenario) fire callbacks with ``client=None``;
those are ignored, so only a person's changes re-plan.

Numeric fields are text boxes in label-less forms (:mod:`server.scene_fields`): a form's
submit (Enter, or leaving the box) posts ``("commit", (group, texts))`` with the texts its
page sent, and the writer parses and validates them and writes back the values in use.
Sliders post each change."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import viser

from planner.scenario import Scenario
from server.scene_fields import NumberField, add_number_field
from server.scene_objects import arc_position, perimeter, pusher_shapes

Post = Callable[[str, object], None]


def _user(post: Post, kind: str, make=lambda e: e.target.value):
    """A callback that posts ``(kind, make(event))`` for changes a person made."""

    def cb(event) -> None:
        if event.client is not None:
            post(kind, make(event))

    return cb


def _mm(v: float) -> float:
    return v * 1e3


def _m(v: float) -> float:
    return v / 1e3


def show_on_slider(handle, value: float, lo: float, hi: float) -> None:
    """Put a value in use on a slider, widening its range [lo, hi] to hold it: a slider
    never shows a clamped value while another is used."""
    handle.min = min(lo, value)
    handle.max = max(hi, value)
    handle.value = value


def _edits(handle, post: Post, section: str, field: str, convert=float) -> None:
    """Wire a GUI control to a scenario edit ``{section: {field: convert(value)}}``."""
    handle.on_update(_user(post, "edit", lambda e: {section: {field: convert(e.target.value)}}))


class SceneGui:
    def __init__(self, server: viser.ViserServer, post: Post, builtins: list[str]):
        self.server = server
        self.post = post
        gui = server.gui
        self.pusher_sliders: list = []
        self._pusher_handles: list = []
        self.groups: dict[str, list[NumberField]] = {}
        """The numeric fields of each form, committed together (Enter or leaving a box)."""

        # The outcome first, where the eye lands: the same status line sits over the scene.
        self.status = gui.add_markdown("**starting…**")
        self.errors = gui.add_markdown("")
        self._outcome_panel(gui, post)

        with gui.add_folder("Scenario"):
            self.scenario = gui.add_dropdown("Scenario", tuple(builtins), initial_value=builtins[0])
            self.scenario.on_update(_user(post, "load"))
            self.upload = gui.add_upload_button(
                "Upload scenario JSON",
                icon=viser.Icon.UPLOAD,
                mime_type="application/json",
            )
            self.upload.on_upload(_user(post, "upload"))
            self.mesh_upload = gui.add_upload_button(
                "Upload mesh (STL/OBJ/PLY)",
                icon=viser.Icon.UPLOAD,
                mime_type=".stl,.obj,.ply",
                hint="The part's mesh, grasped along its Y axis: the section through the "
                "centre of mass becomes the profile; mass and inertia come from the mesh.",
            )
            self.mesh_upload.on_upload(_user(post, "mesh_upload"))
            self.mesh_units = gui.add_dropdown("Mesh units", ("mm", "m"), initial_value="mm")
            with self._form("density"):
                self.mesh_density = self._field(
                    "density", "Mesh density (kg/m³)", 1000.0, decimals=1
                )
            self.download = gui.add_button("Download edited JSON", icon=viser.Icon.DOWNLOAD)
            self.download.on_click(lambda e: post("download", e.client))

        with gui.add_folder("Grasp"):
            self.finger_friction = gui.add_slider(
                "Finger friction μ", min=0.0, max=1.5, step=0.01, initial_value=0.5
            )
            _edits(self.finger_friction, post, "fingers", "friction")
            self.grip = gui.add_slider(
                "Grip force (N)", min=0.5, max=40.0, step=0.1, initial_value=9.0
            )
            _edits(self.grip, post, "fingers", "grip_force")
            with self._form("mass"):
                self.mass = self._field("mass", "Mass (g)", 0.2, to_si=_m, from_si=_mm)
            gui.add_markdown("Where the fingers hold the object at the start (object pose):")
            with self._form("start"):
                self.start_x = self._field("start", "Start x (mm)", 0.0, to_si=_m, from_si=_mm)
                self.start_z = self._field("start", "Start z (mm)", 0.0, to_si=_m, from_si=_mm)
                self.start_t = self._field(
                    "start", "Start θ (deg)", 0.0, to_si=math.radians, from_si=math.degrees
                )
            self.hold = gui.add_markdown("")

        with gui.add_folder("Pushers") as self.pusher_folder:
            self.pusher_list = gui.add_folder("Friction", expand_by_default=True)
            self.selected = gui.add_dropdown("Edit pusher", ("-",))
            self.selected.on_update(_user(post, "select"))
            self.position = gui.add_slider(
                "Along boundary (mm)", min=0.0, max=100.0, step=0.5, initial_value=0.0
            )
            self.position.on_update(_user(post, "pusher_move", lambda e: None))
            with self._form("length"):
                self.length = self._field(
                    "length", "Length (mm, 0 = point)", 0.01, to_si=_m, from_si=_mm
                )
            self.add_remove = gui.add_button_group("Pusher", ("Add", "Remove"))
            self.add_remove.on_click(_user(post, "pusher_button"))

        with gui.add_folder("Goal"):
            with self._form("goal"):
                self.goal_x = self._field("goal", "Goal x (mm)", 0.0, to_si=_m, from_si=_mm)
                self.goal_z = self._field("goal", "Goal z (mm)", 0.0, to_si=_m, from_si=_mm)
                self.goal_t = self._field(
                    "goal", "Goal θ (deg)", 0.0, to_si=math.radians, from_si=math.degrees
                )
            gui.add_markdown("Drag the green ghost's gizmo: X, Z and rotation about Y.")

        with gui.add_folder("Planner"):
            with self._form("seed"):
                self.seed = self._field("seed", "Seed", 0, integer=True)
            self.time_limit = gui.add_slider(
                "Time budget (s)", min=0.1, max=20.0, step=0.1, initial_value=5.0
            )
            _edits(self.time_limit, post, "planner", "time_limit")
            self.margin = gui.add_slider(
                "Robustness margin", min=0.0, max=0.9, step=0.01, initial_value=0.0
            )
            _edits(self.margin, post, "planner", "margin")
            with self._form("switch_overs"):
                self.switch_overs = self._field(
                    "switch_overs",
                    "Search on until ≤ switch-overs",
                    0,
                    integer=True,
                    hint="A threshold, not a cap: the search keeps improving until a plan has "
                    "at most this many switch-overs. If the budget ends first, the best plan "
                    "found is shown, with more; the status line says so. Ignored while 'Stop "
                    "at first plan' is on.",
                )
            self.first_plan = gui.add_checkbox(
                "Stop at first plan",
                initial_value=True,
                hint="Live tuning: return as soon as any plan reaches the goal.",
            )
            self.auto = gui.add_checkbox(
                "Re-plan on change",
                initial_value=True,
                hint="Re-plan 0.15 s after the last change, cancelling the running plan.",
            )
            self.plan = gui.add_button("Plan", icon=viser.Icon.PLAYER_PLAY, color="green")
            self.plan.on_click(lambda e: post("plan", None))
            self.stop = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, color="red")
            self.stop.on_click(lambda e: post("stop", None))
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.stats = gui.add_markdown("**idle**")
            self.cost_plot = gui.add_uplot(
                data=(np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
                series=(
                    {"label": "time (s)"},
                    {"label": "best cost", "stroke": "#1f77b4", "width": 2},
                ),
                title="best cost vs planning time (s)",
                scales={"x": {"time": False}},
                aspect=2.0,
                visible=False,
            )

        with gui.add_folder("View", expand_by_default=False):
            self.show_tree = gui.add_checkbox("Tree (C-space)", initial_value=True)
            self.show_tree.on_update(_user(post, "view"))
            self.show_wrench = gui.add_checkbox("Wrench space", initial_value=True)
            self.show_wrench.on_update(_user(post, "view"))
            self.show_forces = gui.add_checkbox("Force arrows", initial_value=True)
            self.show_forces.on_update(_user(post, "view"))

    def _form(self, group: str):
        """A label-less form for one group of numeric fields: its submit (a person's Enter,
        or leaving a box) posts ``("commit", (group, texts))``, the texts the page sent.

        Both callbacks are ``async``: viser runs them on its loop as each message arrives,
        in the order the page sent them (the drafts, then the submit), so the texts are
        the page's, whatever the writer thread writes into the boxes meanwhile."""
        form = self.server.gui.add_form(None)
        fields = self.groups.setdefault(group, [])

        async def submitted(event) -> None:
            if event.client is not None:
                self.post("commit", (group, [f.take_text() for f in fields]))

        form.on_submit(submitted)
        return form

    def _field(self, group: str, label: str, value: float, **kw) -> NumberField:
        field = add_number_field(self.server.gui, label, value, **kw)

        async def received(event) -> None:
            if event.client is not None:
                field.received = event.target.value

        field.handle.on_update(received)
        self.groups[group].append(field)
        return field

    def _outcome_panel(self, gui, post: Post) -> None:
        """A window over the scene: the status line, playback and its per-step plot, and a
        key to every colour and arrow."""
        self.panel = gui.add_panel()
        with self.panel.add_tab("Outcome", viser.Icon.ROUTE):
            self.status_over = gui.add_markdown("**starting…**")
            self.step = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.step.on_update(_user(post, "step"))
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.play.on_click(lambda e: post("play", None))
            self.speed = gui.add_slider(
                "Speed (steps/s)", min=1.0, max=60.0, step=1.0, initial_value=10.0
            )
            self.autoplay = gui.add_checkbox("Play new plans", initial_value=True)
            self.step_info = gui.add_markdown("")
            self.step_plot = gui.add_uplot(
                data=(np.array([0.0, 1.0]),) + (np.array([np.nan, np.nan]),) * 4,
                series=(
                    {"label": "step"},
                    {"label": "friction margin %", "stroke": "#1f77b4", "width": 2},
                    {"label": "sticking points", "stroke": "#e0a000", "width": 1.5},
                    {"label": "sliding points", "stroke": "#d62728", "width": 1.5},
                    {
                        "label": "now",
                        "stroke": "#fa14a0",
                        "width": 0,
                        "points": {"show": True, "size": 10, "fill": "#fa14a0"},
                    },
                ),
                title="active pusher's friction margin (%), finger points",
                # a fixed y range: uPlot's auto range fails on the mostly-NaN 'now' series
                scales={"x": {"time": False}, "y": {"auto": False, "range": [-100, 100]}},
                axes=({"label": "step"}, {"label": "% / points"}),
                aspect=1.8,
                visible=False,
            )
            self.export = gui.add_button("Export replay (HTML)", icon=viser.Icon.DOWNLOAD)
            self.export.on_click(lambda e: post("export", e.client))
        with self.panel.add_tab("Key", viser.Icon.INFO_CIRCLE):
            self.key = gui.add_html("")
        self.panel.float(x=12, y=12, width=380)

    # ---------------------------------------------------------------- from a scenario

    def load(self, scenario: Scenario, selected: int = 0) -> None:
        """Show a scenario's values (server-side sets: they do not re-plan)."""
        spec = scenario.spec
        show_on_slider(self.finger_friction, spec.fingers.friction, 0.0, 1.5)
        show_on_slider(self.grip, spec.fingers.grip_force, 0.5, 40.0)
        p = spec.planner
        show_on_slider(self.time_limit, p.time_limit, 0.1, 20.0)
        show_on_slider(self.margin, p.margin, 0.0, 0.9)
        self.show_fields(scenario)
        self.rebuild_pushers(scenario, selected)

    def show_fields(self, scenario: Scenario) -> None:
        """Every numeric field but the selected pusher's length shows the value in use."""
        spec = scenario.spec
        self.mass.show(spec.object.mass)
        self.seed.show(spec.planner.seed)
        self.switch_overs.show(spec.planner.max_switch_overs)
        self.set_goal(spec.goal)
        self.set_start(spec.start)

    def set_goal(self, goal) -> None:
        for field, v in zip((self.goal_x, self.goal_z, self.goal_t), goal, strict=True):
            field.show(v)

    def set_start(self, start) -> None:
        for field, v in zip((self.start_x, self.start_z, self.start_t), start, strict=True):
            field.show(v)

    def rebuild_pushers(self, scenario: Scenario, selected: int = 0) -> None:
        for h in self.pusher_sliders:
            h.remove()
        self.pusher_sliders = []
        with self.pusher_list:
            for i, p in enumerate(scenario.spec.pushers):
                s = self.server.gui.add_slider(
                    f"μ {p.name}",
                    min=0.0,
                    max=max(1.5, p.friction),
                    step=0.01,
                    initial_value=p.friction,
                )
                s.on_update(
                    _user(
                        self.post,
                        "pusher_edit",
                        lambda e, i=i: (i, {"friction": e.target.value}),
                    )
                )
                self.pusher_sliders.append(s)
        names = tuple(scenario.pusher_names)
        selected = min(selected, len(names) - 1)
        self.selected.options = names
        self.selected.value = names[selected]
        self.show_selected(scenario, selected)

    def show_selected(self, scenario: Scenario, index: int) -> None:
        shape = pusher_shapes(scenario)[index]
        self.position.max = round(perimeter(scenario.profile) * 1e3, 1)
        self.position.value = round(arc_position(scenario.profile, shape.center) * 1e3, 1)
        self.length.show(shape.length)

    def selected_index(self, scenario: Scenario) -> int:
        names = scenario.pusher_names
        return names.index(self.selected.value) if self.selected.value in names else 0
