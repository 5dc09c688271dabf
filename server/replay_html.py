"""A plan's playback as one self-contained HTML file that opens offline (``file://``).

viser's scene serializer records scene messages with timestamps; its ``as_html`` inlines
them, base64, into viser's prebuilt client (one ~1 MB file, no network, no server). We
build the plan's scene on a private, unadvertised viser server (loopback, ephemeral port,
no client ever connects), record the start, one pose per step at ``steps_per_s``, and a
pause on the last pose. The same function serves the scene's "Export replay" button,
``prepush plan ... --html FILE`` and ``GET /api/plans/{id}/replay.html``.
"""

from __future__ import annotations

import contextlib
import io
import math
import threading

import numpy as np
import viser

from planner.plan import Plan
from planner.scenario import Scenario

STEPS_PER_S = 10.0
HOLD_S = 1.5
"""The replay rests this long on the start and on the last pose."""
_ONE_AT_A_TIME = threading.Semaphore(2)
"""Each export runs a private viser server for a moment: at most two at once."""


def replay_html(plan: Plan, steps_per_s: float = STEPS_PER_S) -> str:
    """The HTML document replaying ``plan`` (found or not: then the start and the goal)."""
    from server.scene_objects import PhysicalScene, xyz

    scenario = Scenario(plan.scenario)
    with _ONE_AT_A_TIME:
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
