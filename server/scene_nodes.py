"""Scene nodes updated idempotently, so that every open page draws what the server holds.

viser keeps a node's pose on an open page apart from the node itself: a node removed and
added again under the same name keeps the page's old pose unless a new pose is sent, and
viser sends none when the new pose equals the default (identity rotation, zero position).
Pages opened later replay only the new node, so they drew it right while open pages drew
stale poses (issue 11). Adding over an existing name instead is viser's replacement path,
which always re-sends the full pose; a :class:`NodeSet` therefore never removes a node it
may add again: a node it no longer needs is hidden (``retire``) and replaced when reused.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser

DRAWN = frozenset({"mesh_simple", "box", "icosphere", "line_segments", "arrows", "point_cloud"})
"""Node kinds whose geometry sits at the node's own pose (not frames, labels or controls;
not cylinders either, whose geometry viser turns inside the node)."""


class NodeSet:
    """The scene nodes one view owns, by name.

    ``add(kind, name, **kw)`` calls ``scene.add_<kind>(name, **kw)``, replacing a node of
    that name in place; ``retire(name)`` hides it (kept, to be replaced when added again);
    ``remove(name)`` deletes it for good (for names that are never reused with a pose)."""

    def __init__(self, server: viser.ViserServer):
        self.scene = server.scene
        self.handles: dict[str, Any] = {}
        self.kinds: dict[str, str] = {}
        self.retired: set[str] = set()
        self.touched: set[str] = set()
        """Names added since the owner last reset it (a rebuild's new nodes)."""

    def add(self, kind: str, name: str, *args, **kw):
        handle = getattr(self.scene, f"add_{kind}")(name, *args, **kw)
        self.handles[name] = handle
        self.kinds[name] = kind
        self.retired.discard(name)
        self.touched.add(name)
        return handle

    def get(self, name: str):
        return None if name in self.retired else self.handles.get(name)

    def retire(self, name: str) -> None:
        handle = self.handles.get(name)
        if handle is not None and name not in self.retired:
            handle.visible = False
            self.retired.add(name)

    def retire_all(self, prefix: str = "/", keep=()) -> None:
        """Hide every live node under ``prefix`` except the names in ``keep``."""
        for name in list(self.handles):
            if name.startswith(prefix) and name not in keep:
                self.retire(name)

    def remove(self, name: str) -> None:
        handle = self.handles.pop(name, None)
        self.kinds.pop(name, None)
        self.retired.discard(name)
        if handle is not None:
            handle.remove()

    def live(self) -> list[str]:
        return [n for n in self.handles if n not in self.retired]


def quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _rotate(q, v) -> np.ndarray:
    p = quat_mul(quat_mul(q, (0.0, *v)), (q[0], -q[1], -q[2], -q[3]))
    return p[1:]


def world_poses(sets: list[NodeSet]) -> dict[str, dict]:
    """World pose (``position``, ``wxyz``) and ``shown`` of every drawn node of ``sets``,
    composed from the server's handles along each node's path: the state every open page
    must draw."""
    handles: dict[str, Any] = {}
    retired: set[str] = set()
    drawn: list[str] = []
    for s in sets:
        handles.update(s.handles)
        retired |= s.retired
        drawn += [n for n, k in s.kinds.items() if k in DRAWN]
    out = {}
    for name in drawn:
        parts = name.strip("/").split("/")
        q, p = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
        shown = True
        for k in range(1, len(parts) + 1):
            path = "/" + "/".join(parts[:k])
            h = handles.get(path)
            if h is None:
                continue  # a virtual anchor at the identity
            p = p + _rotate(q, np.asarray(h.position, dtype=float))
            q = quat_mul(q, np.asarray(h.wxyz, dtype=float))
            shown = shown and bool(h.visible) and path not in retired
        q = q / math.sqrt(float(q @ q))
        if q[0] < 0:
            q = -q
        out[name] = {"position": p.tolist(), "wxyz": q.tolist(), "shown": shown}
    return out
