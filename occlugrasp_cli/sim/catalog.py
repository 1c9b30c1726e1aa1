"""The built-in scenes as ``occlugrasp sim scenes`` lists them: one summary a scene, and its text lines."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from .scene import BUILTIN_SCENES, load_scene

__all__ = ["scene_lines", "scene_summaries"]


def scene_summaries(names: Iterable[str] = BUILTIN_SCENES) -> list[dict[str, Any]]:
    """For each scene (built-in name or file): its name, robot, object names by role, and handles."""
    rows = []
    for name in names:
        scene = load_scene(name)
        roles: dict[str, list[str]] = {}
        for obj in scene.objects:
            roles.setdefault(obj.role, []).append(obj.name)
        rows.append({"name": name, "robot": scene.robot, "objects": roles, "handles": len(scene.handles())})
    return rows


def scene_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line a summary: the name (in a column as wide as the longest), the robot, the graspables
    and what they are among (occluders, then supports)."""
    width = max((len(r["name"]) for r in rows), default=0)
    lines = []
    for r in rows:
        hidden = ", ".join(r["objects"].get("graspable", []))
        among = ", ".join(r["objects"].get("occluder", []) + r["objects"].get("support", []))
        lines.append(f"{r['name']:<{width}} {r['robot']}: graspable {hidden}; among {among}")
    return lines
