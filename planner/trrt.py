"""T-RRT* (paper §V-B, Algorithm 1) over q = (x, z, theta), generic over the mechanics.

Like OMPL, the planner knows nothing of pushing: it asks

- ``motion_valid(q, dq) -> (B, P) bool``: for B steps from q (B, 3) by dq (B, 3), which of
  the P *labels* (pushers) can make the step, and
- ``state_valid(q) -> (B,) bool``: may the configuration be visited (grasp, workspace).

Edges are chains of unit steps that are each feasible with one label; a path's cost adds
``keep_cost`` per unit step and ``switch_cost`` whenever the label changes (a switch-over),
so RRT*'s ``optimEdge`` and ``rewire`` minimise switch-overs first and length second.
The transition test of T-RRT (Jaillet et al. 2010) uses the distance to the goal as the
configuration cost.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from planner.geometry import Array

MotionValidator = Callable[[Array, Array], Array]
StateValidator = Callable[[Array], Array]

NO_LABEL = -1


@dataclass(frozen=True)
class TRRTSettings:
    step: float = 1e-3
    """Unit step length in the metric d = |(dx, dz, rho dtheta)|, m."""
    rho: float = 0.03
    goal_position_tolerance: float = 1e-3
    goal_angle_tolerance: float = math.radians(1.0)
    goal_bias: float = 0.1
    max_switch_overs: int = 0
    time_limit: float = 5.0
    max_iterations: int = 200_000
    max_nodes: int = 200_000
    seed: int = 0
    switch_cost: float = 1.0
    keep_cost: float = 0.02
    near_radius: float = 3e-3
    near_count: int = 12
    max_extend_steps: int = 60
    temperature: float = 1e-3
    temperature_rate: float = 2.0
    max_fails: int = 20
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


@dataclass
class Tree:
    """Nodes in flat numpy arrays, grown by doubling (memory stays ~ proportional to size)."""

    q: Array = field(default_factory=lambda: np.zeros((1024, 3)))
    parent: np.ndarray = field(default_factory=lambda: np.full(1024, -1, dtype=np.int64))
    label: np.ndarray = field(default_factory=lambda: np.full(1024, NO_LABEL, dtype=np.int64))
    cost: Array = field(default_factory=lambda: np.zeros(1024))
    switches: np.ndarray = field(default_factory=lambda: np.zeros(1024, dtype=np.int64))
    children: list[list[int]] = field(default_factory=list)
    size: int = 0

    def add(self, q: Array, parent: int, label: int, cost: float, switches: int) -> int:
        if self.size == len(self.q):
            n = 2 * len(self.q)
            self.q = np.resize(self.q, (n, 3))
            self.parent = np.resize(self.parent, n)
            self.label = np.resize(self.label, n)
            self.cost = np.resize(self.cost, n)
            self.switches = np.resize(self.switches, n)
        i = self.size
        self.q[i] = q
        self.parent[i] = parent
        self.label[i] = label
        self.cost[i] = cost
        self.switches[i] = switches
        self.children.append([])
        if parent >= 0:
            self.children[parent].append(i)
        self.size += 1
        return i

    def path(self, i: int) -> list[int]:
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out[::-1]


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
        x = q * self.scale
        best, best_d = -1, math.inf
        if self.kd is not None:
            best_d, best = self.kd.query(x)
        if self.size > self.indexed:
            d = np.linalg.norm(self.points[self.indexed : self.size] - x, axis=1)
            j = int(np.argmin(d))
            if d[j] < best_d:
                best, best_d = self.indexed + j, d[j]
        return int(best)

    def near(self, q: Array, radius: float, count: int) -> np.ndarray:
        x = q * self.scale
        found: list[tuple[float, int]] = []
        if self.kd is not None:
            k = min(count, self.indexed)
            d, idx = self.kd.query(x, k=k, distance_upper_bound=radius)
            d, idx = np.atleast_1d(d), np.atleast_1d(idx)
            found.extend(
                (float(a), int(b)) for a, b in zip(d, idx, strict=True) if b < self.indexed
            )
        if self.size > self.indexed:
            d = np.linalg.norm(self.points[self.indexed : self.size] - x, axis=1)
            for j in np.flatnonzero(d <= radius):
                found.append((float(d[j]), self.indexed + int(j)))
        found.sort()
        return np.array([i for _, i in found[:count]], dtype=np.int64)


@dataclass
class TRRTResult:
    found: bool
    reason: str
    path: list[int]
    tree: Tree
    iterations: int
    elapsed: float
    history: list[tuple[float, int, float, int, int]]
    """(time, iteration, cost, switch-overs, nodes) each time the best plan improved."""


class TRRTStar:
    """The planner core. ``plan(start, goal)`` grows a tree and returns the best path."""

    def __init__(
        self,
        motion_valid: MotionValidator,
        state_valid: StateValidator,
        labels: int,
        settings: TRRTSettings,
    ):
        self.motion_valid = motion_valid
        self.state_valid = state_valid
        self.labels = labels
        self.s = settings
        self.scale = np.array([1.0, 1.0, settings.rho])
        self.rng = np.random.default_rng(settings.seed)

    # ------------------------------------------------------------- metric and costs

    def distance(self, a: Array, b: Array) -> Array:
        return np.linalg.norm((b - a) * self.scale, axis=-1)

    def in_goal(self, q: Array, goal: Array) -> bool:
        return (
            math.hypot(q[0] - goal[0], q[1] - goal[1]) <= self.s.goal_position_tolerance
            and abs(q[2] - goal[2]) <= self.s.goal_angle_tolerance
        )

    def edge_cost(self, length: float, parent_label: int, label: int) -> tuple[float, int]:
        switch = int(parent_label != NO_LABEL and parent_label != label)
        return self.s.keep_cost * length / self.s.step + self.s.switch_cost * switch, switch

    # ------------------------------------------------------------- edges

    def _edge_labels(self, starts: Array, ends: Array) -> Array:
        """(C, P) labels with which each edge start->end (C, 3) is a chain of feasible unit
        steps; all sub-steps of all edges are checked in one batch."""
        lengths = self.distance(starts, ends)
        n_sub = np.maximum(1, np.ceil(lengths / self.s.step - 1e-9)).astype(int)
        owner = np.repeat(np.arange(len(starts)), n_sub)
        frac0 = np.concatenate([np.arange(n) / n for n in n_sub])
        delta = (ends - starts) / n_sub[:, None]
        q = starts[owner] + frac0[:, None] * (ends - starts)[owner]
        ok = self.motion_valid(q, delta[owner])
        out = np.ones((len(starts), self.labels), dtype=bool)
        np.logical_and.at(out, owner, ok)
        return out

    # ------------------------------------------------------------- main loop

    def plan(
        self,
        start: Array,
        goal: Array,
        on_progress: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> TRRTResult:
        s = self.s
        t0 = time.perf_counter()
        tree = Tree()
        nn = NearestNeighbors(s.rho)
        tree.add(start, -1, NO_LABEL, 0.0, 0)
        nn.add(start)
        low, high = np.asarray(s.bounds_low), np.asarray(s.bounds_high)
        goal_cost_scale = max(float(self.distance(start, goal)), s.step)
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        temperature = s.temperature
        fails = 0
        best: int | None = None
        history: list[tuple[float, int, float, int, int]] = []
        reported_upto = 1
        last_report = t0
        reason = "budget"
        it = 0

        def report(done: bool = False) -> None:
            nonlocal reported_upto, last_report
            idx = np.arange(reported_upto, tree.size)
            edges = np.stack([tree.q[tree.parent[idx]], tree.q[idx]], axis=1)
            on_progress(  # type: ignore[misc]
                Progress(
                    iteration=it,
                    nodes=tree.size,
                    elapsed=time.perf_counter() - t0,
                    best_cost=None if best is None else float(tree.cost[best]),
                    best_switch_overs=None if best is None else int(tree.switches[best]),
                    temperature=temperature,
                    new_edges=edges,
                    new_labels=tree.label[idx].copy(),
                    done=done,
                )
            )
            reported_upto = tree.size
            last_report = time.perf_counter()

        goal_nodes: list[int] = []

        def update_best() -> None:
            # Rewiring can lower any goal node's cost, so rank them all again.
            nonlocal best
            if not goal_nodes:
                return
            g = np.asarray(goal_nodes)
            j = int(g[np.lexsort((tree.cost[g], tree.switches[g]))[0]])
            key = (int(tree.switches[j]), float(tree.cost[j]))
            if (
                best is None
                or key < (int(tree.switches[best]), float(tree.cost[best]))
                or (j != best and key == (int(tree.switches[best]), float(tree.cost[best])))
            ):
                best = j
                history.append((time.perf_counter() - t0, it, key[1], key[0], tree.size))

        while True:
            update_best()
            if best is not None and tree.switches[best] <= s.max_switch_overs:
                reason = "goal reached"
                break
            now = time.perf_counter()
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

            q_rand = goal if self.rng.random() < s.goal_bias else self.rng.uniform(low, high)
            parent = nn.nearest(q_rand)
            q_parent = tree.q[parent].copy()
            total = float(self.distance(q_parent, q_rand))
            if total < 1e-12:
                continue
            n_steps = min(math.ceil(total / s.step - 1e-9), s.max_extend_steps)
            frac = np.minimum(np.arange(n_steps + 1) * s.step / total, 1.0)
            chain = q_parent + frac[:, None] * (q_rand - q_parent)
            valid = self.state_valid(chain[1:])
            feasible = self.motion_valid(chain[:-1], np.diff(chain, axis=0))
            goal_cost = self.distance(chain, goal) / goal_cost_scale
            for k in range(n_steps):
                q_new = chain[k + 1]
                # Transition test (T-RRT): uphill in distance-to-goal passes with
                # probability exp(-dc / T), and T adapts to the failure rate.
                dc = goal_cost[k + 1] - goal_cost[k]
                if dc > 0:
                    if self.rng.random() < math.exp(-dc / temperature):
                        temperature /= s.temperature_rate
                        fails = 0
                    else:
                        fails += 1
                        if fails > s.max_fails:
                            temperature *= s.temperature_rate
                            fails = 0
                        break
                if not valid[k] or not feasible[k].any():
                    break
                parent = self._connect(tree, nn, parent, q_new, feasible[k])
                if self.in_goal(q_new, goal):
                    goal_nodes.append(parent)
                if tree.size >= s.max_nodes:
                    break

        update_best()
        if on_progress is not None:
            report(done=True)
        elapsed = time.perf_counter() - t0
        if best is None:
            return TRRTResult(
                False,
                reason if reason != "goal reached" else "budget",
                [],
                tree,
                it,
                elapsed,
                history,
            )
        return TRRTResult(True, reason, tree.path(best), tree, it, elapsed, history)

    def _connect(
        self, tree: Tree, nn: NearestNeighbors, parent: int, q_new: Array, labels: Array
    ) -> int:
        """optimEdge, add the node, rewire (RRT*). ``labels`` are those with which the step
        from ``parent`` is feasible. Returns the new node's index."""
        s = self.s
        near = nn.near(q_new, s.near_radius, s.near_count)
        near = near[near != parent]
        # Candidate parents: the chain's parent (already checked) and the near nodes.
        best_parent = parent
        best_label, best_cost, best_sw = self._best_label(tree, parent, q_new, labels)
        if len(near):
            starts = tree.q[near]
            to_new = self._edge_labels(starts, np.repeat(q_new[None], len(near), axis=0))
            from_new = self._edge_labels(np.repeat(q_new[None], len(near), axis=0), starts)
            for j, n in enumerate(near):
                if not to_new[j].any():
                    continue
                lab, cost, sw = self._best_label(tree, int(n), q_new, to_new[j])
                if cost < best_cost - 1e-12:
                    best_parent, best_label, best_cost, best_sw = int(n), lab, cost, sw
        i = tree.add(q_new, best_parent, best_label, best_cost, best_sw)
        nn.add(q_new)
        if len(near):
            # Rewire: re-parent a near node through the new one when that is cheaper and
            # the step keeps that node's own label (so its subtree's costs shift uniformly).
            for j, n in enumerate(near):
                n = int(n)
                lab = int(tree.label[n])
                if n == best_parent or lab == NO_LABEL or not from_new[j, lab]:
                    continue
                length = float(self.distance(q_new, tree.q[n]))
                edge, sw = self.edge_cost(length, best_label, lab)
                new_cost = best_cost + edge
                if new_cost < tree.cost[n] - 1e-12 and not self._is_ancestor(tree, n, i):
                    self._reparent(tree, n, i, new_cost, best_sw + sw)
        return i

    def _best_label(
        self, tree: Tree, parent: int, q_new: Array, labels: Array
    ) -> tuple[int, float, int]:
        length = float(self.distance(tree.q[parent], q_new))
        plab = int(tree.label[parent])
        if plab != NO_LABEL and labels[plab]:
            lab = plab
        else:
            lab = int(np.flatnonzero(labels)[0])
        edge, sw = self.edge_cost(length, plab, lab)
        return lab, float(tree.cost[parent] + edge), int(tree.switches[parent] + sw)

    @staticmethod
    def _is_ancestor(tree: Tree, a: int, b: int) -> bool:
        while b >= 0:
            if b == a:
                return True
            b = int(tree.parent[b])
        return False

    @staticmethod
    def _reparent(tree: Tree, n: int, new_parent: int, cost: float, switches: int) -> None:
        old = int(tree.parent[n])
        tree.children[old].remove(n)
        tree.children[new_parent].append(n)
        tree.parent[n] = new_parent
        dcost = cost - tree.cost[n]
        dsw = switches - tree.switches[n]
        stack = [n]
        while stack:
            m = stack.pop()
            tree.cost[m] += dcost
            tree.switches[m] += dsw
            stack.extend(tree.children[m])
