"""The library works without the app: ``planner`` imported and used with the server's
dependencies (FastAPI, Starlette, uvicorn, Viser, Dask) and ``server`` itself blocked.

A fresh interpreter puts a finder first on ``sys.meta_path`` that refuses those names, as
if they were not installed; it imports every module of ``planner``, then loads a built-in,
checks a push and plans a short regrasp. The same blocker refuses ``server.app``, so the
test would notice a library module that reached for the app.
"""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import QUICK

BLOCKED = ("fastapi", "starlette", "uvicorn", "viser", "dask", "distributed", "server")

SCRIPT = f"""
import importlib, importlib.abc, json, pkgutil, sys

BLOCKED = {BLOCKED!r}
already = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)


class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"{{name}} is blocked (not installed)", name=name)
        return None


sys.meta_path.insert(0, Blocker())
try:
    import server.app
    bites = False
except ModuleNotFoundError:
    bites = True

import numpy as np
import planner
from planner import StablePushModel, load_scenario, plan_regrasp, recheck

modules = [m.name for m in pkgutil.walk_packages(planner.__path__, "planner.")]
for name in modules:
    importlib.import_module(name)

scenario = load_scenario({QUICK!r})
check = StablePushModel(scenario).check(np.zeros(3), np.array([0.001, 0.0, 0.0]))
plan = plan_regrasp(scenario.with_changes(planner={{"seed": 0, "time_limit": 10.0}}))
steps = recheck(plan)
print(json.dumps({{
    "already": already,
    "bites": bites,
    "modules": modules,
    "check": check.to_dict(),
    "found": plan.found,
    "pushes": len(plan.pushes),
    "steps": len(steps),
    "held": all(s.stable and s.grasp_kept for s in steps),
    "loaded": sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED),
}}))
"""


def test_planner_imports_and_plans_without_the_app(tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["already"] == [] and got["bites"]  # the blocker was in time, and it blocks
    assert {"planner.cli", "planner.scenario", "planner.replay"} <= set(got["modules"])
    assert "stable" in got["check"]
    assert got["found"] and got["pushes"] >= 1 and got["steps"] >= 1 and got["held"]
    assert got["loaded"] == []
