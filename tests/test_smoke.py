"""The built-in scenarios load and the CLI answers."""

import json
import subprocess
import sys

from planner.scenario import builtin_names, load_scenario


def test_builtins_load():
    names = builtin_names()
    assert "square-prism-offset-low-friction" in names
    for name in names:
        assert load_scenario(name).name == name


def test_cli_check_prints_json():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner.cli",
            "check",
            "square-prism-offset-high-friction",
            "--pose",
            "0",
            "0",
            "0",
            "--motion",
            "0.001",
            "0",
            "0",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    answer = json.loads(out.stdout)
    assert answer["stable"] is True
    assert [p["name"] for p in answer["pushers"]] == ["left", "right", "bottom"]
