"""The live scene without a browser: a :class:`LiveScene` in-process (viser on an ephemeral
port, its planning worker process), driven by the events its GUI callbacks post."""

from __future__ import annotations

import json
import re
import time
from types import SimpleNamespace

import numpy as np
import pytest

from server.scene_objects import place_on_boundary, prism_mesh, theta_of, wxyz

SCENARIO = "square-prism-offset-high-friction"


@pytest.fixture(scope="module")
def scene():
    from planner.scenario import load_scenario
    from server.scene import LiveScene

    quick = load_scenario(SCENARIO).with_changes(planner={"time_limit": 1.0})
    s = LiveScene(port=0, scenario=quick, envmap=False)
    yield s
    s.stop()


@pytest.fixture
def restores(scene):
    """For a test that edits the scenario: the built-in is loaded again afterwards, pass
    or fail, so that one failure does not become the next test's."""
    yield
    job = scene.state()["job"]
    scene.post("load", SCENARIO)
    wait_finished(scene, job)


def wait_finished(scene, after: int, timeout: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = scene.state()
        if st["job"] > after and st["state"] in ("finished", "stopped", "error"):
            return st
        time.sleep(0.02)
    raise AssertionError(f"no plan after job {after}: {scene.state()}")


def commit(scene, group: str) -> None:
    """What a page's submit posts: the group's texts (the boxes' values, set here as a page
    would send them)."""
    scene.post("commit", (group, [f.take_text() for f in scene.gui.groups[group]]))


def settled(scene) -> dict:
    """The current plan's end (the scene's first plan included): each test starts there."""
    return wait_finished(scene, scene.state()["job"] - 1)


def test_geometry_helpers():
    profile = np.array([[-0.05, -0.0125], [0.05, -0.0125], [0.05, 0.0125], [-0.05, 0.0125]])
    mesh = prism_mesh(profile, 0.025)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(0.1 * 0.025 * 0.025)
    l_profile = np.array([[0, 0], [0.04, 0], [0.04, 0.01], [0.01, 0.01], [0.01, 0.03], [0, 0.03]])
    assert prism_mesh(l_profile, 0.01).volume == pytest.approx(0.0006 * 0.01)
    for t in (-2.0, 0.0, 0.3, 1.5):
        assert theta_of(wxyz(t)) == pytest.approx(t)
    # 10 mm pusher centred 5 mm along the bottom edge: pushed inside the edge
    seg = place_on_boundary(profile, 0.005, 0.01)["segment"]
    assert seg == [[-0.05, -0.0125], [-0.04, -0.0125]]
    assert "point" in place_on_boundary(profile, 0.1 + 0.0125, 0.0)


@pytest.mark.parametrize(
    "text, integer, want",
    [
        ("12", False, 12.0),
        (" -5 ", False, -5.0),
        ("\u22125", False, -5.0),  # a typographic minus, as pasted
        (".5", False, 0.5),
        ("2.5e-3", False, 0.0025),
        ("1e3", True, 1000),
        ("18446744073709551615", True, 2**64 - 1),  # exact: a 64-bit seed
        ("abc", False, "'abc' is not a number"),
        ("", False, "the box is empty"),
        ("1e400", False, "'1e400' is not a finite number"),
        ("nan", False, "'nan' is not a number"),
        ("inf", False, "'inf' is not a number"),
        ("0x10", False, "'0x10' is not a number"),
        ("1,5", False, "'1,5' is not a number"),
        ("2.5", True, "'2.5' is not a whole number"),
    ],
)
def test_typed_numbers(text, integer, want):
    from server.scene_fields import parse_number

    if isinstance(want, str):
        with pytest.raises(ValueError, match=re.escape(want)):
            parse_number(text, integer=integer)
    else:
        got = parse_number(text, integer=integer)
        assert got == want and type(got) is type(want)


def test_numbers_as_the_boxes_show_them():
    from server.scene_fields import format_number

    assert format_number(0.1 + 0.2, 3) == "0.3"
    assert format_number(202.0, 3) == "202"
    assert format_number(-0.0001, 3) == "0"
    assert format_number(12.3456, 3) == "12.346"
    assert format_number(7, 3) == "7"


@pytest.mark.parametrize("name", ["square-prism-offset-low-friction", "square-prism-pivot"])
def test_hold_verdict_is_the_validations(name):
    """The scene's hold margin (rest_hold) is the one `prepush check` and the planner's rest
    test compute (StablePushModel.grasp_hold), and a pose validation accepts holds with at
    least planner.hold_margin."""
    from planner.mechanics.stable_push import StablePushModel
    from planner.scenario import load_scenario, rest_hold, rest_pose_problems

    s = load_scenario(name)
    model = StablePushModel(s)
    near_goal = np.asarray(s.goal) + np.array([0.002, -0.001, 0.05])
    for q in (s.start, s.goal, near_goal):
        q = np.asarray(q, dtype=float)
        ours = rest_hold(s.spec, q, s.profile)
        assert ours.margin == pytest.approx(model.grasp_hold(q).margin, abs=1e-12)
        assert ours.margin == pytest.approx(model.check(q, [1e-4, 0, 0]).hold.margin, abs=1e-12)
        refused = any(k == "hold" for k, _ in rest_pose_problems(s.spec, q, s.profile))
        assert refused == (ours.margin < s.spec.planner.hold_margin)
    assert rest_hold(s.spec, np.asarray(s.goal), s.profile).margin >= s.spec.planner.hold_margin


def test_edits_replan_and_bad_input_is_refused(scene):
    first = wait_finished(scene, 0)
    assert first["found"] is True

    # (Values the grasp can still hold the goal with: 2 x 0.55 x 9 N on the 8 mm patch.)
    scene.post("edit", {"fingers": {"friction": 0.55}})
    scene.post("edit", {"fingers": {"grip_force": 9.0}})  # debounced into one re-plan
    st = wait_finished(scene, first["job"])
    assert st["job"] == first["job"] + 1
    assert st["scenario"]["finger_friction"] == 0.55
    assert st["scenario"]["grip_force"] == 9.0
    assert st["latency_s"] is not None

    scene.post("edit", {"fingers": {"friction": -1.0}})  # refused, named field
    time.sleep(0.3)
    assert "fingers.friction" in scene.gui.errors.content
    assert scene.state()["scenario"]["finger_friction"] == 0.55

    bad = SimpleNamespace(name="bad.json", content=b'{"name": "x"}')
    scene.post("upload", bad)
    time.sleep(0.3)
    assert "upload refused" in scene.gui.errors.content


@pytest.mark.usefixtures("restores")
def test_pushers_goal_and_upload(scene):
    job = settled(scene)["job"]
    scene.post("pusher_edit", (0, {"friction": 0.8}))
    st = wait_finished(scene, job)
    assert st["scenario"]["pushers"][0]["friction"] == 0.8

    scene.gui.length.handle.value = "0"  # a point pusher (the length box, as typed) ...
    scene.gui.position.value = 50.0  # ... 50 mm along the boundary (bottom edge)
    scene.post("pusher_button", "Add")
    st = wait_finished(scene, st["job"])
    assert [p["name"] for p in st["scenario"]["pushers"]][-1] == "pusher4"
    assert scene.scenario.spec.pushers[-1].point == pytest.approx((0.0, -0.0125))

    scene.gui.selected.value = "pusher4"
    scene.post("pusher_button", "Remove")
    st = wait_finished(scene, st["job"])
    assert len(st["scenario"]["pushers"]) == 3

    # A goal the 9 mm patch keeps 1 mm clear of the edges (grasp_clearance, issue 9).
    gizmo = SimpleNamespace(position=(0.01, 0.0, 0.001), wxyz=wxyz(0.05))
    scene.post("goal_drag", gizmo)
    st = wait_finished(scene, st["job"])
    assert st["scenario"]["goal"] == pytest.approx([0.01, 0.001, 0.05])
    assert float(scene.gui.goal_t.handle.value) == pytest.approx(np.degrees(0.05), abs=1e-3)

    spec = scene.scenario.spec.model_dump(mode="json")
    spec["name"] = "my-upload"
    up = SimpleNamespace(name="my.json", content=json.dumps(spec).encode())
    scene.post("upload", up)
    st = wait_finished(scene, st["job"])
    assert st["scenario"]["name"] == "my-upload"
    assert "my-upload" in scene.gui.scenario.options

    scene.post("load", SCENARIO)
    st = wait_finished(scene, st["job"])
    assert st["scenario"]["pushers"][0]["friction"] == 0.6  # the built-in again


def test_stop_and_playback(scene):
    job = settled(scene)["job"]
    scene.post("plan")
    st = wait_finished(scene, job)
    assert st["found"] and len(scene.poses) >= 2
    scene.post("step", 1)
    time.sleep(0.3)
    assert "step 1 /" in scene.gui.step_info.content
    assert "/wrench/cone" in scene.wrench.nodes.live()  # step 1's cone and wrenches
    scene.post("stop")  # nothing running: the finished state stays
    time.sleep(0.2)
    assert scene.state()["state"] == "finished"


def test_scrubbing_moves_the_plot_marker_and_speed_sets_the_pace(scene):
    from server.scene_objects import pusher_color
    from server.scene_status import key_html

    job = settled(scene)["job"]
    scene.post("plan")
    wait_finished(scene, job)
    n = len(scene.poses)
    assert n >= 3
    # Scrubbing: the step shown, the object's pose and the plot's 'now' marker follow.
    j = n // 2
    scene.post("step", j)
    time.sleep(0.3)
    steps, margin, stick, slide, now = scene.gui.step_plot.data
    assert steps.tolist() == list(range(n))
    assert np.flatnonzero(~np.isnan(now)).tolist() == [j]
    assert now[j] == pytest.approx(margin[j])
    assert np.allclose(scene.objects.object_frame.position[[0, 2]], scene.poses[j][:2])
    assert f"step {j} / {n - 1}" in scene.gui.step_info.content
    # Every push of a plan sticks: the active pusher's margin is never negative, and every
    # finger point is counted as sticking or sliding.
    assert (margin >= 0).all()
    assert np.all(stick + slide == len(scene.model.fingers.points))
    # The pace: at 1 step/s, half a second of play cannot get past step 1.
    scene.gui.speed.value = 1.0
    try:
        scene.gui.step.value = 0
        scene.post("play")
        time.sleep(0.5)
        assert scene.gui.step.value <= 1
        scene.post("play")  # pause
        time.sleep(0.2)
        assert not scene.state()["playing"]
    finally:
        scene.gui.speed.value = 10.0
    # The key names every pusher with its colour.
    key = key_html(scene.scenario)
    for i, name in enumerate(scene.scenario.pusher_names):
        r, g, b = pusher_color(i)
        assert f"rgb({r},{g},{b})" in key and f"<span>{name}</span>" in key


@pytest.mark.usefixtures("restores")
def test_refused_values_revert_and_clamps_show(scene):
    from server.scene_objects import perimeter

    job = settled(scene)["job"]
    used = scene.scenario.spec.object.mass
    shown = scene.gui.mass.handle.value
    assert float(shown) == pytest.approx(used * 1e3)
    # What a person types is a draft (set here as the browser would) until its form is
    # submitted (Enter, or leaving the box): then the server parses it, the scenario's
    # validation judges it, and the box gets the value in use back, with the reason.
    for typed, why in (
        ("abc", "'abc' is not a number"),
        ("", "the box is empty"),
        ("1e400", "'1e400' is not a finite number"),
        ("-5", "`object.mass`: must be >= 0.0001 kg"),
    ):
        scene.gui.mass.handle.value = typed
        commit(scene, "mass")
        time.sleep(0.3)
        assert "Mass (g)" in scene.gui.errors.content and why in scene.gui.errors.content
        assert scene.gui.mass.handle.value == shown  # the box shows what is used
        assert scene.scenario.spec.object.mass == used
    assert scene.state()["job"] == job  # nothing re-planned
    # A draft that is the value in use, written differently: nothing to re-plan, the box
    # shows it as the server does.
    scene.gui.mass.handle.value = f" {shown}.000 "
    commit(scene, "mass")
    time.sleep(0.3)
    assert scene.gui.mass.handle.value == shown and scene.state()["job"] == job
    assert scene.gui.errors.content == f"nothing to commit: **Mass (g)** {shown} in use"

    # An integer field: a fraction is refused; the mesh density, checked as an upload is.
    seed = scene.gui.seed.handle.value
    scene.gui.seed.handle.value = "2.5"
    commit(scene, "seed")
    time.sleep(0.3)
    assert "'2.5' is not a whole number" in scene.gui.errors.content
    assert scene.gui.seed.handle.value == seed
    scene.gui.mesh_density.handle.value = "-1"
    commit(scene, "density")
    time.sleep(0.3)
    assert "`density`: Input should be greater than 0" in scene.gui.errors.content
    assert scene.gui.mesh_density.handle.value == "1000"
    scene.gui.mesh_density.handle.value = "2700"
    commit(scene, "density")
    time.sleep(0.3)
    assert scene.gui.mesh_density.used() == 2700.0 and scene.gui.errors.content == ""
    assert scene.state()["job"] == job  # nothing re-planned

    total = perimeter(scene.scenario.profile) * 1e3
    scene.gui.position.value = 999.0
    scene.gui.length.handle.value = "500"
    commit(scene, "length")
    wait_finished(scene, job)
    assert "clamped" in scene.gui.errors.content
    assert scene.gui.position.value <= total + 1e-6
    length = float(scene.gui.length.handle.value)
    assert length < 500.0
    shape = scene.scenario.spec.pushers[scene.gui.selected_index(scene.scenario)]
    seg = np.asarray(shape.segment)
    assert np.linalg.norm(seg[1] - seg[0]) * 1e3 == pytest.approx(length, abs=1e-3)


def test_a_slider_shows_a_value_beyond_its_range(scene):
    """A scenario's 60 s budget is shown as 60 on the 0.1-20 s slider (its range widens),
    not as a clamped 20 while 60 is used; the next value inside the range narrows it."""
    from server.scene_gui import show_on_slider

    h = scene.gui.time_limit
    before = h.value
    try:
        show_on_slider(h, 60.0, 0.1, 20.0)
        assert (h.value, h.min, h.max) == (60.0, 0.1, 60.0)
        show_on_slider(h, 5.0, 0.1, 20.0)
        assert (h.value, h.min, h.max) == (5.0, 0.1, 20.0)
    finally:
        show_on_slider(h, before, 0.1, 20.0)


@pytest.mark.usefixtures("restores")
def test_outcome_in_words_stale_and_the_goal_verdict(scene):
    from server.scene_objects import GOAL_COLOR, GOAL_REFUSED_COLOR

    job = settled(scene)["job"]
    assert "plan found" in scene.gui.status.content
    assert scene.gui.status.content == scene.gui.status_over.content  # over the scene too

    # Re-planning off: an accepted edit leaves the shown outcome stale, said so, no re-plan.
    # (An edit the scenario's validation refuses changes nothing, so nothing goes stale.)
    scene.gui.auto.value = False
    try:
        scene.post("edit", {"planner": {"seed": 7}})
        time.sleep(0.4)
        st = scene.state()
        assert st["scenario"] and scene.scenario.spec.planner.seed == 7
        assert st["stale"] is True and st["job"] == job
        assert "stale" in scene.gui.status.content and "press Plan" in scene.gui.status.content
        assert "plan found" in scene.gui.status.content  # the old outcome, marked stale
        # A plan asked for, then the settings changed before it came back: its outcome is
        # stale and it is not played on the new settings.
        scene.post("plan")
        scene.post("edit", {"planner": {"seed": 8}})
        st = wait_finished(scene, job)
        assert st["found"] and st["stale"] is True
        assert len(scene.poses) == 0 and scene.gui.play.disabled
    finally:
        scene.gui.auto.value = True
    scene.post("plan")
    st = wait_finished(scene, st["job"])
    assert st["stale"] is False and "stale" not in scene.gui.status.content
    assert len(scene.poses) >= 2

    # a goal off the grasp is refused by the scenario's validation: said, and put back
    goal = list(scene.scenario.goal)
    scene.post("goal_drag", SimpleNamespace(position=(0.06, 0.0, 0.0), wxyz=wxyz(0.0)))
    time.sleep(0.5)
    assert "goal" in scene.gui.errors.content and "off the object" in scene.gui.errors.content
    assert list(scene.scenario.goal) == pytest.approx(goal)
    assert float(scene.gui.goal_x.handle.value) == pytest.approx(goal[0] * 1e3, abs=1e-3)
    assert tuple(scene.objects.nodes.get("/goal/ghost").color) == GOAL_COLOR  # in use
    # ... and a red ghost where it was asked for, with the reason, said in the status line
    red = scene.objects.nodes.get("/goal_refused/ghost")
    assert red is not None and tuple(red.color) == GOAL_REFUSED_COLOR
    assert np.allclose(scene.objects.nodes.get("/goal_refused").position, (0.06, 0.0, 0.0))
    label = scene.objects.nodes.get("/goal_refused/reason")
    assert "off the object" in label.text.replace("\n", " ")
    # ... placed clear of the C-space and wrench views on the right: its text runs left and
    # up from its bottom-right corner, which is left of both views (world x), and wrapped.
    from planner.mechanics import geometry
    from server.scene_nodes import _rotate

    corner = geometry.to_gripper(
        np.array([0.06, 0.0, 0.0]), np.asarray(label.position)[None, [0, 2]]
    )
    assert label.anchor == "bottom-right"
    assert max(len(line) for line in label.text.splitlines()) <= 40
    views_left = []
    for view in (scene.tree, scene.wrench):
        frame = view.frame
        for name, h in view.nodes.handles.items():
            if name in view.nodes.retired or not hasattr(h, "points"):
                continue
            pts = np.asarray(h.points, dtype=float).reshape(-1, 3)
            world = np.array([_rotate(frame.wxyz, v) for v in pts]) + frame.position
            views_left.append(world[:, 0].min())
    assert len(views_left) >= 2 and corner[0, 0] < min(views_left) - 5e-3, (corner, views_left)
    assert "goal refused" in scene.gui.status.content
    assert "goal refused" in scene.gui.status_over.content
    # an accepted goal: the red ghost goes
    job = scene.state()["job"]
    scene.post("goal_drag", SimpleNamespace(position=(0.015, 0.0, 0.0), wxyz=wxyz(0.0)))
    wait_finished(scene, job)
    assert scene.objects.nodes.get("/goal_refused/ghost") is None
    assert "goal refused" not in scene.gui.status.content


@pytest.mark.usefixtures("restores")
def test_budget_spent_is_said_in_words(scene):
    job = settled(scene)["job"]
    pushers = scene.scenario.spec.model_dump(mode="json")["pushers"]
    for p in pushers:
        p["friction"] = 0.0
    scene.post("edit", {"pushers": pushers, "planner": {"time_limit": 0.3}})
    st = wait_finished(scene, job)
    assert st["found"] is False
    # the planner's own reason (what blocked the search), shown in words
    assert "no plan" in scene.gui.status.content
    assert "time" in scene.gui.status.content
    assert tuple(scene.objects.nodes.get("/goal/ghost").color) != (60, 200, 90)


@pytest.mark.usefixtures("restores")
def test_start_grasp_edit_replans_with_the_hold_verdict(scene):
    job = settled(scene)["job"]
    scene.gui.start_x.handle.value = "3"
    commit(scene, "start")
    st = wait_finished(scene, job)
    assert scene.scenario.spec.start[0] == pytest.approx(0.003)
    assert "holds the object" in scene.gui.hold.content
    assert st["hold"]["start"] > 0

    # 5 kg: a grip of 2 mu F ~ 9 N cannot carry 49 N. The scenario's validation refuses it (the
    # grasp must hold start and goal with planner.hold_margin), saying why, and the mass
    # field goes back to the mass in use.
    mass = scene.scenario.spec.object.mass
    scene.gui.mass.handle.value = "5000"  # typed in grams
    commit(scene, "mass")
    time.sleep(0.5)
    assert "cannot hold" in scene.gui.errors.content and "start" in scene.gui.errors.content
    assert scene.scenario.spec.object.mass == mass
    assert float(scene.gui.mass.handle.value) == pytest.approx(mass * 1e3)
    assert scene.state()["job"] == st["job"]

    # Without a hold demand (the paper's planner) it is accepted and the scene warns.
    scene.post("edit", {"object": {"mass": 5.0}, "planner": {"hold_margin": None}})
    st = wait_finished(scene, st["job"])
    assert "cannot hold" in scene.gui.hold.content
    assert st["hold"]["start"] < 0
    assert "cannot hold" in scene.gui.status.content


def test_replay_html_is_one_offline_file(scene):
    from server.replay_html import replay_html

    st = wait_finished(scene, scene.state()["job"] - 1)
    assert st["found"]
    html = replay_html(scene.plan)
    assert html.startswith("<!doctype html>") and "__VISER_EMBED_DATA__" in html
    assert "http://" not in html.split("__VISER_EMBED_DATA__")[1][:200]


@pytest.mark.usefixtures("restores")
def test_add_does_not_put_the_new_pusher_on_the_selected_one(scene):
    job = settled(scene)["job"]
    scene.post("select", None)  # the fields show the selected pusher's place
    time.sleep(0.3)
    before = [p.model_dump(mode="json") for p in scene.scenario.spec.pushers]
    scene.post("pusher_button", "Add")
    wait_finished(scene, job)
    new = scene.scenario.spec.pushers[-1].model_dump(mode="json")
    geometry = [(p.get("segment"), p.get("point")) for p in before]
    assert (new.get("segment"), new.get("point")) not in geometry


def test_a_published_state_is_already_on_screen(scene, monkeypatch):
    """Whoever polls ``state()`` (the API, the tests, the other pages) never sees an
    outcome the status line and stats panel do not show yet: each published state finds
    its own words on screen."""
    published = []
    publish = scene._set_status

    def spy(**kw):
        if "state" in kw:
            published.append((kw["state"], scene.gui.stats.content))
        publish(**kw)

    monkeypatch.setattr(scene, "_set_status", spy)
    job = settled(scene)["job"]
    scene.post("plan")
    wait_finished(scene, job)
    monkeypatch.undo()
    states = [state for state, _ in published]
    assert states[0] == "planning" and states[-1] == "finished"
    for state, stats in published:
        assert stats.startswith(f"**{state}"), (state, stats)


@pytest.mark.usefixtures("restores")
def test_the_status_line_says_what_blocked_the_search(scene):
    """A goal the pushers cannot reach (conftest.UNREACHABLE): the status line (and the
    stats panel) say where the tree stalled, in the planner's words, as the CLI and the
    API's summary do."""
    from conftest import UNREACHABLE_GOAL, UNREACHABLE_SCENARIO

    spec = dict(UNREACHABLE_SCENARIO, goal=UNREACHABLE_GOAL)
    spec["planner"] = dict(spec["planner"], time_limit=1.0)
    job = settled(scene)["job"]
    scene.post("upload", SimpleNamespace(name="u.json", content=json.dumps(spec).encode()))
    st = wait_finished(scene, job)
    assert st["found"] is False
    assert st["reason"].startswith("time limit: tree stalled") and " mm and " in st["reason"]
    blocked = st["reason"].partition(": ")[2]
    assert "no plan" in scene.gui.status.content and blocked in scene.gui.status.content
    assert f"stopped by: {st['reason']}" in scene.gui.stats.content


def test_export_says_busy_when_every_build_slot_is_taken(scene):
    """The scene's Export replay takes a build slot at once or says "busy": clicks start no
    threads that wait for a slot. With every slot held elsewhere (real slots: the API's
    builds take the same ones), a click is refused in the errors line and starts no
    export thread; once a slot is free, the next click downloads the replay and the
    message goes."""
    import queue
    import threading

    from server.replay_html import REPLAY_SLOTS, build_slot_now

    assert settled(scene)["found"]
    downloads: queue.Queue = queue.Queue()
    client = SimpleNamespace(
        send_file_download=lambda name, data, save_immediately: downloads.put((name, data))
    )

    def exporting() -> int:
        return sum(t.name == "scene-export" for t in threading.enumerate())

    held = [build_slot_now() for _ in range(REPLAY_SLOTS)]
    try:
        for _ in range(3):
            scene.post("export", client)
        deadline = time.monotonic() + 10
        while "export: busy" not in scene.gui.errors.content and time.monotonic() < deadline:
            time.sleep(0.02)
        assert re.search(r"export: busy .*try again", scene.gui.errors.content)
        assert exporting() == 0 and downloads.empty()
    finally:
        for slot in held:
            slot.close()

    scene.post("export", client)
    name, data = downloads.get(timeout=60)
    assert name.endswith("-replay.html") and b"__VISER_EMBED_DATA__" in data
    assert "export: busy" not in scene.gui.errors.content


HARD_GOAL = [-0.01777, 0.019885, 0.757583]
"""A random goal of the high-friction square (bench --random, goal 3) whose plans all
switch pushers: above the scenario's threshold of 0 for the whole budget."""


@pytest.mark.usefixtures("restores")
def test_the_best_plan_so_far_plays_while_the_search_goes_on_and_stop_keeps_it(scene):
    """While the search looks for a plan at the threshold, the status line says a plan was
    found and what it searches for, and the scene already plays that plan; Stop ends the
    search and keeps it, said as the best found so far."""
    job = settled(scene)["job"]
    first_plan = scene.gui.first_plan.value
    scene.gui.first_plan.value = False  # "Search on until ≤ switch-overs"
    try:
        check_best_plan_so_far(scene, job)
    finally:
        scene.gui.first_plan.value = first_plan


def check_best_plan_so_far(scene, job: int) -> None:
    scene.post("edit", {"goal": HARD_GOAL, "planner": {"time_limit": 20.0, "seed": 3}})
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        st = scene.state()
        playing = len(scene.poses) >= 2 and "still searching" in scene.gui.status.content
        if st["job"] > job and st["state"] == "planning" and playing:
            break
        time.sleep(0.02)
    else:
        raise AssertionError(f"no plan shown while planning: {scene.state()}")
    content = scene.gui.status.content
    assert "plan found" in content and "still searching for ≤ 0" in content, content
    shown = len(scene.poses)
    scene.post("stop")
    st = wait_finished(scene, job)
    assert st["state"] == "stopped" and st["found"] and st["switch_overs"] > 0
    assert len(scene.poses) >= 2 and not scene.gui.play.disabled
    assert "stopped: the best plan found so far" in scene.gui.status.content
    assert shown >= 2
