"""The built-in scenarios load and the CLI answers."""

import json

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
