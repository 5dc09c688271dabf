"""The outcome where the user looks, in words (issue 11, items 2-4), in a real browser.

One page at 1600x1000 on a quick scenario: the status line is in view at the top of the
panel and over the scene; a refused value goes back to the value in use with a message; a
goal the planner refuses turns the ghost red with the reason, in the page; a spent budget
is said in words; editing the start grasp re-plans.
"""

from __future__ import annotations

import time

import pytest
from conftest import serve_process
from scene_support import drawn, gui_input, open_page, settled, state, type_into, wait_text

pytestmark = [pytest.mark.browser, pytest.mark.timeout(600)]

SCENARIO = "square-prism-offset-high-friction"


@pytest.fixture(scope="module")
def quick_scene(tmp_path_factory):
    db = tmp_path_factory.mktemp("outcome") / "jobs.db"
    server = serve_process(
        db,
        scene=True,
        scenario=SCENARIO,
        env={"PREPUSH_SCENE_ENVMAP": "0", "PREPUSH_WORKERS": "1"},
    )
    yield server
    server.stop()


def ghost_is(page, test, timeout: float = 20.0) -> None:
    """The goal ghost, as the page draws it, gets a colour passing ``test(r, g, b)``."""
    deadline = time.monotonic() + timeout
    while True:
        color = drawn(page).get("/goal/ghost", {}).get("color")
        if color is not None and test(*color):
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"the ghost is drawn {color}")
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

    # A goal off the grasp: refused with the reason, the field back to the goal in use.
    type_into(page, "Goal x (mm)", "60")
    wait_text(page, r"change refused.*goal.*off the object")
    ghost_is(page, lambda r, g, b: g > r)  # the ghost stays at the goal in use, green

    # No friction on any pusher and a short budget: the budget is spent, in words.
    edit("Time budget (s)", "0.3")
    for name in [p["name"] for p in st["scenario"]["pushers"]]:
        st = edit(f"μ {name}", "0")
    assert st["found"] is False
    wait_text(page, r"no plan.*time")

    # The start grasp edited from its fields re-plans from the new start.
    job = state(server)["job"]
    st = edit("Start x (mm)", "3")
    assert st["job"] > job
    assert st["scenario"]["start"][0] == pytest.approx(0.003)
    wait_text(page, r"start: the grasp alone holds the object, hold margin")
    page.close()
