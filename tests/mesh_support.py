"""Meshes made with trimesh for the mesh tests: the built-ins' parts and some bad files.

Every part is a prism whose profile lies in the mesh's XZ plane and whose thickness runs
along the mesh's Y axis (``--grasp-axis y``), centred on its centre of mass unless moved.
"""

from __future__ import annotations

import numpy as np
import trimesh
from shapely import geometry as sg

T_FLANGE = (0.070, 0.015)
"""The built-in T (its notes): flange 70 x 15 mm on top of a 20 x 35 mm web."""
T_WEB = (0.020, 0.035)


def xz_prism(polygon: sg.Polygon, thickness: float) -> trimesh.Trimesh:
    """A shapely polygon in (x, z) extruded along Y over [-thickness/2, thickness/2]."""
    mesh = trimesh.creation.extrude_polygon(polygon, thickness)  # (x, y) along +z
    mesh.apply_translation([0.0, 0.0, -thickness / 2])
    turn = np.eye(4)
    turn[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # (x, y, z) -> (x, -z, y)
    mesh.apply_transform(turn)
    return mesh


def t_polygon(scale: float = 1.0) -> sg.Polygon:
    """The T with its area centroid at the origin: web below, flange above."""
    (lf, hf), (lw, hw) = T_FLANGE, T_WEB
    area_f, area_w = lf * hf, lw * hw
    # flange centre at z = +d_f, web centre at z = -d_w, centroid at 0
    d = hw / 2 + hf / 2
    d_f = d * area_w / (area_f + area_w)
    top = d_f + hf / 2
    joint = d_f - hf / 2
    bottom = joint - hw
    pts = [
        (-lw / 2, bottom),
        (lw / 2, bottom),
        (lw / 2, joint),
        (lf / 2, joint),
        (lf / 2, top),
        (-lf / 2, top),
        (-lf / 2, joint),
        (-lw / 2, joint),
    ]
    return sg.Polygon([(x * scale, z * scale) for x, z in pts])


def t_inertia(density: float, thickness: float) -> tuple[float, float]:
    """Closed-form mass and inertia about Y through the centroid of the T prism:
    two rectangles, each (m/12)(L^2 + H^2) about its own centre, moved by the parallel-axis
    theorem to the common centroid."""
    (lf, hf), (lw, hw) = T_FLANGE, T_WEB
    mf, mw = density * lf * hf * thickness, density * lw * hw * thickness
    d = hw / 2 + hf / 2
    d_f = d * mw / (mf + mw)
    d_w = d - d_f
    inertia = mf * (lf**2 + hf**2) / 12 + mf * d_f**2 + mw * (lw**2 + hw**2) / 12 + mw * d_w**2
    return mf + mw, inertia


def box_inertia(mass: float, length: float, height: float) -> float:
    """A rectangular prism about the axis through its centre along its thickness."""
    return mass * (length**2 + height**2) / 12


def stl(mesh: trimesh.Trimesh) -> bytes:
    return mesh.export(file_type="stl")


def obj(mesh: trimesh.Trimesh) -> bytes:
    """OBJ with 15 significant digits (STL and PLY store float32)."""
    return mesh.export(file_type="obj", digits=15).encode()


def open_box() -> trimesh.Trimesh:
    """A box with one triangle missing: not watertight."""
    mesh = trimesh.creation.box((0.06, 0.025, 0.03))
    return trimesh.Trimesh(mesh.vertices, mesh.faces[:-1], process=False)


def ring(outer=(0.06, 0.04), inner=(0.02, 0.01), thickness=0.02) -> trimesh.Trimesh:
    """A plate with a rectangular hole through it along Y."""
    (lo, ho), (li, hi) = outer, inner
    polygon = sg.box(-lo / 2, -ho / 2, lo / 2, ho / 2).difference(
        sg.box(-li / 2, -hi / 2, li / 2, hi / 2)
    )
    return xz_prism(polygon, thickness)


def normalised(profile) -> np.ndarray:
    """CCW vertex ring (N, 2) starting at its lowest-then-leftmost vertex."""
    p = np.asarray(profile, dtype=float)
    x, z = p[:, 0], p[:, 1]
    if 0.5 * np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z) < 0:
        p = p[::-1]
    start = min(range(len(p)), key=lambda i: (round(p[i, 1], 12), round(p[i, 0], 12)))
    return np.roll(p, -start, axis=0)
