"""Motion cones (Chavan-Dafle, Holladay & Rodriguez, "In-hand manipulation via motion
cones", RSS 2018): for a pose and a pusher, the set of object motions the pusher can
produce while it sticks.

A unit motion is a direction ``u`` (3,) in the planner's metric, ``dq = step * (ux, uz,
u_theta / rho)``. The push is stable with pusher p iff the required wrench

    R(u) = -(F(u) + G - I(u))        (paper eq. 8, object frame, scaled (fx, fz, ty/rho))

lies in p's generalized friction cone ``{w : n_j . w <= 0}`` (face normals ``n_j``, constant
in the object frame while the pusher sticks). ``F`` is the finger patch's friction wrench,
``G`` gravity, ``I`` the quasi-dynamic inertia term.

**The patch's limit surface.** ``F`` is taken from the ellipsoidal limit surface of the
patch about its centre (Howe & Cutkosky 1996; the motion-cone papers use it too): with
``t = (v_c, w)`` the twist at the patch centre and ``L = diag(f, f, m)`` (``f = mu N`` the
largest friction force, ``m = (2/3) mu N a`` the largest friction torque of a uniform disc
of radius a: the extremes of :class:`planner.mechanics.limit_surface.LimitSurface`),

    F_c = -L^2 t / |L t|.

So with the *chart* ``y = L T u / |L T u|`` on the unit sphere (``T`` the linear map from
``u`` to ``t``), ``F = -M y`` is linear in y (``M = P L``, ``P`` moving the wrench to the
centre of mass and into the object frame), and without the inertia term the stable set
is **exactly polyhedral in the chart**:

    { y in S^2 : a_j . y <= b_j },   a_j = M^T n_j,   b_j = n_j . G.

Without gravity (``b = 0``) it is a polyhedral cone in u as well (generators ``T^-1 L^-1
M^-1 r_k`` of the pusher cone's rays ``r_k``: the RSS paper's motion cone). With gravity the
faces are small circles on the chart's sphere: still exact in the chart, not a cone in u.
The inertia term (at most ~0.3% of ``|F|`` in the built-ins: m * step / h^2 against
mu N) is not linear in y; :meth:`PoseCone.contains` includes it exactly, the polyhedral
description leaves it out, and :func:`steer` verifies every answer with the stable-push
check, which includes it.

**How exact.** Against a continuous patch with an ellipsoidal limit surface the set is
exact. Against the discretised patch of :mod:`stable_push` (today's check) the ellipsoid
matches the patch's friction wrench to 0.5% (median over random twists; 3% at the 95th
percentile); the exceptions are rotations about a point very near one of the patch's
points, where that point *sticks* and the check adds its friction polygon (a flat facet of
the discrete limit surface the ellipsoid rounds off). Sticking is therefore not modelled in
the cone: the cone is a proposal, the stable-push check (sticking included) is the
verdict. :func:`steer` returns only motions the check accepts.

**A push must push** (:meth:`StablePushModel.approach`): the pusher, moving with the
object, must advance into it at one of its points, an end of a segment. That speed is
linear in u, ``c_e . u`` per end e, so each end's condition is a half-space of u and a
hemisphere ``g_e . y >= 0`` of the chart (``g_e = (L T)^-T c_e``: u is ``(L T)^-1 y`` up to
a positive factor); a segment's set is its friction set cut by the union of its two ends'
hemispheres (a point pusher's, by its one). The union is not convex, so it is no face: it
is tested as the largest of the ends' slacks, and the hemispheres' great circles are
boundary candidates like the faces' circles.

Cached: the pushers' face normals (per scenario); per pose, the chart and the faces
(``PoseCone``), built once per call of :meth:`MotionCones.at`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from planner.mechanics.geometry import Array, sphere_points
from planner.mechanics.stable_push import StablePushModel

# Points per face circle when looking for the closest stable motion on the boundary (7.5
# degrees apart on the chart's sphere); the chosen one is then refined on its circle.
_CIRCLE_SAMPLES = 48
# Refinement: this many points within one sample spacing either side.
_REFINE = np.linspace(-1.0, 1.0, 17)
# Fractions of the way from the boundary point to the cone's deepest probe tried, in
# order, when the check rejects the boundary point itself.
_PULL_IN = (0.01, 0.03, 0.07, 0.15)
# Then fractions of the way to the set's deepest probe.
_TOWARDS_DEEP = (0.3, 1.0)
# Faces within this fraction of mu N of a boundary point count as active there.
_ACTIVE = 0.01
# A pose's boundary points are reused for poses within this many unit steps (metric); the
# answers are still checked at the pose itself, and recomputed there if they all fail.
_REUSE = 2.5


# Chart points from which PoseCone._worst reduces pusher by pusher over transposed rows.
_SMALL = 64


def _groups(starts: Array, total: int) -> list[tuple[int, int]]:
    """[start, end) of each pusher's rows, from the first row of each (stored pusher
    after pusher)."""
    first = starts.tolist()
    return list(zip(first, [*first[1:], total], strict=True))


def _unit(v: Array) -> Array:
    return v / np.maximum(np.sqrt((v * v).sum(axis=-1, keepdims=True)), 1e-300)


def _cross(a: Array, b: Array) -> Array:
    """Row-wise cross products of (n, 3) arrays (np.cross is slow for small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


_ANGLES = 2 * np.pi * np.arange(_CIRCLE_SAMPLES) / _CIRCLE_SAMPLES
_COS, _SIN = np.cos(_ANGLES), np.sin(_ANGLES)


@dataclass(frozen=True)
class PatchLimitSurface:
    """Ellipsoidal limit surface of the finger patch about its centre (gripper frame)."""

    center: Array
    """(2,) patch centre, gripper frame, m."""
    force: float
    """Largest friction force mu N (both pads), N."""
    torque: float
    """Largest friction torque about the centre, N m."""

    @classmethod
    def of_model(cls, model: StablePushModel) -> PatchLimitSurface:
        """The ellipsoid through the extremes of the model's patch limit surface
        (:mod:`planner.mechanics.limit_surface`): mu N and (2/3) mu N R."""
        s = model.surface
        return cls(np.asarray(model.patch_center, dtype=float), s.force_limit, s.torque_limit)


@dataclass(frozen=True)
class Circles:
    """The faces' circles ``{|y| = 1, a_j . y = b_j}`` on the chart's sphere:
    ``centre + cos(phi) axis1 + sin(phi) axis2``, each (H, 3); ``face`` (H,) the face."""

    centre: Array
    axis1: Array
    axis2: Array
    face: Array

    def points(self, angles: Array) -> Array:
        """(H, K, 3) points at the angles (K,) (or (H, K): per circle) on every circle."""
        if angles is _ANGLES:
            # The boundary's samples: their cosines and sines once (the same numbers).
            return (
                self.centre[:, None, :]
                + _COS[None, :, None] * self.axis1[:, None, :]
                + _SIN[None, :, None] * self.axis2[:, None, :]
            )
        a = np.broadcast_to(angles, (len(self.face), np.shape(angles)[-1]))
        return (
            self.centre[:, None, :]
            + np.cos(a)[..., None] * self.axis1[:, None, :]
            + np.sin(a)[..., None] * self.axis2[:, None, :]
        )


@dataclass(frozen=True)
class Candidates:
    """Boundary and probe points of a pose's polyhedral sets (:meth:`PoseCone.boundary`)."""

    u: Array
    """(C, 3) unit metric motions; the first ``H * _CIRCLE_SAMPLES`` lie on the circles."""
    ok: Array
    """(C, P) bool: inside pusher p's set."""
    deep: Array
    """(P, 3) the deepest probe of each pusher's set (NaN if empty)."""
    circles: Circles


@dataclass(frozen=True)
class PoseCone:
    """All pushers' motion cones at one pose, in the chart ``y`` (see the module text).

    ``to_chart`` (3, 3) maps a metric motion u to ``L T u`` (normalise for y);
    ``faces`` (F, 3) the a_j of every pusher stacked, ``offsets`` (F,) the b_j, ``owner``
    (F,) the pusher of each face; ``wrench_map`` (3, 3) ``M`` with ``F = -M y``;
    ``gravity`` (3,) and ``inertia`` (3, 3) with ``I(u) = inertia @ u``; ``normals`` (F, 3)
    the pusher cones' face normals (object frame, scaled).
    """

    q: Array
    to_chart: Array
    from_chart: Array
    faces: Array
    offsets: Array
    owner: Array
    wrench_map: Array
    gravity: Array
    inertia: Array
    normals: Array
    labels: int
    pairs: tuple[Array, Array]
    """Index pairs (i, j) of faces of the same pusher (where their circles may cross)."""
    probes: Array
    """(k, 3) fixed chart points, the deepest of which is a pusher's interior point."""
    starts: Array
    """(P,) index of each pusher's first face (faces are stored pusher after pusher)."""
    approach: Array
    """(E, 3) per pusher end e, ``c_e``: the speed ``c_e . u`` at which that end advances
    into the object for the unit metric motion u (:meth:`StablePushModel.approach`)."""
    approach_chart: Array
    """(E, 3) ``g_e`` scaled to ``mu N``: the end's hemisphere ``g_e . y >= 0`` in the
    chart, its slack in N like the faces'."""
    approach_offset: float
    """The hemispheres' shrink (N): the slack they must exceed."""
    end_starts: Array
    """(P,) index of each pusher's first end (ends are stored pusher after pusher)."""
    plane_pairs: tuple[Array, Array]
    """Index pairs of the same pusher's planes (faces, then the ends' hemispheres' planes,
    :meth:`_planes`) where their circles may cross."""
    must_push: bool = True
    """Does the grasp alone hold the object at rest here? Only then must a push push (the
    hemispheres apply)."""

    def chart(self, u: Array) -> Array:
        """(..., 3) chart points y of metric motions u (..., 3)."""
        return _unit(u @ self.to_chart.T)

    def motion(self, y: Array) -> Array:
        """(..., 3) metric unit motions u of chart points y (..., 3)."""
        return _unit(np.asarray(y) @ self.from_chart.T)

    def required(self, u: Array) -> Array:
        """(..., 3) required pusher wrench R(u) of unit motions u, inertia included."""
        u = _unit(np.asarray(u, dtype=float))
        return self.chart(u) @ self.wrench_map.T - self.gravity + u @ self.inertia.T

    def depth(self, u: Array) -> Array:
        """(..., P) signed depth of motions u (..., 3) in each pusher's set, N (positive
        inside): the smaller of -max_j n_j . R(u) (in the cone, the exact
        ellipsoidal-patch answer) and ``mu N`` times the largest speed at which one of
        its ends advances into the object per unit motion (the push pushes)."""
        side = self.required(u) @ self.normals.T  # (..., F)
        out = np.full((*np.shape(side)[:-1], self.labels), -np.inf)
        for p in range(self.labels):
            out[..., p] = -side[..., self.owner == p].max(axis=-1)
        if not self.must_push:
            return out
        advance = _unit(np.asarray(u, dtype=float)) @ self.approach.T  # (..., E)
        pushes = np.maximum.reduceat(advance, self.end_starts, axis=-1)
        return np.minimum(out, self.wrench_scale * pushes)

    @property
    def wrench_scale(self) -> float:
        """mu N of the patch (the norm of the hemispheres' scaled normals), N."""
        return float(np.linalg.norm(self.approach_chart[0])) if len(self.approach_chart) else 1.0

    def contains(self, u: Array) -> Array:
        """(..., P) bool: is motion u inside each pusher's motion cone?"""
        return self.depth(u) >= 0.0

    def slack(self, y: Array) -> Array:
        """(..., F) b_j - a_j . y of chart points y: the polyhedral description (no
        inertia term), non-negative inside, N."""
        return self.offsets - y @ self.faces.T

    def boundary(self) -> Candidates:
        """Points of every pusher's polyhedral set that any closest point may be: points on
        every face's circle ``a_j . y = b_j``, the vertices where two circles cross, and
        fixed probes (the deepest of which is the set's interior point). Depends on the
        pose only, so it is computed once per pose and reused for every direction."""
        circles = self._circles()
        y = np.concatenate([circles.points(_ANGLES).reshape(-1, 3), self._vertices(), self.probes])
        worst = self._worst(y)
        ok = worst >= -1e-9 * np.abs(self.offsets).max(initial=1.0)
        u = self.motion(y)
        deep = u[np.argmax(worst, axis=0)]
        deep[~ok.any(axis=0)] = np.nan
        return Candidates(u, ok, deep, circles)

    def _worst(self, y: Array) -> Array:
        """(C, P) each pusher's smallest slack at chart points y (C, 3): of its faces, and
        the largest of its ends' hemispheres' (the union). Faces and ends are stored
        pusher after pusher, so each is one reduceat."""
        if len(y) <= _SMALL:
            friction = np.minimum.reduceat(self.slack(y), self.starts, axis=1)
            if not self.must_push:
                return friction
            ends = y @ self.approach_chart.T - self.approach_offset
            return np.minimum(friction, np.maximum.reduceat(ends, self.end_starts, axis=1))
        # Many points (a pose's boundary): the same numbers, pusher by pusher over the
        # rows of the transposed slacks, where numpy's reduction is fast (reduceat along
        # the short axis costs three times as much).
        yt = y.T
        slack = self.offsets[:, None] - self.faces @ yt  # (F, C)
        bounds = _groups(self.starts, len(self.faces))
        friction = np.stack([slack[a:b].min(axis=0) for a, b in bounds], axis=1)
        if not self.must_push:
            return friction
        ends = self.approach_chart @ yt - self.approach_offset  # (E, C)
        bounds = _groups(self.end_starts, len(self.approach_chart))
        pushes = np.stack([ends[a:b].max(axis=0) for a, b in bounds], axis=1)
        return np.minimum(friction, pushes)

    def _planes(self) -> tuple[Array, Array]:
        """Every plane ``a . y = b`` whose circle bounds a set: the faces, then the ends'
        hemispheres (``g_e . y >= offset`` written as ``-g_e . y <= -offset``) where they
        apply."""
        if not self.must_push:
            return self.faces, self.offsets
        a = np.concatenate([self.faces, -self.approach_chart])
        b = np.concatenate([self.offsets, np.full(len(self.approach_chart), -self.approach_offset)])
        return a, b

    def closest(self, d: Array, boundary: Candidates | None = None) -> tuple[Array, Array, Array]:
        """Per pusher, the motion of its polyhedral set closest (in angle, in the metric)
        to the unit motion d (3,), a deep interior motion to fall back towards, and the
        index of the closest among the boundary's points (-1 where it is d itself):
        ((P, 3), (P, 3), (P,)), NaN rows where the set is empty. The closest point is d
        when d is inside, else one of the :meth:`boundary` points (48 per face circle,
        7.5 degrees apart on the chart's sphere; :meth:`refine` narrows it down)."""
        d = _unit(np.asarray(d, dtype=float))
        b = self.boundary() if boundary is None else boundary
        k = np.argmax(np.where(b.ok, (b.u @ d)[:, None], -np.inf), axis=0)
        near = b.u[k]
        empty = ~b.ok.any(axis=0)
        near[empty] = np.nan
        inside = self._worst(self.chart(d)[None])[0] >= 0
        near[inside] = d
        k[inside | empty] = -1
        return near, b.deep, k

    def refine(self, d: Array, boundary: Candidates, near: Array, index: Array) -> Array:
        """(P, 3) each pusher's closest motion ``near`` (P, 3) to d (3,) refined where it is
        the boundary point ``index`` (P,) on a face circle: the best of the points within
        one sample spacing either side on that circle that are inside the pusher's set."""
        circles = boundary.circles
        h, k = np.divmod(index, _CIRCLE_SAMPLES)
        on = np.flatnonzero((index >= 0) & (h < len(circles.face)))
        if not len(on):
            return near
        angles = (k[on, None] + _REFINE) * (2 * math.pi / _CIRCLE_SAMPLES)  # (R, K)
        y = Circles(
            circles.centre[h[on]], circles.axis1[h[on]], circles.axis2[h[on]], circles.face[h[on]]
        ).points(angles)
        worst = self._worst(y.reshape(-1, 3)).reshape(len(on), len(_REFINE), self.labels)
        inside = worst[np.arange(len(on)), :, on] >= -1e-9 * np.abs(self.offsets).max(initial=1.0)
        u = self.motion(y)
        score = np.where(inside, u @ d, -np.inf)
        best = np.argmax(score, axis=1)
        out = near.copy()
        found = np.isfinite(score[np.arange(len(on)), best])
        out[on[found]] = u[np.arange(len(on)), best][found]
        return out

    def _circles(self) -> Circles:
        """Every plane's circle {|y| = 1, a.y = b} (:meth:`_planes`; planes that miss the
        sphere skip)."""
        planes, offsets = self._planes()
        a_norm = np.linalg.norm(planes, axis=1)
        c = offsets / np.maximum(a_norm, 1e-300)  # signed distance of the plane
        hit = np.flatnonzero(np.abs(c) < 1.0)
        n = planes[hit] / a_norm[hit, None]
        c = c[hit]
        # An orthonormal basis (e1, e2) of each plane's direction space.
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        e1 = _unit(_cross(n, helper))
        e2 = _cross(n, e1)
        r = np.sqrt(1.0 - c * c)[:, None]
        return Circles(c[:, None] * n, r * e1, r * e2, hit)

    def _vertices(self) -> Array:
        """(V, 3) points where two planes' circles of one pusher cross on the sphere."""
        planes, offsets = self._planes()
        i, j = self.plane_pairs if self.must_push else self.pairs
        a, b = planes[i], planes[j]
        ca, cb = offsets[i], offsets[j]
        line = _cross(a, b)
        ll = np.maximum((line * line).sum(axis=1), 1e-300)
        # The point of both planes nearest the origin, then along the line to |y| = 1
        # (p0 . line = 0, so |p0 + t line|^2 = 1 gives t^2 = (1 - |p0|^2) / |line|^2).
        p0 = (_cross(line, a) * cb[:, None] - _cross(line, b) * ca[:, None]) / ll[:, None]
        rest = 1.0 - (p0 * p0).sum(axis=1)
        ok = rest >= 0
        t = np.sqrt(np.maximum(rest, 0.0) / ll)[:, None]
        return np.concatenate([(p0 + t * line)[ok], (p0 - t * line)[ok]])


class MotionCones:
    """What the mechanics offers the planner besides the validity checks: per pose, each
    pusher's motion cone, and :meth:`steer`, the closest stable motion to a desired one.

    Built once per :class:`StablePushModel` (the pushers' robust cone faces and the patch's
    limit surface do not change); each call builds the pose's chart.
    """

    def __init__(self, model: StablePushModel, step: float, shrink: float = 0.03):
        self.model = model
        self.shrink = shrink
        """Distance (on the chart's unit sphere) by which the polyhedral sets are shrunk:
        their boundary points then lie that deep inside, where the discretised patch's
        check accepts them more often than right on the ellipsoid's boundary. Where the
        step's end pose refuses the closest motion, :meth:`_inward` pulls in against the
        end's own faces; shrinking every set by 0.06 instead (DESIGN §5) cut thin sets
        that need no pulling in, the low-friction square's sinking side push among
        them."""
        self.step = step
        self.patch = PatchLimitSurface.of_model(model)
        self.rho = model.rho
        # A point pusher's cone is a planar wedge: its plane counts as two opposite faces.
        faces = [np.concatenate([c.faces, c.equalities, -c.equalities]) for c in model.robust_cones]
        self.normals = np.concatenate(faces)
        self.owner = np.concatenate([np.full(len(f), i) for i, f in enumerate(faces)]).astype(int)
        self.labels = len(model.pushers)
        self.metric = np.array([1.0, 1.0, self.rho])
        i, j = np.triu_indices(len(self.owner), k=1)
        same = self.owner[i] == self.owner[j]
        self.pairs = (i[same], j[same])
        self.probes = sphere_points(96)
        self.starts = np.searchsorted(self.owner, np.arange(self.labels))
        # The ends' hemispheres (a push must push): rows (n_x, n_z, n_x p_z - n_z p_x).
        self.end_rows = model.approach_rows
        self.end_owner = model.end_owner
        self.end_starts = np.searchsorted(self.end_owner, np.arange(self.labels))
        planes = np.concatenate([self.owner, self.end_owner])
        i, j = np.triu_indices(len(planes), k=1)
        same = planes[i] == planes[j]
        self.plane_pairs = (i[same], j[same])
        self._cached: tuple[Array, PoseCone, Candidates] | None = None

    def at(self, q: Array, hemispheres: bool = True) -> PoseCone:
        """The motion cones of every pusher at pose q (3,); ``hemispheres=False`` leaves
        out the ends' half-spaces (a push must push) and the hold test that decides
        them, for a caller that needs the friction faces only."""
        m = self.model
        x, z, theta = (float(v) for v in q)
        c, s = math.cos(theta), math.sin(theta)
        rho = self.rho
        # Twist at the patch centre from the metric motion u (per unit of step / h).
        pc = self.patch.center
        t_map = np.array(
            [[1.0, 0.0, (pc[1] - z) / rho], [0.0, 1.0, -(pc[0] - x) / rho], [0.0, 0.0, 1 / rho]]
        )
        lsq = np.diag([self.patch.force, self.patch.force, self.patch.torque])
        # Wrench at the patch centre (gripper frame) -> about the COM, object frame, scaled.
        com = np.array([c * m.com[0] + s * m.com[1] + x, -s * m.com[0] + c * m.com[1] + z])
        r = pc - com
        to_com = np.array([[c, -s, 0.0], [s, c, 0.0], [r[1] / rho, -r[0] / rho, 1 / rho]])
        wrench_map = to_com @ lsq
        gravity = np.array([s * m.weight, -c * m.weight, 0.0])
        # Inertia: M a of the COM, per unit metric motion, object frame, scaled.
        k = self.step / m.h**2
        vcom = np.array(
            [[1.0, 0.0, (com[1] - z) / rho], [0.0, 1.0, -(com[0] - x) / rho], [0, 0, 1 / rho]]
        )
        mass = np.diag([m.mass, m.mass, m.inertia])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1 / rho]])
        inertia = k * rot @ mass @ vcom
        faces = self.normals @ wrench_map
        to_chart = lsq @ t_map
        from_chart = np.linalg.inv(to_chart)
        # Each end's advance per unit metric motion: (R n) . v + w (n x p), w = u_theta / rho.
        n_x, n_z, lever = self.end_rows.T
        approach = np.stack([c * n_x + s * n_z, -s * n_x + c * n_z, lever / rho], axis=1)
        chart = _unit(approach @ from_chart) * self.patch.force
        return PoseCone(
            q=np.asarray(q, dtype=float),
            to_chart=to_chart,
            from_chart=from_chart,
            faces=faces,
            offsets=self.normals @ gravity - self.shrink * np.linalg.norm(faces, axis=1),
            owner=self.owner,
            wrench_map=wrench_map,
            gravity=gravity,
            inertia=inertia,
            normals=self.normals,
            labels=self.labels,
            pairs=self.pairs,
            probes=self.probes,
            starts=self.starts,
            approach=approach,
            approach_chart=chart,
            approach_offset=self.shrink * self.patch.force,
            end_starts=self.end_starts,
            plane_pairs=self.plane_pairs,
            must_push=hemispheres
            and m.must_push
            and bool(m.hold_margins(np.asarray(q, dtype=float)[None])[0] >= 0.0),
        )

    def steer(
        self, q: Array, direction: Array, preference: Array | None = None
    ) -> tuple[int, Array] | None:
        """The stable unit step from pose q (3,) closest to the motion ``direction`` (3,)
        (q coordinates): ``(pusher, dq)`` maximising the cosine (in the metric) between dq
        and the direction plus ``preference[pusher]`` ((P,); -inf excludes a pusher, 0 for
        all when None); None when no allowed pusher has a stable step found.

        Each pusher's closest point of its polyhedral set (:meth:`PoseCone.closest`,
        refined on its face circle) bounds what the pusher can score; pushers are tried
        best bound first, and a pusher is tried only while its bound beats the best step
        found. If the stable-push check rejects the closest point (the limit surface is an
        approximation, and the inertia term is left out), points on the way from it
        towards the set's deepest probe are tried, nearest first. Every step returned
        passes the check for its pusher."""
        q = np.asarray(q, dtype=float)
        d = _unit(np.asarray(direction, dtype=float) * self.metric)
        pref = np.zeros(self.labels) if preference is None else np.asarray(preference, float)
        fresh = self._cached is None or (
            np.linalg.norm((q - self._cached[0]) * self.metric) > _REUSE * self.step
        )
        if fresh:
            self._cache(q)
        best = self._best(q, d, pref, *self._cached[1:])  # type: ignore[misc]
        if best is None and not fresh:
            # The reused pose's sets were too far off here: once more, from this pose.
            self._cache(q)
            best = self._best(q, d, pref, *self._cached[1:])  # type: ignore[misc]
        return best

    def steps(self, q: Array, direction: Array) -> Array:
        """(P, 3) per pusher its own :meth:`steer` step, NaN rows where it has none."""
        out = np.full((self.labels, 3), np.nan)
        for p in range(self.labels):
            only = np.where(np.arange(self.labels) == p, 0.0, -np.inf)
            got = self.steer(q, direction, only)
            if got is not None:
                out[p] = got[1]
        return out

    def _cache(self, q: Array) -> None:
        cone = self.at(q)
        self._cached = (q.copy(), cone, cone.boundary())

    def _best(
        self, q: Array, d: Array, pref: Array, cone: PoseCone, boundary: Candidates
    ) -> tuple[int, Array] | None:
        near, deep, index = cone.closest(d, boundary)
        # Pushers the caller excludes (-inf) are not refined: they are never tried.
        near = cone.refine(d, boundary, near, np.where(np.isfinite(pref), index, -1))
        score = near @ d  # NaN where the set is empty
        bound = np.where(np.isnan(score), -np.inf, score) + pref
        best: tuple[int, Array] | None = None
        best_score = -np.inf
        for p in np.argsort(-bound, kind="stable"):
            if not bound[p] > best_score:
                break
            for u in self._inward(q, cone, near[p], deep[p], int(p)):
                dq = self.step * u / self.metric
                # One motion at a time: the check's single-motion path is the fast one.
                if self.model.feasible_steps(q, dq)[0, p]:
                    score = float(u @ d) + pref[p]
                    if score > best_score:
                        best, best_score = (int(p), dq), score
                    break
        return best

    def _inward(
        self, q: Array, cone: PoseCone, near: Array, deep: Array, p: int
    ) -> Iterator[Array]:
        """Motions (3,) from ``near`` into pusher p's set, nearest first: ``near``, then
        along the chart sphere against the faces active there, at q and at the step's end
        pose (by 0.6 to 9 degrees in u), then on the arc to the deepest probe ``deep``.
        Lazily: the first usually does.

        The step is checked at both of its ends (:meth:`StablePushModel.feasible_steps`),
        and a turning step turns the pusher's cone against the gravity and the patch's
        friction: the faces that bound the end pose's set near ``near`` are where the
        step must pull in, and the start pose's set does not have them."""
        yield near
        pull = self._pull(cone, near, p)
        end = self.at(q + self.step * near / self.metric, hemispheres=False)
        pull_end = self._pull(end, near, p)
        if pull_end is not None:
            pull = pull_end if pull is None else _unit(pull + pull_end)
        if pull is not None:
            for t in _PULL_IN:
                yield _unit(near + t * pull)
        for f in _TOWARDS_DEEP:
            yield _unit(near * (1 - f) + deep * f)

    def _pull(self, cone: PoseCone, near: Array, p: int) -> Array | None:
        """(3,) unit metric direction from the motion ``near`` (3,) into pusher p's set
        at the cone's pose, against its faces active at ``near`` (within ``_ACTIVE`` of
        their circle or beyond it); None where none is."""
        y = cone.chart(near)
        own = cone.owner == p
        a = cone.faces[own]
        slack = cone.offsets[own] - a @ y
        active = slack < _ACTIVE * self.patch.force
        if not active.any():
            return None
        g = -a[active].sum(axis=0)
        g -= (g @ y) * y  # tangent to the sphere at y
        # The same direction in u, where the angles are measured.
        v = cone.motion(_unit(y + 1e-6 * g / max(float(np.linalg.norm(g)), 1e-300))) - near
        size = float(np.linalg.norm(v))
        return v / size if size > 0 else None


__all__ = ["Candidates", "Circles", "MotionCones", "PatchLimitSurface", "PoseCone"]
