"""Helpers for the scene's browser tests: open a page, read what it draws, drive its GUI.

What a page draws is read from the viser client itself: ``scene_hook.js`` (installed
before the page loads) collects React's fiber roots, ``scene_probe.js`` walks the three.js
renderer's tree for every scene node's drawn object (world pose, shown, colour).
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import serve_process

from server.scene_nodes import quat_mul

HERE = Path(__file__).resolve().parent
PROBE = (HERE / "scene_probe.js").read_text()
HOOK = HERE / "scene_hook.js"
VISIBLE_CANVAS = "() => [...document.querySelectorAll('canvas')].some(c => c.width > 0)"
"""The 3D view is up (the first canvas in the page may be a hidden plot's)."""


SCENE_ENV = {"PREPUSH_SCENE_ENVMAP": "0", "PREPUSH_WORKERS": "1"}
"""No HDRI (software rendering stalls on it), one planning worker."""


def scene_process(db: Path, scenario: str | None = None, env: dict[str, str] | None = None):
    """``prepush serve`` with the live scene on ``scenario``, on a free loopback port."""
    return serve_process(db, scene=True, scenario=scenario, env={**SCENE_ENV, **(env or {})})


def scene_fixture(scenario: str | None, name: str):
    """A module-scoped fixture: a scene server on ``scenario`` for the module's tests."""

    @pytest.fixture(scope="module")
    def fixture(tmp_path_factory):
        server = scene_process(tmp_path_factory.mktemp(name) / "jobs.db", scenario)
        yield server
        server.stop()

    return fixture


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


def open_page(browser, url: str, width: int = 900, height: int = 560):
    """A page on ``url`` with the probe's hook, once the scene's status has arrived, with
    new plans played at 60 steps/s (the slider's top: a settled scene is a played plan)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.add_init_script(path=str(HOOK))
    page.goto(url)
    # the stats table's line (the status line also sits in the Outcome window, which a
    # narrow page may show collapsed)
    page.get_by_text(re.compile(r"— (plan found|no plan) · job \d+")).wait_for(timeout=120_000)
    type_into(page, "Speed (steps/s)", "60")
    return page


def drawn(page) -> dict[str, dict]:
    """World poses the page draws, in viser's world frame (the client renders viser's
    world under a root turned to its +z-up convention: undo it with /WorldAxes' pose)."""
    raw = page.evaluate(PROBE)
    if "/WorldAxes" not in raw:
        return {}  # not loaded yet
    ref = raw["/WorldAxes"]
    q0 = np.asarray(ref["wxyz"])
    q0_inv = q0 * np.array([1, -1, -1, -1])
    p0 = np.asarray(ref["position"])
    out = {}
    for name, node in raw.items():
        q = quat_mul(q0_inv, node["wxyz"])
        p = quat_mul(quat_mul(q0_inv, (0.0, *(np.asarray(node["position"]) - p0))), q0)[1:]
        out[name] = {
            "position": p,
            "wxyz": q if q[0] >= 0 else -q,
            "shown": node["shown"],
            "color": node.get("color"),
        }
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


def gui_input(page, label: str):
    """The text box of the GUI control labelled ``label`` (numeric fields, sliders)."""
    return page.locator(
        f"xpath=//label[normalize-space()='{label}']"
        "/ancestor::div[contains(@class,'mantine-Flex-root')][1]"
        "//input[not(@type) or @type='text']"
    ).first


def type_into(page, label: str, value: str) -> None:
    box = gui_input(page, label)
    box.fill(value)
    box.press("Enter")


def choose(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def wait_text(page, pattern: str, timeout: float = 60_000):
    loc = page.get_by_text(re.compile(pattern)).first
    loc.wait_for(timeout=timeout)
    return loc
