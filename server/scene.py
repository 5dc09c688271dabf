"""The live Viser scene: see the planner think, edit the setup, re-plan on the spot.

:func:`scene_lifespan` starts a :class:`LiveScene` (a ``viser.ViserServer`` on an internal
port, a planner on the Dask engine and one scene-writer thread); :data:`router` serves the
viser client under ``/scene/`` and relays its websocket to the internal port, so a user
needs only the FastAPI address.

Threads: GUI callbacks (viser's thread pool) and the worker's results only *post events*;
the writer thread owns every scene and GUI handle, debounces edits (re-planning 0.2 s after
the last one, cancelling the running plan), streams the tree in chunks and plays plans.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import io
import math
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse

from planner.mechanics import geometry
from planner.mechanics.stable_push import StablePushModel
from planner.plan import Plan
from planner.planning import default_bounds
from planner.scenario import (
    Scenario,
    ScenarioError,
    builtin_names,
    load_scenario,
    parse_scenario,
    rest_hold,
)
from server.engine import Engine, ScenePlanner
from server.replay_html import ReplayBusy, build_slot_now, replay_html
from server.scene_fields import FieldError, read_commit
from server.scene_gui import SceneGui
from server.scene_nodes import world_poses
from server.scene_objects import (
    FRICTION_COLOR,
    GRAVITY_COLOR,
    NET_FRICTION_COLOR,
    PhysicalScene,
    free_edge_position,
    perimeter,
    place_on_boundary,
    pusher_color,
    pusher_shapes,
    theta_of,
    xyz,
)
from server.scene_status import key_html, reason_words, status_line
from server.scene_views import WRENCH_SIZE, TreeView, WrenchView
from server.web_pages import WEB_DIR

DEFAULT_SCENARIO = "square-prism-offset-high-friction"
DEBOUNCE_S = 0.15
MESH_FACES = 200_000
"""Uploaded meshes with more triangles are drawn as their extruded profile."""
FRAME_S = 1 / 30
EXPORT_BUSY = "export: busy"
"""How the scene says every replay build slot is taken (the message then says why)."""

VISER_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


@functools.cache
def scene_index() -> bytes:
    """Viser's prebuilt client page with ``server/web/scene_inputs.js`` inlined: the numeric
    fields commit on Enter and when a box loses focus (see server/scene_fields.py), and
    a slider's number box sends one value then, or puts back the value in use."""
    page = VISER_INDEX.read_text(encoding="utf-8")
    script = (WEB_DIR / "scene_inputs.js").read_text(encoding="utf-8")
    head = page.find("</head>")
    if head < 0:
        raise RuntimeError(f"{VISER_INDEX}: no </head> to put the scene's script before")
    return (page[:head] + f"<script>\n{script}</script>\n" + page[head:]).encode("utf-8")


def envmap_enabled() -> bool:
    """``PREPUSH_SCENE_ENVMAP=0`` turns viser's HDRI off (software rendering stalls on it)."""
    return os.environ.get("PREPUSH_SCENE_ENVMAP", "1").strip().lower() not in (
        "0",
        "false",
        "no",
    )


class LiveScene:
    """One viser server showing one editable scenario, shared by every browser."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        scenario: str | Scenario | None = None,
        envmap: bool | None = None,
        engine: Engine | None = None,
    ):
        """``engine``: the Dask engine to plan on (the app's); without one the scene
        starts its own."""
        self.host = host
        self._engine = engine
        self._events: queue.Queue = queue.Queue()
        self._stopping = False
        self.builtins = builtin_names()
        self.uploaded: dict[str, Scenario] = {}
        if isinstance(scenario, Scenario):
            first = scenario
        else:
            first = load_scenario(scenario or DEFAULT_SCENARIO)
        if first.name not in self.builtins:
            self.uploaded[first.name] = first
        self.scenario = first
        self.model = StablePushModel(first)

        # viser prints its own address box; users go through /scene/ on the API's address.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host=host, port=port, label="prepush", verbose=False)
        self.viser_port = self.server.get_port()
        try:
            self._build(first, envmap_enabled() if envmap is None else envmap)
        except BaseException:
            self.server.stop()
            raise

    def _build(self, first: Scenario, envmap: bool) -> None:
        self._setup_look(envmap)
        self.objects = PhysicalScene(self.server)
        self.tree = TreeView(self.server)
        self.wrench = WrenchView(self.server)
        self.gui = SceneGui(self.server, self.post, self.builtins + list(self.uploaded))
        self.gui.scenario.value = first.name

        # Plan state (the writer thread's).
        self.job = 0
        self.plan: Plan | None = None
        self.poses = np.zeros((0, 3))
        self.labels = np.zeros(0, dtype=int)
        self._step_cache: dict[int, dict] = {}
        self._cost_t: list[float] = []
        self._cost_v: list[float] = []
        self._deadline: float | None = None
        self._step_series: tuple | None = None
        self._edit_time: float | None = None
        self._playing = False
        self._play_pos = 0.0
        self._last_frame = 0.0
        self._lock = threading.Lock()
        self.status: dict[str, Any] = {"job": 0, "state": "idle", "found": None}
        self._show_scenario(first)

        self.worker = ScenePlanner(self._engine, lambda msg: self._events.put(("worker", msg)))
        self._writer = threading.Thread(target=self._run, name="scene-writer", daemon=True)
        self._writer.start()
        self.post("plan", None)

    def _setup_look(self, envmap: bool) -> None:
        s = self.server
        s.gui.configure_theme(control_width="medium", show_share_button=False, dark_mode=False)
        if not envmap:
            # No HDRI: light the scene ourselves (a key light from the viewer's side).
            s.scene.configure_environment_map(None)
            s.scene.add_light_ambient("/lights/ambient", intensity=1.2)
            s.scene.add_light_hemisphere("/lights/sky", intensity=1.0)
            s.scene.add_light_directional("/lights/key", intensity=1.6, position=(0.2, -1.0, 0.8))
        s.scene.set_up_direction("+z")
        s.scene.add_grid(
            "/ground",
            width=0.5,
            height=0.16,
            plane="xz",
            cell_size=0.01,
            section_size=0.05,
            position=(0.0, 0.04, 0.0),
            cell_color=(225, 225, 230),
            section_color=(190, 190, 200),
        )
        cam = s.initial_camera
        # Framed on the block of content (object, C-space and wrench views on its right),
        # centred between the outcome window (left) and the control panel (right).
        cam.position = (0.06, -0.36, 0.035)
        cam.look_at = (0.06, 0.0, 0.0)
        cam.up = (0.0, 0.0, 1.0)
        cam.near = 0.002
        cam.fov = math.radians(50)

    # ---------------------------------------------------------------- public

    def post(self, kind: str, payload: object = None) -> None:
        """Queue an event for the writer thread (safe from any thread)."""
        self._events.put((kind, payload))

    def state(self, nodes: bool = False) -> dict[str, Any]:
        """The scene's status and scenario; with ``nodes``, also the world pose of every
        drawn node (what each open page must show, read on the writer thread)."""
        with self._lock:
            out = dict(self.status)
        spec = self.scenario.spec
        out["scenario"] = {
            "name": spec.name,
            "finger_friction": spec.fingers.friction,
            "grip_force": spec.fingers.grip_force,
            "mass": spec.object.mass,
            "goal": list(spec.goal),
            "start": list(spec.start),
            "pushers": [{"name": p.name, "friction": p.friction} for p in spec.pushers],
        }
        out["scenario"]["drawn"] = dict(self.objects.drawn)
        out["playing"] = self._playing
        out["viser_port"] = self.viser_port
        out["clients"] = len(self.server.get_clients())
        if nodes:
            out["nodes"] = self.node_poses()
        return out

    def node_poses(self, timeout: float = 10.0) -> dict[str, dict]:
        reply: queue.Queue = queue.Queue(maxsize=1)
        self.post("snapshot", reply)
        return reply.get(timeout=timeout)

    def scenario_json(self) -> str:
        return self.scenario.to_json()

    def stop(self) -> None:
        self._stopping = True
        self.post("quit")
        self._writer.join(3.0)
        self.worker.close()
        self.server.stop()

    # ---------------------------------------------------------------- writer thread

    def _run(self) -> None:
        while not self._stopping:
            now = time.perf_counter()
            waits = [0.5]
            if self._deadline is not None:
                waits.append(self._deadline - now)
            if self._playing:
                waits.append(self._last_frame + FRAME_S - now)
            try:
                kind, payload = self._events.get(timeout=max(0.0, min(waits)))
            except queue.Empty:
                kind, payload = None, None
            try:
                if kind == "quit":
                    return
                if kind is not None:
                    self._handle(kind, payload)
                now = time.perf_counter()
                if self._deadline is not None and now >= self._deadline:
                    self._deadline = None
                    self._start_plan()
                if self._playing and now >= self._last_frame + FRAME_S:
                    self._advance(now)
            except Exception as exc:  # keep the scene alive, say what went wrong
                import traceback

                traceback.print_exc()
                self._playing = False
                self._error(f"{type(exc).__name__}: {exc}")

    def _on_snapshot(self, reply: queue.Queue) -> None:
        reply.put(world_poses([self.objects.nodes, self.tree.nodes, self.wrench.nodes]))

    def _handle(self, kind: str, payload) -> None:
        handler = getattr(self, f"_on_{kind}")
        handler(payload)

    # -- planning

    def _schedule(self) -> None:
        """A change: cancel the running plan now, re-plan after a quiet DEBOUNCE_S. The
        shown outcome is stale until the new plan starts (for good when re-planning is off)."""
        self._edit_time = time.perf_counter()
        self._set_status(stale=True, replan=bool(self.gui.auto.value))
        if self.gui.auto.value:
            self.worker.cancel()
            self._deadline = self._edit_time + DEBOUNCE_S
        self._render_stats()
        self._show_hold()

    def _on_plan(self, _payload) -> None:
        self._deadline = None
        if self._edit_time is None:
            self._edit_time = time.perf_counter()
        self._start_plan()

    def _on_stop(self, _payload) -> None:
        self._deadline = None
        self.worker.cancel()
        if self.status.get("state") == "planning":
            self._render_stats(state="stopping")

    def _start_plan(self) -> None:
        overrides: dict[str, Any] = {}
        first_plan = bool(self.gui.first_plan.value)
        self.job = self.worker.submit(
            self.scenario_json(), overrides | {"first_plan": first_plan, "best_plans": True}
        )
        self._clear_plan()
        self._cost_t, self._cost_v = [], []
        self.gui.cost_plot.visible = False
        self.gui.progress.value = 0.0
        self.objects.goal_verdict(None)
        self._render_stats(
            job=self.job,
            state="planning",
            found=None,
            reason="",
            planning_time_s=0.0,
            nodes=1,
            switch_overs=None,
            best_cost=None,
            requested_at=self._edit_time,
            latency_s=None,
            stale=False,
            pushes=[],
            end_pose=None,
            threshold=None if first_plan else self.scenario.spec.planner.max_switch_overs,
        )

    def _on_worker(self, msg) -> None:
        kind, job, data = msg
        if job != self.job:
            return  # a superseded or cancelled job
        if kind == "progress":
            self._on_progress(data)
        elif kind == "done":
            self._on_done(Plan.model_validate_json(data["plan"]), data["stopped_by"])
        elif kind == "error":
            self._render_stats(state="error", found=False, reason=str(data).splitlines()[-1])

    def _on_progress(self, p: dict) -> None:
        self.tree.add_edges(p["new_edges"], p["new_labels"])
        limit = self.scenario.spec.planner.time_limit
        self.gui.progress.value = 100.0 if p["done"] else min(99.0, 100.0 * p["elapsed"] / limit)
        if p["best_cost"] is not None:
            self._cost_t.append(p["elapsed"])
            self._cost_v.append(p["best_cost"])
            if len(self._cost_t) >= 2:
                self.gui.cost_plot.data = (
                    np.asarray(self._cost_t[-500:]),
                    np.asarray(self._cost_v[-500:]),
                )
                self.gui.cost_plot.visible = True
        best = {} if p.get("best_plan") is None else self._show_best(p["best_plan"])
        self._render_stats(
            planning_time_s=p["elapsed"],
            nodes=p["nodes"],
            iterations=p["iteration"],
            switch_overs=p["best_switch_overs"],
            best_cost=p["best_cost"],
            **best,
        )

    def _show_best(self, plan_json: str) -> dict[str, Any]:
        """Play the search's best plan so far (the search goes on); its status fields."""
        plan = Plan.model_validate_json(plan_json)
        if self.status.get("stale"):
            return {}
        self.plan = plan
        self._load_playback(plan)
        return {"pushes": [p.pusher for p in plan.pushes], "end_pose": plan.poses()[-1].tolist()}

    def _on_done(self, plan: Plan, stopped_by: str | None = None) -> None:
        self.plan = plan
        self.gui.progress.value = 100.0
        if plan.history:
            t = [h.time_s for h in plan.history] + [plan.planning_time_s]
            c = [h.cost for h in plan.history] + [plan.history[-1].cost]
            self.gui.cost_plot.data = (np.asarray(t), np.asarray(c))
            self.gui.cost_plot.visible = True
        if plan.found and not self.status.get("stale"):
            # (a plan for settings changed since it was asked for is not played on them)
            self._load_playback(plan)
        stopped = stopped_by == "user"
        reason = "first plan (stop at first plan)" if stopped_by == "first plan" else plan.reason
        now = time.perf_counter()
        final = dict(
            state="stopped" if stopped else "finished",
            found=plan.found,
            reason=reason,
            planning_time_s=plan.planning_time_s,
            nodes=plan.tree_size,
            iterations=plan.iterations,
            switch_overs=plan.switch_overs if plan.found else None,
            best_cost=plan.cost,
            pushes=[p.pusher for p in plan.pushes],
            end_pose=plan.poses()[-1].tolist() if plan.found else None,
            threshold=None if self.gui.first_plan.value else plan.scenario.planner.max_switch_overs,
            first_plan=bool(self.gui.first_plan.value),
            # from the last edit (or the Plan click) to the re-planned scene on its way
            latency_s=None if self._edit_time is None else now - self._edit_time,
            finished_at=time.time(),
        )
        words = reason_words({**self.status, **final}, self.scenario)
        if not plan.found and not stopped:
            # a goal refused before any search (the planner's check) or not reached
            self.objects.goal_verdict("refused" if plan.iterations == 0 else "unreached", words)
        self._edit_time = None
        # published last: whoever polls sees 'finished' with the scene already updated
        self._render_stats(**final)

    def _render_stats(self, **changes) -> None:
        """Show the status with ``changes`` applied, then publish it: whoever polls
        ``state()`` never sees a state the status line and stats panel do not show yet."""
        s = {**self.status, **changes}
        s["reason_text"] = reason_words(s, self.scenario)
        line = status_line(s)
        self.gui.status.content = line
        self.gui.status_over.content = line
        self._render_table(s)
        self._set_status(**changes, reason_text=s["reason_text"])

    def _render_table(self, s: dict[str, Any]) -> None:
        state = s.get("state", "idle")
        if state == "finished":
            head = f"**finished** — {'plan found' if s.get('found') else 'no plan'}"
        elif state == "stopped":
            head = f"**stopped** — {'plan found' if s.get('found') else 'no plan'}"
        elif state == "error":
            head = "**error**"
        else:
            head = f"**{state}…**"
        sw = s.get("switch_overs")
        cost = s.get("best_cost")
        lines = [
            f"{head} · job {s.get('job', 0)}",
            "",
            "| time | nodes | switch-overs | best cost |",
            "|---:|---:|---:|---:|",
            f"| {s.get('planning_time_s', 0.0):.2f} s | {s.get('nodes', 0)} | "
            f"{'–' if sw is None else sw} | {'–' if cost is None else f'{cost:.3f}'} |",
        ]
        if s.get("pushes"):
            lines += ["", "pushes: " + " → ".join(s["pushes"])]
        if s.get("reason"):
            lines += ["", f"stopped by: {s['reason']}"]
        self.gui.stats.content = "\n".join(lines)

    def _set_status(self, **kw) -> None:
        with self._lock:
            self.status.update(kw)

    def _error(self, message: str) -> None:
        self.gui.errors.content = f"⚠ {message}"

    # -- editing the scenario

    def _apply(
        self, changes: dict, *, rebuild: bool = True, goal_from_gizmo=False, asked: str = ""
    ) -> bool:
        """Validate and use ``changes``; a refusal reverts every field to the value in use
        and says why (``asked``: what was typed, named by its field, leads the message)."""
        try:
            scenario = self.scenario.with_changes(**changes)
        except ScenarioError as exc:
            text = "; ".join(f"`{field}`: {reason}" for field, reason in exc.errors)
            self._error(f"change refused, the fields show what is used — {asked}{text}")
            self._revert()
            goal_why = [r for f, r in exc.errors if f == "goal"]
            if "goal" in changes and goal_why:
                why = _first_clause(goal_why[0])
                self.objects.refused_goal(changes["goal"], why)
                self._render_stats(goal_refused=why)
            return False
        self.gui.errors.content = ""
        self.objects.refused_goal(None, None)
        self._set_status(goal_refused=None)
        self.scenario = scenario
        self.model = StablePushModel(scenario)
        if rebuild:
            self._show_scenario(scenario, keep_gui=True, move_gizmo=not goal_from_gizmo)
        self._schedule()
        return True

    def _revert(self) -> None:
        """Put every field back to the value in use (server-side sets: no re-plan)."""
        self.gui.load(self.scenario, self.gui.selected_index(self.scenario))
        self.objects.set_goal(self.scenario.goal)

    def _on_edit(self, changes: dict) -> None:
        self._apply(changes)

    def _on_pusher_edit(self, payload) -> None:
        i, changes = payload
        pushers = self.scenario.spec.model_dump(mode="json")["pushers"]
        pushers[i].update(changes)
        self._apply({"pushers": pushers}, rebuild=True)

    def _on_select(self, _name) -> None:
        self.gui.show_selected(self.scenario, self.gui.selected_index(self.scenario))

    def _on_commit(self, payload: tuple[str, list[str]]) -> None:
        """A form's numeric fields committed (Enter, or leaving a box) with the texts its
        page sent: parse them, let the scenario's validation judge them, and show the
        values in use on every page (server/scene_fields.py)."""
        group, texts = payload
        fields = self.gui.groups[group]
        try:
            commit = read_commit(fields, texts)
        except FieldError as exc:
            self._error(
                f"change refused, the fields show what is used — **{exc.label}**: {exc.reason}"
            )
            self._revert()
            return
        if commit.values is None:
            for f in fields:  # '202.0' for 202: the box shows the value in use
                f.handle.value = f.shown
            self.gui.errors.content = commit.note
            return
        values, asked = commit.values, commit.asked
        if group == "mass":
            if self._apply({"object": {"mass": values[0]}}, asked=asked):
                self.gui.mass.show(self.scenario.spec.object.mass)
        elif group == "start":
            if self._apply({"start": values}, asked=asked):
                self.gui.set_start(self.scenario.start)
        elif group == "goal":
            self._set_goal_from_fields(values, asked)
        elif group == "length":
            self._move_pusher(float(self.gui.position.value), values[0] * 1e3, asked)
        elif group in ("seed", "switch_overs"):
            key = "seed" if group == "seed" else "max_switch_overs"
            if self._apply({"planner": {key: values[0]}}, asked=asked):
                self.gui.show_fields(self.scenario)
        elif group == "density":
            self._set_density(values[0], asked)

    def _set_density(self, density: float, asked: str) -> None:
        """The mesh density for the next mesh upload, checked as the upload will be."""
        from planner.mesh import mesh_options

        try:
            mesh_options({"units": self.gui.mesh_units.value, "density": density})
        except ScenarioError as exc:
            text = "; ".join(f"`{field}`: {reason}" for field, reason in exc.errors)
            self._error(f"change refused, the fields show what is used — {asked}{text}")
            self.gui.mesh_density.show(self.gui.mesh_density.used())
            return
        self.gui.errors.content = ""
        self.gui.mesh_density.show(density)

    def _on_pusher_move(self, _payload) -> None:
        """The position slider moved: the selected pusher goes there, its length kept."""
        i = self.gui.selected_index(self.scenario)
        length_mm = pusher_shapes(self.scenario)[i].length * 1e3
        self._move_pusher(float(self.gui.position.value), length_mm)

    def _move_pusher(self, asked_s: float, asked_len: float, asked: str = "") -> None:
        """Put the selected pusher ``asked_s`` mm along the boundary, ``asked_len`` mm long,
        clamped onto one edge; the fields show the place and length used, and say so."""
        i = self.gui.selected_index(self.scenario)
        total = perimeter(self.scenario.profile) * 1e3
        s_mm = min(max(asked_s, 0.0), total)
        len_mm = max(asked_len, 0.0)
        geom = place_on_boundary(self.scenario.profile, s_mm / 1e3, len_mm / 1e3)
        pushers = self.scenario.spec.model_dump(mode="json")["pushers"]
        pushers[i].pop("segment", None)
        pushers[i].pop("point", None)
        pushers[i].update(geom)
        if self._apply({"pushers": pushers}, asked=asked):
            self.gui.show_selected(self.scenario, i)  # what is used, clamped
            notes = []
            used_s, used_len = self.gui.position.value, self.gui.length.used() * 1e3
            if abs(used_s - asked_s) > 0.05:
                notes.append(
                    f"along boundary {asked_s:g} mm → {used_s:g} mm "
                    f"(the boundary is {total:.1f} mm; a pusher stays on one edge)"
                )
            if abs(used_len - asked_len) > 0.05:
                notes.append(f"length {asked_len:g} mm → {used_len:g} mm (fits its edge)")
            if notes:
                self._error("clamped: " + "; ".join(notes))

    def _on_pusher_button(self, which: str) -> None:
        pushers = self.scenario.spec.model_dump(mode="json")["pushers"]
        if which == "Add":
            names = {p["name"] for p in pushers}
            k = len(pushers) + 1
            while f"pusher{k}" in names:
                k += 1
            try:  # the length box's number, typed or in use
                length = max(self.gui.length.si(), 0.0)
            except FieldError:
                length = self.gui.length.used()
            geom = place_on_boundary(self.scenario.profile, self.gui.position.value / 1e3, length)
            if any(_same_geometry(geom, p) for p in pushers):
                # the fields show the selected pusher: not on top of it, on a free edge
                s_free = free_edge_position(self.scenario.profile, pusher_shapes(self.scenario))
                geom = place_on_boundary(self.scenario.profile, s_free, length)
            pushers.append({"name": f"pusher{k}", "friction": 0.5, **geom})
            if self._apply({"pushers": pushers}, rebuild=False):
                self._show_scenario(self.scenario, selected=len(pushers) - 1)
        elif which == "Remove":
            if len(pushers) <= 1:
                self._error("a scenario needs at least one pusher")
                return
            pushers.pop(self.gui.selected_index(self.scenario))
            if self._apply({"pushers": pushers}, rebuild=False):
                self._show_scenario(self.scenario)

    def _show_hold(self) -> None:
        """The grasp-alone verdict at the start and the goal, live with every edit: the
        scenario validation's own call (planner.scenario.rest_hold, the finger patch's
        limit surface against the weight), so the scene never disagrees with it."""
        spec, profile = self.scenario.spec, self.scenario.profile
        asked = spec.planner.hold_margin
        lines, margins = [], {}
        for where, q in (("start", self.scenario.start), ("goal", self.scenario.goal)):
            try:
                h = rest_hold(spec, np.asarray(q, dtype=float), profile)
            except Exception as exc:  # a pose off the object has no hold to speak of
                lines.append(f"- {where}: no verdict ({exc})")
                margins[where] = None
                continue
            margins[where] = float(h.margin)
            if h.holds:
                demand = "" if asked is None else f", planner.hold_margin asks {asked:.2f}"
                lines.append(
                    f"- {where}: the grasp alone holds the object, hold margin "
                    f"{h.margin:+.2f} (it needs {100 * (1 - h.margin):.0f} % of the "
                    f"finger friction{demand})"
                )
            else:
                need = 1.0 / max(1.0 + h.margin, 1e-9)
                lines.append(
                    f"- ⚠ {where}: the grasp alone **cannot hold** the object's weight, hold "
                    f"margin {h.margin:+.2f}"
                    + ("" if h.margin <= -1 else f" (it needs {need:.2f}× the finger friction)")
                    + ": raise the grip force or the finger friction"
                )
        self.gui.hold.content = "\n".join(lines)
        self._set_status(hold=margins)

    def _set_goal_from_fields(self, goal: list[float], asked: str) -> None:
        if self._apply({"goal": goal}, rebuild=False, asked=asked):
            self.gui.set_goal(self.scenario.goal)
        self.objects.set_goal(self.scenario.goal)
        self._setup_tree(self.scenario)

    def _on_goal_drag(self, handle) -> None:
        x, _, z = (float(v) for v in handle.position)
        goal = [x, z, theta_of(handle.wxyz)]
        if self._apply({"goal": goal}, rebuild=False):
            self.gui.set_goal(goal)
            self._setup_tree(self.scenario)

    def _on_export(self, client) -> None:
        """The shown plan as one self-contained HTML replay, downloaded by who asked."""
        if client is None:
            return
        if self.plan is None or self.status.get("stale"):
            self._error("export: no plan for these settings yet (press Plan)")
            return
        plan, name = self.plan, f"{self.scenario.name}-replay.html"
        try:  # a slot now or "busy": clicks start no threads that wait for one
            slot = build_slot_now()
        except ReplayBusy as exc:
            self._error(f"{EXPORT_BUSY} ({exc}): try again in a moment")
            return
        if self.gui.errors.content.startswith(f"⚠ {EXPORT_BUSY}"):
            self.gui.errors.content = ""

        def build() -> None:  # off the writer thread: it runs a private viser server
            try:
                with slot:
                    html = replay_html(plan, slot_held=True).encode("utf-8")
                client.send_file_download(name, html, save_immediately=True)
            except Exception as exc:
                self.post("error_message", f"export failed: {type(exc).__name__}: {exc}")

        threading.Thread(target=build, name="scene-export", daemon=True).start()

    def _on_error_message(self, message: str) -> None:
        self._error(message)

    def _on_load(self, name: str) -> None:
        try:
            scenario = self.uploaded.get(name) or load_scenario(name)
        except (ScenarioError, FileNotFoundError) as exc:
            self._error(str(exc))
            return
        self.gui.errors.content = ""
        self._set_status(goal_refused=None)
        self.scenario = scenario
        self.model = StablePushModel(scenario)
        self._show_scenario(scenario)
        self._schedule()

    def _on_upload(self, uploaded) -> None:
        try:
            scenario = parse_scenario(uploaded.content.decode("utf-8"), source=uploaded.name)
        except ScenarioError as exc:
            self._error("upload refused:\n\n" + "\n".join(f"- `{f}`: {r}" for f, r in exc.errors))
            return
        except UnicodeDecodeError:
            self._error("upload refused: not UTF-8 text")
            return
        name = scenario.name
        if name in self.builtins:
            name = f"{name} (uploaded)"
        self.uploaded[name] = scenario
        self.objects.meshes.pop(name, None)  # a document names no display mesh of ours
        self.gui.scenario.options = tuple(self.builtins + list(self.uploaded))
        self.gui.scenario.value = name
        self._on_load(name)

    def _on_mesh_upload(self, uploaded) -> None:
        """A scenario made from a mesh file (planner/mesh.py), drawn with the mesh itself."""
        from planner.mesh import mesh_options, scenario_from_mesh

        values = {
            "units": self.gui.mesh_units.value,
            "density": self.gui.mesh_density.used(),  # the density in use, not a draft
        }
        try:
            made = scenario_from_mesh(uploaded.content, uploaded.name, mesh_options(values))
        except ScenarioError as exc:
            self._error("mesh refused:\n\n" + "\n".join(f"- `{f}`: {r}" for f, r in exc.errors))
            return
        name, r = made.scenario.name, made.report
        self.uploaded[name] = made.scenario
        if len(made.mesh.faces) <= MESH_FACES:
            self.objects.meshes[name] = made.mesh
        else:
            self.objects.meshes.pop(name, None)
        self.gui.scenario.options = tuple(self.builtins + list(self.uploaded))
        self.gui.scenario.value = name
        self._on_load(name)
        lines = [f"mesh {r.source}: {r.faces} triangles, {r.mass * 1e3:.4g} g"]
        if len(made.mesh.faces) > MESH_FACES:
            lines.append(f"drawn as its profile: over {MESH_FACES} triangles to draw")
        self.gui.errors.content = "\n\n".join(lines + [f"- {w}" for w in r.warnings])

    def _on_download(self, client) -> None:
        if client is not None:
            client.send_file_download(
                f"{self.scenario.name}.json", self.scenario_json().encode("utf-8")
            )

    def _on_view(self, _payload) -> None:
        self.tree.frame.visible = bool(self.gui.show_tree.value)
        self.wrench.frame.visible = bool(self.gui.show_wrench.value)
        self._show_step(int(self.gui.step.value))

    def _show_scenario(
        self,
        scenario: Scenario,
        *,
        keep_gui: bool = False,
        move_gizmo=True,
        selected=None,
    ) -> None:
        """Rebuild the physical scene and views for a scenario; the GUI follows unless
        ``keep_gui`` (the change came from the GUI itself)."""
        with self.server.atomic():
            first = self.objects.goal_controls is None
            self.objects.build(scenario)
            if first:
                self.objects.goal_controls.on_update(self._gizmo_callback)
            elif move_gizmo:
                self.objects.set_goal(scenario.goal)
            self._setup_tree(scenario)
            self.wrench.clear()
            spec = scenario.spec
            ref = scenario.mass * spec.gravity + 2 * spec.fingers.friction * spec.fingers.grip_force
            self.wrench.set_scale(WRENCH_SIZE / max(ref, 1e-9))
        if not keep_gui:
            sel = self.gui.selected_index(scenario) if selected is None else selected
            self.gui.load(scenario, sel)
        self.gui.key.content = key_html(scenario)
        self._clear_plan()
        self._show_hold()

    def _gizmo_callback(self, event) -> None:
        if event.client is not None:
            self.post("goal_drag", event.target)

    def _setup_tree(self, scenario: Scenario) -> None:
        low, high = default_bounds(scenario)
        self.tree.setup(
            scenario.rho,
            scenario.start,
            scenario.goal,
            low,
            high,
            scenario.pusher_names,
        )

    # -- playback

    def _clear_plan(self) -> None:
        self._playing = False
        self.poses = np.zeros((0, 3))
        self.labels = np.zeros(0, dtype=int)
        self._step_cache = {}
        self.gui.step.disabled = True
        self.gui.play.disabled = True
        self.gui.play.label = "Play"
        self.gui.step_info.content = ""
        self.gui.step_plot.visible = False
        self._step_series = None
        self.objects.set_pose(self.scenario.start)
        self.objects.highlight(None)
        self.objects.show_trace(self.scenario, self.poses, self.labels)
        self.objects.show_forces(self.scenario, np.zeros((0, 2, 3)), [], [])
        self.tree.clear()
        self.wrench.clear()

    def _load_playback(self, plan: Plan) -> None:
        index = {n: i for i, n in enumerate(self.scenario.pusher_names)}
        poses: list = []
        steps: list[int] = []  # steps[j]: the pusher that moves pose j to pose j + 1
        for push in plan.pushes:
            lab = index.get(push.pusher, 0)
            new = push.poses if not poses else push.poses[1:]
            poses.extend(new)
            steps.extend([lab] * (len(push.poses) - 1))
        self.poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        steps_arr = np.asarray(steps, dtype=int)
        self.labels = np.concatenate([steps_arr, steps_arr[-1:]]) if len(steps) else steps_arr
        self._step_cache = {}
        n = len(self.poses)
        self.objects.show_trace(self.scenario, self.poses, self.labels[:-1])
        self.tree.show_path(self.poses, self.labels[:-1])
        if n < 2:
            return
        self._step_series = self._per_step(n)
        self.gui.step_plot.visible = True
        self.gui.step.max = n - 1
        self.gui.step.disabled = False
        self.gui.play.disabled = False
        if self.gui.autoplay.value:
            self.gui.step.value = 0
            self._show_step(0)
            self._play_pos = 0.0
            self._playing = True
            self._last_frame = time.perf_counter()
            self.gui.play.label = "Pause"
        else:
            self.gui.step.value = n - 1
            self._show_step(n - 1)

    def _on_play(self, _payload) -> None:
        n = len(self.poses)
        if n < 2:
            return
        self._playing = not self._playing
        if self._playing:
            if int(self.gui.step.value) >= n - 1:
                self.gui.step.value = 0
            self._play_pos = float(self.gui.step.value)
            self._last_frame = time.perf_counter()
        self.gui.play.label = "Pause" if self._playing else "Play"

    def _per_step(self, n: int) -> tuple[np.ndarray, ...]:
        """(step, active pusher's friction margin, sticking and sliding finger points)."""
        margin, stick, slide = np.zeros(n), np.zeros(n), np.zeros(n)
        for j in range(n):
            d = self._step_data(j)
            margin[j] = d["verdict"].margin
            stick[j] = int(d["check"].sticking.sum())
            slide[j] = len(d["check"].sticking) - stick[j]
        return np.arange(n, dtype=float), margin, stick, slide

    def _advance(self, now: float) -> None:
        n = len(self.poses)
        self._play_pos += float(self.gui.speed.value) * (now - self._last_frame)
        self._last_frame = now
        j = min(int(self._play_pos), n - 1)
        self.gui.step.value = j
        self._show_step(j)
        if j >= n - 1:
            self._playing = False
            self.gui.play.label = "Play"

    def _on_step(self, j) -> None:
        self._playing = False
        self.gui.play.label = "Play"
        self._show_step(int(j))

    def _step_data(self, j: int) -> dict:
        if j in self._step_cache:
            return self._step_cache[j]
        n = len(self.poses)
        q = self.poses[j]
        dq = self.poses[j + 1] - q if j + 1 < n else q - self.poses[j - 1]
        qa = q if j + 1 < n else self.poses[j - 1]
        lab = int(self.labels[j])
        check = self.model.check(qa, dq)
        verdict = check.pushers[lab]
        rho = self.scenario.rho
        mw = np.asarray(check.motion_wrench)
        required = -mw * np.array([1.0, 1.0, 1.0 / rho])
        witness = (
            None
            if verdict.wrench is None
            else np.asarray(verdict.wrench) * np.array([1.0, 1.0, 1.0 / rho])
        )
        data = {
            "q": q,
            "label": lab,
            "check": check,
            "verdict": verdict,
            "required": required,
            "witness": witness,
        }
        self._step_cache[j] = data
        return data

    def _show_step(self, j: int) -> None:
        if len(self.poses) < 2:
            return
        j = int(np.clip(j, 0, len(self.poses) - 1))
        d = self._step_data(j)
        q, lab, check, verdict = d["q"], d["label"], d["check"], d["verdict"]
        spec = self.scenario.spec
        with self.server.atomic():
            self.objects.set_pose(q)
            self.objects.highlight(lab)
            self.tree.show_marker(q)
            if self.gui.show_forces.value:
                self._show_forces(q, lab, check, verdict)
            else:
                self.objects.show_forces(self.scenario, np.zeros((0, 2, 3)), [], [])
            if self.gui.show_wrench.value:
                ref = self.scenario.mass * spec.gravity + 2 * spec.fingers.friction * (
                    spec.fingers.grip_force
                )
                self.wrench.show(
                    lab,
                    self.model.cones[lab].rays,
                    d["required"],
                    d["witness"],
                    verdict.stable,
                    WRENCH_SIZE / max(ref, 1e-9),
                )
        if self._step_series is not None:
            x, m, st, sl = self._step_series
            now = np.full(len(x), np.nan)
            now[j] = 100 * m[j]
            self.gui.step_plot.data = (x, 100 * m, st, sl, now)
        stick = int(check.sticking.sum())
        margin = verdict.margin
        self.gui.step_info.content = (
            f"step {j} / {len(self.poses) - 1} · pose ({q[0] * 1e3:.1f} mm, "
            f"{q[1] * 1e3:.1f} mm, {math.degrees(q[2]):.1f}°)\n\n"
            f"pusher **{verdict.name}**: {'stable' if verdict.stable else 'NOT stable'}"
            f", friction margin {margin:+.2f}\n\n"
            f"finger points: {stick} stick, {len(check.sticking) - stick} slide"
        )

    def _show_forces(self, q, lab, check, verdict) -> None:
        scenario = self.scenario
        spec = scenario.spec
        k = self.objects.force_scale
        t = spec.object.thickness
        y_front = -t / 2 - 4e-3
        arrows, colors = [], []
        if verdict.wrench is not None:
            shape = pusher_shapes(scenario)[lab]
            fx, fz, ty = verdict.wrench
            f = np.array([fx, fz])
            p = _application_point(shape.points, scenario.com, f, ty)
            tip = geometry.to_gripper(q, p[None])[0]
            force = geometry.rotation(q[2]) @ f
            arrows.append([xyz(tip - force * k, y_front)[0], xyz(tip, y_front)[0]])
            colors.append(pusher_color(lab))
        mu_n = spec.fingers.friction * self.model.fingers.normal_force
        slip = check.slip_velocity
        speed = np.linalg.norm(slip, axis=1)
        pts = check.finger_points
        sliding = np.flatnonzero(~check.sticking & (speed > 0))
        net = np.zeros(2)
        for i in sliding:  # each point's sliding friction on the object, magnified 4x
            fr = -mu_n * slip[i] / speed[i]
            net += fr
            arrows.append([xyz(pts[i], y_front)[0], xyz(pts[i] + 4 * fr * k, y_front)[0]])
            colors.append(FRICTION_COLOR)
        if len(sliding):  # and their sum, from the finger centre, true scale
            c = np.asarray(spec.fingers.center, dtype=float)
            arrows.append([xyz(c, y_front - 1e-3)[0], xyz(c + net * k, y_front - 1e-3)[0]])
            colors.append(NET_FRICTION_COLOR)
        com = geometry.to_gripper(q, scenario.com[None])[0]
        weight = scenario.mass * spec.gravity
        arrows.append([xyz(com, y_front)[0], xyz(com + np.array([0.0, -weight * k]), y_front)[0]])
        colors.append(GRAVITY_COLOR)
        self.objects.show_forces(
            scenario, np.asarray(arrows, dtype=np.float32), colors, pts[check.sticking]
        )


def _first_clause(reason: str, most: int = 110) -> str:
    """The head of a refusal's reason, short enough for a label beside the ghost."""
    for sep in (": ", ". "):
        k = reason.find(sep, 15)
        if k > 0:
            reason = reason[:k]
    return reason if len(reason) <= most else reason[: most - 1] + "…"


def _same_geometry(geom: dict, pusher: dict) -> bool:
    for key in ("segment", "point"):
        if key in geom and pusher.get(key) is not None:
            return bool(np.allclose(np.asarray(geom[key]), np.asarray(pusher[key]), atol=1e-6))
    return False


def _application_point(points: np.ndarray, com: np.ndarray, f: np.ndarray, ty: float):
    """Where on the pusher (segment or point, object frame) the force f gives torque ty
    about the COM (clamped to the pusher)."""
    if len(points) < 2:
        return points[0]
    a, b = points[0] - com, points[-1] - com
    ta, tb = geometry.cross2(a, f), geometry.cross2(b, f)
    s = 0.5 if abs(tb - ta) < 1e-12 else float(np.clip((ty - ta) / (tb - ta), 0.0, 1.0))
    return points[0] + s * (points[-1] - points[0])


# ---------------------------------------------------------------- FastAPI side

router = APIRouter()


def _scene(request_or_ws) -> LiveScene | None:
    return getattr(request_or_ws.app.state, "scene", None)


@router.get("/scene", include_in_schema=False)
def scene_redirect() -> RedirectResponse:
    return RedirectResponse("/scene/")


@router.get("/scene/", response_class=HTMLResponse, include_in_schema=False)
def scene_page(request: Request):
    if _scene(request) is None:
        return HTMLResponse("<p>The scene is not running (started with --no-scene).</p>", 503)
    return HTMLResponse(scene_index())


@router.get("/scene/state", tags=["scene"], summary="State of the live scene")
def scene_state(request: Request, nodes: bool = False):
    """The live scene's current scenario and the state of its latest plan (``job``,
    ``state`` idle/planning/finished/stopped/error, ``found``, ``planning_time_s``,
    ``nodes``, ``switch_overs``, ``best_cost``, ``latency_s`` from the last edit to the
    re-planned scene). ``?nodes=true`` adds ``nodes``: the world pose (``position``,
    ``wxyz``) and ``shown`` of every drawn scene node, which every open page must match."""
    scene = _scene(request)
    if scene is None:
        return JSONResponse({"detail": "the scene is not running"}, 503)
    return scene.state(nodes=nodes)


@router.get("/scene/scenario.json", tags=["scene"], summary="The scene's edited scenario")
def scene_scenario(request: Request):
    scene = _scene(request)
    if scene is None:
        return JSONResponse({"detail": "the scene is not running"}, 503)
    return JSONResponse(scene.scenario.spec.model_dump(mode="json"))


@router.websocket("/scene")
@router.websocket("/scene/")
async def scene_socket(ws: WebSocket) -> None:
    """Relay the viser client's websocket to the internal viser port."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    scene = _scene(ws)
    if scene is None:
        await ws.close(code=1013)
        return
    host = "127.0.0.1" if scene.host in ("", "0.0.0.0", "::", "localhost") else scene.host
    if ":" in host:
        host = f"[{host}]"
    protocols = list(ws.scope.get("subprotocols") or [])
    try:
        upstream = await connect(
            f"ws://{host}:{scene.viser_port}",
            subprotocols=protocols or None,
            max_size=None,
            open_timeout=10,
        )
    except (OSError, TimeoutError):
        await ws.close(code=1011)
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, ConnectionClosed):
        pass
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
        await upstream.close()
        with contextlib.suppress(Exception):
            await ws.close()


@contextlib.asynccontextmanager
async def scene_lifespan(app, host: str = "127.0.0.1", scenario=None, port: int | None = None):
    """Run a :class:`LiveScene` for the app's lifetime, on ``app.state.scene``.

    ``port``: the internal viser port (``PREPUSH_SCENE_PORT``, else an ephemeral one);
    users reach the scene through ``/scene/`` on the app's own address.
    """
    if port is None:
        port = int(os.environ.get("PREPUSH_SCENE_PORT", "0"))
    jobs = getattr(app.state, "jobs", None)
    engine = None if jobs is None else jobs.engine
    scene = await asyncio.to_thread(
        LiveScene, host=host, port=port, scenario=scenario, engine=engine
    )
    app.state.scene = scene
    shown = "localhost" if host in ("0.0.0.0", "") else host
    print(
        "prepush: live scene at /scene/ on the API's address "
        f"(viser's own server: http://{shown}:{scene.viser_port}/)",
        flush=True,
    )
    try:
        yield scene
    finally:
        app.state.scene = None
        await asyncio.to_thread(scene.stop)


def landing_page() -> FileResponse:
    return FileResponse(WEB_DIR / "index.html", media_type="text/html")


__all__ = ["LiveScene", "landing_page", "router", "scene_lifespan"]
