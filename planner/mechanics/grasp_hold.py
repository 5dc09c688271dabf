"""Grasp-alone stability: does the finger patch hold the object at rest, with no pusher?

At pose q the object is at rest in the grasp and no pusher touches it (the goal, or a
switch-over where one pusher may leave before the next arrives). Gravity is the only other
wrench, so the patch must transmit

    w = -(gravity wrench about the patch centre) = (0, m g, -(c - p) x (0, -m g)),

(gripper frame, ``c`` the COM and ``p`` the patch centre, DESIGN.md §1 signs), and it can iff
``w`` lies inside the patch's friction limit surface (:mod:`planner.mechanics.limit_surface`).
The margin is a friction fraction, defined as the pushers' is (DESIGN.md §2). The gauge of
the wrench is linear in 1 / mu, so the friction the hold needs is ``gauge * mu``: the margin
is ``1 - gauge`` when it holds (0.15 means it still holds with 0.85 mu) and
``-(1 - 1 / gauge)`` when not (-1 when no friction would do). A bare ``2 mu F >= m g`` test misses
the torque: the limit surface couples them (a patch that carries the weight has less torque
to spare).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.mechanics.geometry import Array
from planner.mechanics.limit_surface import LimitSurface


@dataclass(frozen=True)
class GraspHold:
    """The answer for one pose: ``holds`` (gauge <= 1); ``margin`` (see the module
    docstring; negative when it does not hold); ``wrench`` (fx, fz, ty) N, N m, the
    friction wrench the patch must transmit about its centre (gripper frame) to balance
    gravity."""

    holds: bool
    margin: float
    wrench: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {
            "grasp_holds": self.holds,
            "hold_margin": self.margin,
            "hold_wrench": list(self.wrench),
        }


def hold_wrench(q: Array, com: Array, patch_center: Array, weight: float) -> Array:
    """(B, 3) friction wrench about the patch centre (gripper frame) that balances gravity
    (weight m g, N) at poses q (B, 3); ``com`` (2,) object frame, ``patch_center`` (2,)
    gripper frame."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    # COM in the gripper frame, relative to the patch centre.
    rx = c * com[0] + s * com[1] + q[:, 0] - patch_center[0]
    # Gravity (0, -m g) at r has ty = rz * 0 - rx * (-m g) = rx m g; the patch gives minus it.
    out = np.zeros((len(q), 3))
    out[:, 1] = weight
    out[:, 2] = -rx * weight
    return out


def hold_margin(
    surface: LimitSurface, q: Array, com: Array, patch_center: Array, weight: float
) -> Array:
    """(B,) friction fraction to spare holding the object at rest at poses q (B, 3), from
    the gauge of :func:`hold_wrench`: 1 for a weightless object, -1 with no friction."""
    return friction_margin(surface.gauge(hold_wrench(q, com, patch_center, weight)))


def friction_margin(gauge: Array) -> Array:
    """(...,) friction fraction to spare for gauges (...,): 1 - g if g <= 1, else
    -(1 - 1/g)."""
    g = np.asarray(gauge, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(g <= 1.0, 1.0 - g, -(1.0 - 1.0 / g))


def grasp_hold(
    surface: LimitSurface, q: Array, com: Array, patch_center: Array, weight: float
) -> GraspHold:
    """Can the patch alone hold the object at rest at pose q (3,)? With what margin?"""
    w = hold_wrench(q, com, patch_center, weight)
    margin = float(friction_margin(surface.gauge(w))[0])
    return GraspHold(margin >= 0.0, margin, tuple(float(v) for v in w[0]))


__all__ = ["GraspHold", "friction_margin", "grasp_hold", "hold_margin", "hold_wrench"]
