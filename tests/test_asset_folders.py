"""Built-ins ship in the package; ``PREPUSH_ASSETS`` adds folders, searched first."""

from __future__ import annotations

import json
import os

from planner.asset_folders import asset_file, builtin_names, package_assets
from planner.scenario import load_scenario

SHIPPED = {
    "rectangular-prism-large",
    "square-prism-offset-high-friction",
    "square-prism-offset-low-friction",
    "square-prism-pivot",
    "t-shape",
}


def a_folder(root, name: str, mass: float):
    """An assets folder holding one scenario: the T, renamed, of the given mass."""
    spec = load_scenario("t-shape").spec.model_dump(mode="json")
    spec["object"]["mass"] = mass
    (root / "scenarios").mkdir(parents=True)
    (root / "scenarios" / f"{name}.json").write_text(json.dumps(spec))
    return root


def test_the_package_carries_the_built_ins(monkeypatch):
    monkeypatch.delenv("PREPUSH_ASSETS", raising=False)
    assert package_assets().name == "assets" and package_assets().parent.name == "planner"
    assert set(builtin_names()) == SHIPPED


def test_an_added_folder_adds_and_stands_in(monkeypatch, tmp_path):
    mine = a_folder(tmp_path / "mine", "my-t", 0.05)
    other = a_folder(tmp_path / "other", "t-shape", 0.04)
    monkeypatch.setenv("PREPUSH_ASSETS", f"{mine}{os.pathsep}{other}")
    assert set(builtin_names()) == SHIPPED | {"my-t"}
    assert load_scenario("my-t").spec.object.mass == 0.05
    assert load_scenario("t-shape").spec.object.mass == 0.04  # the added folder's, first
    monkeypatch.delenv("PREPUSH_ASSETS")
    assert load_scenario("t-shape").spec.object.mass != 0.04


def test_a_mesh_path_stays_inside_its_folder(monkeypatch, tmp_path):
    (tmp_path / "assets" / "meshes").mkdir(parents=True)
    (tmp_path / "assets" / "meshes" / "part.stl").write_text("solid part\nendsolid part\n")
    (tmp_path / "secret.stl").write_text("solid secret\nendsolid secret\n")
    monkeypatch.setenv("PREPUSH_ASSETS", str(tmp_path / "assets"))
    assert asset_file("meshes/part.stl") == (tmp_path / "assets/meshes/part.stl").resolve()
    assert asset_file("../secret.stl") is None
    assert asset_file(str(tmp_path / "secret.stl")) is None  # an absolute path is not one
