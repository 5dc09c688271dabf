"""A mesh uploaded to the live scene (in-process, no browser): the scenario made from it
is shown, and the object is drawn with the mesh itself."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest
import trimesh
from mesh_support import open_box, stl


@pytest.fixture(scope="module")
def scene():
    from server.scene import LiveScene

    s = LiveScene(port=0, scenario="square-prism-offset-high-friction", envmap=False)
    yield s
    s.stop()


def wait_for(predicate, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError("timed out")


def test_mesh_upload_is_drawn_with_the_mesh(scene):
    # A cylinder: its drawn mesh (round, 64 facets) is not an extrusion of 4 corners.
    part = trimesh.creation.cylinder(radius=20.0, height=25.0, sections=64)  # mm, axis Z
    part.apply_transform(trimesh.transformations.rotation_matrix(1.5707963267948966, [1, 0, 0]))
    scene.post("mesh_upload", SimpleNamespace(name="puck.stl", content=stl(part)))
    wait_for(lambda: scene.state()["scenario"]["drawn"]["from"] == "mesh")
    st = scene.state()
    assert st["scenario"]["name"] == "puck (mesh)"
    assert st["scenario"]["drawn"] == {"from": "mesh", "faces": len(part.faces)}
    assert "puck (mesh)" in scene.gui.scenario.options
    wait_for(lambda: "puck.stl: 256 triangles" in scene.gui.errors.content)
    # mm and 1000 kg/m^3 (the GUI's defaults): a 20 mm radius, 25 mm thick puck
    assert st["scenario"]["mass"] == pytest.approx(1000 * part.volume * 1e-9, rel=1e-6)

    scene.post("edit", {"fingers": {"friction": 0.7}})  # an edit keeps the mesh
    wait_for(lambda: scene.state()["scenario"]["finger_friction"] == 0.7)
    assert scene.state()["scenario"]["drawn"]["from"] == "mesh"

    scene.post("mesh_upload", SimpleNamespace(name="open.stl", content=stl(open_box())))
    wait_for(lambda: "mesh refused" in scene.gui.errors.content)
    assert "not watertight" in scene.gui.errors.content
    assert scene.state()["scenario"]["name"] == "puck (mesh)"  # unchanged

    scene.post("load", "square-prism-offset-high-friction")
    wait_for(lambda: scene.state()["scenario"]["drawn"]["from"] == "profile")
