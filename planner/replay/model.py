"""The MuJoCo model of a scenario: object, two fingers and one jointed pusher per pusher.

Nothing here uses the planner's mechanics: the model is built from the scenario's geometry
and physical numbers only, so that the replay is an independent check.

- The object moves in the grasp plane on slide joints along X and Z and a hinge about +Y,
  so its three joint positions are exactly ``q = (x, z, theta)`` (DESIGN.md §1).
- Each finger pad is an array of small spheres at the scenario's finger points (a centre
  point and rings of equal-area points; ``pads="dense"`` gives the physical pad instead,
  many spheres spread uniformly over the disc, see :func:`pad_layout`), so the normal
  pressure is uniform and the torsional friction of the patch comes out right. By
  default (``independent_pads``) every sphere
  rides on its own Y slide joint, squeezed by its own constant-force motor with its
  share ``grip/n`` of the grip force and damped: MuJoCo's convex contact model pushes
  sliding contacts apart a little, so a force-driven pad bounces; one rigid pad bounces
  as a whole and leaves the object held by the pusher alone for a step every few
  milliseconds (the pusher then slips under the weight), while independent spheres with
  slightly detuned masses bounce out of step and the net finger force stays steady.
  Either way the time-averaged normal force of every sphere is exactly its motor force,
  so the time-averaged friction is right. ``independent_pads=False`` gives the rigid pad
  (one Y joint per finger).
- Each pusher is a heavy, gravity-compensated body on its own (x, z, theta) joints whose
  qpos/qvel the replay overwrites before every step (a mocap body would hide its velocity
  from the contact solver). Its contacts are small spheres along the pusher, touching the
  object's edge at the pose where the pusher's joints equal the object's. It also has a
  Y slide joint, held at 0 by the replay: without it neither body of a pusher contact can
  move along Y, one of the contact's two friction directions, and MuJoCo's noslip pass
  (``mju_QCQP2``, which gives up on a singular 2x2 block: ``det < 1e-10``) then sets that
  contact's friction to *zero* instead of clamping it to the cone whenever the friction it
  wants reaches ``mu N``. The pusher lost all its friction for a step several times a
  second, which a low-friction pusher (0.2) showed as slip creeping at ~0.1 mm/s while its
  force stayed at a fifth of its friction cone. The Y joint gives that direction the
  pusher's mobility (1/PUSHER_MASS), which makes the block regular and moves nothing.
- The pusher's spheres are the scenario's pusher points (its ``points``, 5 by default):
  a rigid line's wrench set is the sum of its end cones, so any count from 2 spans it.
  Inside that set the share of each sphere is indeterminate; MuJoCo puts the least
  loaded ones at their limit and the rest below, which moves nothing (one sticking
  sphere holds the rigid pusher). Slip accrues only when the total T/N is at the cone
  (and from the friction rows' velocity lag, about 8 um per speed ramp of a face point
  moving at 16 mm/s at the default step; ``dv (1/b - dt)`` for a change dv of the face
  speed, see :func:`model_xml`'s ``deadbeat_pushers``). The verdict of a push that is
  clearly inside or outside the cone does not depend on the count or the timestep; the
  slip of one that leaves the cone for part of a step does (MuJoCo's soft sliding contact
  pushes the pusher off), which is why the replay also reports the mechanics' margin
  between the planned poses (:func:`planner.replay.run.push_margins`). Numbers:
  docs/DESIGN.md §5.
- All contacts are explicit pairs carrying the scenario's friction; geoms collide with
  nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np

from planner.mechanics.contacts import disc_points, pusher_contacts
from planner.mechanics.geometry import Array
from planner.scenario import Scenario

TIMESTEP = 5e-4
SOLREF = "0.002 1"
SOLIMP = "0.99 0.999 0.0001 0.5 2"
OPTIONS = {
    "cone": "elliptic",
    "impratio": "10",
    # The noslip pass is what keeps a sticking contact from creeping (MuJoCo's main solver
    # lets a sticking contact slip at v = R f / b, 0.16 mm/s for the pivot's centre pad).
    # Its stopping test scales the improvement by 1 / (meaninertia * nv), which the 1e4 kg
    # pushers inflate ~1e5 fold: the default 1e-6 stopped it after one or two sweeps. It
    # needs ~100 sweeps to converge on the coupled pad contacts (the pivot: 1.17 mm of slip
    # at 10, 0.67 at 30, 0.10 at 60, 0.011 at 100 and 0.012 at 200).
    "noslip_iterations": "100",
    "noslip_tolerance": "1e-14",
    "solver": "Newton",
    "tolerance": "1e-8",
    "integrator": "implicitfast",
    "jacobian": "sparse",  # 50 dofs with the independent pads: sparse is ~5x faster
}
DENSE_PAD_SPHERES = 48  # per finger: their mean radius is 2R/3 to 1e-4
DENSE_PAD_GROUPS = 16
# The dense pad's solver. A sticking contact creeps at v = R f / b with R the friction
# regulariser, which impratio divides (a grasp near its hold limit, 1 s, no noslip:
# 0.24 mm of creep at impratio 10, 0.033 mm at 100, 0.006 mm at 300). The pushers carry
# ~30x a pad sphere's friction and need the noslip pass on top: with 10 sweeps the left
# pusher of a rectangular-prism-large plan (seed 1) slipped 0.122 mm on a step the model
# keeps with 15% to spare (0.173 mm at impratio 1000), with 100 sweeps it sticks (28 s
# against 15 s for that replay). Fewer sweeps measure the solver, not the plan.
DENSE_PAD_OPTIONS = {"noslip_iterations": "100", "impratio": "300"}
FINGER_SPHERE_RADIUS = 5e-4
FINGER_MASS = 0.05  # kg
FINGER_DAMPING = 20.0  # N s/m along Y
PUSHER_SPHERE_RADIUS = 5e-4
PUSHER_MASS = 1e4  # kg: the contact solver moves it by nothing measurable
PUSHER_INERTIA = 1e2  # kg m^2 about Y
PAD_DEPTH = 2e-3  # m: depth of the object-side geom each pusher touches
PAD_OVERHANG = 3e-3  # m: pad length beyond the pusher's ends, so slip keeps a flat face
PARK = np.array([0.0, 1.0, 0.0])  # where idle pushers wait: 1 m above the grasp
MIN_FRICTION = 1e-5  # MuJoCo's smallest friction coefficient


def sunflower(center: Array, radius: float, n: int, *, centre_point: bool = True) -> Array:
    """n points on a uniform-area spiral over the disc: point k sits at the median radius
    of its own 1/n share of the area, turned by the golden angle from the previous one.
    With ``centre_point`` point 0 sits at the centre itself: a point exactly there is what
    sticks when the patch pivots about it (paper §IV-E); a real patch has no point carrying
    a finite share of the grip, so the dense pad goes without."""
    k = np.arange(n)
    r = radius * np.sqrt((k + 0.5) / n)
    if centre_point:
        r[0] = 0.0
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.asarray(center, dtype=float) + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def resolved_pads(fingers, pads: str) -> str:
    """ "points" (the scenario's finger points) or "dense" (the physical pad) for the
    ``pads`` setting "scenario" or "dense" (see :func:`pad_layout`)."""
    if pads == "scenario":
        return "points"
    if pads == "dense":
        return "dense"
    raise ValueError(f"pads must be 'scenario' or 'dense', not {pads!r}")


def pad_layout(fingers, pads: str, independent: bool = True) -> tuple[Array, list[list[int]]]:
    """Where one finger's contact spheres sit (``(n, 2)``, gripper frame) and how they are
    grouped onto Y joints (each group one body, one motor: equal penetration, so equal
    normal force for every sphere of a group).

    - ``"scenario"``: the scenario's own finger points (a centre point and its rings,
      :func:`planner.mechanics.contacts.disc_points`), one joint per sphere (one joint
      in all unless ``independent``). For the paper's point-contact patch the layout is
      part of the scenario, like a pusher's points: how much grip the centre point
      carries decides whether a pivot can stick. For a continuous patch it is a
      19-point (rings 2) stand-in with 1/19 of the grip at the centre; the dense pad is
      the physical one, but it is not the default yet: it costs ~4x per simulated
      second (48 spheres a finger, 100 noslip sweeps).
    - ``"dense"``: the physical pad, whatever the scenario's discretisation:
      ``DENSE_PAD_SPHERES`` spheres on a uniform-area spiral without a centre point, on
      ``DENSE_PAD_GROUPS`` joints (and ``DENSE_PAD_OPTIONS`` for the solver); sphere k
      rides on joint ``k mod G``, so every group is itself spread over the whole disc and
      a group's bounce leaves the pressure uniform on average."""
    centre = np.asarray(fingers.center, dtype=float)
    pads = resolved_pads(fingers, pads)
    if pads == "points":
        pts = disc_points(centre, fingers.radius, fingers.rings)
        n = len(pts)
        return pts, ([[k] for k in range(n)] if independent else [list(range(n))])
    n, g = DENSE_PAD_SPHERES, DENSE_PAD_GROUPS
    pts = sunflower(centre, fingers.radius, n, centre_point=False)
    return pts, [list(range(j, n, g)) for j in range(g)]


@dataclass(frozen=True)
class PusherGeometry:
    """One pusher's contact spheres and the object-side pad they touch (object frame)."""

    name: str
    friction: float
    centers: Array
    """(k, 2) sphere centres, object frame: on the edge, backed off by the radius."""
    points: Array
    """(k, 2) contact points on the edge, object frame."""
    tangent: Array
    normal: Array
    """Inward unit normal of the edge, object frame."""


def pusher_geometry(scenario: Scenario) -> list[PusherGeometry]:
    out = []
    for spec in scenario.spec.pushers:
        pc = pusher_contacts(spec, scenario.profile)
        n, t = pc.normals[0], pc.tangents[0]
        out.append(
            PusherGeometry(
                name=spec.name,
                friction=spec.friction,
                centers=pc.points - PUSHER_SPHERE_RADIUS * n,
                points=pc.points.copy(),
                tangent=t.copy(),
                normal=n.copy(),
            )
        )
    return out


@dataclass
class ReplayModel:
    """A compiled model and where its parts live in qpos/qvel/ctrl."""

    model: object  # mujoco.MjModel
    scenario: Scenario
    pushers: list[PusherGeometry]
    object_qpos: slice
    object_qvel: slice
    pusher_qpos: list[slice]
    pusher_qvel: list[slice]
    pusher_geoms: list[set[int]] = field(default_factory=list)
    """Geom ids of each pusher's spheres."""
    xml: str = ""
    pusher_y: list[tuple[int, int]] = field(default_factory=list)
    """(qpos, qvel) address of each pusher's Y slide joint (held at 0)."""

    def new_data(self, start: Array | None = None, grip_force: float | None = None):
        """Fresh MjData with the object at ``start`` (the scenario's start if None),
        pushers parked, fingers squeezing with the grip force (the scenario's if None)."""
        import mujoco

        data = mujoco.MjData(self.model)
        data.qpos[self.object_qpos] = self.scenario.start if start is None else start
        for i in range(len(self.pushers)):
            self.park(data, i)
        grip = self.scenario.spec.fingers.grip_force if grip_force is None else grip_force
        data.ctrl[:] = grip
        mujoco.mj_forward(self.model, data)
        return data

    def _hold_y(self, data, i: int) -> None:
        if self.pusher_y:
            qa, va = self.pusher_y[i]
            data.qpos[qa] = 0.0
            data.qvel[va] = 0.0

    def park(self, data, i: int) -> None:
        data.qpos[self.pusher_qpos[i]] = PARK
        data.qvel[self.pusher_qvel[i]] = 0.0
        self._hold_y(data, i)

    def place(self, data, i: int, q: Array, dq: Array) -> None:
        """Pusher i at the object pose q (it sticks there) moving with velocity dq."""
        data.qpos[self.pusher_qpos[i]] = q
        data.qvel[self.pusher_qvel[i]] = dq
        self._hold_y(data, i)

    def object_pose(self, data) -> Array:
        return np.array(data.qpos[self.object_qpos])


def _attrs(**kw: object) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items())


def _vec(*v: float) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _planar_joints(prefix: str) -> str:
    return (
        f'<joint name="{prefix}_x" type="slide" axis="1 0 0"/>'
        f'<joint name="{prefix}_z" type="slide" axis="0 0 1"/>'
        f'<joint name="{prefix}_theta" type="hinge" axis="0 1 0"/>'
    )


def _box_about_y(center: Array, along: Array, half_along: float, half_across: float, half_y):
    """A box geom's attributes: centre (x, z), local X along the unit vector ``along``."""
    phi = math.atan2(-along[1], along[0])  # rotation about +Y taking X to ``along``
    return dict(
        type="box",
        pos=_vec(center[0], 0.0, center[1]),
        euler=_vec(0.0, phi, 0.0),
        size=_vec(half_along, half_y, half_across),
    )


def _pair(g1: str, g2: str, mu: float, **extra) -> str:
    if mu < MIN_FRICTION:
        return f"<pair {_attrs(geom1=g1, geom2=g2, condim=1, solref=SOLREF, solimp=SOLIMP)}/>"
    friction = _vec(mu, mu, 1e-3, 1e-4, 1e-4)
    attrs = _attrs(
        geom1=g1, geom2=g2, condim=3, friction=friction, solref=SOLREF, solimp=SOLIMP, **extra
    )
    return f"<pair {attrs}/>"


def model_xml(
    scenario: Scenario,
    *,
    with_pushers: bool = True,
    pads: str = "scenario",
    finger_mass: float = FINGER_MASS,
    finger_damping: float = FINGER_DAMPING,
    independent_pads: bool = True,
    pusher_y_joint: bool = True,
    timestep: float = TIMESTEP,
    deadbeat_pushers: bool = False,
) -> str:
    """The MJCF text of the scenario's model (see the module docstring).

    ``deadbeat_pushers``: the pusher pairs' friction rows take the reference acceleration
    ``-v / dt`` (``solreffriction = (-1, -1/dt)``: a tangential velocity is removed in
    one step) instead of ``-b v`` with MuJoCo's ``b = 2 / (dmax timeconst)``, 1000/s
    here. With ``b`` a sticking contact lags by ``dv (1/b - dt)`` along the face for
    every change ``dv`` of the face speed (docs/DESIGN.md §5); deadbeat it does not."""
    pusher_pair = {"solreffriction": f"-1 {-1.0 / timestep:.9g}"} if deadbeat_pushers else {}
    spec = scenario.spec
    obj, fing = spec.object, spec.fingers
    half_t = 0.5 * obj.thickness
    lo, hi = scenario.profile.min(axis=0), scenario.profile.max(axis=0)
    dense = resolved_pads(fing, pads) == "dense"
    solver = {**OPTIONS, **(DENSE_PAD_OPTIONS if dense else {})}
    options = _attrs(timestep=timestep, gravity=_vec(0, 0, -spec.gravity), **solver)
    body = [
        '<body name="object">',
        _planar_joints("object"),
        "<inertial "
        + _attrs(
            pos=_vec(scenario.com[0], 0.0, scenario.com[1]),
            mass=scenario.mass,
            diaginertia=_vec(*(3 * [scenario.inertia])),
        )
        + "/>",
        # The fingers' face: the profile's bounding box. The grasp keeps the whole finger
        # patch inside the profile, where this box's faces are the object's faces.
        "<geom "
        + _attrs(
            name="object_faces",
            type="box",
            pos=_vec(0.5 * (lo[0] + hi[0]), 0.0, 0.5 * (lo[1] + hi[1])),
            size=_vec(0.5 * (hi[0] - lo[0]), half_t, 0.5 * (hi[1] - lo[1])),
            rgba="0.6 0.6 0.7 0.4",
        )
        + "/>",
    ]
    pushers = pusher_geometry(scenario) if with_pushers else []
    for p in pushers:
        ends = p.points @ p.tangent
        mid = p.points[0] + p.tangent * (0.5 * (ends.max() + ends.min()) - ends[0])
        half_len = 0.5 * (ends.max() - ends.min()) + PAD_OVERHANG
        pad = _box_about_y(
            mid + 0.5 * PAD_DEPTH * p.normal, p.tangent, half_len, 0.5 * PAD_DEPTH, half_t
        )
        body.append(f"<geom {_attrs(name=f'pad_{p.name}', rgba='0.8 0.5 0.2 0.5', **pad)}/>")
    body.append("</body>")

    pairs = []
    pad_pts, groups = pad_layout(fing, pads, independent_pads)
    n_pad = len(pad_pts)
    independent = len(groups) > 1
    r = FINGER_SPHERE_RADIUS
    actuators = []
    for side, sign in (("left", -1.0), ("right", 1.0)):
        for g, members in enumerate(groups):
            share = len(members) / n_pad
            # Detuned masses: identical pads would bounce in step (see module docstring).
            detune = 1.0 + 0.3 * math.sin(2.399963 * (g + 1)) if independent else 1.0
            name = f"finger_{side}_{g}" if independent else f"finger_{side}"
            body.append(f'<body name="{name}" pos="{_vec(0, sign * half_t, 0)}">')
            body.append(
                f"<joint {_attrs(name=name, type='slide', axis=_vec(0, -sign, 0))} "
                f"{_attrs(damping=finger_damping * share)}/>"
            )
            inertial = _attrs(
                pos="0 0 0", mass=finger_mass * share * detune, diaginertia="1e-6 1e-6 1e-6"
            )
            body.append(f"<inertial {inertial}/>")
            for k in members:
                px, pz = pad_pts[k]
                geom = f"finger_{side}_{k}_pad"
                attrs = _attrs(name=geom, type="sphere", size=r, pos=_vec(px, sign * r, pz))
                body.append(f"<geom {attrs}/>")
                pairs.append(_pair(geom, "object_faces", fing.friction))
            body.append("</body>")
            actuators.append(f"<motor {_attrs(name=f'grip_{name}', joint=name, gear=share)}/>")

    for p in pushers:
        body.append(f'<body name="pusher_{p.name}" gravcomp="1">')
        body.append(_planar_joints(f"pusher_{p.name}"))
        if pusher_y_joint:  # see the module docstring
            body.append(f'<joint name="pusher_{p.name}_y" type="slide" axis="0 1 0"/>')
        body.append(
            "<inertial "
            + _attrs(pos="0 0 0", mass=PUSHER_MASS, diaginertia=_vec(*(3 * [PUSHER_INERTIA])))
            + "/>"
        )
        for k, c in enumerate(p.centers):
            name = f"pusher_{p.name}_{k}"
            attrs = _attrs(
                name=name, type="sphere", size=PUSHER_SPHERE_RADIUS, pos=_vec(c[0], 0, c[1])
            )
            body.append(f"<geom {attrs} rgba='0.2 0.7 0.3 1'/>")
            pairs.append(_pair(name, f"pad_{p.name}", p.friction, **pusher_pair))
        body.append("</body>")

    return "\n".join(
        [
            f"<mujoco {_attrs(model=f'prepush-replay {spec.name}')}>",
            '<compiler angle="radian" autolimits="true"/>',
            f"<option {options}/>",
            '<default><geom contype="0" conaffinity="0"/></default>',
            "<worldbody>",
            *body,
            "</worldbody>",
            "<contact>",
            *pairs,
            "</contact>",
            "<actuator>",
            *actuators,
            "</actuator>",
            "</mujoco>",
        ]
    )


def build_model(scenario: Scenario, **options) -> ReplayModel:
    """Compile :func:`model_xml` and index it. ``options`` go to :func:`model_xml`."""
    import mujoco

    xml = model_xml(scenario, **options)
    model = mujoco.MjModel.from_xml_string(xml)

    def dofs(prefix: str) -> tuple[slice, slice]:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{prefix}_x")
        a, v = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        return slice(a, a + 3), slice(v, v + 3)

    obj_q, obj_v = dofs("object")
    pushers = pusher_geometry(scenario) if options.get("with_pushers", True) else []
    pq, pv, pg, py = [], [], [], []
    for p in pushers:
        q, v = dofs(f"pusher_{p.name}")
        pq.append(q)
        pv.append(v)
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"pusher_{p.name}")
        pg.append({g for g in range(model.ngeom) if model.geom_bodyid[g] == b})
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"pusher_{p.name}_y")
        if j >= 0:
            py.append((int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])))
    return ReplayModel(model, scenario, pushers, obj_q, obj_v, pq, pv, pg, xml, py)


__all__ = [
    "ReplayModel",
    "build_model",
    "model_xml",
    "pad_layout",
    "pusher_geometry",
    "resolved_pads",
    "sunflower",
]
