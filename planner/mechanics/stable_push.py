"""The stable-push check (paper §IV-C to §IV-E, eq. 8 and 9).

A candidate push moves the object by ``dq`` in one quasi-dynamic step of length ``h`` from
rest. Finger points slide or stick according to their velocity; the sliding ones, gravity
and the inertia term give the *motion wrench* ``W``; the push is stable with a pusher iff
``-(W + s)`` lies in the pusher's generalized friction cone for some wrench ``s`` the
sticking finger points can provide (``s = 0`` when all slide).

All wrenches returned are ``(fx, fz, ty)`` in the object frame about the centre of mass, SI.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner.mechanics import geometry
from planner.mechanics.contacts import (
    FingerContacts,
    PusherContacts,
    finger_contacts,
    pusher_contacts,
)
from planner.mechanics.friction_cone import (
    EQUALITY_TOLERANCE,
    FACE_TOLERANCE,
    SEPARATING_TEST_MAX_POINTS,
    WrenchCone,
    friction_polygon,
    generalized_friction_cone,
    meets_sticking_set,
    point_cone_rays,
    separated,
    sticking_lp,
    sticking_witness,
    sticking_wrench_vertices,
)
from planner.mechanics.geometry import Array
from planner.mechanics.grasp_hold import GraspHold, grasp_hold, hold_margin
from planner.mechanics.limit_surface import (
    TORQUE_FACTOR,
    LimitSurface,
    disc_curve,
    patch_limit_surface,
)

if TYPE_CHECKING:  # the scenario imports the mechanics, not the other way round
    from planner.scenario import Scenario

# Friction values searched when measuring how much friction a push needs.
_MAX_FRICTION = 10.0
# Batches of at most this many motions on the continuous patch are checked one by one
# (measured: 6 us a motion against 65 us a batch call).
_ONE_BY_ONE = 8
# A push must push: moving with the planned motion, the pusher must advance into the
# object (along its inward normal) by at least this fraction of the step (metric) at one
# of its points at least, or a resting object held by the grasp is also a solution of the
# contact problem, and the one a push that starts from rest (unloaded pusher) produces
# (see :meth:`StablePushModel.approach`). Any positive speed excludes the resting
# solution; the 1e-9 is numerical: a motion exactly along the pusher's face (a point
# pusher under a pivot) is no push in whatever frame the profile is written.
MIN_APPROACH = 1e-9


@dataclass(frozen=True)
class PusherVerdict:
    name: str
    stable: bool
    margin: float
    """Friction fraction to spare: 1 - mu_needed/mu when stable (0 at the boundary, 1 if no
    friction is needed); -(1 - mu/mu_needed) when not (-1 if no friction would do)."""
    wrench: tuple[float, float, float] | None
    """A pusher wrench in its friction cone that balances the push (None when none)."""
    approach: float = 1.0
    """How fast the pusher, moving with the object, advances into it along its inward
    normal at its most advancing point, per unit of the step (metric): where the grasp
    alone holds the object at rest, a push needs more than ``MIN_APPROACH`` (a pusher that
    only slides along or leaves a resting object does not set it moving, whatever its
    friction); 1 for a zero motion."""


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
    hold: GraspHold
    """Does the grasp alone hold the object at rest at q (no pusher)?"""

    def to_dict(self) -> dict:
        return {
            "stable": self.stable,
            "grasp_holds": self.hold.holds,
            "hold_margin": self.hold.margin,
            "pushers": [
                {
                    "name": v.name,
                    "stable": v.stable,
                    "margin": v.margin,
                    "wrench": list(v.wrench) if v.wrench is not None else None,
                    "approach": v.approach,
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
    theta: Array
    """(B,) the object's orientation in the gripper frame (rad)."""


class StablePushModel:
    """Everything the check needs that does not change while pushers stick, built once per
    scenario: the finger points, and each pusher's generalized friction cone."""

    def __init__(self, scenario: Scenario, margin: float = 0.0, must_push: bool = True):
        spec = scenario.spec
        self.must_push = must_push
        """Demand that a push pushes where the grasp could hold the object at rest
        (:meth:`approach`); False gives the paper's check (eq. 8 and 9) alone."""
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
        self._prepare_approach()
        self.polygon = friction_polygon(spec.facets)
        self.patch_center = np.asarray(spec.fingers.center, dtype=float)
        self.patch_model = spec.fingers.model
        # 'disc' / 'ellipsoid': the patch slides as a whole on its limit surface for any
        # motion (no point carries a finite share of the grip); 'points': the paper's
        # discretisation, whose points may stick one by one.
        self.continuous = self.patch_model != "points"
        # The patch at rest (grasp hold): the exact disc unless the ellipsoid is chosen.
        self.surface: LimitSurface = patch_limit_surface(
            spec.fingers.radius,
            spec.fingers.grip_force,
            spec.fingers.friction,
            "ellipsoid" if self.patch_model == "ellipsoid" else "disc",
        )
        self.motion_surface = self.surface
        self.margin = margin
        self.cones: list[WrenchCone] = [self.cone(p, p.friction) for p in self.pushers]
        # The cones the planner tests against: friction reduced by the robustness margin.
        self.robust_cones: list[WrenchCone] = (
            self.cones
            if margin == 0.0
            else [self.cone(p, p.friction * (1.0 - margin)) for p in self.pushers]
        )
        self._stack(self.robust_cones)
        self._prepare_single()

    def _prepare_approach(self) -> None:
        """Per pusher its end points (a segment's two, a point pusher's one): the speed at
        which a point p (object frame) of the object advances along the inward normal n
        (object frame) for a twist (v, w) of the object about its origin (v in the
        gripper frame) is n . R(theta)^T v + w (n_x p_z - n_z p_x), linear along the
        pusher, so its largest value is at an end. Rows ``(n_x, n_z, n_x p_z - n_z p_x)``
        (E, 3), pusher after pusher."""
        rows, owner = [], []
        for i, p in enumerate(self.pushers):
            ends = p.points[[0, -1]] if len(p.points) > 1 else p.points
            n = p.normals[0]
            for e in ends:
                rows.append((n[0], n[1], n[0] * e[1] - n[1] * e[0]))
                owner.append(i)
        self.approach_rows = np.asarray(rows, dtype=float)
        self.end_owner = np.asarray(owner, dtype=int)
        self._end_start = np.searchsorted(self.end_owner, np.arange(len(self.pushers)))
        self._approach_one = list(zip(map(tuple, self.approach_rows.tolist()), owner, strict=True))

    def approach(self, q: Array, dq: Array) -> Array:
        """(B, P) for poses q (B, 3) and motions dq (B, 3): the largest speed, per unit
        of the step (metric, ``|(dx, dz, rho dtheta)|``), at which each pusher, moving
        with the object, advances into it along its inward normal (at an end of a
        segment; 1 for a zero motion).

        Why a push needs this to be positive: at its start the object rests in the grasp
        and the pusher carries no load. If no point of the pusher advances into the
        object (each moves away from it or slides along it), the object staying at rest,
        held by the grasp, with the pusher leaving it, satisfies every contact condition,
        and it is what happens: nothing presses the pusher on, so its friction has no
        normal force to work with, however well the wrench of the motion would sit in its
        cone once it were loaded. (MuJoCo shows it: a T-shape plan's first push, a turn
        that carried the bottom pusher along the web and off it, left the object where it
        was while the pusher slid 0.4 mm, with 16% friction to spare in the model.)
        Where the grasp alone cannot hold the object, resting is no solution and the
        condition does not apply: lowering an object too heavy for the grip onto the
        bottom pusher is a push (:meth:`feasible_pushers`)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        dq = np.atleast_2d(np.asarray(dq, dtype=float))
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        vx = c * dq[:, 0] - s * dq[:, 1]  # R(theta)^T v: the origin's motion, object frame
        vz = s * dq[:, 0] + c * dq[:, 1]
        speed = np.stack([vx, vz, dq[:, 2]], axis=1) @ self.approach_rows.T  # (B, E)
        most = np.maximum.reduceat(speed, self._end_start, axis=1)
        size = np.sqrt(dq[:, 0] ** 2 + dq[:, 1] ** 2 + (self.rho * dq[:, 2]) ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = most / size[:, None]
        return np.where(size[:, None] > 0.0, out, 1.0)

    def _pushes(self, q: Array, dq: Array) -> Array:
        """(B, P) does each pusher push (:meth:`approach` above ``MIN_APPROACH``)? One
        motion on Python floats (the planner's hot path, see :meth:`_feasible_one`)."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        if q.size != 3 or dq.size != 3:
            return self.approach(q, dq) > MIN_APPROACH
        theta = float(q.reshape(3)[2])
        dx, dz, dt = dq.reshape(3).tolist()
        size = math.sqrt(dx * dx + dz * dz + (self.rho * dt) ** 2)
        out = np.zeros((1, len(self.pushers)), dtype=bool)
        if size == 0.0:
            out[:] = True
            return out
        c, s = math.cos(theta), math.sin(theta)
        vx, vz = c * dx - s * dz, s * dx + c * dz
        least = MIN_APPROACH * size
        for (nx, nz, lever), i in self._approach_one:
            if nx * vx + nz * vz + lever * dt > least:
                out[0, i] = True
        return out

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
        # Faces then equalities: one product gives both for a single wrench.
        self._planes = np.concatenate([self._faces, self._eqs])

    def _prepare_single(self) -> None:
        """Arrays for the one-motion fast path (:meth:`_feasible_one`).

        For a twist ``(v, w)`` about the pose's origin ``o``, the material velocity at a
        finger point p is ``u = a + w * J p`` with ``J p = (pz, -px)`` and
        ``a = (vx - w oz, vz + w ox)``, so per point everything is a linear function of
        the columns ``[(Jp)x, (Jp)z, |p|^2, 1]`` (n, 4) of ``_basis``: the squared speed
        ``|u|^2 = |a|^2 + 2 w a.Jp + w^2 |p|^2``, and with per-point weights ``k`` the
        summed friction ``sum k u`` and its torque ``sum k Jp.u`` about the gripper
        origin. One product ``k @ _basis`` then gives the whole finger wrench.
        """
        p = self.fingers.points
        self._basis = np.column_stack([p[:, 1], -p[:, 0], (p * p).sum(axis=1), np.ones(len(p))])
        self._slide_force = self.fingers.friction * self.fingers.normal_force
        curve = disc_curve()
        self._curve_force = curve.force.tolist()
        self._curve_torque = curve.torque.tolist()
        self._beta_step = float(curve.beta[1])
        self._tol = FACE_TOLERANCE
        self._eq_tol = EQUALITY_TOLERANCE * FACE_TOLERANCE
        self._n_faces = len(self._faces)
        self._com = tuple(self.com.tolist())
        self._patch_x = float(self.patch_center[0])
        self._curve_psi = curve.psi.tolist()
        self._curve_radius = curve.radius.tolist()
        # Per pusher its robust cone's faces and equalities as rows of floats.
        self._cone_rows = [
            (
                [tuple(f) for f in c.faces.tolist()],
                [tuple(e) for e in np.reshape(c.equalities, (-1, 3)).tolist()],
            )
            for c in self.robust_cones
        ]

    # ---------------------------------------------------------------- motion wrench

    def motion_wrench(self, q: Array, dq: Array) -> MotionWrench:
        """Motion wrenches for poses q (B, 3) and motions dq (B, 3)."""
        q = np.atleast_2d(q)
        dq = np.atleast_2d(dq)
        c, s, cx, cz, v, w, vcx, vcz = self._com_motion(q, dq)
        pts = self.fingers.points  # (n, 2), gripper frame
        # Velocity of the object's material at each finger point (twist about the origin).
        rx = pts[None, :, 0] - q[:, None, 0]
        rz = pts[None, :, 1] - q[:, None, 1]
        ux = v[:, None, 0] + w[:, None] * rz
        uz = v[:, None, 1] - w[:, None] * rx
        speed = np.sqrt(ux * ux + uz * uz)
        scale = np.sqrt(vcx * vcx + vcz * vcz) + self.rho * np.abs(w)
        dx = pts[None, :, 0] - cx[:, None]
        dz = pts[None, :, 1] - cz[:, None]
        if self.continuous:
            # A zero motion (no push) leaves the patch at rest: every point sticks.
            fsx, fsz, tsy = self._patch_friction(q, v, w, cx, cz)
            sticking = np.repeat((scale == 0.0)[:, None], len(pts), axis=1)
        else:
            sticking = speed <= self.stick_tolerance * scale[:, None]
            with np.errstate(invalid="ignore", divide="ignore"):
                k = np.where(sticking, 0.0, -self._slide_force / speed)
            fx, fz = k * ux, k * uz
            fsx, fsz, tsy = fx.sum(1), fz.sum(1), (dz * fx - dx * fz).sum(1)
        wrench = self._object_wrench(c, s, fsx, fsz, tsy, vcx, vcz, w)
        offsets = np.stack(
            [c[:, None] * dx - s[:, None] * dz, s[:, None] * dx + c[:, None] * dz], -1
        )
        return MotionWrench(wrench, sticking, offsets, np.stack([ux, uz], axis=-1), q[:, 2])

    def _patch_friction(
        self, q: Array, v: Array, w: Array, cx: Array, cz: Array
    ) -> tuple[Array, Array, Array]:
        """The continuous patch's friction (fx, fz, ty about the COM at (cx, cz)), gripper
        frame, (B,) each: its limit surface's wrench for the twist (v (B, 2), w (B,)) of
        the object about its origin, taken at the patch centre, carried to the COM."""
        pc = self.patch_center
        twist = np.stack([v[:, 0] + w * (pc[1] - q[:, 1]), v[:, 1] - w * (pc[0] - q[:, 0]), w], 1)
        patch = self.motion_surface.friction_wrench(twist)
        fsx, fsz = patch[:, 0], patch[:, 1]
        return fsx, fsz, patch[:, 2] + (pc[1] - cz) * fsx - (pc[0] - cx) * fsz

    def _object_wrench(self, c, s, fsx, fsz, tsy, vcx, vcz, w) -> Array:
        """(B, 3) scaled motion wrench: the finger friction (gripper frame, about the COM)
        + gravity - M a, forces into the object frame with R(theta)^T."""
        h = self.h
        gx = fsx - self.mass * vcx / h
        gz = fsz - self.weight - self.mass * vcz / h
        ty = tsy - self.inertia * w / h
        return np.stack([c * gx - s * gz, s * gx + c * gz, ty / self.rho], axis=1)

    def _patch_motion_wrench(self, q: Array, dq: Array) -> Array:
        """(B, 3) the scaled motion wrench on the continuous patch: :meth:`motion_wrench`'s
        arithmetic without its per-finger-point outputs (the planner's hot path)."""
        c, s, cx, cz, v, w, vcx, vcz = self._com_motion(q, dq)
        fsx, fsz, tsy = self._patch_friction(q, v, w, cx, cz)
        return self._object_wrench(c, s, fsx, fsz, tsy, vcx, vcz, w)

    def _com_motion(self, q: Array, dq: Array) -> tuple[Array, ...]:
        """Per motion (B,) each: cos and sin of theta, the COM (cx, cz) in the gripper
        frame (R(theta) com + (x, z)), the object's twist about its origin (v (B, 2) and
        w, per s: one step of length h), and the COM's velocity (vcx, vcz)."""
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        cx = c * self.com[0] + s * self.com[1] + q[:, 0]
        cz = -s * self.com[0] + c * self.com[1] + q[:, 1]
        v = dq[:, :2] / self.h
        w = dq[:, 2] / self.h
        vcx = v[:, 0] + w * (cz - q[:, 1])
        vcz = v[:, 1] - w * (cx - q[:, 0])
        return c, s, cx, cz, v, w, vcx, vcz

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

    def feasible_pushers(self, q: Array, dq: Array) -> Array:
        """(B, P) flags: is the motion dq from q a stable push with pusher p (using the
        robust cones when a margin is set), one that the pusher pushes where the grasp
        alone could hold the object at rest (:meth:`approach`)? Accepts a single (3,)
        pair or a batch."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        sliding = self.continuous and q.shape[-1:] == (3,) and q.shape == dq.shape
        if sliding and q.ndim == 1:
            q, dq = q[None], dq[None]
        if sliding and q.ndim == 2 and dq.any(axis=1).all():
            # No finger point sticks (the patch is continuous, every motion moves).
            if len(q) <= _ONE_BY_ONE:
                rows = zip(q.tolist(), dq.tolist(), strict=True)
                return np.array([self._pushers_one(*a, *b) for a, b in rows], dtype=bool)
            ok, pushes = self._sliding_batch(q, dq)
        else:
            ok = self._friction_feasible(q, dq)
            if not self.must_push:
                return ok
            pushes = self._pushes(q, dq)
        if not self.must_push:
            return ok
        idle = ok & ~pushes
        if idle.any():
            # Only where the grasp alone holds the object at rest is resting a solution.
            rows = idle.any(axis=1)
            held = self.hold_margins(np.atleast_2d(np.asarray(q, dtype=float))[rows]) >= 0.0
            ok[rows] &= ~(idle[rows] & held[:, None])
        return ok

    def _pushers_one(
        self, x: float, z: float, theta: float, dx: float, dz: float, dt: float
    ) -> list[bool]:
        """:meth:`feasible_pushers` for one pose and nonzero motion on the continuous
        patch, on Python floats."""
        ok, pushes = self._sliding_one(x, z, theta, dx, dz, dt)
        if not self.must_push or all(p or not o for o, p in zip(ok, pushes, strict=True)):
            return ok
        # Only where the grasp alone holds the object at rest is resting a solution.
        held = bool(self.hold_margins(np.array([[x, z, theta]]))[0] >= 0.0)
        return [o and (p or not held) for o, p in zip(ok, pushes, strict=True)]

    def feasible_steps(self, q: Array, dq: Array) -> Array:
        """(B, P) flags: is the step from q to q + dq a stable push with pusher p all the
        way, checked at both of its ends (:meth:`feasible_pushers` with the step's motion
        at q and at q + dq)? The object turns by dtheta along the step, and with it the
        pusher's cone against gravity and the finger friction (fixed in the gripper
        frame): the friction a push needs moves roughly linearly along it (0.162 -> 0.230
        of the normal force over one 1.8 deg step of the low-friction square), so a check
        at the start alone passed steps that end outside the cone. A straight chain's
        step starts where the one before ends, with the same motion: that verdict is
        shared, so a chain of n steps costs n + 1 checks."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        dq = np.atleast_2d(np.asarray(dq, dtype=float))
        if dq.shape[0] != q.shape[0]:
            dq = np.broadcast_to(dq, q.shape)
        if self.continuous and q.shape == (1, 3) and dq.shape == (1, 3) and dq.any():
            # One step (steering's proposals), on floats: nothing to share, and the end
            # is asked only if some pusher makes the step at its start.
            (x, z, t), (dx, dz, dt) = q[0].tolist(), dq[0].tolist()
            ok = self._pushers_one(x, z, t, dx, dz, dt)
            if any(ok):
                end = self._pushers_one(x + dx, z + dz, t + dt, dx, dz, dt)
                ok = [a and b for a, b in zip(ok, end, strict=True)]
            return np.array([ok], dtype=bool)
        at_start = self.feasible_pushers(q, dq)
        end = q + dq
        shared = np.zeros(len(q), dtype=bool)
        shared[:-1] = np.all(np.abs(end[:-1] - q[1:]) <= 1e-12, axis=1) & np.all(
            np.abs(dq[:-1] - dq[1:]) <= 1e-15, axis=1
        )
        at_end = np.zeros_like(at_start)
        at_end[:-1][shared[:-1]] = at_start[1:][shared[:-1]]
        # A step no pusher makes at its start needs no verdict at its end.
        rest = ~shared & at_start.any(axis=1)
        if rest.any():
            at_end[rest] = self.feasible_pushers(end[rest], dq[rest])
        return at_start & at_end

    def _sliding_one(
        self, x: float, z: float, theta: float, dx: float, dz: float, dt: float
    ) -> tuple[list[bool], list[bool]]:
        """Per pusher (friction-feasible, pushes) for one pose and nonzero motion on the
        continuous patch, on Python floats: :meth:`_feasible_one`'s arithmetic with the
        cone faces' and the ends' tests written out too (for one motion the cost is the
        number of calls, not the flops)."""
        h = self.h
        vx, vz, w = dx / h, dz / h, dt / h
        c, s = math.cos(theta), math.sin(theta)
        com_x, com_z = self._com
        cx = c * com_x + s * com_z + x
        cz = -s * com_x + c * com_z + z
        vcx = vx + w * (cz - z)
        vcz = vz - w * (cx - x)
        fx, fz, torque = self._patch_wrench_one(vx - w * z, vz + w * x, w)
        torque -= cz * fx - cx * fz  # about the gripper origin -> about the COM
        gx = fx - self.mass * vcx / h
        gz = fz - self.weight - self.mass * vcz / h
        ty = torque - self.inertia * w / h
        r0, r1, r2 = -(c * gx - s * gz), -(s * gx + c * gz), -ty / self.rho
        norm = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        tol, eq_tol = self._tol * norm, self._eq_tol * norm
        ok = [
            max(a * r0 + b * r1 + d * r2 for a, b, d in faces) <= tol
            and all(abs(a * r0 + b * r1 + d * r2) <= eq_tol for a, b, d in eqs)
            for faces, eqs in self._cone_rows
        ]
        if not self.must_push:
            return ok, ok
        size = math.sqrt(dx * dx + dz * dz + (self.rho * dt) ** 2)
        ox, oz = c * dx - s * dz, s * dx + c * dz
        least = MIN_APPROACH * size
        pushes = [False] * len(ok)
        for (nx, nz, lever), i in self._approach_one:
            if nx * ox + nz * oz + lever * dt > least:
                pushes[i] = True
        return ok, pushes

    def _sliding_batch(self, q: Array, dq: Array) -> tuple[Array, Array]:
        """((B, P), (B, P)) for poses q (B, 3) and nonzero motions dq (B, 3) on the
        continuous patch (no point sticks): :meth:`_friction_feasible` and
        :meth:`_pushes`, the arithmetic of :meth:`_patch_motion_wrench`,
        :meth:`_all_sliding_stable` and :meth:`approach` in one pass on columns (the
        planner's batches are small, so the cost is the number of numpy calls)."""
        x, z, theta = q[:, 0], q[:, 1], q[:, 2]
        c, s = np.cos(theta), np.sin(theta)
        h = self.h
        com_x, com_z = float(self.com[0]), float(self.com[1])
        px, pz = float(self.patch_center[0]), float(self.patch_center[1])
        cx = c * com_x + s * com_z + x
        cz = -s * com_x + c * com_z + z
        vx, vz, w = dq[:, 0] / h, dq[:, 1] / h, dq[:, 2] / h
        vcx = vx + w * (cz - z)
        vcz = vz - w * (cx - x)
        # The patch centre's twist and the limit surface's wrench there.
        ux = vx + w * (pz - z)
        uz = vz - w * (px - x)
        patch = self.motion_surface.friction_wrench(np.stack([ux, uz, w], axis=1))
        fx, fz, ty = patch[:, 0], patch[:, 1], patch[:, 2]
        tsy = ty + (pz - cz) * fx - (px - cx) * fz
        # + gravity - M a, into the object frame: the required pusher wrench is minus it.
        m = self.mass / h
        gx = fx - m * vcx
        gz = fz - self.weight - m * vcz
        required = np.empty((len(q), 3))
        required[:, 0] = s * gz - c * gx
        required[:, 1] = -(s * gx + c * gz)
        required[:, 2] = (self.inertia / h * w - tsy) / self.rho
        ok = self._all_sliding_stable(required)
        if not self.must_push:
            return ok, ok
        # Approach: each end's advance, the origin's motion in the object frame.
        motion = np.empty((len(q), 3))
        motion[:, 0] = c * dq[:, 0] - s * dq[:, 1]
        motion[:, 1] = s * dq[:, 0] + c * dq[:, 1]
        motion[:, 2] = dq[:, 2]
        most = np.maximum.reduceat(motion @ self.approach_rows.T, self._end_start, axis=1)
        size = np.sqrt(dq[:, 0] ** 2 + dq[:, 1] ** 2 + (self.rho * dq[:, 2]) ** 2)
        return ok, most > MIN_APPROACH * size[:, None]

    def _friction_feasible(self, q: Array, dq: Array) -> Array:
        """(B, P) :meth:`feasible_pushers` without the approach condition."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        if q.size == 3 and dq.size == 3 and (not self.continuous or dq.any()):
            return self._feasible_one(q.reshape(3), dq.reshape(3))
        q, dq = np.atleast_2d(q), np.atleast_2d(dq)
        if self.continuous and dq.any(axis=1).all():
            # No finger point sticks: the wrench alone decides (the planner's batches).
            # A few motions cost less one by one than the batch's numpy calls do.
            if len(q) == len(dq) <= _ONE_BY_ONE:
                rows = [self._feasible_one(a, b) for a, b in zip(q, dq, strict=True)]
                return np.concatenate(rows)
            return self._all_sliding_stable(-self._patch_motion_wrench(q, dq))
        mw = self.motion_wrench(q, dq)
        required = -mw.wrench
        ok = self._all_sliding_stable(required)
        for b in np.flatnonzero(mw.sticking.any(axis=1)):
            ok[b] = self._sticking_verdicts(required[b], self._sticking_vertices(mw, b), ok[b])
        return ok

    def _sticking_verdicts(self, required: Array, verts: Array, sliding_ok: Array) -> Array:
        """(P,) verdicts with sticking points whose friction polygons have scaled wrench
        vertices ``verts`` (s, f, 3); ``sliding_ok`` (P,) are the verdicts with s = 0,
        already true where the pusher alone suffices (each polygon holds the origin)."""
        ok = sliding_ok.copy()
        for i in np.flatnonzero(~sliding_ok):
            ok[i] = meets_sticking_set(required, self.robust_cones[i], verts)[0]
        return ok

    def _feasible_one(self, q: Array, dq: Array) -> Array:
        """(1, P) verdicts for one pose q (3,) and motion dq (3,): the same arithmetic as
        :meth:`motion_wrench` and :meth:`_all_sliding_stable`, on Python floats and the
        precomputed ``_basis`` (see :meth:`_prepare_single`), because for one motion the
        cost is the number of numpy calls, not the flops."""
        x, z, theta = q.tolist()
        h = self.h
        vx, vz, w = (dq / h).tolist()
        c, s = math.cos(theta), math.sin(theta)
        com_x, com_z = self.com.tolist()
        # COM in the gripper frame and its velocity.
        cx = c * com_x + s * com_z + x
        cz = -s * com_x + c * com_z + z
        vcx = vx + w * (cz - z)
        vcz = vz - w * (cx - x)
        # Material velocity at finger point p: u = a + w J p (twist about the origin).
        ax, az = vx - w * z, vz + w * x
        any_sticking = False
        if self.continuous:
            fx, fz, torque = self._patch_wrench_one(ax, az, w)
            torque -= cz * fx - cx * fz  # about the gripper origin -> about the COM
        else:
            speed2 = self._basis @ (2.0 * w * ax, 2.0 * w * az, w * w, ax * ax + az * az)
            scale = math.hypot(vcx, vcz) + self.rho * abs(w)
            sticking = speed2 <= (self.stick_tolerance * scale) ** 2
            any_sticking = bool(sticking.any())
            if any_sticking:
                with np.errstate(invalid="ignore", divide="ignore"):
                    k = np.where(sticking, 0.0, -self._slide_force / np.sqrt(speed2))
            else:
                k = -self._slide_force / np.sqrt(speed2)
            # Sliding friction: sum k u and its torque sum k (Jp . u) about the gripper
            # origin.
            kjx, kjz, kp2, ksum = (k @ self._basis).tolist()
            fx = w * kjx + ax * ksum
            fz = w * kjz + az * ksum
            torque = w * kp2 + ax * kjx + az * kjz - (cz * fx - cx * fz)  # now about the COM
        # + gravity - M a (gripper frame), then forces into the object frame with R^T.
        gx = fx - self.mass * vcx / h
        gz = fz - self.weight - self.mass * vcz / h
        ty = torque - self.inertia * w / h
        required = (-(c * gx - s * gz), -(s * gx + c * gz), -ty / self.rho)
        norm = math.sqrt(required[0] ** 2 + required[1] ** 2 + required[2] ** 2)
        side = self._planes @ required
        ok = np.maximum.reduceat(side[: self._n_faces], self._face_start) <= self._tol * norm
        if len(self._eqs):
            off = np.abs(side[self._n_faces :]) > self._eq_tol * norm
            ok[self._eq_owner[off]] = False
        if any_sticking:
            # Sticking points relative to the COM, into the object frame.
            dx = self.fingers.points[sticking, 0] - cx
            dz = self.fingers.points[sticking, 1] - cz
            offsets = np.column_stack([c * dx - s * dz, s * dx + c * dz])
            verts = self._vertices(offsets, theta)
            ok = self._sticking_verdicts(np.array(required), verts, ok)
        return ok[None, :]

    def _patch_wrench_one(self, ax: float, az: float, w: float) -> tuple[float, float, float]:
        """The continuous patch's friction (fx, fz, ty) on the object, ty about the gripper
        origin, for the twist (a, w) about that origin (one motion, Python floats):
        :meth:`LimitSurface.friction_wrench` written out, for speed."""
        px, pz = self.patch_center.tolist()
        ux, uz = ax + w * pz, az - w * px  # the patch centre's velocity
        speed = math.hypot(ux, uz)
        surface = self.motion_surface
        limit, radius = surface.force_limit, surface.radius
        spin = abs(w) * radius
        if surface.model == "ellipsoid":
            c = (TORQUE_FACTOR * radius) ** 2
            norm = math.sqrt(ux * ux + uz * uz + c * w * w)
            fx, fz, ty = -limit * ux / norm, -limit * uz / norm, -limit * c * w / norm
        else:
            x = math.atan2(spin, speed) / self._beta_step
            i = min(int(x), len(self._curve_force) - 2)
            t = x - i
            cf, ct = self._curve_force, self._curve_torque
            f = limit * (cf[i] + t * (cf[i + 1] - cf[i]))
            tau = limit * radius * (ct[i] + t * (ct[i + 1] - ct[i]))
            fx = -f * ux / speed if speed > 0.0 else 0.0
            fz = -f * uz / speed if speed > 0.0 else 0.0
            ty = -math.copysign(tau, w) if w != 0.0 else 0.0
        return fx, fz, ty + pz * fx - px * fz

    def _sticking_vertices(self, mw: MotionWrench, b: int) -> Array:
        return self._vertices(mw.offsets[b][mw.sticking[b]], float(mw.theta[b]))

    def _vertices(self, offsets: Array, theta: float) -> Array:
        """Scaled wrench vertices (s, f, 3) of the friction polygons of sticking points at
        ``offsets`` (s, 2) from the COM, object frame, with the object at orientation
        ``theta``.

        The polygon stands for an isotropic friction circle; its vertices are fixed in the
        gripper frame and carried into the object frame (u R(theta)^T, row vectors), so
        that a verdict does not depend on the frame the profile happens to be written in.
        """
        c, s = math.cos(theta), math.sin(theta)
        polygon = self.polygon @ np.array([[c, s], [-s, c]])
        limit = np.full(len(offsets), self._slide_force)
        return sticking_wrench_vertices(offsets, limit, polygon, self.rho)

    # ---------------------------------------------------------------- grasp hold

    def grasp_hold(self, q: Array) -> GraspHold:
        """Can the patch alone hold the object at rest at pose q (3,)? (no pusher)"""
        return grasp_hold(self.surface, q, self.com, self.patch_center, self.weight)

    def hold_margins(self, q: Array) -> Array:
        """(B,) friction fraction the grasp spares holding the object at rest at q (B, 3)."""
        q = np.asarray(q, dtype=float)
        if q.shape == (1, 3) and self.surface.force_limit > 0.0:
            return np.array([self._hold_margin_one(float(q[0, 0]), float(q[0, 2]))])
        return hold_margin(self.surface, q, self.com, self.patch_center, self.weight)

    def _hold_margin_one(self, x: float, theta: float) -> float:
        """:func:`hold_margin` for one pose on Python floats (the planner asks it at every
        node): the patch must carry the weight and its torque ``-rx m g`` about its
        centre, ``rx`` the COM's x relative to the patch centre (gripper frame)."""
        surface = self.surface
        com_x, com_z = self._com
        rx = math.cos(theta) * com_x + math.sin(theta) * com_z + x - self._patch_x
        limit = surface.force_limit
        f = abs(self.weight) / limit
        tau = abs(rx * self.weight) / (limit * surface.radius)
        if surface.model == "ellipsoid":
            gauge = math.sqrt(f * f + (tau / TORQUE_FACTOR) ** 2)
        else:
            # np.interp of the curve's radius at the wrench's angle psi.
            psi, xp, fp = math.atan2(tau, f), self._curve_psi, self._curve_radius
            if psi <= xp[0]:
                reach = fp[0]
            elif psi >= xp[-1]:
                reach = fp[-1]
            else:
                j = bisect.bisect_right(xp, psi) - 1
                reach = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (psi - xp[j]) + fp[j]
            gauge = math.hypot(f, tau) / reach
        return 1.0 - gauge if gauge <= 1.0 else -(1.0 - 1.0 / gauge)

    # ---------------------------------------------------------------- full answer

    def check(self, q: Array, dq: Array) -> PushCheck:
        """The full answer for one pose and motion with the scenario's friction: per pusher
        the verdict, the friction margin and a witness wrench; the finger modes."""
        mw = self.motion_wrench(np.asarray(q, dtype=float), np.asarray(dq, dtype=float))
        required = -mw.wrench[0]
        sticking = mw.sticking[0]
        verts = self._sticking_vertices(mw, 0)
        approach = self.approach(q, dq)[0]
        must_push = self.must_push and self.grasp_hold(np.asarray(q, dtype=float)).holds
        verdicts = []
        for i, pusher in enumerate(self.pushers):
            if sticking.any():
                stable, witness = meets_sticking_set(required, self.cones[i], verts)
                if stable and witness is None:
                    witness = sticking_witness(required, self.cones[i], verts)
            else:
                stable, witness = self.cones[i].contains(required), required
            wrench = (
                (float(witness[0]), float(witness[1]), float(witness[2] * self.rho))
                if stable and witness is not None
                else None
            )
            margin = self._friction_margin(required, verts, pusher)
            pushes = bool(approach[i] > MIN_APPROACH) or not must_push
            verdicts.append(
                PusherVerdict(
                    pusher.name,
                    stable and pushes,
                    margin,
                    wrench,
                    float(approach[i]),
                )
            )
        w = mw.wrench[0]
        return PushCheck(
            stable=any(v.stable for v in verdicts),
            pushers=verdicts,
            motion_wrench=(float(w[0]), float(w[1]), float(w[2] * self.rho)),
            finger_points=self.fingers.points.copy(),
            sticking=sticking.copy(),
            slip_velocity=mw.slip[0].copy(),
            hold=self.grasp_hold(np.asarray(q, dtype=float)),
        )

    def friction_needed(self, required: Array, verts: Array, pusher: PusherContacts) -> float:
        """Least friction of ``pusher`` that makes the scaled required wrench (3,) stable
        with sticking polygons ``verts`` (s, f, 3) (s may be 0); inf if no friction up to
        ``_MAX_FRICTION`` would do. Closed form when all finger points slide
        (:func:`segment_friction_needed`), else bisection: feasibility is monotone in the
        pusher's friction (the cones grow with it)."""
        if len(verts) == 0:
            return segment_friction_needed(required, pusher, self.com, self.rho)

        alone = segment_friction_needed(required, pusher, self.com, self.rho)

        def feasible(mu: float) -> bool:
            # The pusher alone may do (s = 0); otherwise the LP over the cone's rays.
            if alone <= mu:
                return True
            rays = point_cone_rays(pusher, self.com, self.rho, mu)
            if len(verts) > SEPARATING_TEST_MAX_POINTS:
                return sticking_lp(required, rays, verts)[0]
            return not separated(required, rays, verts, np.empty((0, 3)))

        if not feasible(_MAX_FRICTION):
            return math.inf
        if feasible(0.0):
            return 0.0
        lo, hi = 0.0, _MAX_FRICTION
        while hi - lo > 1e-6 * max(hi, 1e-3):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
        return hi

    def _friction_margin(self, required: Array, verts: Array, pusher: PusherContacts) -> float:
        """Friction fraction to spare (see :class:`PusherVerdict`)."""
        needed = self.friction_needed(required, verts, pusher)
        if math.isinf(needed):
            return -1.0
        mu = pusher.friction
        if needed <= mu:
            return 1.0 if mu == 0 else 1.0 - needed / mu
        return -(1.0 - mu / needed)


def segment_friction_needed(
    required: Array, pusher: PusherContacts, com: Array, rho: float
) -> float:
    """Least friction for which the pusher alone gives the scaled wrench ``required``
    (fx, fz, ty / rho) (object frame, about the COM); inf if none (any friction).

    A pusher's points lie on one edge, ``p_i = p_0 + s_i t``, with one inward normal n.
    Forces ``a_i n + b_i t`` (a_i >= 0) sum to the normal force ``A = sum a_i`` and the
    tangential force ``B = sum b_i``, and their torque about the COM is (``x`` the planar
    cross product rz*fx - rx*fz)

        ty = A (p_0 - c) x n + (t x n) sum s_i a_i + B (p_0 - c) x t,

    because ``t x t = 0``. So the wrench is feasible iff ``A >= 0``, the centre of pressure
    ``sum s_i a_i / A`` lies within the points' span [min s_i, max s_i], and
    ``|B| <= mu A`` (take ``b_i = B a_i / A``): the friction needed is ``|B| / A``.
    """
    n, t = pusher.normals[0], pusher.tangents[0]
    p0 = pusher.points[0] - com
    s = (pusher.points - pusher.points[0]) @ t
    fx, fz, ty = float(required[0]), float(required[1]), float(required[2]) * rho
    size = math.sqrt(fx * fx + fz * fz + (ty / rho) ** 2)
    if size == 0.0:
        return 0.0
    a = fx * n[0] + fz * n[1]
    b = fx * t[0] + fz * t[1]
    t_x_n = float(geometry.cross2(t, n))
    # sum s_i a_i that the torque asks for, and how far it is from what the span allows.
    moment = (ty - a * float(geometry.cross2(p0, n)) - b * float(geometry.cross2(p0, t))) / t_x_n
    tol = FACE_TOLERANCE * size
    if a < -tol:
        return math.inf
    a = max(a, 0.0)
    excess = max(a * float(s.min()) - moment, moment - a * float(s.max()), 0.0)
    # The torque it cannot make, scaled like the cone's torque row.
    if excess * abs(t_x_n) / rho > EQUALITY_TOLERANCE * tol:
        return math.inf
    if abs(b) <= tol:
        # No tangential force to speak of (the cone test's own tolerance).
        return 0.0
    return abs(b) / a if a > tol else math.inf


def check_push(scenario: Scenario, q, dq) -> PushCheck:
    """One-off check of the motion dq from pose q (builds the model each call)."""
    return StablePushModel(scenario).check(np.asarray(q, float), np.asarray(dq, float))


__all__ = [
    "MIN_APPROACH",
    "PushCheck",
    "PusherVerdict",
    "StablePushModel",
    "check_push",
    "segment_friction_needed",
]
