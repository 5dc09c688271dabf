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


def test_replay_requests_wait_in_a_short_queue_then_are_refused():
    """The API's replay gate (real builds): with its one slot taken, one request waits and
    is built once the slot comes free; the next is refused at once, as is a wait that ends
    before a slot comes free. No thread is held while waiting."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from planner.planning import plan_regrasp
    from planner.scenario import load_scenario
    from server.replay_html import ReplayBusy, ReplayGate, replay_html_async

    plan = plan_regrasp(load_scenario(QUICK), seed=1)
    assert plan.found

    async def queued() -> str:
        gate = ReplayGate(slots=1, queue=1, wait_s=60.0)
        async with gate.slot():  # a build in progress holds the only slot
            waiting = asyncio.create_task(replay_html_async(plan, gate))
            await asyncio.sleep(0)  # ... and one request waits for it
            with pytest.raises(ReplayBusy, match=r"1 at once, 1 waiting, at most 1"):
                await replay_html_async(plan, gate)
            assert not waiting.done()
        return await waiting

    def run(main):  # a loop of its own (the browser tests' Playwright runs one here)
        with ThreadPoolExecutor(1) as pool:
            return pool.submit(asyncio.run, main()).result()

    assert "__VISER_EMBED_DATA__" in run(queued)

    async def timed_out() -> None:
        gate = ReplayGate(slots=1, queue=4, wait_s=0.05)
        async with gate.slot():
            with pytest.raises(ReplayBusy, match=r"within 0\.05 s"):
                await replay_html_async(plan, gate)

    run(timed_out)


@pytest.fixture
def one_slot_server(tmp_path):
    """An API server that builds one replay at a time and lets none wait."""
    from conftest import serve_process

    server = serve_process(
        tmp_path / "jobs.db",
        env={"PREPUSH_WORKERS": "1", "PREPUSH_REPLAY_SLOTS": "1", "PREPUSH_REPLAY_QUEUE": "0"},
    )
    yield server
    server.stop()


def test_api_refuses_replays_past_its_queue_with_retry_after(one_slot_server):
    """Four replay requests at once on a server with one slot and no queue: one is built
    (200), the others are refused with 503, Retry-After and the reason."""
    import threading

    import httpx

    url = one_slot_server.url
    with httpx.Client(base_url=url, timeout=60.0) as api:
        job = api.post("/api/plans", json={"scenario": QUICK}).raise_for_status().json()
        wait_for_job(api, job["id"])
    go = threading.Barrier(4)
    answers: list[httpx.Response] = []

    def ask() -> None:
        with httpx.Client(base_url=url, timeout=120.0) as client:
            go.wait()
            answers.append(client.get(f"/api/plans/{job['id']}/replay.html"))

    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    codes = sorted(r.status_code for r in answers)
    assert set(codes) == {200, 503}, codes
    for r in answers:
        if r.status_code == 503:
            assert r.headers["retry-after"] == "2"
            body = r.json()
            assert body["error"] == "busy"
            assert "the replay builder is busy (1 at once" in body["detail"][0]["reason"]
        else:
            assert "__VISER_EMBED_DATA__" in r.text
