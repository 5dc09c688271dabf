"""End to end in a real browser: Debian's headless Chromium, driven by Playwright for Python.

``prepush serve`` runs with the live scene (HDRI off: software rendering stalls on it); the
test opens the landing page, follows it to the scene, waits for the 3D canvas, nudges the
finger-friction slider, clicks Plan, and checks that the stats panel reports a finished
plan that ``GET /scene/state`` confirms. A screenshot goes to ``test-artifacts/``.

Without a browser the test skips, except in CI (``CI=true``) where it fails.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from scene_support import VISIBLE_CANVAS, scene_fixture, settled, state

pytestmark = [pytest.mark.browser, pytest.mark.timeout(360)]

SCENARIO = "square-prism-offset-high-friction"
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


scene_server = scene_fixture(SCENARIO, "scene")


def test_scene_plans_in_the_browser(browser, scene_server):
    first = settled(scene_server, 0)  # the plan the scene makes on start
    assert first["scenario"]["name"] == SCENARIO

    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(scene_server.url + "/")
    page.get_by_role("link", name=re.compile("Live 3D scene")).click()
    page.wait_for_url("**/scene/")
    page.wait_for_function(VISIBLE_CANVAS, timeout=90_000)
    # A late joiner sees the current state: the start-up plan is in the stats panel.
    page.get_by_text(re.compile(r"finished — plan found · job \d+")).wait_for(timeout=90_000)

    # The finger-friction slider (Grasp folder), found by its label.
    slider = page.locator(
        "xpath=//label[normalize-space()='Finger friction μ']"
        "/ancestor::div[contains(@class,'mantine-Flex-root')][1]//*[@role='slider']"
    ).first
    assert slider.get_attribute("aria-valuemax") == "1.5"
    before = state(scene_server)
    mu = before["scenario"]["finger_friction"]
    slider.press("ArrowRight")
    edited = settled(scene_server, before["job"])  # re-planned on its own
    assert edited["scenario"]["finger_friction"] == pytest.approx(mu + 0.01)

    page.get_by_role("button", name="Plan", exact=True).click()
    planned = settled(scene_server, edited["job"])
    stats = page.get_by_text(re.compile(rf"finished — plan found · job {planned['job']}\b"))
    stats.wait_for(timeout=90_000)

    assert planned["found"] is True
    assert planned["nodes"] >= 2
    assert planned["scenario"]["finger_friction"] == pytest.approx(mu + 0.01)
    # A second browser watching at the same time sees the same plan.
    other = browser.new_page(viewport={"width": 800, "height": 600})
    other.goto(scene_server.url + "/scene/")
    other.get_by_text(re.compile(rf"— plan found · job {planned['job']}\b")).wait_for(
        timeout=90_000
    )
    assert state(scene_server)["clients"] == 2
    other.close()

    ARTIFACTS.mkdir(exist_ok=True)
    page.wait_for_timeout(1500)  # let the playback reach the goal
    page.screenshot(path=str(ARTIFACTS / "scene-browser.png"))
    page.close()


def test_the_printed_scene_address_opens_the_scene(browser, scene_server):
    """``prepush serve`` prints where the scene is once uvicorn has bound; that address,
    as printed, brings the 3D scene up."""
    printed = re.findall(r"^prepush: scene on (\S+)$", scene_server.log(), re.M)
    assert printed == [f"{scene_server.url}/scene/"], scene_server.log()[-2000:]
    page = browser.new_page(viewport={"width": 800, "height": 600})
    assert page.goto(printed[0]).status == 200
    page.wait_for_function(VISIBLE_CANVAS, timeout=90_000)
    page.get_by_text(re.compile(r"— (plan found|no plan) · job \d+")).wait_for(timeout=90_000)
    assert state(scene_server)["scenario"]["name"] == SCENARIO
    page.close()
