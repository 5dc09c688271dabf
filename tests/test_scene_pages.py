"""Every open page draws what the server holds (issue 11, item 1).

Two pages are open on the live scene from the start; one of them makes the edits that
used to leave open pages drawing stale poses (the bottom pusher's μ to 0, a switch to
``square-prism-pivot``, the bottom pusher moved to 240 mm then 50 mm along the boundary,
a pusher added). After each edit both pages, and a page opened afterwards, must draw every
node at the world pose the server's ``/scene/state?nodes=true`` gives. What a page draws
is read from the viser client itself (``scene_probe.js``: the three.js objects it renders).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from scene_support import (
    choose,
    drawn,
    gui_input,
    mismatches,
    open_page,
    scene_fixture,
    settled,
    state,
    type_into,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(600)]


low_friction_scene = scene_fixture("square-prism-offset-low-friction", "pages")


def assert_pages_match(server, pages, timeout: float = 15.0) -> dict:
    """Every page draws every node where the server has it (allowing messages in flight)."""
    deadline = time.monotonic() + timeout
    while True:
        want = state(server, nodes=True)["nodes"]
        bad = {i: mismatches(want, drawn(p)) for i, p in enumerate(pages)}
        if not any(bad.values()):
            return want
        if time.monotonic() > deadline:
            raise AssertionError(f"pages differ from the server: {bad}")
        time.sleep(0.5)


def test_open_pages_draw_what_the_server_holds(browser, low_friction_scene):
    server = low_friction_scene
    st = settled(server, 0)
    url = server.url + "/scene/"
    editor, watcher = open_page(browser, url), open_page(browser, url)
    nodes = assert_pages_match(server, [editor, watcher])
    assert "/object/body" in nodes and "/object/pushers/2/body" in nodes

    def edit(action, label: str | None = None) -> dict:
        job = state(server)["job"]
        action()
        try:
            return settled(server, job)
        except AssertionError as exc:  # what the page showed: a lost draft, a refusal?
            if label is None:
                raise
            box = gui_input(editor, label).input_value()
            notes = editor.locator(".prepush-slider-note").all_inner_texts()
            raise AssertionError(f"{exc}; {label!r} box shows {box!r}, notes {notes}") from None

    # 1. The bottom pusher without friction: played plans leave the object elsewhere,
    #    the rebuilt scene puts it back at the start pose (the identity).
    st = edit(lambda: type_into(editor, "μ bottom", "0"), "μ bottom")
    assert [p["friction"] for p in st["scenario"]["pushers"]][2] == 0.0
    nodes = assert_pages_match(server, [editor, watcher])
    assert np.allclose(nodes["/object/body"]["position"], 0.0)

    # 2. Another scenario: a pivot whose plan ends turned 90°.
    st = edit(lambda: choose(editor, "Scenario", "square-prism-pivot"))
    assert st["scenario"]["name"] == "square-prism-pivot"
    assert_pages_match(server, [editor, watcher])

    # 3. The bottom pusher moved along the boundary to another edge and back.
    choose(editor, "Edit pusher", "bottom")
    for mm in ("240", "50"):
        edit(lambda mm=mm: type_into(editor, "Along boundary (mm)", mm), "Along boundary (mm)")
        assert_pages_match(server, [editor, watcher])

    # 4. A pusher added.
    st = edit(lambda: editor.get_by_role("button", name="Add", exact=True).click())
    assert len(st["scenario"]["pushers"]) == 4
    late = open_page(browser, url)
    nodes = assert_pages_match(server, [editor, watcher, late])
    assert nodes["/object/pushers/3/body"]["shown"]
    for page in (editor, watcher, late):
        page.close()
