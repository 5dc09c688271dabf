"""Small scenarios built in the tests (not the built-in assets), shared by the mechanics tests.

A box is the rectangle [-a, a] x [-b, b] in its object frame (origin at the centre, which is
the centre of mass), grasped by one finger patch at the gripper origin.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from planner.scenario import Scenario, parse_scenario

G = 9.81


def segment(name: str, p: tuple[float, float], q: tuple[float, float], mu: float, points=5):
    return {"name": name, "segment": [list(p), list(q)], "friction": mu, "points": points}


def point(name: str, p: tuple[float, float], mu: float):
    return {"name": name, "point": list(p), "friction": mu}


def box_doc(
    a: float = 0.05,
    b: float = 0.0125,
    mass: float = 0.202,
    grip: float = 9.0,
    mu_f: float = 0.5,
    radius: float = 0.006,
    rings: int = 2,
    pushers: list[dict] | None = None,
    time_step: float = 0.1,
    model: str = "disc",
    **extra,
) -> dict:
    """A box scenario document; ``pushers`` default to full left, right and bottom sides.

    These boxes test pushes, where a pusher is there: the grasp need not hold the object
    alone (``planner.hold_margin`` null, no clearance) unless ``planner`` says so."""
    if pushers is None:
        pushers = [
            segment("left", (-a, -b), (-a, b), 0.6),
            segment("right", (a, -b), (a, b), 0.6),
            segment("bottom", (-a, -b), (a, -b), 0.6),
        ]
    doc = {
        "name": "test-box",
        "object": {
            "profile": [[-a, -b], [a, -b], [a, b], [-a, b]],
            "thickness": 0.025,
            "mass": mass,
        },
        "fingers": {
            "center": [0.0, 0.0],
            "radius": radius,
            "grip_force": grip,
            "friction": mu_f,
            "rings": rings,
            "model": model,
        },
        "pushers": pushers,
        "start": [0.0, 0.0, 0.0],
        "goal": [0.0, 0.0, 0.0],
        "time_step": time_step,
        "planner": {"hold_margin": None, "grasp_clearance": 0.0},
    }
    doc.update(extra)
    return doc


def box(**kw) -> Scenario:
    return parse_scenario(box_doc(**kw))


def rot(phi: float) -> np.ndarray:
    """R(phi) = [[cos, sin], [-sin, cos]] (DESIGN.md §1), written out here on purpose."""
    return np.array([[math.cos(phi), math.sin(phi)], [-math.sin(phi), math.cos(phi)]])


def map_points(doc: dict, fn) -> dict:
    """A copy of the document with every object-frame point (profile, com, pushers) mapped
    by ``fn`` (2,) -> (2,)."""
    out = copy.deepcopy(doc)
    obj = out["object"]
    obj["profile"] = [list(map(float, fn(np.asarray(p)))) for p in obj["profile"]]
    if obj.get("com") is not None:
        obj["com"] = list(map(float, fn(np.asarray(obj["com"]))))
    for p in out["pushers"]:
        if "segment" in p:
            p["segment"] = [list(map(float, fn(np.asarray(e)))) for e in p["segment"]]
        else:
            p["point"] = list(map(float, fn(np.asarray(p["point"]))))
    return out


def motion_wrench_by_hand(
    scenario: Scenario, points: np.ndarray, q, dq
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 8's left side written directly from DESIGN.md §2, one point at a time.

    Returns the unscaled wrench (fx, fz, ty) in the object frame about the COM, the
    sticking mask (n,), and the sticking points' offsets from the COM (object frame).
    """
    spec = scenario.spec
    h = spec.time_step
    x, z, th = (float(v) for v in q)
    v = np.array(dq[:2], dtype=float) / h
    w = float(dq[2]) / h
    r = rot(th)
    com_g = r @ scenario.com + np.array([x, z])
    # COM velocity: the twist about the origin (x, z) carried to the COM.
    dc = com_g - np.array([x, z])
    v_com = np.array([v[0] + w * dc[1], v[1] - w * dc[0]])
    n = len(points)
    normal = 2.0 * spec.fingers.grip_force / n
    mu = spec.fingers.friction
    scale = math.hypot(*v_com) + scenario.rho * abs(w)
    force = np.zeros(2)
    torque = 0.0
    sticking = np.zeros(n, dtype=bool)
    for i, p in enumerate(points):
        d = p - np.array([x, z])
        u = np.array([v[0] + w * d[1], v[1] - w * d[0]])
        speed = math.hypot(*u)
        if speed <= spec.stick_tolerance * scale:
            sticking[i] = True
            continue
        f = -mu * normal * u / speed
        rc = p - com_g
        force += f
        torque += rc[1] * f[0] - rc[0] * f[1]
    m = scenario.mass
    force += np.array([0.0, -m * spec.gravity]) - m * v_com / h
    torque -= scenario.inertia * w / h
    f_obj = r.T @ force
    offsets = (points[sticking] - com_g) @ r  # rows r.T @ d
    return np.array([f_obj[0], f_obj[1], torque]), sticking, offsets
