"""Every open page draws what the server holds (issue 11, item 1).

Two pages are open on the live scene from the start; one of them makes the edits that
used to leave open pages drawing stale poses (the bottom pusher's μ to 0, a switch to
``square-prism-pivot``, the bottom pusher moved to 240 mm then 50 mm along the boundary,
a pusher added). After each edit both pages, and a page opened afterwards, must draw every
node at the world pose the server's ``/scene/state?nodes=true`` gives. What a page draws
is read from the viser client itself (``scene_probe.js``: the three.js objects it renders).
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import serve_process

pytestmark = [pytest.mark.browser, pytest.mark.timeout(240)]

HERE = Path(__file__).resolve().parent
PROBE = (HERE / "scene_probe.js").read_text()
HOOK = HERE / "scene_hook.js"


@pytest.fixture(scope="module")
def low_friction_scene(tmp_path_factory):
    db = tmp_path_factory.mktemp("pages") / "jobs.db"
    server = serve_process(
        db,
        scene=True,
        scenario="square-prism-offset-low-friction",
        env={"PREPUSH_SCENE_ENVMAP": "0", "PREPUSH_WORKERS": "1"},
    )
    yield server
    server.stop()


def state(server, nodes: bool = False) -> dict:
    r = httpx.get(f"{server.url}/scene/state", params={"nodes": nodes}, timeout=20)
    r.raise_for_status()
    return r.json()


def settled(server, after_job: int, timeout: float = 60.0) -> dict:
    """Wait for a plan newer than ``after_job`` to end and its playback to stop."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = state(server)
        if st["job"] > after_job and st["state"] in ("finished", "stopped", "error"):
            if not st["playing"]:
                return st
        time.sleep(0.1)
    raise AssertionError(f"no settled plan after job {after_job}: {state(server)}")


def open_page(browser, server):
    # small pages: three software-rendered pages on two busy cores
    page = browser.new_page(viewport={"width": 900, "height": 560})
    page.add_init_script(path=str(HOOK))
    page.goto(server.url + "/scene/")
    page.get_by_text(re.compile(r"· job \d+")).first.wait_for(timeout=120_000)
    return page


def _mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def drawn(page) -> dict[str, dict]:
    """World poses the page draws, in viser's world frame (the client renders viser's
    world under a root turned to its +z-up convention: undo it with /WorldAxes' pose)."""
    raw = page.evaluate(PROBE)
    ref = raw["/WorldAxes"]
    q0 = np.asarray(ref["wxyz"])
    q0_inv = q0 * np.array([1, -1, -1, -1])
    p0 = np.asarray(ref["position"])
    out = {}
    for name, node in raw.items():
        q = _mul(q0_inv, node["wxyz"])
        p = _mul(_mul(q0_inv, (0.0, *(np.asarray(node["position"]) - p0))), q0)[1:]
        out[name] = {"position": p, "wxyz": q if q[0] >= 0 else -q, "shown": node["shown"]}
    return out


def mismatches(server_nodes: dict, page_nodes: dict) -> list[str]:
    bad = []
    for name, want in server_nodes.items():
        got = page_nodes.get(name)
        if not want["shown"]:
            if got is not None and got["shown"]:
                bad.append(f"{name}: drawn but the server hides it")
            continue
        if got is None or not got["shown"]:
            bad.append(f"{name}: not drawn")
            continue
        dp = np.linalg.norm(np.asarray(want["position"]) - got["position"])
        dq = 1 - abs(float(np.dot(want["wxyz"], got["wxyz"])))
        if dp > 1e-5 or dq > 1e-6:
            bad.append(
                f"{name}: at {np.round(got['position'] * 1e3, 2)} mm "
                f"{np.round(got['wxyz'], 3)}, server "
                f"{np.round(np.asarray(want['position']) * 1e3, 2)} mm "
                f"{np.round(want['wxyz'], 3)}"
            )
    return bad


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


def gui_input(page, label: str):
    """The text box of the GUI control labelled ``label`` (number inputs and sliders)."""
    return page.locator(
        f"xpath=//label[normalize-space()='{label}']"
        "/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input[@type='text']"
    ).first


def type_into(page, label: str, value: str) -> None:
    box = gui_input(page, label)
    box.fill(value)
    box.press("Enter")


def choose(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_open_pages_draw_what_the_server_holds(browser, low_friction_scene):
    server = low_friction_scene
    st = settled(server, 0)
    editor, watcher = open_page(browser, server), open_page(browser, server)
    nodes = assert_pages_match(server, [editor, watcher])
    assert "/object/body" in nodes and "/object/pushers/2/body" in nodes

    def edit(action) -> dict:
        job = state(server)["job"]
        action()
        return settled(server, job)

    # 1. The bottom pusher without friction: played plans leave the object elsewhere,
    #    the rebuilt scene puts it back at the start pose (the identity).
    st = edit(lambda: type_into(editor, "μ bottom", "0"))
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
        edit(lambda mm=mm: type_into(editor, "Along boundary (mm)", mm))
        assert_pages_match(server, [editor, watcher])

    # 4. A pusher added.
    st = edit(lambda: editor.get_by_role("button", name="Add", exact=True).click())
    assert len(st["scenario"]["pushers"]) == 4
    late = open_page(browser, server)
    nodes = assert_pages_match(server, [editor, watcher, late])
    assert nodes["/object/pushers/3/body"]["shown"]
    for page in (editor, watcher, late):
        page.close()
