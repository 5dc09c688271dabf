"""Contact discretisation (paper §IV-A, Fig. 2): patches and lines become point contacts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner.mechanics import geometry
from planner.mechanics.geometry import Array

if TYPE_CHECKING:  # the scenario imports the mechanics, not the other way round
    from planner.scenario import FingerSpec, PusherSpec


@dataclass(frozen=True)
class FingerContacts:
    """The finger patch as XZ point contacts, fixed in the gripper frame.

    ``points`` (n, 2) gripper frame, m. Both pads project onto the same patch, so each XZ
    point carries the normal force of two constituent contacts: ``normal_force`` =
    2 * grip_force / n (uniform pressure).
    """

    points: Array
    normal_force: float
    friction: float

    @property
    def count(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class PusherContacts:
    """A pusher as point contacts fixed in the object frame.

    ``points`` (k, 2), ``normals`` (k, 2) inward unit normals, ``tangents`` (k, 2) unit
    tangents, all in the object frame.
    """

    name: str
    points: Array
    normals: Array
    tangents: Array
    friction: float


def disc_points(center: Array, radius: float, rings: int) -> Array:
    """A centre point plus ``rings`` rings of 6k points (ring k), placed so that every point
    stands for the same area of the disc: uniform pressure gives the right torsional
    friction, and the centre point is there to stick when the patch pivots about it."""
    n_total = 1 + 3 * rings * (rings + 1)
    pts = [np.zeros(2)]
    inner = 1.0
    for k in range(1, rings + 1):
        outer = 1 + 3 * k * (k + 1)
        # Median-area radius of the annulus that holds this ring's 6k points.
        r = radius * np.sqrt(0.5 * (inner + outer) / n_total)
        phase = 0.5 * (k % 2) * (2 * np.pi / (6 * k))
        ang = phase + 2 * np.pi * np.arange(6 * k) / (6 * k)
        pts.extend(np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1))
        inner = outer
    return np.asarray(pts) + center


def finger_contacts(spec: FingerSpec) -> FingerContacts:
    pts = disc_points(np.asarray(spec.center, dtype=float), spec.radius, spec.rings)
    return FingerContacts(pts, 2.0 * spec.grip_force / len(pts), spec.friction)


def pusher_contacts(spec: PusherSpec, profile_ccw: Array) -> PusherContacts:
    if spec.segment is not None:
        a, b = (np.asarray(p, dtype=float) for p in spec.segment)
        edge = geometry.edge_of(profile_ccw, a, b, tol=1e-6)
        s = np.linspace(0.0, 1.0, spec.points)[:, None]
        pts = a + s * (b - a)
    else:
        pts = np.asarray([spec.point], dtype=float)
        edge = geometry.edge_of(profile_ccw, pts[0], tol=1e-6)
    if edge is None:
        raise ValueError(f"pusher {spec.name!r} is not on the profile's boundary")
    t, n = geometry.inward_normal(profile_ccw, edge)
    k = len(pts)
    return PusherContacts(spec.name, pts, np.tile(n, (k, 1)), np.tile(t, (k, 1)), spec.friction)
