"""Planning stable pushing strategies (paper §V): T-RRT* over q = (x, z, theta).

The search knows nothing of mechanics: it asks a state validator and a motion validator
(:mod:`~planner.search.trrt`), which :func:`planner.planning.plan_regrasp` builds from the
mechanics.
"""

from planner.search.trrt import Progress, TRRTResult, TRRTSettings, TRRTStar

__all__ = ["Progress", "TRRTResult", "TRRTSettings", "TRRTStar"]
