"""The mechanics of stable prehensile pushing (paper §IV).

- :mod:`~planner.mechanics.geometry`: planar geometry in the XZ plane (frames, polygons).
- :mod:`~planner.mechanics.contacts`: finger patches and pushers as point contacts (§IV-A).
- :mod:`~planner.mechanics.friction_cone`: generalized friction cones, sticking sets (§IV-B).
- :mod:`~planner.mechanics.stable_push`: the stable-push check, eq. 8 and 9 (§IV-C to E).

Nothing here imports :mod:`planner.scenario` at run time: the scenario document is built on
the geometry, and the mechanics read the scenario it produces.
"""

from planner.mechanics.stable_push import PushCheck, PusherVerdict, StablePushModel, check_push

__all__ = ["PushCheck", "PusherVerdict", "StablePushModel", "check_push"]
