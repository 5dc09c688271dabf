"""A mesh uploaded through the scene's GUI in headless Chromium: the scenario made from it
is planned, and the object is drawn with the mesh itself (``/scene/state`` says which)."""

from __future__ import annotations

import re
import time

import pytest
import trimesh
from mesh_support import stl
from scene_support import VISIBLE_CANVAS, scene_fixture, state
from test_browser import ARTIFACTS  # the browser fixture is in conftest

pytestmark = [pytest.mark.browser, pytest.mark.timeout(360)]


scene_server = scene_fixture(None, "scene-mesh")


def test_mesh_uploaded_in_the_browser_is_drawn_and_planned(browser, scene_server, tmp_path):
    part = tmp_path / "block.stl"
    part.write_bytes(stl(trimesh.creation.box((80.0, 25.0, 40.0))))  # mm, the GUI's default
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(scene_server.url + "/scene/")
    page.wait_for_function(VISIBLE_CANVAS, timeout=90_000)
    page.get_by_text(re.compile(r"· job \d+")).first.wait_for(timeout=90_000)
    before = state(scene_server)["job"]

    page.set_input_files('input[type=file][accept=".stl,.obj,.ply"]', str(part))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        st = state(scene_server)
        if st["scenario"]["name"] == "block (mesh)" and st["job"] > before:
            if st["state"] == "finished":
                break
        time.sleep(0.1)
    else:
        raise AssertionError(f"the uploaded mesh was not planned: {state(scene_server)}")
    assert st["scenario"]["drawn"] == {"from": "mesh", "faces": 12}
    assert st["scenario"]["mass"] == pytest.approx(1000 * 0.08 * 0.025 * 0.04)
    assert st["found"] is True
    page.get_by_text(re.compile(rf"— (plan found|no plan) · job {st['job']}\b")).wait_for(
        timeout=90_000
    )
    page.get_by_text("mesh block.stl: 12 triangles").wait_for(timeout=10_000)

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "scene-mesh.png"))
    page.close()
