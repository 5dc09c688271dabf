"""The built-in scenarios load and the CLI answers."""

import json
import subprocess
import sys

from conftest import CHECK_ARGS, run_prepush

from planner.scenario import builtin_names, load_scenario


def test_builtins_load():
    names = builtin_names()
    assert "square-prism-offset-low-friction" in names
    for name in names:
        assert load_scenario(name).name == name


def test_cli_check_prints_json():
    out = run_prepush("check", "square-prism-offset-high-friction", *CHECK_ARGS, check=True)
    answer = json.loads(out.stdout)
    assert answer["stable"] is True
    assert [p["name"] for p in answer["pushers"]] == ["left", "right", "bottom"]


def test_planner_imports_without_web_or_physics_dependencies():
    code = (
        "import sys, planner\n"
        "from planner import load_scenario, plan_regrasp\n"
        "plan = plan_regrasp(load_scenario('square-prism-offset-high-friction'))\n"
        "assert plan.found\n"
        "print(sorted(m for m in ('fastapi', 'uvicorn', 'viser', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
