"""Edit -> new plan shown in the page: the live scene's latency, per built-in.

    .venv/bin/python benchmarks/scene_latency.py [--edits N] [--code DIR ...] [SCENARIO ...]

For each scenario and each code tree (``--code DIR``: a checkout whose ``planner`` and
``server`` packages the server imports, via PYTHONPATH; default: this one), starts
``prepush serve`` on a free loopback port, opens the scene in headless Debian Chromium
(Playwright, ``/usr/bin/chromium`` or ``PREPUSH_CHROMIUM``; HDRI off), nudges the
finger-friction slider N times (default 12, alternating up and down) and reports the
median and 90th percentile of:

- ``plan``: the planner's own time;
- ``server``: the scene's edit-to-re-planned-scene time (``/scene/state``'s ``latency_s``,
  the 0.15 s debounce included);
- ``page``: the key's ``keydown`` in the page to the page showing the new plan (its status
  line names the new job), both read off the page's own clock. Timing from Playwright's
  ``press`` call instead would add its actionability wait (the slider must hold still for
  two animation frames), seen here at 0 to 2.9 s under software WebGL: the harness's
  time, not the product's.

Code trees run one after the other per scenario, so their figures are side by side on
the same machine load. To compare against an older commit:
``git archive COMMIT | tar -x -C /tmp/before`` and ``--code /tmp/before --code .``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import httpx
import numpy as np
from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from conftest import CHROMIUM_FLAGS
from scene_support import scene_process

ROOT = Path(__file__).resolve().parent.parent

DEFAULT = ["square-prism-offset-low-friction", "square-prism-pivot", "t-shape"]
SLIDER = (
    "xpath=//label[normalize-space()='Finger friction μ']"
    "/ancestor::div[contains(@class,'mantine-Flex-root')][1]//*[@role='slider']"
)


WATCH = """() => {
  window.__keydown = null;
  window.__shown = {};
  document.addEventListener("keydown", () => { window.__keydown = performance.now(); }, true);
  new MutationObserver(() => {
    for (const m of document.body.innerText.matchAll(/finished[^\\n]*job (\\d+)\\b/g)) {
      if (!(m[1] in window.__shown)) window.__shown[m[1]] = performance.now();
    }
  }).observe(document.body, { subtree: true, childList: true, characterData: true });
}"""
"""Page-side clocks: the last keydown, and when each job's 'finished' line first shows."""


def measure(browser, name: str, code: Path, folder: Path, edits: int) -> list[dict]:
    db = folder / f"{name}-{time.monotonic_ns()}.db"
    srv = scene_process(db, name, env={"PYTHONPATH": str(code.resolve())})
    try:

        def state() -> dict:
            return httpx.get(srv.url + "/scene/state", timeout=30).json()

        t = time.time()
        while state()["state"] != "finished" and time.time() - t < 60:
            time.sleep(0.05)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(srv.url + "/scene/")
        page.wait_for_function("() => /finished/.test(document.body.innerText)", timeout=90000)
        page.evaluate(WATCH)
        slider = page.locator(SLIDER).first
        rows = []
        for k in range(edits):
            job0 = state()["job"]
            t0 = time.perf_counter()
            slider.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")
            while True:
                s = state()
                done = s["job"] > job0 and s["state"] in ("finished", "stopped", "error")
                if done or time.perf_counter() - t0 > 60:
                    break
                time.sleep(0.01)
            job = s["job"]
            page.wait_for_function(f"() => {job} in window.__shown", timeout=60000, polling=20)
            page_s = page.evaluate(f"() => (window.__shown[{job}] - window.__keydown) / 1e3")
            rows.append({"plan": s["planning_time_s"], "server": s["latency_s"], "page": page_s})
            time.sleep(0.5)
        page.close()
        return rows
    finally:
        srv.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=DEFAULT)
    ap.add_argument("--edits", type=int, default=12)
    ap.add_argument("--code", action="append", type=Path, help="code tree (repeatable)")
    args = ap.parse_args()
    codes = args.code or [ROOT]
    chromium = os.environ.get("PREPUSH_CHROMIUM", "/usr/bin/chromium")
    print(f"load average {os.getloadavg()[0]:.1f}; {args.edits} edits each; ms", flush=True)
    print(
        f"{'scenario':34s} {'code':>14s} "
        + " ".join(f"{k:>15s}" for k in ("plan p50/p90", "server p50/p90", "page p50/p90"))
    )
    with sync_playwright() as p, TemporaryDirectory() as tmp:
        browser = p.chromium.launch(
            executable_path=chromium, headless=True, args=list(CHROMIUM_FLAGS)
        )
        for name in args.scenarios:
            for code in codes:
                rows = measure(browser, name, code, Path(tmp), args.edits)

                def stat(key: str, rows: list[dict] = rows) -> str:
                    v = np.asarray([r[key] for r in rows]) * 1e3
                    return f"{statistics.median(v):7.0f}/{np.percentile(v, 90):<7.0f}"

                print(
                    f"{name:34s} {code.resolve().name[-14:]:>14s} "
                    + " ".join(stat(k) for k in ("plan", "server", "page")),
                    flush=True,
                )
        browser.close()


if __name__ == "__main__":
    main()
