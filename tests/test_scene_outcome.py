"""The outcome where the user looks, in words (issue 11, items 2-4), in a real browser.

One page at 1600x1000 on a quick scenario: the status line is in view at the top of the
panel and over the scene; a refused value goes back to the value in use with a message; a
refused goal (off the object; one the grasp alone cannot hold) is drawn as a red ghost
where it was asked, with the reason, while the green one stays at the goal in use; each
way the search can end without a plan is said in words (budget spent: the tree never left
the start / no stable push from the start for any pusher / the tree stalled short of the
goal); editing the start grasp re-plans.
"""

from __future__ import annotations

import re
import time

import pytest
from scene_support import (
    choose,
    drawn,
    gui_input,
    open_page,
    scene_fixture,
    settled,
    state,
    type_into,
    wait_text,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(600)]

SCENARIO = "square-prism-offset-high-friction"


quick_scene = scene_fixture(SCENARIO, "outcome")


def ghost_is(page, test, timeout: float = 60.0) -> None:
    """The goal ghost, as the page draws it, gets a colour passing ``test(r, g, b)``."""
    deadline = time.monotonic() + timeout
    while True:
        color = drawn(page).get("/goal/ghost", {}).get("color")
        if color is not None and test(*color):
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"the ghost is drawn {color}")
        time.sleep(0.2)


def refused_ghost(page, x: float, timeout: float = 60.0) -> dict:
    """The red ghost of a refused goal, as the page draws it: shown, red, at ``x`` (m).
    (The page's text may come before its next frame draws the ghost's new pose.)"""
    deadline = time.monotonic() + timeout
    while True:
        node = drawn(page).get("/goal_refused/ghost")
        if node is not None and node["shown"] and node["color"] is not None:
            r, g, b = node["color"]
            if r > 3 * max(g, b) and abs(node["position"][0] - x) < 1e-6:
                return node
        if time.monotonic() > deadline:
            raise AssertionError(f"no red ghost drawn: {node}")
        time.sleep(0.2)


def shown(page, timeout: float = 60.0) -> set[str]:
    """Names of the nodes the page shows, once the refused ghost is hidden (or timeout)."""
    deadline = time.monotonic() + timeout
    while True:
        names = {n for n, v in drawn(page).items() if v["shown"]}
        if "/goal_refused/ghost" not in names or time.monotonic() > deadline:
            return names
        time.sleep(0.2)


def in_view(locator, height: int = 1000) -> bool:
    box = locator.bounding_box()
    return box is not None and 0 <= box["y"] and box["y"] + box["height"] <= height


def test_status_line_reasons_reverts_red_ghost_and_start_grasp(browser, quick_scene):
    server = quick_scene
    st = settled(server, 0)
    page = open_page(browser, server.url + "/scene/", 1600, 1000)

    # The outcome is in view without scrolling, in the panel and over the scene.
    found = page.get_by_text("plan found:")
    found.first.wait_for(timeout=60_000)
    assert found.count() >= 2
    assert all(in_view(found.nth(i)) for i in range(found.count()))

    def edit(label: str, value: str) -> dict:
        job = state(server)["job"]
        type_into(page, label, value)
        return settled(server, job)

    # A refused value goes back to the one in use, with the field and the reason.
    used = state(server)["scenario"]["mass"] * 1e3
    type_into(page, "Mass (g)", "-5")
    wait_text(page, r"change refused.*object\.mass")
    page.wait_for_function(
        "([el, v]) => Math.abs(parseFloat(el.value) - v) < 1e-6",
        arg=[gui_input(page, "Mass (g)").element_handle(), used],
        timeout=20_000,
    )
    assert state(server)["scenario"]["mass"] * 1e3 == pytest.approx(used)

    # A value past its bound is clamped: the box shows what is used, the message says so.
    job = state(server)["job"]
    type_into(page, "Length (mm, 0 = point)", "500")
    wait_text(page, r"clamped: length 500 mm → 25 mm")
    settled(server, job)
    assert float(gui_input(page, "Length (mm, 0 = point)").input_value()) == pytest.approx(25.0)

    # A goal off the grasp: refused with the reason, the field back to the goal in use,
    # the green ghost at the goal in use and a red one where it was asked, 60 mm right.
    goal_mm = state(server)["scenario"]["goal"][0] * 1e3
    type_into(page, "Goal x (mm)", "60")
    wait_text(page, r"goal refused.*off the object")
    said = page.get_by_text(re.compile(r"goal refused.*off the object"))
    assert any(in_view(said.nth(i)) for i in range(said.count())), said.count()  # over the scene
    red = refused_ghost(page, 0.06)
    assert red["position"][2] == pytest.approx(0.0, abs=1e-6)
    ghost_is(page, lambda r, g, b: g > r)  # the goal in use, green
    assert drawn(page)["/goal/ghost"]["position"][0] == pytest.approx(goal_mm / 1e3, abs=1e-6)
    assert float(gui_input(page, "Goal x (mm)").input_value()) == pytest.approx(goal_mm)

    # A goal on the object the grasp alone cannot hold (its COM 30 mm out): refused, why.
    type_into(page, "Goal x (mm)", "30")
    wait_text(page, r"goal refused.*cannot hold the object")
    refused_ghost(page, 0.03)

    # Budget spent, and what blocked the search, in words. A short budget; then no
    # friction on any pusher: only the bottom one can push (straight up), never to the goal.
    edit("Time budget (s)", "0.3")
    assert "/goal_refused/ghost" not in shown(page)  # an accepted edit: gone
    for name in [p["name"] for p in st["scenario"]["pushers"]]:
        st = edit(f"μ {name}", "0")
    assert st["found"] is False
    wait_text(page, r"no plan.*time budget spent.*never left the start")

    # Without the bottom pusher, frictionless side pushers cannot carry the weight.
    choose(page, "Edit pusher", "bottom")
    job = state(server)["job"]
    page.get_by_role("button", name="Remove", exact=True).click()
    st = settled(server, job)
    assert [p["name"] for p in st["scenario"]["pushers"]] == ["left", "right"]
    wait_text(page, r"no plan.*time budget spent.*no stable push from the start for any pusher")

    # A little friction on the left pusher: it pushes, but the tree stalls short of the goal.
    st = edit("μ left", "0.1")
    assert st["found"] is False
    wait_text(page, r"no plan.*time budget spent.*tree stalled [0-9.]+ mm")

    # The start grasp edited from its fields re-plans from the new start.
    job = state(server)["job"]
    st = edit("Start x (mm)", "3")
    assert st["job"] > job
    assert st["scenario"]["start"][0] == pytest.approx(0.003)
    wait_text(page, r"start: the grasp alone holds the object, hold margin")
    page.close()
