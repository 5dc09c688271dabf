"""A plan's playback as one self-contained HTML file that opens offline (``file://``).

viser's scene serializer records scene messages with timestamps; its ``as_html`` inlines
them, base64, into viser's prebuilt client (one ~1 MB file, no network, no server). We
build the plan's scene on a private, unadvertised viser server (loopback, ephemeral port,
no client ever connects), record the start, one pose per step at ``steps_per_s``, and a
pause on the last pose. The same function serves the scene's "Export replay" button,
``prepush plan ... --html FILE`` and ``GET /api/plans/{id}/replay.html``.

Each build runs a private viser server for a moment: at most ``REPLAY_SLOTS`` at once in
the process. The scene's export takes a slot at once or is told "busy"
(:func:`build_slot_now`), so clicks queue no threads. The API's requests go through
:func:`replay_html_async`, whose :class:`ReplayGate` lets at most ``REPLAY_QUEUE`` of them
wait for a slot, on the event loop (holding no thread: the default executor's few threads
also validate request bodies), for at most ``REPLAY_WAIT_S``; the rest are refused at
once with :class:`ReplayBusy` (the route's 503 with Retry-After).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
import os
import threading

import numpy as np
import viser

from planner.plan import Plan
from planner.scenario import Scenario

STEPS_PER_S = 10.0
HOLD_S = 1.5
"""The replay rests this long on the start and on the last pose."""


def _env_count(name: str, default: int, least: int) -> int:
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    if not raw.isdigit() or int(raw) < least:
        raise ValueError(f"{name} must be a whole number >= {least}, got {raw!r}")
    return int(raw)


REPLAY_SLOTS = _env_count("PREPUSH_REPLAY_SLOTS", 2, 1)
"""Replays built at once in the process (each runs a private viser server)."""
REPLAY_QUEUE = _env_count("PREPUSH_REPLAY_QUEUE", 4, 0)
"""API requests that may wait for a slot; more are refused at once."""
REPLAY_WAIT_S = 20.0
"""s: the longest an API request waits for a slot before it is refused."""
RETRY_AFTER_S = 2
"""s: the Retry-After a refused request gets (a replay takes about a second to build)."""
POLL_S = 0.05
"""s: how often a waiting API request looks for a free slot (no thread waits for one)."""


class ReplayBusy(RuntimeError):
    """Every replay slot is taken and the queue for them is full (or the wait too long)."""

    def __init__(self, reason: str, retry_after_s: int = RETRY_AFTER_S):
        self.retry_after_s = retry_after_s
        super().__init__(reason)


class ReplayGate:
    """The one bound on replay builds: ``slots`` at once, whoever builds (the API, the
    scene's export, the CLI), and for the API ``queue`` requests waiting for a slot on the
    event loop, each for at most ``wait_s``."""

    def __init__(self, slots: int, queue: int, wait_s: float):
        self.slots, self.queue, self.wait_s = slots, queue, wait_s
        self._free = threading.BoundedSemaphore(slots)
        self._lock = threading.Lock()
        self._waiting = 0

    def _busy(self, detail: str = "") -> str:
        return f"the replay builder is busy ({self.slots} at once{detail})"

    def take_now(self) -> contextlib.ExitStack:
        """A slot now, held until the returned stack is closed (``with``); raises
        :class:`ReplayBusy` when none is free."""
        if not self._free.acquire(blocking=False):
            raise ReplayBusy(self._busy())
        held = contextlib.ExitStack()
        held.callback(self._free.release)
        return held

    @contextlib.contextmanager
    def wait(self):
        """Hold a slot, waiting in this thread for one (the CLI: one build at a time)."""
        with self._free:
            yield

    @contextlib.asynccontextmanager
    async def slot(self):
        """Hold a slot, waiting on the event loop for one; raises :class:`ReplayBusy` when
        the queue is full or the wait ends first."""
        if not self._free.acquire(blocking=False):
            with self._lock:
                if self._waiting >= self.queue:
                    detail = f", {self._waiting} waiting, at most {self.queue}"
                    raise ReplayBusy(f"{self._busy(detail)}: try again shortly")
                self._waiting += 1
            try:
                deadline = asyncio.get_running_loop().time() + self.wait_s
                while not self._free.acquire(blocking=False):
                    if asyncio.get_running_loop().time() >= deadline:
                        raise ReplayBusy(
                            f"no replay slot came free within {self.wait_s:g} s: try again shortly"
                        )
                    await asyncio.sleep(POLL_S)
            finally:
                with self._lock:
                    self._waiting -= 1
        try:
            yield
        finally:
            self._free.release()


GATE = ReplayGate(REPLAY_SLOTS, REPLAY_QUEUE, REPLAY_WAIT_S)
"""The process's replay builds."""


async def replay_html_async(plan: Plan, gate: ReplayGate | None = None) -> str:
    """:func:`replay_html` in a worker thread once ``gate`` (the process's) gives a slot;
    raises :class:`ReplayBusy` when it does not."""
    async with (gate or GATE).slot():
        return await asyncio.to_thread(replay_html, plan, slot_held=True)


def build_slot_now() -> contextlib.ExitStack:
    """One of the process's ``REPLAY_SLOTS`` build slots, taken now (the scene's export:
    a click gets a slot or a "busy" at once, and no thread waits); hold it with ``with``
    around :func:`replay_html` with ``slot_held=True``. Raises :class:`ReplayBusy`."""
    return GATE.take_now()


def replay_html(plan: Plan, steps_per_s: float = STEPS_PER_S, *, slot_held: bool = False) -> str:
    """The HTML document replaying ``plan`` (found or not: then the start and the goal).
    It waits for a build slot unless the caller holds one (``slot_held``)."""
    with contextlib.nullcontext() if slot_held else GATE.wait():
        return _build(plan, steps_per_s)


def _build(plan: Plan, steps_per_s: float) -> str:
    from server.scene_objects import PhysicalScene, xyz

    scenario = Scenario(plan.scenario)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = server.scene
        scene.configure_environment_map(None)
        scene.add_light_ambient("/lights/ambient", intensity=1.2)
        scene.add_light_hemisphere("/lights/sky", intensity=1.0)
        scene.add_light_directional("/lights/key", intensity=1.6, position=(0.2, -1.0, 0.8))
        scene.set_up_direction("+z")
        objects = PhysicalScene(server)
        objects.build(scenario)
        objects.goal_controls.visible = False  # no gizmo in a replay: the ghost stays
        poses = plan.poses()
        labels = _step_labels(plan, scenario)
        objects.show_trace(scenario, poses, labels[:-1] if len(labels) else labels)
        scene.add_label(
            "/title",
            _title(plan),
            position=xyz(np.array([scenario.start[0], scenario.start[1] + 0.06]))[0],
            font_screen_scale=1.1,
        )
        cam = server.initial_camera
        centre = 0.5 * (np.asarray(scenario.start[:2]) + np.asarray(scenario.goal[:2]))
        cam.look_at = xyz(centre, 0.0)[0]
        cam.position = xyz(centre, -0.32)[0] + np.array([0.0, 0.0, 0.03])
        cam.up = (0.0, 0.0, 1.0)
        cam.fov = math.radians(45)

        objects.set_pose(poses[0])
        objects.highlight(int(labels[0]) if len(labels) else None)
        recorder = server.get_scene_serializer()
        recorder.insert_sleep(HOLD_S)
        for j in range(1, len(poses)):
            objects.set_pose(poses[j])
            objects.highlight(int(labels[j]))
            recorder.insert_sleep(1.0 / max(steps_per_s, 1e-3))
        recorder.insert_sleep(HOLD_S)
        return recorder.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def _step_labels(plan: Plan, scenario: Scenario) -> np.ndarray:
    """(N,) the pusher index that moves each pose on (the last pose repeats the last)."""
    index = {n: i for i, n in enumerate(scenario.pusher_names)}
    steps: list[int] = []
    for push in plan.pushes:
        steps += [index.get(push.pusher, 0)] * (len(push.poses) - 1)
    return np.asarray(steps + steps[-1:], dtype=int)


def _title(plan: Plan) -> str:
    if not plan.found:
        return f"{plan.scenario.name}: no plan ({plan.reason})"
    order = " → ".join(p.pusher for p in plan.pushes)
    return (
        f"{plan.scenario.name}: {len(plan.pushes)} pushes ({order}), "
        f"{plan.switch_overs} switch-overs, planned in {plan.planning_time_s * 1e3:.0f} ms"
    )
