"""The built-in scenes as ``occlugrasp sim scenes`` lists them: one summary a scene (report.text formats it)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from .scene import BUILTIN_SCENES, load_scene

__all__ = ["scene_summaries"]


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
