"""The exported replay: one HTML file that opens offline from file:// (issue 11, Share).

``prepush plan square-prism-pivot --html FILE`` writes it; headless Chromium opens it from
a ``file://`` URL with no server running; what the page draws (read from the viser client,
scene_probe.js) passes through the plan's first pose and its last, and the screenshots at
the two differ. ``GET /api/plans/{id}/replay.html`` serves the same document.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import QUICK, run_prepush, wait_for_job
from scene_support import HOOK, drawn

from planner.plan import Plan


def _theta(wxyz) -> float:
    w, _, y, _ = wxyz  # a rotation about +Y (DESIGN.md §1)
    return 2 * math.atan2(y, w)


@pytest.mark.browser
@pytest.mark.timeout(180)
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
    text = html.read_text()
    assert "__VISER_EMBED_DATA__" in text and len(text) < 5_000_000

    page = browser.new_page(viewport={"width": 900, "height": 560})
    page.add_init_script(path=str(HOOK))
    page.goto(html.as_uri())  # file://, no server anywhere
    shots: dict[str, bytes] = {}
    deadline = time.monotonic() + 120
    while len(shots) < 2 and time.monotonic() < deadline:
        nodes = drawn(page)
        body = nodes.get("/object/body")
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
    assert set(shots) == {"first", "last"}, (
        f"the replay never showed: {set(shots) ^ {'first', 'last'}}"
    )
    assert shots["first"] != shots["last"]
    page.close()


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
