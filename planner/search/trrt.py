"""T-RRT* (paper §V-B, Algorithm 1) over q = (x, z, theta), generic over the mechanics.

Like OMPL, the planner knows nothing of pushing: it asks

- ``motion_valid(q, dq) -> (B, P) bool``: for B unit steps from q (B, 3) by dq (B, 3),
  which of the P *labels* (pushers) can make the step, and
- ``state_valid(q) -> (B,) bool``: may the configuration be visited (grasp, workspace);
- ``rest_valid(q) -> (B,) bool`` (optional): may the labels change there, and may a path
  end there? (For pushing: the grasp alone holds the object at rest, so any pusher
  schedule, break-before-make included, keeps it.) Labels change only at such nodes, and
  only such nodes count as reaching the goal;
- optionally ``steer(q, direction, preference) -> (label, dq) | None``: a unit step dq
  from q (3,) that ``motion_valid`` accepts for ``label``, maximising its cosine (in the
  metric) with ``direction`` plus ``preference[label]`` ((P,), -inf: not that label), or
  None; like OMPL's directed control sampler. With it, an extension whose straight step
  fails takes the closest feasible step instead, and stops only where no label can move
  towards its target.

Which pusher is in contact is part of the search state: every node keeps, per label, the
cheapest way found to arrive there pushing with that label (cost, parent node, parent's
label). A path's cost adds ``keep_cost`` per unit step and ``switch_cost`` whenever the
label changes (a switch-over), so RRT*'s ``optimEdge`` and ``rewire`` minimise
switch-overs first and length second. The transition test of T-RRT (Jaillet et al. 2010)
uses the distance to the goal as the configuration cost.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from planner.mechanics.geometry import Array, sphere_points
from planner.search.anytime import push_shortcut

MotionValidator = Callable[[Array, Array], Array]
StateValidator = Callable[[Array], Array]
Steer = Callable[[Array, Array, Array], "tuple[int, Array] | None"]

NO_LABEL = -1
# Unit steps of an extension checked per batch call after the first two.
_CHUNK = 8
# Steering: how much nearer (in cosine) another label's step must aim than the branch's
# own label's to switch over.
_KEEP_LABEL_BONUS = 0.3
# Steering: where a switch-over would take the branch past the threshold, it keeps its
# pusher only while that pusher's closest step aims at least this much (cosine) towards
# the target; a branch that kept it for any progress at all wandered along curved
# pushes far from the goal.
_KEEP_MIN_TOWARD = 0.5
# Unit steps towards the goal checked ahead for each goal-extension candidate.
_GOAL_LOOKAHEAD = 12


@dataclass(frozen=True)
class TRRTSettings:
    step: float = 1e-3
    """Unit step length in the metric d = |(dx, dz, rho dtheta)|, m."""
    rho: float = 0.03
    goal_position_tolerance: float = 1e-3
    goal_angle_tolerance: float = math.radians(1.0)
    goal_bias: float = 0.1
    max_switch_overs: int = 0
    """The stopping threshold: the search ends once its best plan has at most this many
    switch-overs (or at its budget, with the best plan it has). Never a cap."""
    switch_over_cap: int | None = None
    """A hard cap: no branch switches over more often than this (None: no cap)."""
    time_limit: float = 5.0
    max_iterations: int = 200_000
    max_nodes: int = 200_000
    seed: int = 0
    switch_cost: float = 1.0
    keep_cost: float = 0.1
    near_radius: float = 5e-3
    near_count: int = 12
    max_extend_steps: int = 60
    goal_candidates: int = 8
    """Nodes near the goal (and as many random ones) tried for a goal-biased extension."""
    goal_region_bias: float = 0.1
    """Probability of sampling around the goal (normal, ``goal_region_sigma`` in metric)."""
    goal_region_sigma: float = 5e-3
    shortcut_rate: float = 0.2
    """Once a plan exists, the fraction of iterations spent shortcutting it by a straight
    push."""
    push_shortcut_rate: float = 0.15
    """... by one pusher's steered push through its later pushes (with a ``steer``)."""
    keep_pusher_rate: float = 0.4
    """Fraction of random extensions that only take steps with the parent's pusher."""
    steer_goal_rate: float = 1.0
    """With a ``steer`` callable: the share of extensions towards the goal that steer."""
    steer_region_rate: float = 0.0
    """... of extensions towards samples around the goal."""
    steer_rate: float = 0.0
    """... of random extensions (exploring: steering them grows long curved branches
    that cost time and rarely help; measured with benchmarks/bench_steer.py)."""
    steer_improve_rate: float = 0.0
    """... of every extension once a plan exists: improving it is about switch-overs,
    which straight pushes save (on Table II's pivot, steering on grew 40% more nodes)."""
    steer_max_steps: int = 60
    """Unit steps a steered extension may take."""
    steer_min_progress: float = 0.0
    """A steered step must aim at least this much (cosine) towards the target."""
    temperature: float = 0.05
    temperature_rate: float = 2.0
    max_fails: int = 5
    bounds_low: tuple[float, float, float] = (-0.05, -0.05, -math.pi)
    bounds_high: tuple[float, float, float] = (0.05, 0.05, math.pi)
    progress_every: float = 0.05
    """Seconds between progress reports."""


@dataclass
class Progress:
    """What the planner reports while it runs (and once more at the end)."""

    iteration: int
    nodes: int
    elapsed: float
    best_cost: float | None
    best_switch_overs: int | None
    temperature: float
    new_edges: Array
    """(E, 2, 3) (parent q, child q) of nodes added since the last report."""
    new_labels: Array
    """(E,) label of each new edge."""
    done: bool = False
    best_path: tuple[Array, Array] | None = None
    """When the best plan changed since the last report: its nodes' configurations
    (N, 3) and the label of the edge into each (N,) (the root's: NO_LABEL)."""
    best_plan: object | None = None
    """What the caller's layer makes of ``best_path`` (planning: a Plan)."""


class Tree:
    """Nodes in flat numpy arrays grown by doubling, so memory stays proportional to size.

    Per node i and label l: ``cost[i, l]`` (inf if not reached with l), ``parent[i, l]``
    and ``parent_label[i, l]``, ``switches[i, l]`` along that path. Per node, the unit step
    it was grown by: from node ``grown_from[i]`` (-1: none, or not a checked unit step),
    feasible with the labels ``step_ok[i]`` (P,) (every label's verdict, before an
    extension narrows them).
    """

    def __init__(self, labels: int, capacity: int = 1024):
        self.labels = labels
        self.q = np.zeros((capacity, 3))
        self.cost = np.full((capacity, labels), np.inf)
        self.parent = np.full((capacity, labels), -1, dtype=np.int64)
        self.parent_label = np.full((capacity, labels), NO_LABEL, dtype=np.int64)
        self.switches = np.zeros((capacity, labels), dtype=np.int64)
        self.rest = np.ones(capacity, dtype=bool)
        """Per node: may the label change here (``rest_valid``)?"""
        self.grown_from = np.full(capacity, -1, dtype=np.int64)
        self.step_ok = np.zeros((capacity, labels), dtype=bool)
        self.children: dict[tuple[int, int], list[tuple[int, int]]] = {}
        self.size = 0

    def _grow(self) -> None:
        n = 2 * len(self.q)
        self.q = np.resize(self.q, (n, 3))
        self.rest = np.resize(self.rest, n)
        for name, fill in (
            ("cost", np.inf),
            ("parent", -1),
            ("parent_label", NO_LABEL),
            ("switches", 0),
            ("grown_from", -1),
            ("step_ok", False),
        ):
            old = getattr(self, name)
            new = np.full((n, *old.shape[1:]), fill, dtype=old.dtype)
            new[: len(old)] = old
            setattr(self, name, new)

    def add(self, q: Array, rest: bool = True) -> int:
        if self.size == len(self.q):
            self._grow()
        self.q[self.size] = q
        self.rest[self.size] = rest
        self.size += 1
        return self.size - 1

    def link(self, i: int, label: int, parent: int, parent_label: int, cost: float, sw: int):
        """Arrive at node i with ``label`` from (parent, parent_label)."""
        old = (int(self.parent[i, label]), int(self.parent_label[i, label]))
        if old[0] >= 0:
            self.children[old].remove((i, label))
        self.parent[i, label] = parent
        self.parent_label[i, label] = parent_label
        self.cost[i, label] = cost
        self.switches[i, label] = sw
        self.children.setdefault((parent, parent_label), []).append((i, label))

    def best_label(self, i: int) -> int:
        """The label with the fewest switch-overs, then the least cost (reached ones)."""
        reached = np.isfinite(self.cost[i])
        sw = np.where(reached, self.switches[i], np.iinfo(np.int64).max)
        return int(np.lexsort((self.cost[i], sw))[0])

    def path(self, i: int, label: int) -> tuple[list[int], list[int]]:
        """Nodes from the root to i, and the label of the edge into each (root: NO_LABEL)."""
        nodes, labels = [], []
        while i >= 0:
            nodes.append(i)
            labels.append(label)
            i, label = int(self.parent[i, label]), int(self.parent_label[i, label])
        labels[-1] = NO_LABEL
        return nodes[::-1], labels[::-1]

    def is_ancestor(self, node: int, label: int, i: int, label_i: int) -> bool:
        while i >= 0:
            if i == node and label_i == label:
                return True
            i, label_i = int(self.parent[i, label_i]), int(self.parent_label[i, label_i])
        return False

    def shift_subtree(self, i: int, label: int, dcost: float, dsw: int) -> None:
        stack = list(self.children.get((i, label), []))
        while stack:
            j, lab = stack.pop()
            self.cost[j, lab] += dcost
            self.switches[j, lab] += dsw
            stack.extend(self.children.get((j, lab), []))


class NearestNeighbors:
    """k-d tree over the metric coordinates (x, z, rho*theta), rebuilt in batches; nodes
    added since the last rebuild are scanned directly (at most ``batch`` of them)."""

    def __init__(self, rho: float, batch: int = 512):
        self.scale = np.array([1.0, 1.0, rho])
        self.batch = batch
        self.kd: cKDTree | None = None
        self.indexed = 0
        self.points = np.zeros((1024, 3))
        self.size = 0

    def add(self, q: Array) -> None:
        if self.size == len(self.points):
            self.points = np.resize(self.points, (2 * self.size, 3))
        self.points[self.size] = q * self.scale
        self.size += 1
        if self.size - self.indexed >= self.batch:
            self.kd = cKDTree(self.points[: self.size])
            self.indexed = self.size

    def nearest(self, q: Array) -> int:
        return int(self.near(q, math.inf, 1)[0])

    def k_nearest(self, q: Array, count: int) -> np.ndarray:
        """Indices of up to ``count`` nearest nodes, nearest first."""
        return self.near(q, math.inf, count)

    def near(self, q: Array, radius: float, count: int) -> np.ndarray:
        """Indices of up to ``count`` nodes within ``radius``, nearest first."""
        x = q * self.scale
        dist = np.zeros(0)
        idx = np.zeros(0, dtype=np.int64)
        if self.kd is not None:
            d, i = self.kd.query(x, k=min(count, self.indexed), distance_upper_bound=radius)
            d, i = np.atleast_1d(d), np.atleast_1d(i)
            keep = i < self.indexed
            dist, idx = d[keep], i[keep].astype(np.int64)
        if self.size > self.indexed:
            # Squared distances: the same order, without the square roots.
            gap = self.points[self.indexed : self.size] - x
            d2 = (gap * gap).sum(axis=1)
            i = np.flatnonzero(d2 <= radius * radius)
            if len(i) > count:
                i = i[np.argpartition(d2[i], count - 1)[:count]]
            if self.kd is None:
                return self.indexed + i[np.argsort(d2[i], kind="stable")]
            dist = np.concatenate([dist, np.sqrt(d2[i])])
            idx = np.concatenate([idx, self.indexed + i])
        return idx[np.argsort(dist, kind="stable")[:count]]


@dataclass(frozen=True)
class _Search:
    """What one call of :meth:`TRRTStar.plan` grows towards."""

    tree: Tree
    nn: NearestNeighbors
    goal: Array
    goal_scale: float
    """The start's distance to the goal: T-RRT's configuration cost is the distance to
    the goal divided by it."""
    deadline: float
    """The planner's ``clock()`` at which the time budget ends."""


@dataclass(frozen=True)
class Blocked:
    """What kept the search from the goal, when the budget ended without a plan."""

    kind: str
    """"no motion": no label can make any unit step from the start; "no valid motion":
    the steps some label can make from the start all leave the valid states; "stalled":
    the tree grew but got no nearer to the goal than ``nearest``."""
    nearest: Array
    """(3,) the node nearest the goal (metric)."""
    distance: float
    """Its metric distance to the goal."""
    moving: Array
    """(P,) bool: labels with some feasible, valid unit step from the start (probed)."""


@dataclass
class TRRTResult:
    found: bool
    reason: str
    """goal reached, time limit, iteration limit, node limit, cancelled, invalid goal."""
    path: list[int]
    """Node indices from the root to the best goal node."""
    labels: list[int]
    """Label of the edge into each node of ``path`` (NO_LABEL for the root)."""
    tree: Tree
    iterations: int
    elapsed: float
    history: list[tuple[float, int, float, int, int]]
    """(time, iteration, cost, switch-overs, nodes) each time the best plan improved."""
    stats: dict[str, int]
    blocked: Blocked | None = None
    """Set when the budget (time, iterations, nodes) ended without a plan."""


class TRRTStar:
    """The planner core. ``plan(start, goal)`` grows a tree and returns the best path."""

    def __init__(
        self,
        motion_valid: MotionValidator,
        state_valid: StateValidator,
        labels: int,
        settings: TRRTSettings,
        rest_valid: StateValidator | None = None,
        steer: Steer | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.motion_valid = motion_valid
        self.clock = clock
        """Seconds, for the time budget (a test may pass its own)."""
        self.state_valid = state_valid
        self.rest_valid = rest_valid
        self.steer = steer
        self.labels = labels
        self._label_index = np.arange(labels)
        self.s = settings
        self.scale = np.array([1.0, 1.0, settings.rho])
        self.rng = np.random.default_rng(settings.seed)
        self.stats: Counter[str] = Counter()
        """Why extensions stopped (transition_rejected, grasp_lost, not_stable,
        no_switch_here) and how many unit steps were added."""
        self.temperature = settings.temperature
        self._fails = 0
        self._samples = np.zeros((0, 3))

    # ------------------------------------------------------------- metric and costs

    def distance(self, a: Array, b: Array) -> Array:
        d = (b - a) * self.scale
        return np.sqrt((d * d).sum(axis=-1))

    def _in_goal_region(self, goal: Array) -> Array:
        """A uniform random configuration within the goal tolerances (3,)."""
        s = self.s
        r = s.goal_position_tolerance * math.sqrt(self.rng.random())
        a = self.rng.uniform(0.0, 2.0 * math.pi)
        dt = self.rng.uniform(-1.0, 1.0) * s.goal_angle_tolerance
        return goal + np.array([r * math.cos(a), r * math.sin(a), dt])

    def _rest(self, q: Array) -> bool:
        """``rest_valid`` for one configuration (3,) (True when none is given)."""
        return True if self.rest_valid is None else bool(self.rest_valid(q[None])[0])

    def _rests(self, q: Array) -> Array:
        """``rest_valid`` for configurations (B, 3) in one call (all True when none)."""
        return np.ones(len(q), dtype=bool) if self.rest_valid is None else self.rest_valid(q)

    def in_goal(self, q: Array, goal: Array) -> bool:
        return (
            math.hypot(q[0] - goal[0], q[1] - goal[1]) <= self.s.goal_position_tolerance
            and abs(q[2] - goal[2]) <= self.s.goal_angle_tolerance
        )

    def arrival(
        self, cost: Array, switches: Array, rest: Array | bool = True
    ) -> tuple[Array, Array, Array]:
        """Cheapest way to *leave* a node with each label, given its per-label arrival
        costs (..., P): keep the label, or switch over from the cheapest one where the
        node allows it (``rest`` (...,) bool, see ``rest_valid``).
        Returns (cost (..., P), parent label (..., P), switches (..., P))."""
        if cost.ndim == 1:  # one node, the common case: on floats
            one = self._arrival_one(cost.tolist(), switches.tolist(), bool(rest))
            return tuple(np.array(a) for a in one)  # type: ignore[return-value]
        # The cheapest label m to switch over from; every label either keeps its own cost
        # or takes m's plus a switch-over, whichever is less (its own on a tie).
        # (Plain indexing rather than take_along_axis: these arrays are tiny and the
        # generic helper costs more than the arithmetic.)
        flat_cost = cost.reshape(-1, self.labels)
        rows = np.arange(len(flat_cost))
        m = flat_cost.argmin(axis=1)
        shape = (*cost.shape[:-1], 1)
        sw_m = switches.reshape(-1, self.labels)[rows, m].reshape(shape)
        may_switch = np.asarray(rest)[..., None]
        if self.s.switch_over_cap is not None:  # a switch-over past the hard cap: none
            may_switch = may_switch & (sw_m < self.s.switch_over_cap)
        switched = flat_cost[rows, m].reshape(shape) + np.where(
            may_switch, self.s.switch_cost, np.inf
        )
        keep = cost <= switched
        leave = np.where(keep, cost, switched)
        from_label = np.where(keep, self._label_index, m.reshape(shape))
        sw = np.where(keep, switches, sw_m + 1)
        return leave, from_label, sw

    # ------------------------------------------------------------- edges

    def _edge_labels(self, starts: Array, ends: Array) -> Array:
        """(C, P) labels with which each edge start->end (C, 3) is a chain of feasible unit
        steps; all sub-steps of all edges are checked in one batch."""
        lengths = self.distance(starts, ends)
        n_sub = np.maximum(1, np.ceil(lengths / self.s.step - 1e-9)).astype(int)
        first = np.concatenate([[0], np.cumsum(n_sub)[:-1]])
        owner = np.repeat(np.arange(len(starts)), n_sub)
        delta = (ends - starts) / n_sub[:, None]
        # Sub-step k of edge e starts at starts[e] + k delta[e].
        k = np.arange(len(owner)) - first[owner]
        ok = self.motion_valid(starts[owner] + k[:, None] * delta[owner], delta[owner])
        return np.logical_and.reduceat(ok, first, axis=0)

    # ------------------------------------------------------------- main loop

    def plan(
        self,
        start: Array,
        goal: Array,
        on_progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> TRRTResult:
        s = self.s
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        t0 = self.clock()
        tree = Tree(self.labels)
        nn = NearestNeighbors(s.rho)
        tree.add(start)
        tree.cost[0] = 0.0  # the first push is no switch-over, whichever pusher
        nn.add(start)
        low, high = np.asarray(s.bounds_low), np.asarray(s.bounds_high)
        run = _Search(
            tree, nn, goal, max(float(self.distance(start, goal)), s.step), t0 + s.time_limit
        )
        goal_nodes: list[int] = []
        self._goal_nodes = goal_nodes
        best: tuple[int, int] | None = None
        history: list[tuple[float, int, float, int, int]] = []
        reported = 1
        last_report = t0
        reason = "budget"
        it = 0

        def best_key(node: int, label: int) -> tuple[int, float]:
            return int(tree.switches[node, label]), float(tree.cost[node, label])

        def update_best() -> None:
            # Rewiring can lower any goal node's cost, so rank them all again: fewest
            # switch-overs first, then least cost, over every (goal node, pusher).
            nonlocal best
            if not goal_nodes:
                return
            g = np.asarray(goal_nodes)
            cost = tree.cost[g].ravel()
            if not np.isfinite(cost).any():
                return
            sw = tree.switches[g].ravel()
            if s.switch_over_cap is not None:  # (a rewired subtree may have gained some)
                cost = np.where(sw <= s.switch_over_cap, cost, np.inf)
                if not np.isfinite(cost).any():
                    return
            sw = np.where(np.isfinite(cost), sw, np.iinfo(np.int64).max)
            fewest = np.flatnonzero(sw == sw.min())
            k = int(fewest[np.argmin(cost[fewest])])
            node, lab = int(g[k // self.labels]), k % self.labels
            if best is None or best_key(node, lab) < best_key(*best):
                best = (node, lab)
            # A new best, or rewiring lowered the best's own cost: the history records it.
            n_sw, c = best_key(*best)
            if not history or (n_sw, c) < (history[-1][3], history[-1][2]):
                history.append((self.clock() - t0, it, c, n_sw, tree.size))

        reported_best: list = [None]

        def best_path() -> tuple[Array, Array] | None:
            """The best plan's path, if it changed since the last report."""
            if best is None or (best, best_key(*best)) == reported_best[0]:
                return None
            reported_best[0] = (best, best_key(*best))
            nodes, labels = tree.path(*best)
            return tree.q[nodes].copy(), np.asarray(labels)

        def report(done: bool = False) -> None:
            nonlocal reported, last_report
            idx = np.arange(reported, tree.size)
            lab = np.array([tree.best_label(i) for i in idx], dtype=np.int64)
            par = tree.parent[idx, lab] if len(idx) else np.zeros(0, dtype=np.int64)
            on_progress(  # type: ignore[misc]
                Progress(
                    iteration=it,
                    nodes=tree.size,
                    elapsed=self.clock() - t0,
                    best_cost=None if best is None else best_key(*best)[1],
                    best_switch_overs=None if best is None else best_key(*best)[0],
                    temperature=self.temperature,
                    new_edges=np.stack([tree.q[par], tree.q[idx]], axis=1),
                    new_labels=lab,
                    done=done,
                    best_path=best_path(),
                )
            )
            reported = tree.size
            last_report = self.clock()

        if not self.state_valid(goal[None])[0] or not self._rest(goal):
            reason = "invalid goal"  # no search can end there
        while reason != "invalid goal":
            update_best()
            if best is not None and best_key(*best)[0] <= s.max_switch_overs:
                reason = "goal reached"
                break
            now = self.clock()
            if now - t0 >= s.time_limit:
                reason = "time limit"
                break
            if it >= s.max_iterations:
                reason = "iteration limit"
                break
            if tree.size >= s.max_nodes:
                reason = "node limit"
                break
            if should_stop is not None and should_stop():
                reason = "cancelled"
                break
            if on_progress is not None and now - last_report >= s.progress_every:
                report()
            it += 1
            only = None
            if best is not None:
                # Anytime phase: try to replace a stretch of the best path that switches
                # pushers by one straight push, or by one pusher's steered push.
                u = self.rng.random()
                if u < s.shortcut_rate:
                    self._shortcut(tree, nn, *tree.path(*best))
                    continue
                if self.steer is not None and u < s.shortcut_rate + s.push_shortcut_rate:
                    for node in push_shortcut(self, run, *tree.path(*best)):
                        if self.in_goal(tree.q[node], goal) and tree.rest[node]:
                            goal_nodes.append(node)
                    continue
            u = self.rng.random()
            if u < s.goal_bias:
                path = tree.path(*best)[0] if best is not None else []
                # Half the time a point of the goal region rather than its centre: a
                # push that is stable only along a slightly curved line (a rotation
                # about a point near, not at, the finger centre) may still end there.
                target = goal if self.rng.random() < 0.5 else self._in_goal_region(goal)
                parent = self._goal_parent(tree, nn, target, np.asarray(path))
            elif u < s.goal_bias + s.goal_region_bias:
                # The last pushes must arrive along a stable direction, rarely the
                # straight one: denser samples around the goal give them somewhere to
                # start from.
                target = goal + self.rng.normal(0.0, s.goal_region_sigma, 3) / self.scale
                parent = nn.nearest(target)
            else:
                target = self._sample(low, high)
                parent = nn.nearest(target)
                if self.rng.random() < s.keep_pusher_rate:
                    # Grow a branch that keeps one pusher: switch-overs are what the plan
                    # is ranked by, and branches that never switch are rare otherwise.
                    only = tree.best_label(parent) if parent else self.rng.integers(self.labels)
            rate = (
                s.steer_goal_rate
                if u < s.goal_bias
                else s.steer_region_rate
                if u < s.goal_bias + s.goal_region_bias
                else s.steer_rate
            )
            if best is not None:
                rate = s.steer_improve_rate
            steered = self.steer is not None and self.rng.random() < rate
            extend = self._extend_steered if steered else self._extend
            for node in extend(run, parent, target, only):
                if self.in_goal(tree.q[node], goal) and tree.rest[node]:
                    goal_nodes.append(node)

        update_best()
        if on_progress is not None:
            report(done=True)
        elapsed = self.clock() - t0
        stats = dict(self.stats)
        if best is None:
            budget = reason in ("time limit", "iteration limit", "node limit")
            blocked = self._blocked(tree, goal) if budget else None
            return TRRTResult(False, reason, [], [], tree, it, elapsed, history, stats, blocked)
        nodes, labels = tree.path(*best)
        return TRRTResult(True, reason, nodes, labels, tree, it, elapsed, history, stats)

    def _blocked(self, tree: Tree, goal: Array) -> Blocked:
        """Why no plan: probe unit steps from the root in directions all over the sphere
        (and straight at the goal), and find the node nearest the goal."""
        root = tree.q[0]
        axes = np.concatenate([np.eye(3), -np.eye(3)])
        dirs = np.concatenate([sphere_points(256), axes, [(goal - root) * self.scale]])
        dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-300)
        dq = self.s.step * dirs / self.scale
        feasible = self.motion_valid(np.repeat(root[None], len(dq), axis=0), dq)
        valid = self.state_valid(root + dq)
        moving = (feasible & valid[:, None]).any(axis=0)
        d = self.distance(tree.q[: tree.size], goal)
        i = int(np.argmin(d))
        # A tree that grew had some step from the root, whatever the probes found.
        if tree.size == 1 and not feasible.any():
            kind = "no motion"
        elif tree.size == 1 and not moving.any():
            kind = "no valid motion"
        else:
            kind = "stalled"
        return Blocked(kind, tree.q[i].copy(), float(d[i]), moving)

    def _extend(
        self, run: _Search, parent: int, target: Array, only: int | None = None
    ) -> list[int]:
        """Take unit steps from ``parent`` towards ``target`` while each passes the
        transition test, keeps the grasp and is a stable push (Algorithm 1's inner loop),
        until the budget ends. Returns the nodes added."""
        s = self.s
        tree = run.tree
        q0 = tree.q[parent].copy()
        total = float(self.distance(q0, target))
        if total < 1e-12:
            return []
        n_steps = min(math.ceil(total / s.step - 1e-9), s.max_extend_steps)
        frac = np.minimum(np.arange(n_steps + 1) * s.step / total, 1.0)
        chain = q0 + frac[:, None] * (target - q0)
        goal_cost = self.distance(chain, run.goal) / run.goal_scale
        added: list[int] = []
        checked = 0  # steps [0, checked) have grasp and mechanics verdicts
        rest = None  # rest_valid of the chunk's poses, asked when its first node is added
        for k in range(n_steps):
            if self.clock() >= run.deadline:
                break
            if not self._transition_test(goal_cost[k + 1] - goal_cost[k]):
                break
            if k == checked:
                # A few unit steps per batch call: batched, but not wasted when the
                # extension stops early.
                upto = min(k + (2 if k == 0 else _CHUNK), n_steps)
                valid = self.state_valid(chain[k + 1 : upto + 1])
                feasible = self.motion_valid(chain[k:upto], np.diff(chain[k : upto + 1], axis=0))
                base, checked, rest = k, upto, None
            j = k - base
            if not valid[j]:
                self.stats["grasp_lost"] += 1
                break
            step_ok = labels = feasible[j]
            if only is not None:
                labels = labels & (np.arange(self.labels) == only)
            if not labels.any():
                self.stats["not_stable"] += 1
                break
            labels = self._leaving(tree, parent, labels)
            if labels is None:
                break
            if rest is None:
                rest = self._rests(chain[base + 1 : checked + 1])
            self.stats["steps_added"] += 1
            parent = self._connect(
                tree, run.nn, parent, chain[k + 1], labels, bool(rest[j]), step_ok
            )
            added.append(parent)
            if tree.size >= s.max_nodes:
                break
        return added

    def _leaving(
        self, tree: Tree, parent: int, labels: Array, leave: Array | None = None
    ) -> Array | None:
        """Of ``labels`` (P,) those ``parent`` can be left with: where it is no rest_valid
        configuration, only the one it was reached with (None if that leaves none).
        ``leave``: the parent's :meth:`arrival` costs, if already at hand."""
        if leave is None:
            leave = self.arrival(tree.cost[parent], tree.switches[parent], tree.rest[parent])[0]
        labels = labels & np.isfinite(leave)
        if not labels.any():
            self.stats["no_switch_here"] += 1
            return None
        return labels

    def _within_threshold(self, tree: Tree, parent: int, current: int, sw: Array) -> Array:
        """(P,) labels ``parent`` can be left with without the branch (pushing with
        ``current``, -1 for none yet) switching past ``max_switch_overs``, or switching
        again if it already is past it. ``sw``: the switch-overs of the parent's
        :meth:`arrival`. Steering prefers these; it is no cap."""
        limit = self.s.max_switch_overs
        if current >= 0:
            limit = max(limit, int(tree.switches[parent, current]))
        return sw <= limit

    def _steered_step(
        self,
        q: Array,
        gap: Array,
        dist: float,
        labels: Array,
        current: int,
        min_toward: float | None = None,
    ) -> tuple[tuple[int, Array, Array] | None, str]:
        """The feasible unit step from q (3,) closest to the direction ``gap`` (3,) (at
        most ``dist`` long) with one of ``labels`` (P,), ``current`` preferred, aiming
        more than ``min_toward`` (cosine; default ``steer_min_progress``) towards it:
        (label, dq, every label's verdict on it), or None and why not."""
        s = self.s
        if min_toward is None:
            min_toward = s.steer_min_progress
        preference = np.where(labels, 0.0, -np.inf)
        if current >= 0:
            preference[current] += _KEEP_LABEL_BONUS
        got = self.steer(q, gap, preference)  # type: ignore[misc]
        if got is None:
            return None, "not_stable"
        label, step = got
        toward = float((step * self.scale) @ (gap * self.scale)) / (s.step * dist)
        if toward <= min_toward:
            return None, "no_progress"
        dq = step * (min(s.step, dist) / s.step)
        # Every label that can make the step (and the shortened last one).
        step_ok = self.motion_valid(q, dq)[0]
        if not (step_ok & labels).any():
            return None, "not_stable"
        return (label, dq, step_ok), ""

    def _extend_steered(
        self,
        run: _Search,
        parent: int,
        target: Array,
        only: int | None = None,
        arrive: float = 0.0,
        transition: bool = True,
    ) -> list[int]:
        """:meth:`_extend` with steering: each unit step goes straight at ``target`` if
        some label can make it, else takes the feasible step closest to that direction
        (``steer``, the branch's own label preferred); the branch stops where no label can
        move towards the target, at the transition test (unless ``transition`` is off),
        where the grasp is lost, within ``arrive`` of the target, or when the budget
        ends."""
        s = self.s
        tree = run.tree
        allowed = np.ones(self.labels, dtype=bool)
        if only is not None:
            allowed = np.arange(self.labels) == only
        q = tree.q[parent].copy()
        cost = float(self.distance(q, run.goal)) / run.goal_scale
        added: list[int] = []
        # The label the branch pushes with: steering keeps it unless another label gets
        # much nearer the target direction (each change is a switch-over). None where
        # several are as cheap (the start): the first steered step picks one.
        cost_in = tree.cost[parent]
        current = tree.best_label(parent) if np.isfinite(cost_in).any() else -1
        if current >= 0 and (cost_in <= cost_in[current] + 1e-12).sum() > 1:
            current = -1
        # Straight steps are checked a few ahead per batch call, as in _extend: 1, then 2,
        # 4, 8 while they keep passing; a steered step leaves the line, so 1 again. The
        # line's grasp and rest verdicts are asked when a straight step is first taken.
        points, feasible = np.zeros((1, 3)), np.zeros((0, self.labels), dtype=bool)
        valid: Array | None = None
        line_rest: Array | None = None
        at, batch = 0, 1
        for taken in range(s.steer_max_steps):
            if self.clock() >= run.deadline:
                break
            gap = target - q
            dist = float(self.distance(q, target))
            if dist < 1e-6 * s.step:
                break
            if at == len(feasible):
                n = min(batch, math.ceil(dist / s.step - 1e-9), s.steer_max_steps - taken)
                frac = np.minimum(np.arange(n + 1) * s.step / dist, 1.0)
                points = q + frac[:, None] * gap
                feasible = self.motion_valid(points[:-1], np.diff(points, axis=0))
                at, batch, valid, line_rest = 0, min(2 * batch, _CHUNK), None, None
            q_new, on_line = points[at + 1], at
            # Straight and steered steps alike take only labels the parent can be left with
            # (reached with it, or switched to where the grasp holds; within the hard cap,
            # if one is set). The threshold prunes nothing: it only ends the search. But
            # where one more switch-over would take the branch past it, the branch keeps
            # its pusher (``keep``) while that pusher has a step towards the target,
            # straight or steered, and switches only where it has none.
            leave, _, sw = self.arrival(tree.cost[parent], tree.switches[parent], tree.rest[parent])
            ok = allowed & np.isfinite(leave)
            keep = ok & self._within_threshold(tree, parent, current, sw)
            straight_ok = feasible[at]
            at += 1
            labels, got, why = straight_ok & keep, None, ""
            if not labels.any():
                got, why = self._steered_step(q, gap, dist, keep, current, _KEEP_MIN_TOWARD)
                if got is None and (ok & ~keep).any():
                    labels = straight_ok & ok
                    if not labels.any():
                        got, why = self._steered_step(q, gap, dist, ok, current)
            step_ok = straight_ok
            if not labels.any():
                # Off the line: the next straight step starts a new one.
                feasible, at, batch, on_line = feasible[:0], 0, 1, -1
                if got is None:
                    self.stats[why] += 1
                    break
                current, dq, step_ok = got
                labels = step_ok & ok
                self.stats["steered"] += 1
                q_new = q + dq
            new_cost = float(self.distance(q_new, run.goal)) / run.goal_scale
            if transition and not self._transition_test(new_cost - cost):
                break
            if on_line >= 0:
                if valid is None:
                    valid = self.state_valid(points[1:])
                q_valid = bool(valid[on_line])
            else:
                q_valid = bool(self.state_valid(q_new[None])[0])
            if not q_valid:
                self.stats["grasp_lost"] += 1
                break
            labels = self._leaving(tree, parent, labels, leave)
            if labels is None:
                break
            rest = None
            if on_line >= 0:
                if line_rest is None:
                    line_rest = self._rests(points[1:])
                rest = bool(line_rest[on_line])
            self.stats["steps_added"] += 1
            parent = self._connect(tree, run.nn, parent, q_new, labels, rest, step_ok)
            added.append(parent)
            q, cost = q_new, new_cost
            if current < 0 or not labels[current]:
                current = int(np.argmax(labels))
            if tree.size >= s.max_nodes:
                break
            if tree.rest[parent] and self.in_goal(q, run.goal):
                # Arrived: a steered branch only creeps closer to its target from here
                # (each step at most the remaining distance, at an angle to it), adding
                # nodes and, as the direction turns, switch-overs.
                self.stats["steered_arrived"] += 1
                break
            if arrive > 0.0 and float(self.distance(q, target)) <= arrive:
                break
        return added

    def _goal_parent(self, tree: Tree, nn: NearestNeighbors, goal: Array, extra: np.ndarray) -> int:
        """The node a goal-biased extension starts from.

        Candidates are nodes near the goal (nearest and cheapest), a few random ones, the
        root and
        ``extra`` (the nodes of the best path so far, whose switch-overs a straight push
        to the goal may save). The straight push from each towards the goal is checked
        ahead in one batch, per pusher: among those that reach the goal with one pusher
        the cheapest (cost-to-come, a switch-over if the pusher changes, cost-to-go)
        wins; otherwise a random one of those that can make progress. Always taking the
        nearest node would retry the same unstable push forever.
        """
        s = self.s
        k = s.goal_candidates
        # Near the goal, the cheapest (fewest switch-overs) of a wider neighbourhood as
        # well as the nearest: the tree gets dense there, and the node that saves a
        # switch-over is rarely the very nearest.
        around = nn.k_nearest(goal, 4 * k)
        d_around = self.distance(tree.q[around], goal)
        value = tree.cost[around].min(axis=1) + s.keep_cost * d_around / s.step
        cheap = around[np.argsort(value, kind="stable")[:k]]
        cand = np.unique(
            np.concatenate(
                [around[: k // 2], cheap, self.rng.integers(0, tree.size, size=k), [0], extra]
            ).astype(np.int64)
        )
        q = tree.q[cand]
        d = self.distance(q, goal)
        n_steps = np.ceil(d / s.step - 1e-9).astype(int)
        # Look a few steps ahead for all, then further for those still going.
        prefix = self._straight_prefix(q, goal, d, np.zeros(len(cand), int), _GOAL_LOOKAHEAD)
        going = np.flatnonzero(
            (prefix.max(axis=1) == _GOAL_LOOKAHEAD) & (n_steps > _GOAL_LOOKAHEAD)
        )
        if len(going):
            start = np.full(len(going), _GOAL_LOOKAHEAD)
            more = self._straight_prefix(q[going], goal, d[going], start, s.max_extend_steps)
            prefix[going] = np.where(prefix[going] == _GOAL_LOOKAHEAD, more, prefix[going])
        complete = (prefix >= n_steps[:, None]) & (n_steps[:, None] > 0)  # (C, P)
        if complete.any():
            leave, _, _ = self.arrival(tree.cost[cand], tree.switches[cand], tree.rest[cand])
            score = np.where(complete, leave, np.inf).min(axis=1) + s.keep_cost * d / s.step
            return int(cand[np.argmin(score)])
        moving = np.flatnonzero(prefix.max(axis=1) > 0)
        if len(moving):
            return int(cand[self.rng.choice(moving)])
        return int(cand[np.argmin(d)])

    def _straight_prefix(
        self, q: Array, goal: Array, d: Array, first: np.ndarray, upto: int
    ) -> np.ndarray:
        """(C, P): per pusher, how many unit steps in a row of the straight push from each
        q (C, 3) towards the goal are feasible, counting from step ``first`` (C,) (all
        earlier ones taken as feasible) and checking up to step ``upto``."""
        s = self.s
        total = np.ceil(d / s.step - 1e-9).astype(int)
        count = np.maximum(np.minimum(total, upto) - first, 0)
        prefix = np.repeat(first[:, None], self.labels, axis=1)
        if not count.any():
            return prefix
        owner = np.repeat(np.arange(len(q)), count)
        k = np.concatenate([np.arange(f, f + c) for f, c in zip(first, count, strict=True)])
        dist = np.maximum(d[owner], 1e-12)
        a = q[owner] + np.minimum(k * s.step / dist, 1.0)[:, None] * (goal - q[owner])
        b = q[owner] + np.minimum((k + 1) * s.step / dist, 1.0)[:, None] * (goal - q[owner])
        ok = self.motion_valid(a, b - a) & self.state_valid(b)[:, None]
        starts = np.concatenate([[0], np.cumsum(count)[:-1]])
        for c in np.flatnonzero(count):
            seg = ok[starts[c] : starts[c] + count[c]]  # (count, P)
            # Steps before the first failure, per label (all of them if none fails).
            prefix[c] = first[c] + np.where(seg.all(axis=0), count[c], np.argmin(seg, axis=0))
        return prefix

    def _shortcut(
        self, tree: Tree, nn: NearestNeighbors, path: list[int], labels: list[int]
    ) -> None:
        """Path shortcutting with pushers (cf. OMPL's PathSimplifier): pick two nodes i < j
        of the path with a switch-over between them; if one pusher can push straight from
        node i to node j's pose at lower cost, add that push as new nodes and hang the
        rest of the path (from node j+1 on) below its end."""
        s = self.s
        switch_at = [m for m in range(2, len(path)) if labels[m] != labels[m - 1]]
        if not switch_at or len(path) < 3:
            return
        if self.rng.random() < 0.5:
            # Whole pushes: from where one starts to where a later one ends.
            starts = [0, *(m - 1 for m in switch_at)]
            ends = [*(m - 1 for m in switch_at), len(path) - 1]
            i = starts[self.rng.integers(len(starts))]
            later = [e for e in ends if e > i + 1]
            if not later:
                return
            j = later[self.rng.integers(len(later))]
        else:
            m = switch_at[self.rng.integers(len(switch_at))]
            i = int(self.rng.integers(0, m))
            j = int(self.rng.integers(m, len(path)))
        qi, qj = tree.q[path[i]], tree.q[path[j]]
        d = float(self.distance(qi, qj))
        n = math.ceil(d / s.step - 1e-9)
        if n < 1 or n > s.max_extend_steps:
            return
        chain = qi + (np.arange(n + 1) / n)[:, None] * (qj - qi)
        ok = self.motion_valid(chain[:-1], np.diff(chain, axis=0)).all(axis=0)
        if not ok.any() or not self.state_valid(chain[1:]).all():
            return
        leave, from_label, sw = self.arrival(
            tree.cost[path[i]], tree.switches[path[i]], tree.rest[path[i]]
        )
        step_cost = s.keep_cost * d / s.step / n
        end_cost = np.where(ok, leave + n * step_cost, np.inf)  # arriving at qj with l
        nxt = labels[j + 1] if j + 1 < len(path) else None
        if nxt is None:
            # j is the goal node: compare (switches, cost) of arriving there.
            current = (int(tree.switches[path[j], labels[j]]), float(tree.cost[path[j], labels[j]]))
            lab = int(np.argmin(np.where(ok, sw * 1e6 + end_cost, np.inf)))
            if (int(sw[lab]), float(end_cost[lab])) >= current:
                return
        else:
            # Leaving qj with the next push's pusher: switch-over if it differs.
            change = s.switch_cost if self._rest(qj) else np.inf
            via = end_cost + np.where(np.arange(self.labels) != nxt, change, 0.0)
            lab = int(np.argmin(via))
            old = tree.cost[path[j + 1], nxt]
            edge = old - tree.cost[path[j], labels[j]] - s.switch_cost * (labels[j] != nxt)
            if not np.isfinite(via[lab]) or via[lab] + edge >= old - 1e-12:
                return
        self.stats["shortcuts"] += 1
        prev, prev_label = path[i], int(from_label[lab])
        cost, switches = float(leave[lab]), int(sw[lab])
        for k in range(1, n + 1):
            node = tree.add(chain[k], self._rest(chain[k]))
            nn.add(chain[k])
            cost += step_cost
            tree.link(node, lab, prev, prev_label, cost, switches)
            prev, prev_label = node, lab
        if nxt is None:
            self._goal_nodes.append(prev)
            return
        child = path[j + 1]
        new_cost = cost + edge + s.switch_cost * (lab != nxt)
        new_sw = switches + int(lab != nxt)
        tree.shift_subtree(
            child, nxt, new_cost - tree.cost[child, nxt], new_sw - int(tree.switches[child, nxt])
        )
        tree.link(child, nxt, prev, lab, new_cost, new_sw)

    def _transition_test(self, dc: float) -> bool:
        """T-RRT's transition test on the change ``dc`` of the (normalised) distance to the
        goal: downhill always passes, uphill with probability exp(-dc / T). Passing uphill
        cools T in proportion to the climb; too many failures in a row heat it."""
        if dc <= 0:
            return True
        s = self.s
        if self.rng.random() < math.exp(-dc / self.temperature):
            self.temperature /= s.temperature_rate ** (dc / 0.1)
            self._fails = 0
            return True
        self.stats["transition_rejected"] += 1
        self._fails += 1
        if self._fails > s.max_fails:
            self.temperature *= s.temperature_rate
            self._fails = 0
        return False

    def _sample(self, low: Array, high: Array) -> Array:
        """A uniform sample of the valid configurations (grasp kept), by rejection from the
        bounding box in batches; falls back to the box if valid ones are very rare."""
        if len(self._samples) == 0:
            for _ in range(8):
                cand = self.rng.uniform(low, high, size=(256, 3))
                cand = cand[self.state_valid(cand)]
                if len(cand):
                    break
            self._samples = cand if len(cand) else self.rng.uniform(low, high, size=(1, 3))
        q, self._samples = self._samples[0], self._samples[1:]
        return q

    def _connect(
        self,
        tree: Tree,
        nn: NearestNeighbors,
        parent: int,
        q_new: Array,
        labels: Array,
        rest: bool | None = None,
        step_ok: Array | None = None,
    ) -> int:
        """optimEdge, add the node, rewire (RRT*), per label. ``labels`` (P,) are those
        with which the step from ``parent`` may be taken; ``rest``: ``rest_valid`` at
        q_new, if already known; ``step_ok`` (P,): every label's verdict on the step, if
        it is a checked one (an extension may take fewer labels than can make it).
        Returns the new node."""
        s = self.s
        near = nn.near(q_new, s.near_radius, s.near_count)
        # A zero-length edge is no push (and a static check is the most expensive one);
        # duplicates arise where several extensions end exactly on the goal.
        gap = self.distance(tree.q[near], q_new) if len(near) else np.zeros(0)
        near = near[(near != parent) & (gap > 1e-6 * s.step)]
        cand = [parent, *near.tolist()]
        # The candidates' rows are a few numbers each (C <= near_count + 1, P labels):
        # their arrivals come from one numpy call, the rest is on Python lists, where
        # numpy's per-call cost would dominate.
        length = self.distance(tree.q[cand], q_new).tolist()
        leave, from_label, sw = (
            a.tolist() for a in self.arrival(tree.cost[cand], tree.switches[cand], tree.rest[cand])
        )
        # (C, P) the cost of arriving with each label, if the edge is feasible.
        bound = [
            [c + s.keep_cost * d / s.step for c in row]
            for row, d in zip(leave, length, strict=True)
        ]
        first = labels.tolist()
        ok = [first] + [[False] * self.labels for _ in near]
        # optimEdge: per label, the cheapest feasible parent. Only near nodes that could
        # beat the chain's parent for some label are checked (the check is the cost).
        inf = math.inf
        via_parent = [b if f else inf for b, f in zip(bound[0], first, strict=True)]
        if rest is None:
            rest = self._rest(q_new)
        limit = [v - 1e-12 for v in via_parent]
        if rest and any(first):
            # Where labels may change, leaving with a label costs at most a switch-over
            # from the cheapest arrival (and one more switch-over than it): an arrival
            # with the label that costs more and has no fewer switch-overs is never used
            # (not to leave, nor to end a plan), so its edge is not checked.
            m = via_parent.index(min(via_parent))
            dearest = via_parent[m] + s.switch_cost + 1e-12
            fewer = sw[0][m] + 1
            worth = [
                c
                for c in range(1, len(cand))
                if any(
                    b < lim and (b <= dearest or n < fewer)
                    for b, lim, n in zip(bound[c], limit, sw[c], strict=True)
                )
            ]
        else:
            worth = [
                c
                for c in range(1, len(cand))
                if any(b < lim for b, lim in zip(bound[c], limit, strict=True))
            ]
        if worth and step_ok is not None:
            # Near nodes behind the parent on the line the step continues: their edges'
            # sub-steps are that line's steps, whose verdicts are at hand.
            behind = self._line_behind(tree, parent, q_new, step_ok)
            for c in worth:
                if cand[c] in behind:
                    ok[c] = behind[cand[c]]
            worth = [c for c in worth if cand[c] not in behind]
        if worth:
            ends = np.repeat(q_new[None], len(worth), axis=0)
            starts = tree.q[[cand[c] for c in worth]]
            for c, row in zip(worth, self._edge_labels(starts, ends).tolist(), strict=True):
                ok[c] = row
        i = tree.add(q_new, rest)
        if step_ok is not None:
            tree.grown_from[i] = parent
            tree.step_ok[i] = step_ok
        nn.add(q_new)
        for lab in range(self.labels):
            # The first cheapest feasible candidate (np.argmin's tie rule).
            best, pick = inf, -1
            for c in range(len(cand)):
                if ok[c][lab] and bound[c][lab] < best:
                    best, pick = bound[c][lab], c
            if pick >= 0 and best < inf:
                tree.link(i, lab, cand[pick], from_label[pick][lab], best, sw[pick][lab])
        if len(near):
            self._rewire(tree, i, near)
        return i

    def _line_behind(
        self, tree: Tree, parent: int, q_new: Array, step_ok: Array
    ) -> dict[int, list[bool]]:
        """The nodes n behind ``parent`` on the straight line of unit steps that the step
        parent -> q_new (verdicts ``step_ok`` (P,)) continues, within the near radius:
        {n: (P,) labels with which the edge n -> q_new is feasible}. Split into unit steps
        (:meth:`_edge_labels`), that edge is the line's steps from n on, so its verdict
        is theirs and-ed together; the tree keeps each node's step verdicts
        (``Tree.step_ok``)."""
        s = self.s
        dq = q_new - tree.q[parent]
        tol = 1e-9 * s.step
        out: dict[int, list[bool]] = {}
        if abs(float(self.distance(dq, np.zeros(3))) - s.step) > tol:
            return out  # not a whole unit step: an edge behind would split elsewhere
        ok = step_ok.copy()
        node = parent
        for _ in range(int(s.near_radius / s.step) + 1):
            prev = int(tree.grown_from[node])
            if prev < 0 or np.abs((tree.q[node] - tree.q[prev] - dq) * self.scale).max() > tol:
                break
            ok &= tree.step_ok[node]
            out[prev] = ok.tolist()
            node = prev
        return out

    def _arrival_one(
        self, cost: list[float], switches: list[int], rest: bool
    ) -> tuple[list[float], list[int], list[int]]:
        """:meth:`arrival` for one node's row, on Python floats (the same arithmetic and
        tie rules; for one row numpy's per-call cost is most of the time)."""
        m = cost.index(min(cost))
        cap = self.s.switch_over_cap
        if cap is not None and switches[m] >= cap:
            rest = False  # a switch-over here would pass the hard cap
        switched = cost[m] + (self.s.switch_cost if rest else math.inf)
        keep = [c <= switched for c in cost]
        return (
            [c if k else switched for c, k in zip(cost, keep, strict=True)],
            [lab if k else m for lab, k in enumerate(keep)],
            [n if k else switches[m] + 1 for n, k in zip(switches, keep, strict=True)],
        )

    def _rewire(self, tree: Tree, i: int, near: np.ndarray) -> None:
        """Re-parent near nodes (per label) through the new node i when that is cheaper
        and feasible; their subtrees' costs shift by the same amount."""
        s = self.s
        leave, from_label, sw = self._arrival_one(
            tree.cost[i].tolist(), tree.switches[i].tolist(), bool(tree.rest[i])
        )
        length = self.distance(tree.q[i], tree.q[near]).tolist()
        # (C, P) the near nodes' costs through i, per label.
        new = [[c + s.keep_cost * d / s.step for c in leave] for d in length]
        # Only edges that would lower some label's cost are checked. A label a near node
        # was not reached with (no subtree hangs from it) is worth giving it only if that
        # costs no more, or has fewer switch-overs, than switching over to it from its
        # cheapest arrival, where labels may change.
        cost = tree.cost[near].tolist()
        switches = tree.switches[near].tolist()
        rests = tree.rest[near].tolist()
        inf = math.inf
        gain = []
        for row, new_row, sws, r in zip(cost, new, switches, rests, strict=True):
            m = row.index(min(row))
            cheapest = row[m] + (s.switch_cost if r else inf) + 1e-12
            fewer = sws[m] + 1
            gain.append(
                [
                    b < c - 1e-12 and (c < inf or b <= cheapest or n < fewer)
                    for b, c, n in zip(new_row, row, sw, strict=True)
                ]
            )
        worth = [c for c, g in enumerate(gain) if any(g)]
        if not worth:
            return
        starts = np.repeat(tree.q[i][None], len(worth), axis=0)
        ok = self._edge_labels(starts, tree.q[near[worth]]).tolist()
        for c, row in zip(worth, ok, strict=True):
            for lab in range(self.labels):
                if not (row[lab] and gain[c][lab]):
                    continue
                n = int(near[c])
                if tree.is_ancestor(n, lab, i, from_label[lab]):
                    continue
                dcost = new[c][lab] - float(tree.cost[n, lab])
                dsw = sw[lab] - int(tree.switches[n, lab])
                if math.isfinite(dcost):
                    tree.shift_subtree(n, lab, dcost, dsw)
                tree.link(n, lab, i, from_label[lab], new[c][lab], sw[lab])
