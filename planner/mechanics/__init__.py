"""The mechanics of stable prehensile pushing (paper §IV).

- :mod:`~planner.mechanics.geometry`: planar geometry in the XZ plane (frames, polygons).
- :mod:`~planner.mechanics.contacts`: finger patches and pushers as point contacts (§IV-A).
- :mod:`~planner.mechanics.friction_cone`: generalized friction cones, sticking sets (§IV-B).
- :mod:`~planner.mechanics.limit_surface`: the friction limit surface of a pressed finger
  patch (uniform disc, exact or ellipsoidal): gauge, and the wrench of a sliding patch.
- :mod:`~planner.mechanics.grasp_hold`: can the patch alone hold the object at rest?
- :mod:`~planner.mechanics.stable_push`: the stable-push check, eq. 8 and 9 (§IV-C to E).

Nothing here imports :mod:`planner.scenario` at run time: the scenario document is built on
the geometry, and the mechanics read the scenario it produces.
"""

from planner.mechanics.grasp_hold import GraspHold, grasp_hold, hold_margin
from planner.mechanics.limit_surface import LimitSurface, patch_limit_surface
from planner.mechanics.stable_push import PushCheck, PusherVerdict, StablePushModel, check_push

__all__ = [
    "GraspHold",
    "LimitSurface",
    "PushCheck",
    "PusherVerdict",
    "StablePushModel",
    "check_push",
    "grasp_hold",
    "hold_margin",
    "patch_limit_surface",
]
