"""The exported replay: one HTML file that opens offline from file:// (issue 11, Share).

``prepush plan square-prism-pivot --html FILE`` writes it, and so does the scene's "Export
replay (HTML)" button (downloaded from the page); headless Chromium opens it from a
``file://`` URL with no server running; what the page draws (read from the viser client,
scene_probe.js) passes through the plan's first pose and its last, and the screenshots at
the two differ. ``GET /api/plans/{id}/replay.html`` serves the same document.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import QUICK, run_prepush, wait_for_job
from scene_support import HOOK, drawn, open_page, scene_process, settled

from planner.plan import Plan


def _theta(wxyz) -> float:
    w, _, y, _ = wxyz  # a rotation about +Y (DESIGN.md §1)
    return 2 * math.atan2(y, w)


def assert_replay_plays(browser, html: Path, first, last) -> None:
    """Opened from file:// (no server anywhere), the replay draws the object at the plan's
    first pose and at its last, and the screenshots at the two differ."""
    text = html.read_text()
    assert "__VISER_EMBED_DATA__" in text and len(text) < 5_000_000
    page = browser.new_page(viewport={"width": 900, "height": 560})
    page.add_init_script(path=str(HOOK))
    page.goto(html.as_uri())
    shots: dict[str, bytes] = {}
    deadline = time.monotonic() + 120
    while len(shots) < 2 and time.monotonic() < deadline:
        body = drawn(page).get("/object/body")
        if body is not None:
            theta = _theta(body["wxyz"])
            xz = body["position"][[0, 2]]
            for key, q in (("first", first), ("last", last)):
                if (
                    key not in shots
                    and abs(theta - q[2]) < 1e-3
                    and np.allclose(xz, q[:2], atol=1e-5)
                ):
                    shots[key] = page.screenshot()
        time.sleep(0.1)
    page.close()
    assert set(shots) == {"first", "last"}, (
        f"the replay never showed: {set(shots) ^ {'first', 'last'}}"
    )
    assert shots["first"] != shots["last"]


@pytest.mark.browser
@pytest.mark.timeout(300)
def test_exported_replay_opens_offline_and_plays_the_plan(browser, tmp_path):
    html, plan_json = tmp_path / "replay.html", tmp_path / "plan.json"
    done = run_prepush(
        "plan", "square-prism-pivot", "--quiet", "--out", str(plan_json), "--html", str(html)
    )
    assert done.returncode == 0, done.stderr
    plan = Plan.load(plan_json)
    assert plan.found
    first, last = plan.poses()[0], plan.poses()[-1]
    assert abs(last[2] - first[2]) > 1.0  # the pivot turns the object 90°
    assert_replay_plays(browser, html, first, last)


@pytest.mark.browser
@pytest.mark.timeout(600)
def test_scene_exports_the_shown_plan_as_an_offline_replay(browser, tmp_path):
    """The scene's "Export replay (HTML)" downloads the shown plan; the server is then
    stopped and the file plays that plan from file://."""
    server = scene_process(tmp_path / "jobs.db", "square-prism-pivot")
    try:
        st = settled(server, 0)
        assert st["found"] and st["end_pose"] is not None
        page = open_page(browser, server.url + "/scene/", 1600, 1000)
        with page.expect_download(timeout=120_000) as download:
            page.get_by_role("button", name="Export replay (HTML)").click()
        html = tmp_path / "scene-replay.html"
        download.value.save_as(html)
        assert download.value.suggested_filename == "square-prism-pivot-replay.html"
        page.close()
    finally:
        server.stop()
    first, last = st["scenario"]["start"], st["end_pose"]
    assert abs(last[2] - first[2]) > 1.0
    assert_replay_plays(browser, html, first, last)


def test_api_serves_the_replay_of_a_stored_plan(api):
    job = api.post("/api/plans", json={"scenario": QUICK}).raise_for_status().json()
    wait_for_job(api, job["id"])
    r = api.get(f"/api/plans/{job['id']}/replay.html")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "__VISER_EMBED_DATA__" in r.text
    assert api.get("/api/plans/00000000000000000000000000000000/replay.html").status_code in (
        404,
        422,
    )
