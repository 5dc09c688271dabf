"""Planar geometry in the grasp (XZ) plane.

Conventions (DESIGN.md §1): points are ``(x, z)``; a pose ``q = (x, z, theta)`` takes
object-frame points to the gripper frame with ``R(theta) = [[cos, sin], [-sin, cos]]``
(a right-handed rotation about +Y) followed by the translation ``(x, z)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def sphere_points(n: int) -> Array:
    """(n, 3) unit vectors spread evenly over the sphere (Fibonacci lattice): directions
    of motion (dx, dz, rho dtheta) in the planner's metric, for probing all of them."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def rotation(theta: float) -> Array:
    """(2, 2) matrix taking object-frame (x, z) to gripper-frame (x, z)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s], [-s, c]])


def to_gripper(q: Array, points: Array) -> Array:
    """Object-frame points (N, 2) to gripper-frame points (N, 2) at pose q = (x, z, theta)."""
    return points @ rotation(q[2]).T + q[:2]


def to_gripper_along(poses: Array, points: Array) -> Array:
    """Object-frame points (K, 2) to gripper-frame points (N, K, 2) at each of the poses
    (N, 3): :func:`to_gripper` for a whole path at once."""
    poses = np.asarray(poses, dtype=float)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    px, pz = points[:, 0], points[:, 1]
    return np.stack([c * px + s * pz + poses[:, :1], -s * px + c * pz + poses[:, 1:2]], axis=-1)


def to_object(q: Array, points: Array) -> Array:
    """Gripper-frame points (N, 2) to object-frame points (N, 2) at pose q."""
    return (points - q[:2]) @ rotation(q[2])


def cross2(a: Array, b: Array) -> Array:
    """Y component of r x f for planar r = (rx, rz), f = (fx, fz): rz*fx - rx*fz."""
    return a[..., 1] * b[..., 0] - a[..., 0] * b[..., 1]


def signed_area(profile: Array) -> float:
    """Shoelace area in the (x, z) plane; positive when the vertices run counter-clockwise
    seen with X to the right and Z up."""
    x, z = profile[:, 0], profile[:, 1]
    return 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))


def counter_clockwise(profile: Array) -> Array:
    """The same polygon with counter-clockwise vertex order (interior on the left of edges)."""
    return profile if signed_area(profile) > 0 else profile[::-1].copy()


def centroid(profile: Array) -> Array:
    """Area centroid (2,) of a simple polygon."""
    p = counter_clockwise(profile)
    x, z = p[:, 0], p[:, 1]
    xn, zn = np.roll(x, -1), np.roll(z, -1)
    c = x * zn - xn * z
    a = 0.5 * c.sum()
    return np.array([((x + xn) * c).sum(), ((z + zn) * c).sum()]) / (6.0 * a)


def polar_moment(profile: Array, about: Array) -> float:
    """Second moment of area about the Y axis through ``about``: integral of r^2 dA."""
    p = counter_clockwise(profile) - about
    x, z = p[:, 0], p[:, 1]
    xn, zn = np.roll(x, -1), np.roll(z, -1)
    c = x * zn - xn * z
    ixx = (c * (z * z + z * zn + zn * zn)).sum() / 12.0
    izz = (c * (x * x + x * xn + xn * xn)).sum() / 12.0
    return float(ixx + izz)


def is_simple(profile: Array) -> bool:
    """True when no two non-adjacent edges of the closed polygon meet (GEOS, through
    shapely: O(n log n), where the pairwise test was quadratic in pure Python)."""
    import shapely

    n = len(profile)
    if n < 3 or abs(signed_area(profile)) < 1e-15:
        return False
    return bool(shapely.LinearRing(profile).is_simple)


def edge_of(profile: Array, p: Array, q: Array | None = None, tol: float = 1e-9) -> int | None:
    """Index i of the edge (profile[i], profile[i+1]) that contains point p (and q, if given),
    or None. The tolerance is a distance in metres."""
    a = np.asarray(profile, dtype=float)
    e = np.roll(a, -1, axis=0) - a
    length = np.hypot(e[:, 0], e[:, 1])
    u = e / length[:, None]
    on = np.ones(len(a), dtype=bool)
    for r in (p,) if q is None else (p, q):
        d = np.asarray(r, dtype=float) - a
        s = (d * u).sum(axis=1)
        off = np.abs(cross2(u, d))
        on &= (off <= tol) & (s >= -tol) & (s <= length + tol)
    hits = np.flatnonzero(on)
    return int(hits[0]) if len(hits) else None


def inward_normal(profile_ccw: Array, edge: int) -> tuple[Array, Array]:
    """Unit tangent (along the edge) and inward normal of edge ``edge`` of a CCW polygon."""
    a = profile_ccw[edge]
    b = profile_ccw[(edge + 1) % len(profile_ccw)]
    t = (b - a) / np.hypot(*(b - a))
    return t, np.array([-t[1], t[0]])


class Polygon:
    """A polygon with its edge arrays precomputed: membership (even-odd rule) and clearance
    (distance to the boundary) for batches of points, as the planner's inner loop needs."""

    def __init__(self, vertices: Array):
        self.a = np.asarray(vertices, dtype=float)
        self.b = np.roll(self.a, -1, axis=0)
        self.e = self.b - self.a
        self.e_len2 = (self.e * self.e).sum(-1)
        self._dz = self.b[:, 1] - self.a[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            self._slope = np.where(self._dz != 0, self.e[:, 0] / self._dz, 0.0)

    def contains(self, points: Array) -> NDArray[np.bool_]:
        """Even-odd membership of points (B, 2)."""
        z = points[:, 1:2]
        straddle = (self.a[:, 1] > z) != (self.b[:, 1] > z)
        x_cross = self.a[:, 0] + (z - self.a[:, 1]) * self._slope
        return (np.count_nonzero(straddle & (points[:, 0:1] < x_cross), axis=1) % 2) == 1

    def clearance(self, points: Array) -> Array:
        """Distance (B,) from points (B, 2) to the boundary."""
        px = points[:, 0:1] - self.a[:, 0]
        pz = points[:, 1:2] - self.a[:, 1]
        t = np.clip((px * self.e[:, 0] + pz * self.e[:, 1]) / self.e_len2, 0.0, 1.0)
        dx = px - t * self.e[:, 0]
        dz = pz - t * self.e[:, 1]
        return np.sqrt((dx * dx + dz * dz).min(axis=1))
