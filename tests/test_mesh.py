"""Scenarios from meshes (planner/mesh.py, ``prepush scenario from-mesh``): round trips of
the built-ins' parts against closed forms, bad files refused by field, a plan verified."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from mesh_support import (
    box_inertia,
    normalised,
    obj,
    open_box,
    ring,
    stl,
    t_inertia,
    t_polygon,
    xz_prism,
)
from shapely import geometry as sg

from planner.cli import main
from planner.mesh import MeshOptions, scenario_from_mesh
from planner.scenario import ScenarioError, load_scenario

BOXES = {  # built-in name: (L along x, H along z), m (docs/DESIGN.md Table I)
    "square-prism-offset-low-friction": (0.100, 0.025),
    "rectangular-prism-large": (0.080, 0.038),
}


def made(mesh: trimesh.Trimesh, fmt: str, **options):
    scale = 1e3 if options.get("units") == "mm" else 1.0
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    data = stl(mesh) if fmt == "stl" else obj(mesh)
    return scenario_from_mesh(data, f"part.{fmt}", MeshOptions(**options))


def refusal(data: bytes, filename: str, **options) -> dict[str, str]:
    with pytest.raises(ScenarioError) as info:
        scenario_from_mesh(data, filename, MeshOptions(**options))
    return dict(info.value.errors)


def assert_profile(got, expected, tol=1e-9) -> None:
    a, b = normalised(got), normalised(expected)
    assert a.shape == b.shape, (a, b)
    assert np.max(np.abs(a - b)) <= tol, np.max(np.abs(a - b))


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt, units", [("stl", "mm"), ("obj", "m")])
@pytest.mark.parametrize("name", sorted(BOXES))
def test_box_round_trip(name, fmt, units):
    builtin = load_scenario(name).spec
    (length, height), t = BOXES[name], builtin.object.thickness
    density = builtin.object.mass / (length * height * t)
    result = made(trimesh.creation.box((length, t, height)), fmt, units=units, density=density)
    spec = result.scenario.spec
    assert_profile(spec.object.profile, builtin.object.profile)
    assert spec.object.thickness == pytest.approx(t, rel=1e-9)
    assert spec.object.mass == pytest.approx(builtin.object.mass, rel=1e-6)
    assert result.scenario.inertia == pytest.approx(
        box_inertia(builtin.object.mass, length, height), rel=1e-6
    )
    assert np.allclose(result.scenario.com, 0.0, atol=1e-12)
    assert result.report.prism and not result.report.warnings
    # The finger patch starts at the centroid, where the built-ins hold these prisms.
    assert np.allclose(spec.fingers.center, builtin.fingers.center, atol=1e-9)


@pytest.mark.parametrize("fmt, units", [("stl", "mm"), ("obj", "m")])
def test_t_round_trip(fmt, units):
    builtin = load_scenario("t-shape").spec
    t = builtin.object.thickness
    mass, inertia = t_inertia(density=1.0, thickness=t)
    density = builtin.object.mass / mass
    result = made(xz_prism(t_polygon(), t), fmt, units=units, density=density)
    spec = result.scenario.spec
    assert_profile(spec.object.profile, builtin.object.profile)
    assert spec.object.mass == pytest.approx(builtin.object.mass, rel=1e-6)
    assert result.scenario.inertia == pytest.approx(inertia * density, rel=1e-6)
    assert np.allclose(result.scenario.com, 0.0, atol=1e-12)
    # Pushers on the long straight edges: the flange's top, and the web's sides and bottom.
    facing = {p.name for p in spec.pushers}
    assert {"left", "right", "bottom", "top"} <= facing, facing


def test_grasp_axis_turns_the_mesh_onto_y():
    """The same box stood with its thickness along the mesh's Z (grasp-axis z) and along
    X (grasp-axis x) gives the profile, mass and inertia of the box read along Y."""
    length, height, t = 0.08, 0.038, 0.025
    along_y = made(trimesh.creation.box((length, t, height)), "obj", mass=0.13)
    along_z = made(trimesh.creation.box((length, height, t)), "obj", mass=0.13, grasp_axis="z")
    along_x = made(trimesh.creation.box((t, length, height)), "obj", mass=0.13, grasp_axis="x")
    for other in (along_z, along_x):
        assert_profile(other.scenario.spec.object.profile, along_y.scenario.spec.object.profile)
        assert other.scenario.inertia == pytest.approx(box_inertia(0.13, length, height), 1e-9)
        assert other.report.thickness == pytest.approx(t, rel=1e-9)


# ---------------------------------------------------------------- parts that are not simple


def test_hole_profile_is_the_held_part_without_the_hole():
    outer, inner, t, density = (0.06, 0.04), (0.02, 0.01), 0.02, 1000.0
    result = made(ring(outer, inner, t), "obj", density=density)
    spec, report = result.scenario.spec, result.report
    assert report.section_holes == 1
    assert any("hole" in w for w in report.warnings)
    mass = density * t * (outer[0] * outer[1] - inner[0] * inner[1])
    assert spec.object.mass == pytest.approx(mass, rel=1e-9)
    # Mass properties are the ring's: its centre of mass is in the hole.
    assert np.allclose(result.scenario.com, 0.0, atol=1e-12)
    profile = sg.Polygon(spec.object.profile)
    hole = sg.box(-inner[0] / 2, -inner[1] / 2, inner[0] / 2, inner[1] / 2)
    material = sg.box(-outer[0] / 2, -outer[1] / 2, outer[0] / 2, outer[1] / 2).difference(hole)
    assert profile.intersection(hole).area < 1e-12
    assert profile.difference(material).area < 1e-12
    # The finger patch starts on material, clear of the hole.
    patch = sg.Point(*spec.fingers.center).buffer(spec.fingers.radius, 64)
    assert patch.intersection(hole).area == 0 and material.contains(patch)
    # Every pusher lies on a true boundary of the part (no cut edge).
    for p in spec.pushers:
        for end in p.segment:
            assert material.boundary.distance(sg.Point(*end)) < 1e-9, p


def test_several_bodies_use_the_largest():
    big = trimesh.creation.box((0.06, 0.025, 0.03))
    small = trimesh.creation.box((0.01, 0.01, 0.01))
    small.apply_translation([0.1, 0.0, 0.0])
    result = made(trimesh.util.concatenate([big, small]), "obj", density=1000.0)
    assert result.report.bodies == 2
    assert any("2 separate bodies" in w for w in result.report.warnings)
    assert result.scenario.spec.object.mass == pytest.approx(1000.0 * 0.06 * 0.025 * 0.03)


def test_not_a_prism_warns_that_the_model_is_planar():
    cone = trimesh.creation.cone(radius=0.03, height=0.04, sections=32)  # axis along Z
    result = made(cone, "obj", density=1000.0, grasp_axis="z")
    assert not result.report.prism
    assert any("not a prism" in w and "approximation" in w for w in result.report.warnings)
    # The mass is the cone's, not the section's prism.
    volume = cone.volume
    assert volume == pytest.approx(math.pi * 0.03**2 * 0.04 / 3, rel=0.02)  # 32-gon
    assert result.scenario.spec.object.mass == pytest.approx(1000.0 * volume, rel=1e-9)


def test_centroid_off_the_part_grasps_at_the_largest_inscribed_spot():
    """An L-bracket of thin legs: its centroid lies off the material, so the patch goes to
    the widest place, wholly on the part."""
    ell = sg.Polygon([(0, 0), (0.06, 0), (0.06, 0.012), (0.012, 0.012), (0.012, 0.06), (0, 0.06)])
    result = made(xz_prism(ell, 0.02), "obj", density=2700.0)
    spec = result.scenario.spec
    profile = sg.Polygon(spec.object.profile)
    centroid = sg.Point(0.0, 0.0)  # the origin is the centre of mass
    assert not profile.contains(centroid)
    patch = sg.Point(*spec.fingers.center).buffer(spec.fingers.radius, 64)
    assert profile.contains(patch)
    assert any("inscribed" in w for w in result.report.warnings)


# ---------------------------------------------------------------- refusals


def test_refusals_name_the_field_and_reason():
    box = trimesh.creation.box((0.06, 0.025, 0.03))
    assert "empty" in refusal(b"", "part.stl", density=1000)["file"]
    assert "not a STL mesh" in refusal(b"solid nothing\n" * 50, "part.stl", density=1000)["file"]
    assert "not a readable PLY" in refusal(b"hello\n", "part.ply", density=1000)["file"]
    assert "unsupported file type .step" in refusal(stl(box), "part.step", density=1000)["file"]
    reason = refusal(stl(open_box()), "part.stl", density=1000)["file"]
    assert "not watertight" in reason and "open edge" in reason
    reason = refusal(stl(box), "part.stl", density=1000, offset=0.05)["offset"]
    assert "misses the part" in reason
    assert "exactly one" in refusal(stl(box), "part.stl")["density"]


def test_huge_file_is_refused_before_reading():
    with pytest.raises(ScenarioError) as info:
        scenario_from_mesh(b"\0" * 2048, "part.stl", MeshOptions(density=1000), max_bytes=1024)
    assert "2048 bytes; at most 1024" in dict(info.value.errors)["file"]


def test_mm_file_read_as_metres_is_called_out():
    box_mm = trimesh.creation.box((100.0, 25.0, 25.0))
    reason = refusal(stl(box_mm), "part.stl", density=2700)["units"]
    assert "100 m across" in reason and "almost certainly in mm" in reason
    right = scenario_from_mesh(stl(box_mm), "part.stl", MeshOptions(density=2700, units="mm"))
    assert right.report.warnings == []
    assert right.scenario.spec.object.mass == pytest.approx(2700 * 0.1 * 0.025 * 0.025, 1e-6)
    # A 0.8 mm part (a file in metres read as mm): no finger fits, and the error says why.
    small = trimesh.creation.box((0.8, 0.25, 0.4))
    errors = refusal(stl(small), "part.stl", mass=1e-3, units="mm")
    assert "does not fit" in errors["fingers.radius"] and "use units m" in errors["units"]


# ---------------------------------------------------------------- the command


def prepush(capsys, *args: str) -> tuple[int, str, str]:
    """The ``prepush`` command in this process: (exit status, stdout, stderr)."""
    capsys.readouterr()
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_refusals_store_nothing(tmp_path, capsys):
    files = {
        "empty.stl": b"",
        "text.stl": b"this is not a mesh\n" * 40,
        "open.stl": stl(open_box()),
        "huge.stl": b"\0" * ((32 << 20) + 1),
    }
    expected = {
        "empty.stl": "the file is empty",
        "text.stl": "no triangles found",
        "open.stl": "not watertight",
        "huge.stl": "at most 33554432",
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        out = tmp_path / f"{name}.json"
        code, _, err = prepush(
            capsys, "scenario", "from-mesh", str(tmp_path / name), "--density", "1000",
            "--out", str(out),
        )  # fmt: skip
        assert code == 2, (name, err)
        assert "prepush scenario from-mesh: error:" in err
        assert expected[name] in err, (name, err)
        assert not out.exists()


def test_cli_mm_warning_and_out(tmp_path, capsys):
    mesh = tmp_path / "block.stl"
    mesh.write_bytes(stl(trimesh.creation.box((80.0, 25.0, 40.0))))
    out = tmp_path / "block.json"
    code, _, err = prepush(capsys, "scenario", "from-mesh", str(mesh), "--mass", "0.1")
    assert code == 2 and "units: the part is 80 m across" in err, err
    assert not out.exists()
    code, _, err = prepush(
        capsys, "scenario", "from-mesh", str(mesh), "--units", "mm", "--mass", "0.1",
        "--out", str(out),
    )  # fmt: skip
    assert code == 0, err
    assert "scenario written to" in err
    doc = json.loads(out.read_text())
    assert doc["object"]["mass"] == 0.1
    assert doc["object"]["thickness"] == pytest.approx(0.025)


def test_mesh_scenario_planned_and_verified_end_to_end(tmp_path, capsys):
    """From a mesh file to a plan replayed in real MuJoCo: the README's three commands."""
    pytest.importorskip("mujoco")
    mesh = tmp_path / "block.stl"
    mesh.write_bytes(stl(trimesh.creation.box((80.0, 25.0, 40.0))))  # mm
    scenario, plan = tmp_path / "block.json", tmp_path / "plan.json"
    code, _, err = prepush(
        capsys, "scenario", "from-mesh", str(mesh), "--units", "mm", "--density", "1400",
        "--out", str(scenario),
    )  # fmt: skip
    assert code == 0, err
    code, out, err = prepush(capsys, "plan", str(scenario), "--out", str(plan), "--quiet")
    assert code == 0, out + err
    code, out, err = prepush(capsys, "verify", str(plan), "--json")
    assert code == 0, out + err
    report = json.loads(out)
    assert report["verdict"] in ("passed", "marginal"), report


@pytest.mark.parametrize("part", ["block", "t", "ell"])
def test_chosen_grip_holds_the_part_at_start_and_goal(part):
    """The grip is chosen so that the patch alone holds the part at rest at the start and
    the goal with the hold factor to spare: the hold margin there is 1 - 1/4.5."""
    from planner.mechanics.stable_push import StablePushModel

    meshes = {
        "block": trimesh.creation.box((0.08, 0.025, 0.04)),
        "t": xz_prism(t_polygon(), 0.025),
        "ell": xz_prism(
            sg.Polygon(
                [(0, 0), (0.06, 0), (0.06, 0.012), (0.012, 0.012), (0.012, 0.06), (0, 0.06)]
            ),
            0.02,
        ),
    }
    scenario = made(meshes[part], "obj", density=1200.0).scenario
    margins = StablePushModel(scenario).hold_margins(np.stack([scenario.start, scenario.goal]))
    assert margins.min() == pytest.approx(1 - 1 / 4.5, abs=0.02), margins


def test_finely_tessellated_flat_faces_give_the_same_profile():
    """A CAD export cuts flat faces into many triangles: the section then has many vertices
    on each straight edge, and the profile must still be the four corners."""
    box = trimesh.creation.box((0.1, 0.025, 0.025))
    fine = box.subdivide_to_size(0.002)
    assert len(fine.faces) > 2000
    coarse, dense = made(box, "obj", density=2700), made(fine, "obj", density=2700)
    assert dense.report.profile_vertices == 4 and not dense.report.warnings
    assert_profile(dense.scenario.spec.object.profile, coarse.scenario.spec.object.profile)
    assert dense.scenario.inertia == pytest.approx(coarse.scenario.inertia, rel=1e-9)
