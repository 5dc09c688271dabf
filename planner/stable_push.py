"""The stable-push check (paper §IV-C to §IV-E, eq. 8 and 9).

A candidate push moves the object by ``dq`` in one quasi-dynamic step of length ``h`` from
rest. Finger points slide or stick according to their velocity; the sliding ones, gravity
and the inertia term give the *motion wrench* ``W``; the push is stable with a pusher iff
``-(W + s)`` lies in the pusher's generalized friction cone for some wrench ``s`` the
sticking finger points can provide (``s = 0`` when all slide).

All wrenches returned are ``(fx, fz, ty)`` in the object frame about the centre of mass, SI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from planner import geometry
from planner.contacts import (
    FingerContacts,
    PusherContacts,
    finger_contacts,
    pusher_contacts,
)
from planner.friction_cone import (
    EQUALITY_TOLERANCE,
    FACE_TOLERANCE,
    WrenchCone,
    friction_polygon,
    generalized_friction_cone,
    point_cone_rays,
    sticking_wrench_vertices,
)
from planner.geometry import Array
from planner.scenario import Scenario

# Relative residual under which the NNLS feasibility problem counts as solved exactly.
_FEASIBLE_RESIDUAL = 1e-9
# Friction values searched when measuring how much friction a push needs.
_MAX_FRICTION = 10.0


@dataclass(frozen=True)
class PusherVerdict:
    name: str
    stable: bool
    margin: float
    """Friction fraction to spare: 1 - mu_needed/mu when stable (0 at the boundary, 1 if no
    friction is needed); -(1 - mu/mu_needed) when not (-1 if no friction would do)."""
    wrench: tuple[float, float, float] | None
    """A pusher wrench that balances the push (None when not stable)."""


@dataclass(frozen=True)
class PushCheck:
    """The answer for one pose q and motion dq."""

    stable: bool
    pushers: list[PusherVerdict]
    motion_wrench: tuple[float, float, float]
    finger_points: Array
    """(n, 2) finger points in the gripper frame."""
    sticking: Array
    """(n,) bool, True where the finger point sticks."""
    slip_velocity: Array
    """(n, 2) object velocity relative to the finger at each point, gripper frame, m/s."""

    def to_dict(self) -> dict:
        return {
            "stable": self.stable,
            "pushers": [
                {
                    "name": v.name,
                    "stable": v.stable,
                    "margin": v.margin,
                    "wrench": list(v.wrench) if v.wrench is not None else None,
                }
                for v in self.pushers
            ],
            "motion_wrench": list(self.motion_wrench),
            "fingers": {
                "points": self.finger_points.tolist(),
                "modes": ["stick" if s else "slide" for s in self.sticking],
                "sticking": int(self.sticking.sum()),
                "sliding": int((~self.sticking).sum()),
            },
        }


@dataclass(frozen=True)
class MotionWrench:
    """Eq. 8's left side for a batch of B motions."""

    wrench: Array
    """(B, 3) scaled motion wrench (fx, fz, ty / rho), object frame."""
    sticking: Array
    """(B, n) bool."""
    offsets: Array
    """(B, n, 2) finger points relative to the COM, object frame."""
    slip: Array
    """(B, n, 2) relative velocity of the object at each finger point, gripper frame."""


class StablePushModel:
    """Everything the check needs that does not change while pushers stick, built once per
    scenario: the finger points, and each pusher's generalized friction cone."""

    def __init__(self, scenario: Scenario, margin: float = 0.0):
        spec = scenario.spec
        self.scenario = scenario
        self.rho = scenario.rho
        self.h = spec.time_step
        self.mass = scenario.mass
        self.inertia = scenario.inertia
        self.com = scenario.com
        self.weight = scenario.mass * spec.gravity
        self.stick_tolerance = spec.stick_tolerance
        self.fingers: FingerContacts = finger_contacts(spec.fingers)
        self.pushers: list[PusherContacts] = [
            pusher_contacts(p, scenario.profile) for p in spec.pushers
        ]
        self.names = [p.name for p in self.pushers]
        self.polygon = friction_polygon(spec.facets)
        self.margin = margin
        self.cones: list[WrenchCone] = [self.cone(p, p.friction) for p in self.pushers]
        # The cones the planner tests against: friction reduced by the robustness margin.
        self.robust_cones: list[WrenchCone] = (
            self.cones
            if margin == 0.0
            else [self.cone(p, p.friction * (1.0 - margin)) for p in self.pushers]
        )
        self._stack(self.robust_cones)

    def cone(self, pusher: PusherContacts, friction: float) -> WrenchCone:
        return generalized_friction_cone(point_cone_rays(pusher, self.com, self.rho, friction))

    def _stack(self, cones: list[WrenchCone]) -> None:
        # One matrix for all pushers' faces and equalities, so that the all-sliding test
        # of every pusher is a single matrix product.
        self._faces = np.concatenate([c.faces for c in cones])
        counts = [len(c.faces) for c in cones]
        if min(counts) == 0:
            raise ValueError("every pusher cone needs at least one face")
        self._face_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        self._eqs = np.concatenate([c.equalities for c in cones]).reshape(-1, 3)
        self._eq_owner = np.concatenate(
            [np.full(len(c.equalities), i) for i, c in enumerate(cones)]
        ).astype(int)

    # ---------------------------------------------------------------- motion wrench

    def motion_wrench(self, q: Array, dq: Array) -> MotionWrench:
        """Motion wrenches for poses q (B, 3) and motions dq (B, 3)."""
        q = np.atleast_2d(q)
        dq = np.atleast_2d(dq)
        h = self.h
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        pts = self.fingers.points  # (n, 2), gripper frame
        # COM in the gripper frame: R(theta) com + (x, z)
        cx = c * self.com[0] + s * self.com[1] + q[:, 0]
        cz = -s * self.com[0] + c * self.com[1] + q[:, 1]
        v = dq[:, :2] / h
        w = dq[:, 2] / h
        # Velocity of the object's material at each finger point (twist about the origin).
        rx = pts[None, :, 0] - q[:, None, 0]
        rz = pts[None, :, 1] - q[:, None, 1]
        ux = v[:, None, 0] + w[:, None] * rz
        uz = v[:, None, 1] - w[:, None] * rx
        speed = np.sqrt(ux * ux + uz * uz)
        vcx = v[:, 0] + w * (cz - q[:, 1])
        vcz = v[:, 1] - w * (cx - q[:, 0])
        scale = np.sqrt(vcx * vcx + vcz * vcz) + self.rho * np.abs(w)
        sticking = speed <= self.stick_tolerance * scale[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(sticking, 0.0, -self.fingers.friction * self.fingers.normal_force / speed)
        fx = k * ux
        fz = k * uz
        dx = pts[None, :, 0] - cx[:, None]
        dz = pts[None, :, 1] - cz[:, None]
        # Sliding friction + gravity - M a, gripper frame, about the COM.
        gx = fx.sum(1) - self.mass * vcx / h
        gz = fz.sum(1) - self.weight - self.mass * vcz / h
        ty = (dz * fx - dx * fz).sum(1) - self.inertia * w / h
        # Forces into the object frame with R(theta)^T.
        wrench = np.stack([c * gx - s * gz, s * gx + c * gz, ty / self.rho], axis=1)
        offsets = np.stack(
            [c[:, None] * dx - s[:, None] * dz, s[:, None] * dx + c[:, None] * dz], -1
        )
        return MotionWrench(wrench, sticking, offsets, np.stack([ux, uz], axis=-1))

    # ---------------------------------------------------------------- feasibility

    def _all_sliding_stable(self, required: Array) -> Array:
        """(B, P) stable flags for required pusher wrenches (B, 3) = -W, no sticking."""
        tol = FACE_TOLERANCE * np.linalg.norm(required, axis=1, keepdims=True)
        # Faces are stored pusher after pusher: the worst face of each is one reduceat.
        worst = np.maximum.reduceat(required @ self._faces.T, self._face_start, axis=1)
        ok = worst <= tol
        if len(self._eqs):
            off = np.abs(required @ self._eqs.T)
            for col, i in enumerate(self._eq_owner):
                ok[:, i] &= off[:, col] <= EQUALITY_TOLERANCE * tol[:, 0]
        return ok

    def _sticking_feasible(
        self, required: Array, vertices: Array, rays: Array
    ) -> tuple[bool, Array | None]:
        """Is ``required - s`` in cone(rays) for some s in the Minkowski sum of the sticking
        polygons? Solved as non-negative least squares:
        ``rays @ lam + sum_j V_j @ alpha_j = required``, ``sum alpha_j + slack_j = 1``.
        Returns the verdict and the pusher wrench (scaled) that does it."""
        n_s, n_f, _ = vertices.shape
        n_r = len(rays)
        cols = n_r + n_s * n_f + n_s
        a = np.zeros((3 + n_s, cols))
        a[:3, :n_r] = rays.T
        a[:3, n_r : n_r + n_s * n_f] = vertices.reshape(-1, 3).T
        weight = max(float(np.linalg.norm(required)), 1.0)
        for j in range(n_s):
            a[3 + j, n_r + j * n_f : n_r + (j + 1) * n_f] = weight
            a[3 + j, n_r + n_s * n_f + j] = weight
        b = np.concatenate([required, np.full(n_s, weight)])
        x, residual = nnls(a, b, maxiter=50 * cols)
        ok = residual <= _FEASIBLE_RESIDUAL * weight * 10
        return bool(ok), rays.T @ x[:n_r]

    def feasible_pushers(self, q: Array, dq: Array) -> Array:
        """(B, P) flags: is the motion dq from q a stable push with pusher p (using the
        robust cones when a margin is set)? Accepts a single (3,) pair or a batch."""
        mw = self.motion_wrench(q, dq)
        required = -mw.wrench
        ok = self._all_sliding_stable(required)
        for b in np.flatnonzero(mw.sticking.any(axis=1)):
            verts = self._sticking_vertices(mw, b)
            for i, cone in enumerate(self.robust_cones):
                ok[b, i] = self._sticking_feasible(required[b], verts, cone.rays)[0]
        return ok

    def _sticking_vertices(self, mw: MotionWrench, b: int) -> Array:
        mask = mw.sticking[b]
        offsets = mw.offsets[b][mask]
        limit = np.full(len(offsets), self.fingers.friction * self.fingers.normal_force)
        return sticking_wrench_vertices(offsets, limit, self.polygon, self.rho)

    # ---------------------------------------------------------------- full answer

    def check(self, q: Array, dq: Array) -> PushCheck:
        """The full answer for one pose and motion with the scenario's friction: per pusher
        the verdict, the friction margin and a witness wrench; the finger modes."""
        mw = self.motion_wrench(np.asarray(q, dtype=float), np.asarray(dq, dtype=float))
        required = -mw.wrench[0]
        sticking = mw.sticking[0]
        verts = self._sticking_vertices(mw, 0)
        verdicts = []
        for i, pusher in enumerate(self.pushers):
            if sticking.any():
                stable, witness = self._sticking_feasible(required, verts, self.cones[i].rays)
            else:
                stable = self.cones[i].contains(required)
                witness = required
            wrench = (
                (float(witness[0]), float(witness[1]), float(witness[2] * self.rho))
                if stable
                else None
            )
            margin = self._friction_margin(required, verts, pusher)
            verdicts.append(PusherVerdict(pusher.name, stable, margin, wrench))
        w = mw.wrench[0]
        return PushCheck(
            stable=any(v.stable for v in verdicts),
            pushers=verdicts,
            motion_wrench=(float(w[0]), float(w[1]), float(w[2] * self.rho)),
            finger_points=self.fingers.points.copy(),
            sticking=sticking.copy(),
            slip_velocity=mw.slip[0].copy(),
        )

    def _friction_margin(self, required: Array, verts: Array, pusher: PusherContacts) -> float:
        """Friction fraction to spare (see :class:`PusherVerdict`), by bisection on mu;
        feasibility is monotone in the pusher's friction."""

        def feasible(mu: float) -> bool:
            rays = point_cone_rays(pusher, self.com, self.rho, mu)
            return self._sticking_feasible(required, verts, rays)[0]

        if not feasible(_MAX_FRICTION):
            return -1.0
        needed = 0.0
        if not feasible(0.0):
            lo, hi = 0.0, _MAX_FRICTION
            while hi - lo > 1e-6 * max(hi, 1e-3):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
            needed = hi
        mu = pusher.friction
        if needed <= mu:
            return 1.0 if mu == 0 else 1.0 - needed / mu
        return -(1.0 - mu / needed)


def check_push(scenario: Scenario, q, dq) -> PushCheck:
    """One-off check of the motion dq from pose q (builds the model each call)."""
    return StablePushModel(scenario).check(np.asarray(q, float), np.asarray(dq, float))


__all__ = ["PushCheck", "PusherVerdict", "StablePushModel", "check_push", "geometry"]
