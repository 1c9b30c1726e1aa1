"""A transform buffer built from ``/tf_static`` and ``/tf``: a tree of frames, lookup at a time.

Each frame has one parent (the tf tree). Static edges hold one transform; dynamic edges hold a
time series, looked up by interpolation between the samples around the query time (linear in
translation, slerp in rotation) — never extrapolated beyond ``tolerance_ns`` from a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..transforms import interpolate_transforms, invert, make_transform

__all__ = ["TransformBuffer", "TransformLookupError"]


class TransformLookupError(Exception):
    """A transform isn't available: the frames aren't connected, or no sample is near the time."""


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    transforms: list[NDArray[np.float64]] = field(default_factory=list)
    _sorted: bool = True


_UNIT_TOLERANCE = 1e-3  # |‖q‖ − 1| beyond rounding in a float32/float64 writer


class TransformBuffer:
    """Frames and the transforms between them. ``T_parent_child`` per edge, times in ns."""

    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}
        self.conflicts: list[str] = []  # children seen with more than one parent (later ones ignored)
        # Edges that would close a loop (ignored): each as the frames of the loop, child first.
        self.cycles: list[tuple[str, ...]] = []
        self._not_unit: set[str] = set()  # edges already noted for a quaternion that is not of unit norm

    def add(
        self, parent: str, child: str, stamp_ns: int, T_parent_child: NDArray[np.float64], static: bool
    ) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self._edges.get(child)
        if edge is None:
            up = self.ancestors(parent)
            if child in up:
                # parent → child would close a loop: a lookup through it would take the reverse
                # edge for the forward one. Kept out of the tree and reported.
                loop = (child, *up[: up.index(child) + 1])
                if loop not in self.cycles:
                    self.cycles.append(loop)
                return
            edge = self._edges[child] = _Edge(parent, static)
        elif edge.parent != parent:
            msg = f"{child} has parents {edge.parent} and {parent}"
            if msg not in self.conflicts:
                self.conflicts.append(msg)
            return
        if static or edge.static:
            edge.static = True
            edge.stamps, edge.transforms = [stamp_ns], [np.asarray(T_parent_child, dtype=float)]
            return
        if edge.stamps and stamp_ns < edge.stamps[-1]:
            edge._sorted = False
        edge.stamps.append(int(stamp_ns))
        edge.transforms.append(np.asarray(T_parent_child, dtype=float))

    def add_message(self, msg: object, static: bool) -> None:
        """Add every transform of a decoded ``tf2_msgs/msg/TFMessage``."""
        for ts in msg.transforms:  # type: ignore[attr-defined]
            tr, q = ts.transform.translation, ts.transform.rotation
            stamp = int(ts.header.stamp.sec) * 1_000_000_000 + int(ts.header.stamp.nanosec)
            t, quat = np.array([tr.x, tr.y, tr.z], float), np.array([q.x, q.y, q.z, q.w], float)
            norm = float(np.linalg.norm(quat))
            if not (np.all(np.isfinite(t)) and math.isfinite(norm) and norm > 1e-6):
                # A transform that is no rigid motion: ignored (and said) rather than a NaN pose.
                msg_ = (
                    f"{ts.header.frame_id} → {ts.child_frame_id} ignored: translation {t.tolist()}, "
                    f"quaternion {quat.tolist()} (not finite, or zero)"
                )
                if msg_ not in self.conflicts:
                    self.conflicts.append(msg_)
                continue
            if (
                abs(norm - 1.0) > _UNIT_TOLERANCE
            ):  # used normalized, but a writer that gets this wrong may get more wrong
                edge_name = f"{ts.header.frame_id} → {ts.child_frame_id}"
                if edge_name not in self._not_unit:  # once per edge
                    self._not_unit.add(edge_name)
                    self.conflicts.append(
                        f"{edge_name}: a quaternion of norm {norm:.4g} (not a unit quaternion), used normalized"
                    )
            T = make_transform(t, quat)
            self.add(ts.header.frame_id, ts.child_frame_id, stamp, T, static)

    @property
    def frames(self) -> set[str]:
        out = set(self._edges)
        out.update(e.parent for e in self._edges.values())
        return out

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(frame)
        return edge.parent if edge else None

    def is_static(self, frame: str) -> bool:
        """Whether the edge from ``frame`` to its parent is static."""
        edge = self._edges.get(frame)
        return bool(edge and edge.static)

    def ancestors(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root of its tree."""
        out = [frame]
        while (p := self.parent(out[-1])) is not None and p not in out:
            out.append(p)
        return out

    def moves(self, target: str, source: str) -> bool:
        """Whether ``T_target_source`` can change over time: a dynamic edge lies between them."""
        up_s, up_t = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            return False
        path = up_s[: up_s.index(common)] + up_t[: up_t.index(common)]
        return any(not self.is_static(f) for f in path)

    def root(self, frame: str) -> str:
        return self.ancestors(frame)[-1]

    def _edge_at(self, child: str, stamp_ns: int | None, tolerance_ns: int) -> NDArray[np.float64]:
        edge = self._edges[child]
        if edge.static:
            return edge.transforms[0]
        if not edge._sorted:
            order = np.argsort(edge.stamps, kind="stable")
            edge.stamps = [edge.stamps[i] for i in order]
            edge.transforms = [edge.transforms[i] for i in order]
            edge._sorted = True
        if stamp_ns is None:
            raise TransformLookupError(f"{edge.parent} → {child} changes over time; a time is needed")
        stamps = edge.stamps
        i = int(np.searchsorted(stamps, stamp_ns))
        near = min(
            (abs(stamps[j] - stamp_ns) for j in (i - 1, i) if 0 <= j < len(stamps)),
            default=None,
        )
        if near is None or near > tolerance_ns:
            gap = "no sample" if near is None else f"nearest {near / 1e6:.0f} ms away"
            raise TransformLookupError(
                f"no /tf sample of {edge.parent} → {child} within {tolerance_ns / 1e6:g} ms ({gap})"
            )
        if 0 < i < len(stamps):
            t0, t1 = stamps[i - 1], stamps[i]
            s = 0.0 if t1 == t0 else (stamp_ns - t0) / (t1 - t0)
            return interpolate_transforms(edge.transforms[i - 1], edge.transforms[i], s)
        return edge.transforms[min(i, len(stamps) - 1)]

    def lookup(
        self, target: str, source: str, stamp_ns: int | None = None, tolerance_ns: int = 20_000_000
    ) -> NDArray[np.float64]:
        """``T_target_source`` (4, 4) at ``stamp_ns``; ``stamp_ns=None`` only through static edges.

        Raises :class:`TransformLookupError` with the reason when the frames aren't connected or a
        dynamic edge has no sample within ``tolerance_ns``.
        """
        up_s, up_t = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            raise TransformLookupError(f"{source} and {target} are not connected in tf")
        T_common_source = np.eye(4)
        for child in up_s[: up_s.index(common)]:
            T_common_source = self._edge_at(child, stamp_ns, tolerance_ns) @ T_common_source
        T_common_target = np.eye(4)
        for child in up_t[: up_t.index(common)]:
            T_common_target = self._edge_at(child, stamp_ns, tolerance_ns) @ T_common_target
        return invert(T_common_target) @ T_common_source
