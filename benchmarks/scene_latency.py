"""Time from a slider change in the live scene to the re-planned scene, per built-in.

    .venv/bin/python benchmarks/scene_latency.py [SCENARIO ...]

Starts ``prepush serve`` on a free loopback port for each scenario, opens the scene in
headless Debian Chromium (Playwright, ``/usr/bin/chromium`` or ``PREPUSH_CHROMIUM``), nudges
the finger-friction slider four times and reports medians of: the planning time, the
server's edit-to-scene latency (``/scene/state``; includes the 150 ms debounce) and the
browser's key-press-to-stats-panel time.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import httpx
from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from conftest import CHROMIUM_FLAGS, serve_process

from planner.scenario import builtin_names


def measure(browser, name: str, folder: Path, nudges: int = 4) -> list[dict]:
    env = {"PREPUSH_SCENE_ENVMAP": "0", "PREPUSH_WORKERS": "1"}
    srv = serve_process(folder / f"{name}.db", scene=True, scenario=name, env=env)
    try:

        def state() -> dict:
            return httpx.get(srv.url + "/scene/state").json()

        t = time.time()
        while state()["state"] != "finished" and time.time() - t < 60:
            time.sleep(0.05)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(srv.url + "/scene/")
        page.wait_for_selector("canvas")
        page.wait_for_function("() => /finished/.test(document.body.innerText)", timeout=60000)
        slider = page.get_by_role("slider").first
        rows = []
        for k in range(nudges):
            job0 = state()["job"]
            t0 = time.perf_counter()
            slider.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")
            while True:
                s = state()
                done = s["job"] > job0 and s["state"] in ("finished", "stopped", "error")
                if done or time.perf_counter() - t0 > 60:
                    break
                time.sleep(0.01)
            page.wait_for_function(
                f"() => /job {s['job']}\\b/.test(document.body.innerText)"
                " && /finished/.test(document.body.innerText)",
                timeout=60000,
                polling=20,
            )
            rows.append(
                {
                    "plan_s": s["planning_time_s"],
                    "server_s": s["latency_s"],
                    "browser_s": time.perf_counter() - t0,
                }
            )
            time.sleep(0.5)
        page.close()
        return rows
    finally:
        srv.stop()


def main() -> None:
    names = sys.argv[1:] or builtin_names()
    chromium = os.environ.get("PREPUSH_CHROMIUM", "/usr/bin/chromium")
    with sync_playwright() as p, TemporaryDirectory() as tmp:
        browser = p.chromium.launch(
            executable_path=chromium, headless=True, args=list(CHROMIUM_FLAGS)
        )
        for name in names:
            rows = measure(browser, name, Path(tmp))

            def med(key: str, rows: list[dict] = rows) -> float:
                return statistics.median(r[key] for r in rows) * 1e3

            print(
                f"{name:36s} plan {med('plan_s'):7.1f} ms  server edit->scene "
                f"{med('server_s'):7.1f} ms  browser key->stats {med('browser_s'):7.1f} ms",
                flush=True,
            )
        browser.close()


if __name__ == "__main__":
    main()
